"""L3D, Lcontact and Lsmooth kernels: against the torch references, finite differences, edge cases."""

from __future__ import annotations

import pytest
import torch
from loss_helpers import matches_reference, random_cameras

from coin_warp.kernels import reference_losses as ref
from coin_warp.kernels.contact import contact_loss
from coin_warp.kernels.joints3d import joints3d_loss
from coin_warp.kernels.smoothness import camera_smoothness_loss, smoothness_loss
from coin_warp.validate import InputError


def _randn(*shape, dtype, device, seed=0, grad=False):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(*shape, generator=g, dtype=torch.float64).to(device=device, dtype=dtype).requires_grad_(grad)


def _rand(*shape, dtype, device, seed=0, grad=False):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(*shape, generator=g, dtype=torch.float64).to(device=device, dtype=dtype).requires_grad_(grad)


# ---------------------------------------------------------------- L3D


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("frames", [(7,), (2, 4)])
@pytest.mark.parametrize("with_rotation", [False, True])
def test_joints3d_matches_reference(device, dtype, frames, with_rotation):
    X = _randn(*frames, 24, 3, dtype=dtype, device=device, grad=True)
    Y = _randn(*frames, 24, 3, dtype=dtype, device=device, seed=1)
    conf = _rand(*frames, 24, dtype=dtype, device=device, seed=2)
    R = random_cameras(frames, dtype, device)[0].requires_grad_() if with_rotation else None
    wrt = (X, R) if with_rotation else (X,)
    for root in (0, 5):
        _, grads = matches_reference(
            lambda root=root: joints3d_loss(X, Y, conf, rotation=R, root=root),
            lambda root=root: ref.joints3d_loss(X, Y, conf, rotation=R, root=root),
            wrt,
            dtype,
        )
        assert all(float(g.abs().max()) > 0 for g in grads)


def test_joints3d_finite_differences(device):
    X = _randn(3, 6, 3, dtype=torch.float64, device=device, grad=True)
    Y = _randn(3, 6, 3, dtype=torch.float64, device=device, seed=1)
    conf = _rand(3, 6, dtype=torch.float64, device=device, seed=2)
    R = _randn(3, 3, 3, dtype=torch.float64, device=device, seed=3, grad=True)  # any matrix will do
    assert torch.autograd.gradcheck(lambda X, R: joints3d_loss(X, Y, conf, rotation=R, root=2), (X, R))


def test_joints3d_edge_cases(device):
    X = _randn(4, 24, 3, dtype=torch.float32, device=device, grad=True)
    Y = _randn(4, 24, 3, dtype=torch.float32, device=device, seed=1)
    loss = joints3d_loss(X, Y, torch.zeros(4, 24, device=device))
    loss.backward()
    assert float(loss.detach()) == 0.0 and float(X.grad.abs().max()) == 0.0
    # a translated copy of the target costs nothing: the loss is root-relative
    shifted = Y + torch.tensor([1.0, -2.0, 3.0], device=device)
    assert float(joints3d_loss(shifted, Y, torch.ones(4, 24, device=device))) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(InputError, match="root"):
        joints3d_loss(X, Y, torch.ones(4, 24, device=device), root=24)
    with pytest.raises(InputError, match="target"):
        joints3d_loss(X, Y[:, :5], torch.ones(4, 24, device=device))
    with pytest.raises(InputError, match="rotation"):
        joints3d_loss(X, Y, torch.ones(4, 24, device=device), rotation=torch.eye(3, device=device))


# ---------------------------------------------------------------- Lcontact


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("windows", [None, 3])
def test_contact_matches_reference(device, dtype, windows):
    lead = (windows,) if windows else ()
    X = _randn(*lead, 6, 24, 3, dtype=dtype, device=device, grad=True)
    c = _rand(*lead, 6, 4, dtype=dtype, device=device, seed=1, grad=True)
    _, grads = matches_reference(lambda: contact_loss(X, c), lambda: ref.contact_loss(X, c), (X, c), dtype)
    assert all(float(g.abs().max()) > 0 for g in grads)
    # only the contact joints receive a gradient
    others = [j for j in range(24) if j not in (7, 8, 10, 11)]
    assert float(grads[0][..., others, :].abs().max()) == 0.0


