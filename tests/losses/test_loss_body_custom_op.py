"""The fused body losses and Lsmooth as PyTorch custom operators: torch.library's checks, full-graph compiles.

``coin_warp::body_losses`` (and its backward op) must satisfy the dispatcher's contract
(schema, fake tensors, registered autograd), so that torch.compile can trace a fitting step
through the Warp kernels without a graph break: the fused terms alone, with the skeleton and
skinning operators in front of them (the step's body part), and the camera smoothness. The
compiled values and gradients must be the eager ones.
"""

from __future__ import annotations

import pytest
import torch
from loss_helpers import compiles_like_eager

from coin_warp.bench.losses import body_problem
from coin_warp.body import load_body_model, reference
from coin_warp.kernels import body as body_kernels
from coin_warp.kernels.body_losses import STRATEGIES, body_losses, body_losses_backward_op, body_losses_op
from coin_warp.kernels.smoothness import camera_smoothness_loss, smoothness_op


def _op_inputs(d, strategy, shared=True):
    """The op's flattened arguments for a (T, J, 3) problem, as body_losses builds them."""
    nj = d["joints"].shape[-2]
    n = d["joints"].numel() // (3 * nj)
    joints = d["joints"].reshape(n, nj, 3).clone().requires_grad_()
    points = joints if shared else (joints.detach() + 0.01).requires_grad_()
    index = torch.tensor([7, 8, 10, 11], dtype=torch.int32, device=joints.device)
    variables = (
        points,
        d["R"].reshape(n, 3, 3).clone().requires_grad_(),
        d["t"].reshape(n, 3).clone().requires_grad_(),
        joints,
        d["contact"].reshape(n, 4).clone().requires_grad_(),
    )
    constants = [
        d["K"].reshape(1, 3, 3).expand(n, 3, 3).contiguous(),
        d["keypoints"].reshape(n, nj, 2),
        d["kp_conf"].reshape(n, nj),
        d["joints3d"].reshape(n, nj, 3),
        d["j3d_conf"].reshape(n, nj),
        index,
    ]
    floats = [100.0, 0.3, 0.05, 1.0 / n, 1.0 / (n - 1), 1.0 / (n - 2)]
    return (*variables, constants, floats, [0, n], shared, strategy)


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
    detached = tuple(a.detach() if isinstance(a, torch.Tensor) else a for a in args)  # the lists hold constants
    torch.library.opcheck(body_losses_backward_op, (grad, *detached), test_utils=("test_schema", "test_faketensor"))


def test_backward_op_keypoints_share(device):
    # shared points: the keypoints' share is in the joints' gradient, and the points' slot is empty
    d = body_problem(9, device, dtype=torch.float64)
    grad = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64, device=device)
    shared = tuple(a.detach() if isinstance(a, torch.Tensor) else a for a in _op_inputs(d, "per_frame", True))
    apart = list(shared)
    apart[8] = False  # shared_points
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

    compiles_like_eager(loss, [d[k] for k in ("joints", "R", "t", "contact")])


@pytest.mark.parametrize("strategy", body_kernels.STRATEGIES)
def test_skeleton_skinning_and_losses_compile_whole(device, strategy):
    # a fitting step's differentiable body part: skeleton and skinned keypoint vertices -> body terms
    body = load_body_model().to(device=device, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    leaves = [
        0.3 * torch.randn(9, 3, generator=g),
        0.3 * torch.randn(9, 23, 3, generator=g),
        torch.randn(9, body.joint_shapedirs.shape[2], generator=g),
    ]
    leaves = [x.to(device=device, dtype=torch.float64) for x in leaves]
    tree = body_kernels.kinematic_tree(body.parents, torch.device(device))
    # 24 of the mesh's vertices stand for the 2D keypoints: the fitter skins its face keypoints so
    subset = body.vertex_subset(torch.arange(0, 6890, 287, device=device)[:24])
    skin_tables = body_kernels.skinning_layout(subset).tables()
    d = body_problem(9, device, dtype=torch.float64)
    transl = torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64, device=device)
    weights = torch.tensor([1e-3, 10.0, 100.0, 10.0], dtype=torch.float64, device=device)

    def loss(go, bp, b):
        rotation, world, joints, _, trans = body_kernels.pose_skeleton_op(
            go, bp, b, body.joint_template, body.joint_shapedirs, *tree.tables(), strategy
        )
        v_posed = subset.v_template + reference.shape_blend(b, subset.shapedirs)
        v_posed = v_posed + (reference.pose_features(rotation) @ subset.posedirs).reshape(v_posed.shape)
        points = body_kernels.skin_op(v_posed, world, trans, *skin_tables) + transl
        values = body_losses(
            joints + transl, d["R"][0], d["t"][0], d["K"], d["keypoints"][0], d["kp_conf"][0], d["joints3d"][0],
            d["j3d_conf"][0], d["contact"][0], keypoints_world=points, check_values=False,
        )  # fmt: skip
        return (weights * values).sum()

    compiles_like_eager(loss, leaves, rtol=1e-10, atol=1e-12)


def test_smoothness_op_and_the_camera_smoothness_compile_whole(device):
    g = torch.Generator().manual_seed(3)
    x = torch.randn(2, 7, 5, generator=g, dtype=torch.float64).to(device).requires_grad_()
    checks = ("test_schema", "test_faketensor", "test_autograd_registration")
    torch.library.opcheck(smoothness_op, (x,), test_utils=checks)
    R = torch.linalg.qr(torch.randn(9, 3, 3, generator=g, dtype=torch.float64))[0].to(device)
    t = torch.randn(9, 3, generator=g, dtype=torch.float64).to(device)
    compiles_like_eager(lambda R, t: camera_smoothness_loss(R, t, rotation_weight=0.5, check_values=False), [R, t])
