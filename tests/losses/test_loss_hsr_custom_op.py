"""L_HSR's statistics kernel as a PyTorch custom operator: torch.library's checks, and a full-graph compile.

The loss is the kernel's statistics (constants) inside an exact torch expression, so with the
kernel as one opaque op torch.compile traces the whole loss; its value and gradients must be
the eager ones.
"""

from __future__ import annotations

import torch
from loss_helpers import compiles_like_eager

from coin_warp.bench.losses import scene_problem
from coin_warp.kernels.scene import hsr_loss, hsr_statistics_op


def test_opcheck(device):
    d = scene_problem(6, 200, device, dtype=torch.float64)
    n, nj = d["joints"].shape[:2]
    args = (
        d["points"], d["R"], d["c"], d["scale"].reshape(1),
        d["K"].new_tensor([[1000.0, 1000.0, 640.0, 360.0]]).expand(n, 4).contiguous(),
        torch.rand(n, nj, 2, dtype=torch.float64, device=device) * 1000.0, d["joints"][..., 2].contiguous(),
        d["seen"].to(torch.uint8), d["K"].new_tensor([[300.0, 100.0, 900.0, 700.0]]).expand(n, 4).contiguous(),
        torch.zeros(1, 1, 1, dtype=torch.uint8, device=device), False, 0.05, 2,
    )  # fmt: skip
    torch.library.opcheck(hsr_statistics_op, args, test_utils=("test_schema", "test_faketensor"))
    counts, offsets = hsr_statistics_op(*args)
    assert counts.shape == (n, 2, nj) and offsets.shape == (n, 2, 3) and int(counts.sum()) > 0


def test_compiles_whole_with_the_eager_value_and_gradients(device):
    d = scene_problem(8, 400, device, dtype=torch.float64)

    def loss(joints, scale):
        return hsr_loss(d["points"], d["R"], d["c"], scale, joints, d["K"], d["seen"], check_values=False)

    value = compiles_like_eager(loss, [d["joints"], d["scale"]], rtol=1e-10)
    assert value > 0  # some hidden points lie in front of the joints: the test has a signal
