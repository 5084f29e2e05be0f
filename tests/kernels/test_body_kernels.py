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
    """Random rotations spanning the range that matters.

    Zero, tiny, the series/closed-form switch at 0.1 rad, ordinary, and angles at and near pi.
    """
    g = torch.Generator().manual_seed(seed)
    axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=-1)
    special = torch.tensor(
        [0.0, 1e-9, 1e-4, 0.0999, 0.1001, 0.5, 2.0, math.pi - 1e-3, math.pi, math.pi + 1e-3], dtype=torch.float64
    )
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


def _skeleton_inputs(n: int, dtype, device, seed: int = 0):
    g = torch.Generator().manual_seed(seed)

    def make(*shape, scale=1.0):
        return (torch.randn(*shape, generator=g, dtype=torch.float64) * scale).to(dtype=dtype, device=device)

    return dict(
        global_orient=make(n, 3),
        body_pose=make(n, 23, 3),
        betas=make(n, 10),
        joint_template=make(24, 3, scale=0.3),
        joint_shapedirs=make(24, 3, 10, scale=0.02),
        parents=torch.as_tensor(PARENTS, device=device),
    )


DIFFERENTIABLE = ("global_orient", "body_pose", "betas")


@pytest.mark.parametrize("strategy", wb.STRATEGIES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pose_skeleton_matches_reference(device, dtype, strategy):
    inputs = _skeleton_inputs(9, dtype, device)
    a = {k: (v.clone().requires_grad_(True) if k in DIFFERENTIABLE else v) for k, v in inputs.items()}
    b = {k: (v.clone().requires_grad_(True) if k in DIFFERENTIABLE else v) for k, v in inputs.items()}
    ours = wb.pose_skeleton(**a, strategy=strategy)
    theirs = reference.pose_skeleton(**b)
    names = ("rotations", "world_rotations", "joints", "joints_rest", "transform_translation")
    for name, x, y in zip(names, ours, theirs, strict=True):
        torch.testing.assert_close(x, y, **TOL[dtype], msg=lambda m, n=name: f"{n}: {m}")
    # a gradient on every output at once, as the full mesh path gives them
    g = torch.Generator().manual_seed(11)
    ups = [torch.randn(x.shape, generator=g, dtype=torch.float64).to(dtype=dtype, device=device) for x in ours]
    sum((x * u).sum() for x, u in zip(ours, ups, strict=True)).backward()
    sum((y * u).sum() for y, u in zip(theirs, ups, strict=True)).backward()
    for name in DIFFERENTIABLE:
        torch.testing.assert_close(a[name].grad, b[name].grad, **TOL[dtype], msg=lambda m, n=name: f"{n}: {m}")


@pytest.mark.parametrize("strategy", wb.STRATEGIES)
@pytest.mark.parametrize("used", [(0, 1, 2, 3, 4), (2,), (1, 4), (0, 3)])
def test_pose_skeleton_gradcheck(device, used, strategy):
    """Finite differences in float64, with gradients reaching all outputs or only some."""
    inputs = _skeleton_inputs(2, torch.float64, device, seed=3)
    fixed = {k: v for k, v in inputs.items() if k not in DIFFERENTIABLE}
    leaves = tuple(inputs[k].clone().requires_grad_(True) for k in DIFFERENTIABLE)

    def outputs(go, bp, betas):
        out = wb.pose_skeleton(go, bp, betas, **fixed, strategy=strategy)
        return tuple(out[i] for i in used)

    assert torch.autograd.gradcheck(outputs, leaves, eps=1e-6, atol=1e-6)


def test_kinematic_tree_tables():
    tree = wb.KinematicTree.from_parents([int(p) for p in PARENTS], torch.device("cpu"))
    # SMPL: left wrist (20) <- elbow 18 <- shoulder 16 <- collar 13 <- spine3 9 <- 6 <- 3 <- pelvis 0
    assert tree.ancestors[20, : tree.depth[20]].tolist() == [0, 3, 6, 9, 13, 16, 18, 20]
    assert tree.num_descendants[0] == 24 and tree.descendants[0, 0] == 0
    assert sorted(tree.descendants[4, : tree.num_descendants[4]].tolist()) == [4, 7, 10]
    assert tree.num_descendants[15] == 1  # the head is a leaf
    with pytest.raises(ValueError, match="parents before children"):
        wb.KinematicTree.from_parents([-1, 2, 0], torch.device("cpu"))


def test_kinematic_tree_cached_per_tensor():
    parents = torch.as_tensor(PARENTS)
    assert wb.kinematic_tree(parents, parents.device) is wb.kinematic_tree(parents, parents.device)
    other = parents.clone()
    other[23] = 0  # a different tree in another tensor gets its own tables
    assert wb.kinematic_tree(other, other.device).ancestors[23, :3].tolist() == [0, 23, -1]
    assert wb.kinematic_tree(parents, parents.device).ancestors[23, :3].tolist() == [0, 3, 6]


def test_pose_skeleton_rejects_unknown_strategy():
    with pytest.raises(ValueError, match="strategy"):
        wb.pose_skeleton(**_skeleton_inputs(1, torch.float32, "cpu"), strategy="per_bone")


def _rotations(n: int, dtype, device, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return aa_to_matrix_ref(torch.randn(n, 24, 3, generator=g, dtype=torch.float64)).to(dtype=dtype, device=device)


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
    rot = _rotations(N, dtype, device, seed=2)
    transl = torch.randn(N, 24, 3, generator=g, dtype=torch.float64).to(dtype=dtype, device=device)
    a = [x.clone().requires_grad_(True) for x in (pts, rot, transl)]
    b = [x.clone().requires_grad_(True) for x in (pts, rot, transl)]
    out = wb.skin_points(*a, layout)
    out_ref = reference.skin(weights, *b)
    torch.testing.assert_close(out, out_ref, **TOL[dtype])
    up = torch.randn_like(out)
    (out * up).sum().backward()
    (out_ref * up).sum().backward()
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x.grad, y.grad, **TOL[dtype])


def test_skinning_gradcheck(device):
    weights = _random_weights(40, 24, 3, seed=4).to(device)
    layout = wb.SkinningLayout.from_dense(weights)
    g = torch.Generator().manual_seed(5)
    pts = torch.randn(2, 40, 3, generator=g, dtype=torch.float64).to(device).requires_grad_(True)
    rot = torch.randn(2, 24, 3, 3, generator=g, dtype=torch.float64).to(device).requires_grad_(True)
    transl = torch.randn(2, 24, 3, generator=g, dtype=torch.float64).to(device).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda p, R, t: wb.skin_points(p, R, t, layout), (pts, rot, transl), eps=1e-6, atol=1e-6
    )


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


def test_a_traced_step_builds_the_skinning_layout_eagerly(monkeypatch):
    # A layout built inside a compiled step would be a graph output, which a CUDA-graph replay
    # overwrites at the next step: it must be built outside the trace, once, and then reused.
    class Source:
        lbs_weights = _random_weights(30, 24, 3, seed=8).float()

    built_while_tracing = []
    from_dense = wb.SkinningLayout.from_dense
    monkeypatch.setattr(
        wb.SkinningLayout, "from_dense",
        staticmethod(lambda w: built_while_tracing.append(torch.compiler.is_compiling()) or from_dense(w)),
    )  # fmt: skip
    source = Source()
    g = torch.Generator().manual_seed(9)
    pts, transl = torch.randn(2, 30, 3, generator=g), torch.randn(2, 24, 3, generator=g)
    rot = _rotations(2, torch.float32, "cpu", seed=10)
    torch._dynamo.reset()
    step = torch.compile(lambda p: wb.skin(source, p, rot, transl), backend="aot_eager")
    for _ in range(2):
        out = step(pts)
    assert built_while_tracing == [False]
    torch.testing.assert_close(out, reference.skin(Source.lbs_weights, pts, rot, transl))
