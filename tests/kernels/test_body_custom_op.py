"""The skeleton and skinning kernels as PyTorch custom operators: torch.library's checks.

Their full-graph compile with the body terms is in tests/losses/test_loss_body_custom_op.py.
"""

from __future__ import annotations

import pytest
import torch

from coin_warp.body import load_body_model
from coin_warp.kernels import body as wb


def _body(device):
    return load_body_model().to(device=device, dtype=torch.float64)


def _skeleton_inputs(device, strategy, frames=5, seed=0):
    body = _body(device)
    g = torch.Generator().manual_seed(seed)
    pose = [0.3 * torch.randn(frames, 3, generator=g), 0.3 * torch.randn(frames, 23, 3, generator=g)]
    pose = [x.to(device=device, dtype=torch.float64).requires_grad_() for x in pose]
    betas = torch.randn(frames, body.joint_shapedirs.shape[2], generator=g, dtype=torch.float64).to(device)
    tree = wb.kinematic_tree(body.parents, torch.device(device))
    return (*pose, betas.requires_grad_(), body.joint_template, body.joint_shapedirs, *tree.tables(), strategy)


@pytest.mark.parametrize("strategy", wb.STRATEGIES)
def test_opcheck(device, strategy):
    args = _skeleton_inputs(device, strategy)
    checks = ("test_schema", "test_faketensor", "test_autograd_registration")
    torch.library.opcheck(wb.pose_skeleton_op, args, test_utils=checks)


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
    torch.library.opcheck(wb.skin_op, (points, rotation, translation, *layout.tables()), test_utils=checks)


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
def test_strided_pose_inputs_give_the_dense_results(device, strategy):
    # the op takes its pose as it comes (a column slice here) and gives the same values and gradients
    args = _skeleton_inputs(device, strategy)
    wide = torch.cat([args[1].detach(), torch.zeros_like(args[1])], dim=-1)[..., :3].requires_grad_()
    assert not wide.is_contiguous()
    dense = args[1].detach().clone().requires_grad_()
    out_strided = wb.pose_skeleton_op(args[0], wide, *args[2:])
    out_dense = wb.pose_skeleton_op(args[0], dense, *args[2:])
    torch.testing.assert_close(out_strided[2], out_dense[2], rtol=0, atol=0)
    out_strided[2].square().sum().backward()
    out_dense[2].square().sum().backward()
    torch.testing.assert_close(wide.grad, dense.grad, rtol=1e-12, atol=1e-14)


def test_the_posed_body_compiles_as_one_graph_once_its_tables_are_built(device):
    # the kinematic tree's and the skinning layout's caches are looked up by data pointer, which
    # torch.compile cannot trace: a traced call reads the tables an eager call built
    body = _body(device)
    subset = body.vertex_subset(torch.tensor([10, 200, 3000, 5000], device=device))
    g = torch.Generator().manual_seed(3)
    args = [0.3 * torch.randn(4, 3, generator=g), 0.3 * torch.randn(4, 23, 3, generator=g)]
    args = [torch.zeros(4, body.joint_shapedirs.shape[2], dtype=torch.float64)] + args
    args = [x.to(device=device, dtype=torch.float64).requires_grad_() for x in args]

    def posed(betas, global_orient, body_pose):
        out = body(betas, global_orient, body_pose, vertex_ids=subset, check_values=False)
        return out.joints.square().sum() + out.vertices.square().sum()

    eager = posed(*args)
    eager_grads = torch.autograd.grad(eager, args)
    torch._dynamo.reset()
    compiled = torch.compile(posed, fullgraph=True, backend="aot_eager")(*args)
    grads = torch.autograd.grad(compiled, args)
    torch.testing.assert_close(compiled, eager)
    for a, b in zip(grads, eager_grads, strict=True):
        torch.testing.assert_close(a, b)
