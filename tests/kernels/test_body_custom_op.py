"""The skeleton and skinning kernels as PyTorch custom operators: torch.library's checks, one graph.

A fitting step's differentiable body part, skeleton and skinned keypoint vertices -> the fused
body losses, must compile whole (``fullgraph``: a graph break is an error) and give the eager
values and gradients.
"""

from __future__ import annotations

import pytest
import torch

from coin_warp.bench.losses import body_problem
from coin_warp.body import load_body_model, reference
from coin_warp.kernels import body as wb
from coin_warp.kernels.body_losses import body_losses


def _body(device):
    return load_body_model().to(device=device, dtype=torch.float64)


def _skeleton_inputs(device, strategy, frames=5, seed=0):
    body = _body(device)
    g = torch.Generator().manual_seed(seed)
    pose = [0.3 * torch.randn(frames, 3, generator=g), 0.3 * torch.randn(frames, 23, 3, generator=g)]
    pose = [x.to(device=device, dtype=torch.float64).requires_grad_() for x in pose]
    betas = torch.randn(frames, body.joint_shapedirs.shape[2], generator=g, dtype=torch.float64).to(device)
    tree = wb.kinematic_tree(body.parents, torch.device(device))
    tables = (tree.parents, tree.ancestors, tree.depth, tree.descendants, tree.num_descendants)
    return (*pose, betas.requires_grad_(), body.joint_template, body.joint_shapedirs, *tables, strategy)


@pytest.mark.parametrize("strategy", wb.STRATEGIES)
def test_opcheck(device, strategy):
    args = _skeleton_inputs(device, strategy)
    checks = ("test_schema", "test_faketensor", "test_autograd_registration")
    torch.library.opcheck(wb.pose_skeleton_op, args, test_utils=checks)


def _layout_tables(layout: wb.SkinningLayout) -> tuple:
    return (layout.weight_joint, layout.weight, layout.entry_vertex, layout.entry_weight, layout.chunk_joint,
            layout.chunk_start, layout.chunk_end)  # fmt: skip


def test_skin_opcheck(device):
    g = torch.Generator().manual_seed(4)
    N, K, J = 3, 10, 24
    weights = torch.rand(K, J, generator=g, dtype=torch.float64) * (torch.rand(K, J, generator=g) < 0.2)
    weights[:, 0] += 0.1
    layout = wb.SkinningLayout.from_dense((weights / weights.sum(1, keepdim=True)).to(device))
    points = torch.randn(N, K, 3, generator=g, dtype=torch.float64).to(device).requires_grad_()
    rotation = torch.randn(N, J, 3, 3, generator=g, dtype=torch.float64).to(device).requires_grad_()
    translation = torch.randn(N, J, 3, generator=g, dtype=torch.float64).to(device).requires_grad_()
    checks = ("test_schema", "test_faketensor", "test_autograd_registration")
    torch.library.opcheck(wb.skin_op, (points, rotation, translation, *_layout_tables(layout)), test_utils=checks)


@pytest.mark.parametrize("strategy", wb.STRATEGIES)
def test_unused_outputs_get_no_gradient(device, strategy):
    # only the joints feed the loss: the backward reads the other four outputs' gradients as absent
    args = _skeleton_inputs(device, strategy)
    reference = [x.detach().clone().requires_grad_() for x in args[:3]]
    joints = wb.pose_skeleton_op(*args)[2]
    joints.square().sum().backward()
    rotation, world, joints_ref, rest, trans = wb.pose_skeleton_op(*reference, *args[3:])
    (joints_ref.square().sum() + 0 * (rotation.sum() + world.sum() + rest.sum() + trans.sum())).backward()
    for x, x_ref in zip(args[:3], reference, strict=True):
        torch.testing.assert_close(x.grad, x_ref.grad, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("strategy", wb.STRATEGIES)
def test_skeleton_skinning_and_losses_compile_whole(device, strategy):
    (global_orient, body_pose, betas, template, shapedirs, *tables, _) = _skeleton_inputs(device, strategy, frames=9)
    d = body_problem(9, device, dtype=torch.float64)
    transl = torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64, device=device)
    weights = torch.tensor([1e-3, 10.0, 100.0, 10.0], dtype=torch.float64, device=device)

    # 24 of the mesh's vertices stand for the 2D keypoints: the fitter skins its face keypoints so
    subset = _body(device).vertex_subset(torch.arange(0, 6890, 287, device=device)[:24])
    skin_tables = _layout_tables(wb.skinning_layout(subset))

    def loss(go, bp, b):
        rotation, world, joints, _, trans = wb.pose_skeleton_op(go, bp, b, template, shapedirs, *tables, strategy)
        v_posed = subset.v_template + reference.shape_blend(b, subset.shapedirs)
        v_posed = v_posed + (reference.pose_features(rotation) @ subset.posedirs).reshape(v_posed.shape)
        points = wb.skin_op(v_posed, world, trans, *skin_tables) + transl
        values = body_losses(
            joints + transl, d["R"][0], d["t"][0], d["K"], d["keypoints"][0], d["kp_conf"][0], d["joints3d"][0],
            d["j3d_conf"][0], d["contact"][0], keypoints_world=points, check_values=False,
        )  # fmt: skip
        return (weights * values).sum()

    def run(fn):
        leaves = [x.detach().clone().requires_grad_() for x in (global_orient, body_pose, betas)]
        value = fn(*leaves)
        value.backward()
        return value.detach(), [x.grad for x in leaves]

    torch._dynamo.reset()
    value, grads = run(torch.compile(loss, fullgraph=True, backend="aot_eager"))
    value_eager, grads_eager = run(loss)
    torch.testing.assert_close(value, value_eager, rtol=1e-12, atol=0)
    for g, g_eager in zip(grads, grads_eager, strict=True):
        torch.testing.assert_close(g, g_eager, rtol=1e-10, atol=1e-12)
