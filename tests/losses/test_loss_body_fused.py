"""The fused body-loss kernel: each of its four values and their gradients against the references."""

from __future__ import annotations

import pytest
import torch
from loss_helpers import matches_reference

from coin_warp.bench.losses import body_problem
from coin_warp.kernels import reference_losses as ref
from coin_warp.kernels.body_losses import BODY_TERMS, STRATEGIES, body_losses
from coin_warp.validate import InputError


def _leaves(d):
    return [d[k].clone().requires_grad_() for k in ("joints", "R", "t", "contact")]


def _reference_values(X, R, t, c, d, points=None):
    points = X if points is None else points
    return torch.stack(
        [
            ref.reprojection_loss(points, R, t, d["K"], d["keypoints"], d["kp_conf"]),
            ref.joints3d_loss(X, d["joints3d"], d["j3d_conf"], rotation=R),
            ref.contact_loss(X, c),
            ref.smoothness_loss(X),
        ]
    )


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("frames", [7, 256])
def test_each_term_matches_reference(device, dtype, frames, strategy):
    d = body_problem(frames, device, dtype=dtype)  # 256 frames: two windows of 128
    X, R, t, c = _leaves(d)

    def values():
        return body_losses(
            X, R, t, d["K"], d["keypoints"], d["kp_conf"], d["joints3d"], d["j3d_conf"], c, strategy=strategy
        )

    assert values().shape == (len(BODY_TERMS),)
    for i in range(len(BODY_TERMS)):
        matches_reference(lambda i=i: values()[i], lambda i=i: _reference_values(X, R, t, c, d)[i], (X, R, t, c), dtype)
    # the weighted sum, as a fitting stage uses it
    w = torch.tensor([1e-3, 10.0, 5.0, 2.0], dtype=dtype, device=device)
    matches_reference(
        lambda: (w * values()).sum(), lambda: (w * _reference_values(X, R, t, c, d)).sum(), (X, R, t, c), dtype
    )


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_strided_upstream_gradients(device, strategy):
    # the backward reads the (4,) upstream gradient as it comes: stride 0 from loss.sum(),
    # stride 2 from a stack's backward (one column of a (4, 2) gradient), values distinct
    d = body_problem(6, device, dtype=torch.float64)
    X, R, t, c = _leaves(d)
    W = torch.tensor([[1e-3, 7.0], [3.0, 5.0], [2.0, 1.0], [0.5, 9.0]], dtype=torch.float64, device=device)

    upstreams = (
        lambda values: values.sum(),
        lambda values: (torch.stack([values, values.detach() ** 2], dim=1) * W).sum(),
    )
    for upstream in upstreams:

        def ours(upstream=upstream):
            observed = (d["K"], d["keypoints"], d["kp_conf"], d["joints3d"], d["j3d_conf"])
            return upstream(body_losses(X, R, t, *observed, c, strategy=strategy))

        def theirs(upstream=upstream):
            return upstream(_reference_values(X, R, t, c, d))

        matches_reference(ours, theirs, (X, R, t, c), torch.float64)


@pytest.mark.parametrize("strategy", STRATEGIES)
@pytest.mark.parametrize(
    "num_points", [10, 30, 40]
)  # fewer and more keypoints than joints (40: more than a CUDA block of lanes)
def test_separate_keypoint_points_and_finite_differences(device, strategy, num_points):
    d = body_problem(5, device, dtype=torch.float64)
    X, R, t, c = _leaves(d)
    take = torch.arange(num_points, device=device) % X.shape[-2]
    P = (X.detach()[..., take, :] + 0.01 * (1 + take[:, None] // X.shape[-2])).requires_grad_()
    kp, conf = d["keypoints"][..., take, :], d["kp_conf"][..., take]
    w = torch.tensor([1e-4, 1.0, 1.0, 1.0], dtype=torch.float64, device=device)

    def fn(X, P, R, t, c):
        values = body_losses(
            X,
            R,
            t,
            d["K"],
            kp,
            conf,
            d["joints3d"],
            d["j3d_conf"],
            c,
            keypoints_world=P,
            check_values=False,
            strategy=strategy,
        )
        return (w * values).sum()

    assert torch.autograd.gradcheck(fn, (X, P, R, t, c))
    expected = _reference_values(X, R, t, c, {**d, "keypoints": kp, "kp_conf": conf}, points=P)
    values = body_losses(
        X, R, t, d["K"], kp, conf, d["joints3d"], d["j3d_conf"], c, keypoints_world=P, strategy=strategy
    )
    torch.testing.assert_close(values, expected)


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_shared_points_windows_and_per_frame_cameras_finite_differences(device, strategy):
    # the 2D keypoints are the joints (one gradient buffer for both terms), two windows of 4
    # frames (contact and smoothness stop at the window's edge), a camera matrix per frame
    d = body_problem(8, device, dtype=torch.float64)
    X, R, t, c = (v.reshape(2, 4, *v.shape[2:]).detach().requires_grad_() for v in _leaves(d))
    names = ("keypoints", "kp_conf", "joints3d", "j3d_conf")
    kp, conf, j3d, j3d_conf = (d[k].reshape(2, 4, *d[k].shape[2:]) for k in names)
    K = d["K"].expand(2, 4, 3, 3).clone()
    K[1, :, 0, 0] = 900.0
    w = torch.tensor([1e-4, 1.0, 1.0, 1.0], dtype=torch.float64, device=device)

    def fn(X, R, t, c):
        return (w * body_losses(X, R, t, K, kp, conf, j3d, j3d_conf, c, check_values=False, strategy=strategy)).sum()

    assert torch.autograd.gradcheck(fn, (X, R, t, c))
    expected = torch.stack(
        [
            ref.reprojection_loss(X, R, t, K, kp, conf),
            ref.joints3d_loss(X, j3d, j3d_conf, rotation=R),
            ref.contact_loss(X, c),
            ref.smoothness_loss(X),
        ]
    )
    torch.testing.assert_close(body_losses(X, R, t, K, kp, conf, j3d, j3d_conf, c, strategy=strategy), expected)


def test_bad_input_is_rejected(device):
    d = body_problem(5, device)
    args = [d[k] for k in ("joints", "R", "t", "K", "keypoints", "kp_conf", "joints3d", "j3d_conf", "contact")]
    with pytest.raises(InputError, match="contact"):
        body_losses(*args[:-1], args[-1][..., :2])
    with pytest.raises(InputError, match="3 frames"):
        body_losses(*[a[:, :2] if a.dim() > 2 else a for a in args])
    with pytest.raises(InputError, match="strategy"):
        body_losses(*args, strategy="per_joint")
