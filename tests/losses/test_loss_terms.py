"""Loss terms: one interface over the kernels, weights, the fused body terms, HSR's frames."""

from __future__ import annotations

import pytest
import torch

from coin_warp.bench.losses import body_problem
from coin_warp.fit.terms import (
    BetaTerm,
    BodyTerms,
    CameraSmoothnessTerm,
    ContactTerm,
    HSRTerm,
    Joints3DTerm,
    JointSmoothnessTerm,
    LocalSmoothnessTerm,
    LossInputs,
    ReprojectionTerm,
)
from coin_warp.geometry.rigid import invert_rigid, scaled_camera, transform_points
from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.kernels.body_losses import STRATEGIES
from coin_warp.kernels.joints3d import joints3d_loss
from coin_warp.kernels.reprojection import reprojection_loss
from coin_warp.kernels.scene import hsr_loss
from coin_warp.validate import InputError


def _inputs(device, dtype=torch.float64):
    d = body_problem(6, device, dtype=dtype)
    return LossInputs(
        joints_world=d["joints"],
        R_w2c=d["R"],
        t_w2c=d["t"],
        K=d["K"],
        keypoints2d=d["keypoints"],
        keypoints_conf=d["kp_conf"],
        joints3d=d["joints3d"],
        joints3d_conf=d["j3d_conf"],
        contact=d["contact"],
        betas=torch.ones(1, 10, dtype=dtype, device=device),
    )


def test_terms_are_their_kernels_times_weight(device):
    x = _inputs(device)
    term = ReprojectionTerm(weight=0.5, sigma=80.0)
    expected = reprojection_loss(x.joints_world, x.R_w2c, x.t_w2c, x.K, x.keypoints2d, x.keypoints_conf, sigma=80.0)
    assert float(term(x)) == pytest.approx(0.5 * float(expected))
    assert float(Joints3DTerm(weight=2.0)(x)) == pytest.approx(
        2.0 * float(joints3d_loss(x.joints_world, x.joints3d, x.joints3d_conf, rotation=x.R_w2c))
    )
    assert float(BetaTerm()(x)) == pytest.approx(10.0)
    for t in (ContactTerm(), JointSmoothnessTerm(), CameraSmoothnessTerm()):
        assert torch.isfinite(t(x)) and float(t(x)) >= 0
    assert [t.name for t in (ReprojectionTerm(), Joints3DTerm(), HSRTerm(), BodyTerms())] == ["2d", "3d", "hsr", "body"]


def test_local_smoothness_ignores_the_root_path_and_matches_the_reference(device):
    from dataclasses import replace

    from coin_warp.kernels import reference_losses as ref

    x = _inputs(device)
    g = torch.Generator().manual_seed(0)
    wobble = 0.02 * torch.randn(x.joints_world.shape, generator=g, dtype=x.joints_world.dtype)
    x = replace(x, joints_world=x.joints_world + wobble.to(device))  # the local pose moves too
    joints = x.joints_world.detach().clone().requires_grad_(True)
    term = LocalSmoothnessTerm(weight=3.0)
    value = term(replace(x, joints_world=joints))
    local = joints[..., 1:, :] - joints[..., :1, :]  # (1, T, 23, 3): one window
    expected = 3.0 * ref.smoothness_loss(local)
    assert float(expected) > 0
    assert float(value) == pytest.approx(float(expected), rel=1e-10)
    (grad,) = torch.autograd.grad(value, joints)
    (expected_grad,) = torch.autograd.grad(expected, joints)
    torch.testing.assert_close(grad, expected_grad, rtol=1e-9, atol=1e-12)
    # any root path added to every joint (a turn's, an acceleration's) leaves it unchanged
    t = torch.arange(joints.shape[1], dtype=joints.dtype, device=device)
    path = torch.stack([0.3 * t**2, torch.sin(t), 0.1 * t**3], -1)[None, :, None, :]
    moved = term(replace(x, joints_world=x.joints_world + path))
    assert float(moved) == pytest.approx(float(term(x)), rel=1e-9)
    assert float(JointSmoothnessTerm()(replace(x, joints_world=x.joints_world + path))) > 10 * float(
        JointSmoothnessTerm()(x)
    )  # the world one is not


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_fused_body_terms_equal_the_separate_terms(device, strategy):
    x = _inputs(device)
    x.joints_world.requires_grad_()
    weights = {"2d": 1e-3, "3d": 10.0, "contact": 3.0, "smooth": 0.5}
    fused = BodyTerms(weights=weights, strategy=strategy)(x)
    separate = sum(
        t(x)
        for t in (
            ReprojectionTerm(weight=1e-3),
            Joints3DTerm(weight=10.0),
            ContactTerm(weight=3.0),
            JointSmoothnessTerm(weight=0.5),
        )
    )
    g_fused = torch.autograd.grad(fused, x.joints_world)[0]
    g_separate = torch.autograd.grad(separate, x.joints_world)[0]
    torch.testing.assert_close(fused, separate)
    torch.testing.assert_close(g_fused, g_separate)
    # a term left out weighs nothing
    with torch.no_grad():
        assert float(BodyTerms(weights={"3d": 1.0})(x)) == pytest.approx(float(Joints3DTerm()(x)))
    with pytest.raises(InputError, match="weights"):
        BodyTerms(weights={"2D": 1.0})


