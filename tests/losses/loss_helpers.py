"""Helpers shared by the loss-kernel tests: a kernel-vs-reference comparison, a compiled-vs-eager one, cameras."""

from __future__ import annotations

import torch

from coin_warp.geometry.rotations import axis_angle_to_matrix

TOLERANCES = {torch.float64: dict(rtol=1e-9, atol=1e-10), torch.float32: dict(rtol=2e-4, atol=1e-5)}


def matches_reference(kernel_fn, reference_fn, wrt, dtype):
    """Assert that ``kernel_fn()`` and ``reference_fn()`` agree in value and in gradient w.r.t. ``wrt``.

    Returns the kernel's (value, gradients), detached.
    """
    value = kernel_fn()
    grads = torch.autograd.grad(value, wrt, allow_unused=True)
    ref_value = reference_fn()
    ref_grads = torch.autograd.grad(ref_value, wrt, allow_unused=True)
    tol = TOLERANCES[dtype]
    torch.testing.assert_close(value, ref_value, **tol)
    for g, rg in zip(grads, ref_grads, strict=True):
        g = torch.zeros_like(rg) if g is None else g
        rg = torch.zeros_like(g) if rg is None else rg
        scale = max(1.0, float(rg.abs().max())) if rg.numel() else 1.0
        torch.testing.assert_close(g / scale, rg / scale, **tol)
    return value.detach(), grads


def compiles_like_eager(loss_fn, leaves, *, rtol=1e-12, atol=1e-14):
    """Assert that ``torch.compile(loss_fn, fullgraph=True)`` runs and equals eager in value and gradients.

    ``fullgraph``: a graph break (an op dynamo cannot trace, e.g. a bare Warp launch) is an
    error, not a silent fallback. ``aot_eager`` traces forward and backward without a C++
    compiler. Returns the eager value.
    """

    def run(fn):
        inputs = [x.detach().clone().requires_grad_() for x in leaves]
        value = fn(*inputs)
        value.backward()
        return value.detach(), [x.grad for x in inputs]

    torch._dynamo.reset()
    value, grads = run(torch.compile(loss_fn, fullgraph=True, backend="aot_eager"))
    value_eager, grads_eager = run(loss_fn)
    torch.testing.assert_close(value, value_eager, rtol=rtol, atol=0)
    for g, g_eager in zip(grads, grads_eager, strict=True):
        torch.testing.assert_close(g, g_eager, rtol=rtol, atol=atol)
    return value_eager


def random_cameras(frames: tuple[int, ...], dtype, device, *, distance: float = 4.0, seed: int = 0):
    """World-to-camera (R, t) looking at the origin from about ``distance`` metres."""
    g = torch.Generator().manual_seed(seed)
    R = axis_angle_to_matrix(0.2 * torch.randn(*frames, 3, generator=g, dtype=torch.float64))
    t = torch.tensor([0.0, 0.0, distance], dtype=torch.float64)
    t = t + 0.1 * torch.randn(*frames, 3, generator=g, dtype=torch.float64)
    return R.to(device=device, dtype=dtype), t.to(device=device, dtype=dtype)


INTRINSICS = [[500.0, 0.0, 320.0], [0.0, 520.0, 240.0], [0.0, 0.0, 1.0]]
