"""Warp body kernels against the plain-torch reference and finite differences."""
from __future__ import annotations

import math

import pytest
import torch

from coin_warp.body import reference
from coin_warp.body.skeleton import PARENTS
from coin_warp.geometry.rotations import axis_angle_to_matrix as aa_to_matrix_ref
from coin_warp.kernels import body as wb

TOL = {torch.float32: dict(atol=2e-5, rtol=1e-4), torch.float64: dict(atol=1e-10, rtol=1e-9)}


def _axis_angles(n: int, dtype, device, seed: int = 0) -> torch.Tensor:
    """Random rotations spanning the range that matters: zero, tiny, the series/closed-form
    switch at 0.1 rad, ordinary, and angles at and near pi."""
    g = torch.Generator().manual_seed(seed)
    axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=-1)
    special = torch.tensor([0.0, 1e-9, 1e-4, 0.0999, 0.1001, 0.5, 2.0, math.pi - 1e-3, math.pi, math.pi + 1e-3], dtype=torch.float64)
    angle = torch.cat([special, torch.rand(n - len(special), generator=g, dtype=torch.float64) * math.pi])
    return (axis * angle[:, None]).to(dtype=dtype, device=device)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_axis_angle_to_matrix_matches_reference(device, dtype):
    r = _axis_angles(64, dtype, device).requires_grad_(True)
    r_ref = r.detach().clone().requires_grad_(True)
    R = wb.axis_angle_to_matrix(r)
    R_ref = aa_to_matrix_ref(r_ref)
    torch.testing.assert_close(R, R_ref, **TOL[dtype])
    upstream = torch.randn_like(R)
    (R * upstream).sum().backward()
    (R_ref * upstream).sum().backward()
    torch.testing.assert_close(r.grad, r_ref.grad, **TOL[dtype])
    # Rotations: orthonormal with determinant one.
    eye = torch.eye(3, dtype=dtype, device=device).expand_as(R)
    torch.testing.assert_close(R @ R.transpose(-1, -2), eye, **TOL[dtype])


def test_axis_angle_to_matrix_gradcheck(device):
    r = _axis_angles(12, torch.float64, device, seed=1).requires_grad_(True)
    assert torch.autograd.gradcheck(wb.axis_angle_to_matrix, (r,), eps=1e-6, atol=1e-6)


def _skeleton(n: int, dtype, device, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    rot = aa_to_matrix_ref(torch.randn(n, 24, 3, generator=g, dtype=torch.float64))
    joints_rest = torch.randn(n, 24, 3, generator=g, dtype=torch.float64) * 0.3
    parents = torch.as_tensor(PARENTS)
    return rot.to(dtype=dtype, device=device), joints_rest.to(dtype=dtype, device=device), parents.to(device)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_forward_kinematics_matches_reference(device, dtype):
    rot, jr, parents = _skeleton(9, dtype, device)
    rot_a, jr_a = rot.clone().requires_grad_(True), jr.clone().requires_grad_(True)
    rot_b, jr_b = rot.clone().requires_grad_(True), jr.clone().requires_grad_(True)
    joints, world = wb.forward_kinematics(rot_a, jr_a, parents)
    joints_ref, world_ref = reference.forward_kinematics(rot_b, jr_b, parents)
    torch.testing.assert_close(joints, joints_ref, **TOL[dtype])
    torch.testing.assert_close(world, world_ref, **TOL[dtype])
    gj, gw = torch.randn_like(joints), torch.randn_like(world)
    ((joints * gj).sum() + (world * gw).sum()).backward()
    ((joints_ref * gj).sum() + (world_ref * gw).sum()).backward()
    torch.testing.assert_close(rot_a.grad, rot_b.grad, **TOL[dtype])
    torch.testing.assert_close(jr_a.grad, jr_b.grad, **TOL[dtype])


def test_forward_kinematics_gradcheck(device):
    rot, jr, parents = _skeleton(2, torch.float64, device, seed=3)
    rot.requires_grad_(True)
    jr.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda R, J: wb.forward_kinematics(R, J, parents), (rot, jr), eps=1e-6, atol=1e-6)


def _random_weights(V: int, J: int, per_vertex: int, seed: int = 0) -> torch.Tensor:
    """(V, J) weights with a few nonzeros per row (like a body's), rows summing to one."""
    g = torch.Generator().manual_seed(seed)
    w = torch.zeros(V, J, dtype=torch.float64)
    for v in range(V):
        joints = torch.randperm(J, generator=g)[: 1 + v % per_vertex]
        w[v, joints] = torch.rand(len(joints), generator=g, dtype=torch.float64) + 0.05
    return w / w.sum(1, keepdim=True)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_skinning_matches_reference(device, dtype):
    N, V = 5, 300  # V > CHUNK per joint, so joints span several chunks
    weights = _random_weights(V, 24, 4).to(dtype=dtype, device=device)
    layout = wb.SkinningLayout.from_dense(weights)
    g = torch.Generator().manual_seed(1)
    pts = torch.randn(N, V, 3, generator=g, dtype=torch.float64).to(dtype=dtype, device=device)
    rot, _, _ = _skeleton(N, dtype, device, seed=2)
    trans = torch.cat([rot, torch.randn(N, 24, 3, 1, generator=g, dtype=torch.float64).to(dtype=dtype, device=device)], -1)
    pa, ta = pts.clone().requires_grad_(True), trans.clone().requires_grad_(True)
    pb, tb = pts.clone().requires_grad_(True), trans.clone().requires_grad_(True)
    out = wb.skin_points(pa, ta, layout)
    out_ref = reference.linear_blend_skinning(pb, weights, tb)
    torch.testing.assert_close(out, out_ref, **TOL[dtype])
    up = torch.randn_like(out)
    (out * up).sum().backward()
    (out_ref * up).sum().backward()
    torch.testing.assert_close(pa.grad, pb.grad, **TOL[dtype])
    torch.testing.assert_close(ta.grad, tb.grad, **TOL[dtype])


def test_skinning_gradcheck(device):
    weights = _random_weights(40, 24, 3, seed=4).to(device)
    layout = wb.SkinningLayout.from_dense(weights)
    g = torch.Generator().manual_seed(5)
    pts = torch.randn(2, 40, 3, generator=g, dtype=torch.float64).to(device).requires_grad_(True)
    trans = torch.randn(2, 24, 3, 4, generator=g, dtype=torch.float64).to(device).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p, t: wb.skin_points(p, t, layout), (pts, trans), eps=1e-6, atol=1e-6)


def test_skinning_layout_is_exact():
    weights = _random_weights(200, 24, 5, seed=6)
    layout = wb.SkinningLayout.from_dense(weights)
    dense = torch.zeros_like(weights)
    dense.scatter_add_(1, layout.weight_joint.long(), layout.weight)
    torch.testing.assert_close(dense, weights)
    assert int(layout.weight.shape[1]) == int((weights != 0).sum(1).max())
    # every nonzero entry appears once in the by-joint layout, chunks cover it without overlap
    assert layout.entry_vertex.numel() == int((weights != 0).sum())
    sizes = layout.chunk_end - layout.chunk_start
    assert int(sizes.min()) >= 1 and int(sizes.max()) <= wb.CHUNK
    assert int(sizes.sum()) == layout.entry_vertex.numel()
