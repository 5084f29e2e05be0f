"""The fused body terms can be captured in a CUDA graph and replayed (a fitting loop's fast path)."""

import pytest
import torch

from coin_warp.bench.losses import body_problem, graph_replay
from coin_warp.kernels.body_losses import STRATEGIES, body_losses


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_fused_body_terms_replay_as_a_cuda_graph(device, strategy):
    if device == "cpu":
        pytest.skip("CUDA graphs need a GPU")
    d = body_problem(256, device)
    X, R, t = (d[k].clone().requires_grad_() for k in ("joints", "R", "t"))
    observed = [d[k] for k in ("K", "keypoints", "kp_conf", "joints3d", "j3d_conf", "contact")]
    out = {}

    def step():
        values = body_losses(X, R, t, *observed, check_values=False, strategy=strategy)
        out["values"] = values
        out["grads"] = torch.autograd.grad(values.sum(), (X, R, t))

    replay = graph_replay(step)
    with torch.no_grad():
        X.add_(0.01 * torch.randn_like(X))  # new inputs in the same buffers
    replay()
    torch.cuda.synchronize()
    values = body_losses(X, R, t, *observed, check_values=False, strategy=strategy)
    grads = torch.autograd.grad(values.sum(), (X, R, t))
    torch.testing.assert_close(out["values"], values)
    for got, want in zip(out["grads"], grads, strict=True):
        torch.testing.assert_close(got, want)
