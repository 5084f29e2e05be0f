"""L_HSR's statistics kernel as a PyTorch custom operator: torch.library's checks, and a full-graph compile.

The loss is the kernel's statistics (constants) inside an exact torch expression, so with the
kernel as one opaque op torch.compile traces the whole loss; its value and gradients must be
the eager ones.
"""

from __future__ import annotations

import torch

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

    def run(fn):
        leaves = [d["joints"].clone().requires_grad_(), d["scale"].clone().requires_grad_()]
        value = fn(*leaves)
        value.backward()
        return value.detach(), [x.grad for x in leaves]

    torch._dynamo.reset()
    value, grads = run(torch.compile(loss, fullgraph=True, backend="aot_eager"))
    value_eager, grads_eager = run(loss)
    assert value_eager > 0  # some hidden points lie in front of the joints: the test has a signal
    torch.testing.assert_close(value, value_eager, rtol=1e-12, atol=0)
    for g, g_eager in zip(grads, grads_eager, strict=True):
        torch.testing.assert_close(g, g_eager, rtol=1e-10, atol=1e-14)
