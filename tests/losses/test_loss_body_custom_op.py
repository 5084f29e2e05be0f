"""The fused body losses as a PyTorch custom operator: torch.library's checks, and a full-graph compile.

``coin_warp::body_losses`` (and its backward op) must satisfy the dispatcher's contract
(schema, fake tensors, registered autograd), so that torch.compile can trace a fitting step
through the Warp kernels without a graph break; the compiled values and gradients must be
the eager ones.
"""

from __future__ import annotations

import pytest
import torch

from coin_warp.bench.losses import body_problem
from coin_warp.kernels.body_losses import STRATEGIES, body_losses, body_losses_backward_op, body_losses_op


def _op_inputs(d, strategy, shared=True):
    """The op's flattened arguments for a (T, J, 3) problem, as body_losses builds them."""
    nj = d["joints"].shape[-2]
    n = d["joints"].numel() // (3 * nj)
    joints = d["joints"].reshape(n, nj, 3).clone().requires_grad_()
    points = joints if shared else (joints.detach() + 0.01).requires_grad_()
    index = torch.tensor([7, 8, 10, 11], dtype=torch.int32, device=joints.device)
    return (
        points,
        d["R"].reshape(n, 3, 3).clone().requires_grad_(),
        d["t"].reshape(n, 3).clone().requires_grad_(),
        joints,
        d["contact"].reshape(n, 4).clone().requires_grad_(),
        d["K"].reshape(1, 3, 3).expand(n, 3, 3).contiguous(),
        d["keypoints"].reshape(n, nj, 2),
        d["kp_conf"].reshape(n, nj),
        d["joints3d"].reshape(n, nj, 3),
        d["j3d_conf"].reshape(n, nj),
        index,
        100.0,
        0.3,
        0.05,
        0,
        n,
        1.0 / n,
        1.0 / (n - 1),
        1.0 / (n - 2),
        shared,
        strategy,
    )


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("shared", [True, False])
def test_opcheck(device, strategy, shared):
    d = body_problem(9, device, dtype=torch.float64)
    args = _op_inputs(d, strategy, shared)
    # schema, fake (meta) implementation, autograd registration and their agreement
    torch.library.opcheck(
        body_losses_op, args, test_utils=("test_schema", "test_faketensor", "test_autograd_registration")
    )
    grad = torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=torch.float64, device=device)
    detached = tuple(a.detach() if isinstance(a, torch.Tensor) else a for a in args)
    torch.library.opcheck(body_losses_backward_op, (grad, *detached), test_utils=("test_schema", "test_faketensor"))


def test_backward_op_keypoints_share(device):
    # shared points: the keypoints' share is in the joints' gradient, and the points' slot is empty
    d = body_problem(9, device, dtype=torch.float64)
    grad = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64, device=device)
    shared = tuple(a.detach() if isinstance(a, torch.Tensor) else a for a in _op_inputs(d, "per_frame", True))
    apart = list(shared)
    apart[19] = False
    g_shared = body_losses_backward_op(grad, *shared)
    g_apart = body_losses_backward_op(grad, *apart)
    assert g_shared[0].numel() == 0
    # L2D alone (grad on term 0): apart, the joints get nothing from it and the points all of it
    assert torch.count_nonzero(g_apart[3]) == 0
    torch.testing.assert_close(g_shared[3], g_apart[0])


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_compiles_whole_with_the_eager_values_and_gradients(device, strategy):
    d = body_problem(18, device, dtype=torch.float64)
    d = {k: v if k == "K" else v.reshape(2, 9, *v.shape[2:]) for k, v in d.items()}  # two windows of 9 frames
    weights = torch.tensor([1e-3, 10.0, 100.0, 10.0], dtype=torch.float64, device=device)

    def loss(X, R, t, c):
        values = body_losses(
            X, R, t, d["K"], d["keypoints"], d["kp_conf"], d["joints3d"], d["j3d_conf"], c,
            check_values=False, strategy=strategy,
        )  # fmt: skip
        return (weights * values).sum()

    def run(fn):
        leaves = [d[k].clone().requires_grad_() for k in ("joints", "R", "t", "contact")]
        value = fn(*leaves)
        value.backward()
        return value.detach(), [x.grad for x in leaves]

    torch._dynamo.reset()
    # fullgraph: any graph break (an op dynamo cannot trace) is an error, not a silent fallback
    compiled = torch.compile(loss, fullgraph=True, backend="aot_eager")
    value, grads = run(compiled)
    value_eager, grads_eager = run(loss)
    torch.testing.assert_close(value, value_eager, rtol=1e-12, atol=0)
    for g, g_eager in zip(grads, grads_eager, strict=True):
        torch.testing.assert_close(g, g_eager, rtol=1e-12, atol=1e-15)


def test_smoothness_op_and_the_camera_smoothness_compile_whole(device):
    from coin_warp.kernels.smoothness import camera_smoothness_loss, smoothness_op

    g = torch.Generator().manual_seed(3)
    x = torch.randn(2, 7, 5, generator=g, dtype=torch.float64).to(device).requires_grad_()
    checks = ("test_schema", "test_faketensor", "test_autograd_registration")
    torch.library.opcheck(smoothness_op, (x,), test_utils=checks)
    R = torch.linalg.qr(torch.randn(9, 3, 3, generator=g, dtype=torch.float64))[0].to(device)
    t = torch.randn(9, 3, generator=g, dtype=torch.float64).to(device)

    def loss(R, t):
        return camera_smoothness_loss(R, t, rotation_weight=0.5, check_values=False)

    def run(fn):
        leaves = [R.clone().requires_grad_(), t.clone().requires_grad_()]
        value = fn(*leaves)
        value.backward()
        return value.detach(), [v.grad for v in leaves]

    torch._dynamo.reset()
    value, grads = run(torch.compile(loss, fullgraph=True, backend="aot_eager"))
    value_eager, grads_eager = run(loss)
    torch.testing.assert_close(value, value_eager, rtol=1e-12, atol=0)
    for a, b in zip(grads, grads_eager, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-15)
