"""The procedural motion generator: planted feet, honest contact labels, feet on the ground."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from coin_warp.body import skeleton
from coin_warp.data.synth.motions import MOTION_KINDS, MotionClip, generate_motion, motion_corpus
from coin_warp.validate import InputError

T = 90


@pytest.fixture(scope="module")
def clips(joint_body):
    return {
        kind: [generate_motion(kind, T, np.random.default_rng(seed), body=joint_body) for seed in (0, 1)]
        for kind in MOTION_KINDS
    }


def _feet(clip: MotionClip) -> np.ndarray:
    return clip.joints[:, list(skeleton.CONTACT_JOINTS)].astype(np.float64)


def test_clip_fields(clips):
    for kind, (clip, _) in clips.items():
        assert clip.kind == kind and clip.fps == 30.0 and clip.num_frames == T
        shapes = {
            "global_orient": (T, 3),
            "body_pose": (T, 23, 3),
            "transl": (T, 3),
            "betas": (10,),
            "contacts": (T, 4),
        }
        for name, shape in shapes.items():
            value = getattr(clip, name)
            assert value.shape == shape and value.dtype == np.float32, name
            assert np.isfinite(value).all(), name
        assert set(np.unique(clip.contacts)) <= {0.0, 1.0}


def test_joints_are_the_body_of_the_parameters(clips, joint_body):
    """The stored world joints are the body posed by the stored parameters (transl included)."""
    clip = clips["walk"][0]
    t = lambda a: torch.as_tensor(a)  # noqa: E731
    joints = joint_body.joints(
        t(clip.betas[None]), t(clip.global_orient), t(clip.body_pose), t(clip.transl), backend="torch"
    )
    np.testing.assert_allclose(joints.numpy(), clip.joints, atol=1e-4)


def test_planted_feet_do_not_skate(clips):
    for kind, pair in clips.items():
        for clip in pair:
            feet, c = _feet(clip), clip.contacts
            step = np.linalg.norm(np.diff(feet, axis=0), axis=-1)  # (T-1, 4) [m/frame]
            planted = (c[1:] > 0) & (c[:-1] > 0)
            assert step[planted].max(initial=0.0) < 0.01, kind


def test_contacts_agree_with_foot_velocity_and_height(clips):
    for kind, pair in clips.items():
        for clip in pair:
            feet = _feet(clip)
            step = np.linalg.norm(np.diff(feet, axis=0), axis=-1)
            fast = np.zeros_like(clip.contacts, dtype=bool)
            fast[1:] |= step > 0.02
            fast[:-1] |= step > 0.02
            assert not (clip.contacts.astype(bool) & fast).any(), kind  # a fast foot is never "in contact"
            low = feet[..., 1] < feet[..., 1].min(0) + 0.06
            assert (low[clip.contacts > 0]).all(), kind  # a contact foot is near its lowest


def test_feet_on_the_ground(clips):
    for kind, pair in clips.items():
        for clip in pair:
            soles = clip.sole_heights
            height = _feet(clip)[..., 1] - soles  # (T, 4) above the ground
            assert height.min() > -0.01, kind  # never through the floor
            if kind != "jump" and kind != "run":
                # always some foot on the ground (lowest foot at y = 0)
                np.testing.assert_allclose(height.min(1), 0.0, atol=0.012, err_msg=kind)


def test_locomotion_has_contacts_and_moves(clips):
    for kind in ("walk", "run", "turn", "side_step"):
        for clip in clips[kind]:
            per_foot = np.stack([clip.contacts[:, [0, 2]].max(1), clip.contacts[:, [1, 3]].max(1)], 1)
            assert (per_foot.mean(0) > 0.1).all(), kind  # each foot planted for a good part of the clip
            travelled = np.linalg.norm(clip.joints[-1, 0, [0, 2]] - clip.joints[0, 0, [0, 2]])
            assert travelled > 0.3, kind
    for clip in clips["run"]:
        assert (clip.contacts.max(1) == 0).any()  # flight phases
    for clip in clips["jump"]:
        assert clip.joints[:, 0, 1].max() > clip.joints[0, 0, 1] + 0.08  # takes off


def test_glide_moves_a_still_body(clips):
    for clip in clips["glide"]:
        pose_change = np.abs(np.diff(clip.body_pose, axis=0)).max()
        assert pose_change < 1e-4
        speed = np.linalg.norm(np.diff(clip.joints[:, 0, [0, 2]], axis=0), axis=1) * clip.fps
        assert speed.max() > 1.0


def test_deterministic_corpus(joint_body):
    a = motion_corpus(3, 40, seed=7, body=joint_body)
    b = motion_corpus(3, 40, seed=7, body=joint_body)
    c = motion_corpus(3, 40, seed=8, body=joint_body)
    assert [x.kind for x in a] == list(MOTION_KINDS[:3])
    for x, y in zip(a, b, strict=False):
        np.testing.assert_array_equal(x.body_pose, y.body_pose)
        np.testing.assert_array_equal(x.transl, y.transl)
    assert not np.allclose(a[0].body_pose, c[0].body_pose)


def test_bad_arguments(joint_body):
    rng = np.random.default_rng(0)
    with pytest.raises(InputError, match="kind"):
        generate_motion("moonwalk", 30, rng, body=joint_body)
    with pytest.raises(InputError, match="num_frames"):
        generate_motion("walk", 1, rng, body=joint_body)
    with pytest.raises(InputError, match="kinds"):
        motion_corpus(2, 30, 0, kinds=("walk", "fly"), body=joint_body)