def test_contact_custom_joints_and_finite_differences(device):
    X = _randn(2, 4, 5, 3, dtype=torch.float64, device=device, grad=True)
    c = _rand(2, 4, 2, dtype=torch.float64, device=device, seed=1, grad=True)
    assert torch.autograd.gradcheck(lambda X, c: contact_loss(X, c, contact_joints=(4, 1)), (X, c))
    matches_reference(
        lambda: contact_loss(X, c, contact_joints=(4, 1)),
        lambda: ref.contact_loss(X, c, contact_joints=(4, 1)),
        (X, c),
        torch.float64,
    )


def test_contact_edge_cases(device):
    X = _randn(5, 24, 3, dtype=torch.float32, device=device, grad=True)
    loss = contact_loss(X, torch.zeros(5, 4, device=device))
    loss.backward()
    assert float(loss.detach()) == 0.0 and float(X.grad.abs().max()) == 0.0
    # a foot lifting off (contact on t, none on t+1) is not held back
    lift = torch.zeros(5, 4, device=device)
    lift[:3] = 1.0
    moving = X.detach().clone()
    moving[3:, 7] += 1.0
    assert float(contact_loss(moving, lift)) == pytest.approx(float(contact_loss(X.detach(), lift)), rel=1e-6)
    with pytest.raises(InputError, match="2 frames"):
        contact_loss(X[:1], torch.ones(1, 4, device=device))
    with pytest.raises(InputError, match="0, 1"):
        contact_loss(X, torch.full((5, 4), 1.5, device=device))
    with pytest.raises(InputError, match="contact_joints"):
        contact_loss(X, torch.ones(5, 2, device=device), contact_joints=(7, 7))
    with pytest.raises(InputError, match="one joint"):
        contact_loss(X[:, :0], torch.ones(5, 0, device=device), contact_joints=())
    # no contact labels at all: nothing to hold still
    assert float(contact_loss(X.detach(), torch.ones(5, 0, device=device), contact_joints=())) == 0.0


# ---------------------------------------------------------------- Lsmooth


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_smoothness_matches_reference(device, dtype):
    X = _randn(3, 8, 24, 3, dtype=dtype, device=device, grad=True)
    matches_reference(lambda: smoothness_loss(X, batched=True), lambda: ref.smoothness_loss(X), (X,), dtype)
    x = _randn(9, 5, dtype=dtype, device=device, grad=True)
    matches_reference(lambda: smoothness_loss(x), lambda: ref.smoothness_loss(x), (x,), dtype)


def test_smoothness_finite_differences_and_edge_cases(device):
    x = _randn(2, 5, 4, dtype=torch.float64, device=device, grad=True)
    assert torch.autograd.gradcheck(lambda x: smoothness_loss(x, batched=True), (x,))
    # constant-velocity motion has no acceleration
    t = torch.arange(6, dtype=torch.float64, device=device)
    line = torch.stack([t, 2 * t, -t], dim=-1)
    assert float(smoothness_loss(line)) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InputError, match="3 frames"):
        smoothness_loss(line[:2])
    with pytest.raises(InputError, match="feature"):
        smoothness_loss(line[:, :0])


def test_camera_smoothness(device):
    R, t = random_cameras((2, 6), torch.float64, device)
    R.requires_grad_()
    t.requires_grad_()
    features = lambda: torch.cat([0.5 * R.reshape(2, 6, 9), t], dim=-1)  # noqa: E731
    matches_reference(
        lambda: camera_smoothness_loss(R, t, rotation_weight=0.5),
        lambda: ref.smoothness_loss(features()),
        (R, t),
        torch.float64,
    )
    with pytest.raises(InputError, match="R_c2w"):
        camera_smoothness_loss(R[0, 0], t[0, 0])