def test_missing_inputs_are_named(device):
    x = _inputs(device)
    x.contact = None
    with pytest.raises(InputError, match="contact"):
        ContactTerm()(x)
    with pytest.raises(InputError, match="points_slam"):
        HSRTerm()(x)


def test_hsr_term_reads_world_joints_through_the_world_cameras(device):
    # The metric camera of a SLAM camera is the world camera X_world = R0 s X_slam + t0 maps it to.
    dtype = torch.float64
    g = torch.Generator().manual_seed(0)
    T, P = 5, 300
    R_slam = axis_angle_to_matrix(0.05 * torch.randn(T, 3, generator=g, dtype=dtype)).to(device)
    t_slam = (0.05 * torch.randn(T, 3, generator=g, dtype=dtype)).to(device)
    s = torch.tensor(1.3, dtype=dtype, device=device)
    points = (torch.randn(P, 3, generator=g, dtype=dtype) * 0.6 + torch.tensor([0.0, 0.0, 1.4], dtype=dtype)).to(device)
    joints_slam_scaled = torch.randn(T, 24, 3, generator=g, dtype=dtype) * 0.3 + torch.tensor([0, 0, 2.0], dtype=dtype)
    joints_slam_scaled = joints_slam_scaled.to(device)
    R0 = axis_angle_to_matrix(torch.tensor([0.3, -0.2, 0.1], dtype=dtype)).to(device)
    t0 = torch.tensor([0.0, 1.5, 0.0], dtype=dtype, device=device)
    joints_world = transform_points(R0.expand(T, 3, 3), t0.expand(T, 3), joints_slam_scaled)
    seen = (torch.rand(T, P, generator=g) < 0.3).to(device)
    K = torch.tensor([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]], dtype=dtype, device=device)
    world_R_w2c, world_t_w2c = invert_rigid(R0 @ R_slam, s * t_slam @ R0.T + t0)
    x = LossInputs(
        joints_world=joints_world, K=K, points_slam=points, seen=seen, R_c2w_slam=R_slam, t_c2w_slam=t_slam, scale=s,
        R_w2c=world_R_w2c, t_w2c=world_t_w2c,
    )  # fmt: skip
    R_w2c, t_w2c = scaled_camera(R_slam, t_slam, s)
    expected = hsr_loss(points, R_slam, t_slam, s, transform_points(R_w2c, t_w2c, joints_slam_scaled), K, seen)
    value = HSRTerm()(x)
    assert float(value) > 0
    torch.testing.assert_close(value, expected)
    # given the camera-space joints, the term reads them as they are
    x.joints_cam = transform_points(R_w2c, t_w2c, joints_slam_scaled)
    torch.testing.assert_close(HSRTerm()(x), expected)


def test_invert_rigid(device):
    R = axis_angle_to_matrix(torch.randn(4, 3, dtype=torch.float64)).to(device)
    t = torch.randn(4, 3, dtype=torch.float64, device=device)
    Ri, ti = invert_rigid(R, t)
    p = torch.randn(4, 7, 3, dtype=torch.float64, device=device)
    torch.testing.assert_close(transform_points(Ri, ti, transform_points(R, t, p)), p)
    with pytest.raises(InputError):
        invert_rigid(R, t[:2])
