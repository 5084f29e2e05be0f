import pytest
import torch

from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.motion import FEATURE_DIM, MotionParams, feature_mask, joint_slice, layout, pack_motion, unpack_motion
from coin_warp.validate import InputError


def random_motion(batch=(2,), frames=16, seed=0, dtype=torch.float32) -> MotionParams:
    g = torch.Generator().manual_seed(seed)

    def aa(*shape):  # angles up to 3 rad, away from pi where axis-angle is two-valued
        v = torch.randn(*shape, 3, generator=g, dtype=torch.float64)
        return (v / v.norm(dim=-1, keepdim=True) * torch.rand(*shape, 1, generator=g, dtype=torch.float64) * 3.0).to(
            dtype
        )

    return MotionParams(
        global_orient=aa(*batch, frames),
        body_pose=aa(*batch, frames, 23),
        transl=torch.randn(*batch, frames, 3, generator=g).to(dtype),
        contacts=(torch.rand(*batch, frames, 4, generator=g) > 0.5).to(dtype),
    )


def test_layout_covers_every_dim_once():
    owner = layout.joint_of_dim()
    assert owner.shape == (FEATURE_DIM,) == (151,)
    assert (owner[layout.TRANSL] == -1).all()
    assert joint_slice(0) == layout.ROOT_ORIENT
    assert joint_slice(23).stop == layout.BODY_POSE.stop
    assert owner[layout.CONTACTS].tolist() == [7, 8, 10, 11]


def test_pack_unpack_is_an_exact_inverse():
    motion = random_motion()
    features = pack_motion(motion)
    assert features.shape == (2, 16, FEATURE_DIM)
    back = unpack_motion(features)
    for name in ("global_orient", "body_pose", "transl", "contacts"):
        assert torch.allclose(getattr(back, name), getattr(motion, name), atol=1e-5), name
    assert torch.allclose(pack_motion(back), features, atol=1e-5)


def test_unpack_projects_unconstrained_6d_onto_rotations():
    features = torch.randn(3, 8, FEATURE_DIM)
    R = axis_angle_to_matrix(unpack_motion(features).body_pose)
    eye = torch.eye(3).expand_as(R)
    assert torch.allclose(R @ R.transpose(-1, -2), eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(R.shape[:-2]), atol=1e-5)


def test_feature_mask_maps_joints_and_trajectory_to_their_dims():
    T = 5
    trajectory = torch.tensor([True, False, True, True, False])
    joints = torch.ones(T, 24, dtype=torch.bool)
    joints[:, 0] = False  # root orientation hidden everywhere
    joints[2, 7] = False  # left ankle hidden in frame 2
    mask = feature_mask(trajectory, joints)
    assert mask.shape == (T, FEATURE_DIM)
    assert mask[:, layout.TRANSL].tolist() == [[float(v)] * 3 for v in trajectory.tolist()]
    assert (mask[:, layout.ROOT_ORIENT] == 0).all()
    assert (mask[2, joint_slice(7)] == 0).all() and (mask[1, joint_slice(7)] == 1).all()
    assert mask[2, layout.CONTACTS].tolist() == [0.0, 1.0, 1.0, 1.0]  # the ankle's contact goes with it
    assert mask[:, layout.BODY_POSE].sum() == T * 138 - 6


def test_bad_shapes_are_named():
    motion = random_motion()
    motion.body_pose = motion.body_pose[..., :22, :]
    with pytest.raises(InputError, match="body_pose"):
        pack_motion(motion)
    with pytest.raises(InputError, match="features"):
        unpack_motion(torch.zeros(4, 150))
    with pytest.raises(InputError, match="joints_visible"):
        feature_mask(torch.ones(4, dtype=torch.bool), torch.ones(4, 23, dtype=torch.bool))
