"""L2D kernel: against the torch reference, finite differences, behind-camera safety, bad input."""

from __future__ import annotations

import pytest
import torch
from loss_helpers import INTRINSICS, matches_reference, random_cameras

from coin_warp.kernels import reference_losses as ref
from coin_warp.kernels.reprojection import reprojection_loss
from coin_warp.validate import InputError


def _problem(frames, nk, dtype, device, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = (0.5 * torch.randn(*frames, nk, 3, generator=g, dtype=torch.float64)).to(device=device, dtype=dtype)
    R, t = random_cameras(frames, dtype, device, seed=seed)
    K = torch.tensor(INTRINSICS, dtype=dtype, device=device)
    kp = (torch.tensor([320.0, 240.0]) + 80 * torch.randn(*frames, nk, 2, generator=g)).to(device=device, dtype=dtype)
    conf = torch.rand(*frames, nk, generator=g, dtype=torch.float64).to(device=device, dtype=dtype)
    return X.requires_grad_(), R.requires_grad_(), t.requires_grad_(), K, kp, conf


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("frames", [(9,), (2, 5)])
def test_matches_reference(device, dtype, frames):
    X, R, t, K, kp, conf = _problem(frames, 17, dtype, device)
    kw = dict(sigma=60.0, conf_threshold=0.3, near=0.05)
    value, grads = matches_reference(
        lambda: reprojection_loss(X, R, t, K, kp, conf, **kw),
        lambda: ref.reprojection_loss(X, R, t, K, kp, conf, **kw),
        (X, R, t),
        dtype,
    )
    assert float(value) > 0 and all(float(g.abs().max()) > 0 for g in grads)


def test_per_frame_intrinsics(device):
    X, R, t, K, kp, conf = _problem((6,), 5, torch.float64, device)
    Ks = K.expand(6, 3, 3).clone()
    Ks[:, 0, 0] += torch.arange(6, device=device, dtype=Ks.dtype) * 10
    matches_reference(
        lambda: reprojection_loss(X, R, t, Ks, kp, conf),
        lambda: ref.reprojection_loss(X, R, t, Ks, kp, conf),
        (X, R, t),
        torch.float64,
    )


def test_finite_differences(device):
    X, R, t, K, kp, conf = _problem((3,), 4, torch.float64, device)
    assert torch.autograd.gradcheck(lambda X, R, t: reprojection_loss(X, R, t, K, kp, conf, sigma=50.0), (X, R, t))


def test_zero_confidence_gives_zero(device):
    X, R, t, K, kp, conf = _problem((4,), 6, torch.float32, device)
    loss = reprojection_loss(X, R, t, K, kp, torch.zeros_like(conf))
    loss.backward()
    assert float(loss.detach()) == 0.0
    assert all(float(g.abs().max()) == 0.0 for g in (X.grad, R.grad, t.grad))


def test_confidence_threshold_drops_keypoints(device):
    X, R, t, K, kp, conf = _problem((4,), 6, torch.float64, device)
    low = conf.clone()
    low[:, :3] = 0.29
    kept = low.clone()
    kept[:, :3] = 0.0
    with torch.no_grad():
        dropped = reprojection_loss(X, R, t, K, kp, low, conf_threshold=0.3)
        zeroed = reprojection_loss(X, R, t, K, kp, kept, conf_threshold=0.3)
    assert float(dropped) == pytest.approx(float(zeroed))


def test_points_at_and_behind_the_camera_are_safe(device):
    dtype = torch.float32
    X, R, t, K, kp, conf = _problem((3,), 4, dtype, device)
    eye = torch.eye(3, dtype=dtype, device=device).expand(3, 3, 3).contiguous().requires_grad_()
    zero_t = torch.zeros(3, 3, dtype=dtype, device=device, requires_grad=True)
    # depth exactly 0, slightly in front (below the near plane), and behind the camera
    pts = torch.tensor(
        [[0.1, 0.1, 0.0], [0.2, -0.1, 1e-7], [0.3, 0.2, -2.0], [0.0, 0.0, 3.0]], dtype=dtype, device=device
    )
    pts = pts.expand(3, 4, 3).contiguous().requires_grad_()
    loss = reprojection_loss(pts, eye, zero_t, K, kp, torch.ones_like(conf))
    loss.backward()
    assert torch.isfinite(loss)
    for g in (pts.grad, eye.grad, zero_t.grad):
        assert torch.isfinite(g).all()
    assert float(pts.grad[:, :3].abs().max()) == 0.0  # culled points: no gradient
    assert float(pts.grad[:, 3].abs().max()) > 0.0  # the visible one still pulls


def test_gradient_is_bounded_near_the_near_plane(device):
    dtype = torch.float64
    K = torch.tensor(INTRINSICS, dtype=dtype, device=device)
    eye = torch.eye(3, dtype=dtype, device=device).unsqueeze(0)
    t = torch.zeros(1, 3, dtype=dtype, device=device)
    kp = torch.tensor([[[320.0, 240.0]]], dtype=dtype, device=device)
    grads = []
    for z in (0.05, 0.051, 0.06, 0.1):
        p = torch.tensor([[[0.02, 0.01, z]]], dtype=dtype, device=device, requires_grad=True)
        reprojection_loss(
            p, eye, t, K, kp, torch.ones(1, 1, dtype=dtype, device=device), sigma=100.0, near=0.05
        ).backward()
        grads.append(float(p.grad.abs().max()))
    # Geman-McClure saturates: |d rho/d e| <= 1, so the gradient stays below 2 sigma f / near
    assert max(grads) < 2 * 100.0 * 520.0 / 0.05


def test_bad_input_is_rejected(device):
    X, R, t, K, kp, conf = _problem((4,), 6, torch.float32, device)
    with pytest.raises(InputError, match="t_w2c"):
        reprojection_loss(X, R, t[:3], K, kp, conf)
    with pytest.raises(InputError, match="keypoints2d"):
        reprojection_loss(X, R, t, K, kp.double(), conf)
    with pytest.raises(InputError, match="conf"):
        reprojection_loss(X, R, t, K, kp, -conf)
    bad = X.detach().clone()
    bad[1, 2, 0] = float("nan")
    with pytest.raises(InputError, match="points_world"):
        reprojection_loss(bad, R, t, K, kp, conf)
    with pytest.raises(InputError, match="K"):
        reprojection_loss(X, R, t, K[:2], kp, conf)
