"""The synthetic world: cameras, scene, simulator consistency with the ground truth, files, picture."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from coin_warp.body import skeleton
from coin_warp.body.keypoints import KeypointMap
from coin_warp.data.observations import Observations
from coin_warp.data.synth.cameras import CAMERA_KINDS, make_camera, project, to_camera
from coin_warp.data.synth.simulate import GroundTruth, NoiseConfig
from coin_warp.data.synth.world import SequenceSpec, synthesize, write_sequence
from coin_warp.validate import InputError

T = 60


@pytest.fixture(scope="module")
def clean(joint_body):
    spec = SequenceSpec(
        seed=3, motion="walk", camera="orbiting", num_frames=T, keypoint_format="smpl24", num_points=2000
    )
    return synthesize(spec, body=joint_body, noise=NoiseConfig.clean())


def _t(a):
    return torch.as_tensor(np.asarray(a), dtype=torch.float32)


def test_projected_ground_truth_joints_are_the_clean_keypoints(clean):
    obs, gt = clean
    cam = to_camera(gt.joints.astype(np.float64), gt.cam_to_world)
    uv = project(cam, gt.intrinsics)
    seen = gt.keypoints_in_view
    assert seen.mean() > 0.9
    np.testing.assert_allclose(obs.keypoints_2d[seen], uv[seen], atol=0.05)  # px
    assert (obs.keypoints_2d_conf[~seen] == 0).all() and (obs.keypoints_2d_conf[seen] == 1).all()


def test_slam_trajectory_rescaled_and_aligned_is_the_camera(clean):
    obs, gt = clean
    slam = obs.slam_cam_to_world
    np.testing.assert_allclose(slam[0], np.eye(4), atol=1e-6)  # the SLAM frame is the first camera's
    centres = gt.slam_to_world(slam[:, :3, 3].astype(np.float64))
    np.testing.assert_allclose(centres, gt.cam_to_world[:, :3, 3], atol=1e-4 * max(1.0, gt.slam_scale))
    np.testing.assert_allclose(gt.slam_rotation @ slam[:, :3, :3], gt.cam_to_world[:, :3, :3], atol=1e-5)
    assert 0.2 <= gt.slam_scale <= 5.0
    np.testing.assert_allclose(gt.cam_to_world[0, [0, 2], 3], 0.0, atol=1e-9)  # first camera above the origin


def test_scene_points_in_slam_units_and_visible_ones_in_view(clean):
    obs, gt = clean
    np.testing.assert_allclose(
        gt.slam_to_world(obs.scene_points.astype(np.float64)), gt.scene_points, atol=1e-4 * max(1, gt.slam_scale)
    )
    W, H = obs.image_size
    for t in (0, T // 2, T - 1):
        seen = obs.visible_points(t)
        assert len(seen) > 50
        cam = to_camera(gt.scene_points[seen][None], gt.cam_to_world[t : t + 1])[0]
        uv = project(cam, gt.intrinsics)
        assert (cam[:, 2] > 0).all() and (uv >= 0).all() and (uv[:, 0] < W).all() and (uv[:, 1] < H).all()
    # hidden behind the person: points just behind the pelvis along the viewing ray are never visible
    dense = obs.visibility_dense()
    assert dense.any(1).all() and not dense.all()


def test_camera_space_smpl_is_the_world_body_seen_by_the_camera(clean, joint_body):
    obs, gt = clean
    joints_cam = joint_body.joints(
        _t(obs.smpl_betas),
        _t(obs.smpl_global_orient),
        _t(obs.smpl_body_pose.reshape(T, -1)),
        _t(obs.smpl_transl),
        backend="torch",
    )
    expected = to_camera(gt.joints.astype(np.float64), gt.cam_to_world)
    np.testing.assert_allclose(joints_cam.numpy(), expected, atol=2e-4)
    np.testing.assert_allclose(obs.joints_3d, expected - expected[:, :1], atol=2e-4)


def test_ground_truth_contacts_agree_with_foot_velocity(clean):
    _, gt = clean
    feet = gt.joints[:, list(skeleton.CONTACT_JOINTS)]
    step = np.linalg.norm(np.diff(feet, axis=0), axis=-1)
    planted = (gt.contacts[1:] > 0) & (gt.contacts[:-1] > 0)
    assert planted.any() and step[planted].max() < 0.01


def test_noisy_observations(joint_body):
    spec = SequenceSpec(seed=5, motion="run", camera="handheld", num_frames=T, num_points=2000)
    obs, gt = synthesize(spec, body=joint_body, noise=NoiseConfig(bad_frame_rate=0.1, occlusion_rate=0.1))
    assert obs.keypoints_2d_format == "coco17" and obs.num_keypoints == 17
    seen = gt.keypoints_in_view
    error = np.linalg.norm(obs.keypoints_2d - gt.keypoints_2d, axis=-1)[seen & (obs.keypoints_2d_conf > 0.5)]
    assert 1.0 < np.median(error) < 8.0  # about the configured 3 px
    assert ((obs.keypoints_2d_conf < 0.3) & seen).any()  # occlusion gaps
    cam_depth = np.linalg.norm(obs.smpl_transl - gt.cam_transl, axis=1)
    assert cam_depth.max() > 0.05  # depth errors and bad frames
    assert len(obs.visible_points(0)) <= NoiseConfig().max_points_per_frame


@pytest.mark.parametrize("kind", CAMERA_KINDS)
def test_cameras_film_the_person(kind, joint_body):
    rng = np.random.default_rng(1)
    t = np.arange(T) / 30.0
    pelvis = np.stack([1.2 * t, np.full(T, 0.93), 0.3 * np.sin(t)], 1)  # walking past
    track = make_camera(kind, pelvis, rng)
    R = track.cam_to_world[:, :3, :3]
    np.testing.assert_allclose(np.einsum("tji,tjk->tik", R, R), np.tile(np.eye(3), (T, 1, 1)), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    cam = to_camera(pelvis[:, None], track.cam_to_world)[:, 0]
    uv = project(cam, track.intrinsics)
    W, H = track.image_size
    inside = (cam[:, 2] > 0) & (uv[:, 0] > 0) & (uv[:, 0] < W) & (uv[:, 1] > 0) & (uv[:, 1] < H)
    assert inside.mean() > (0.8 if kind == "fast" else 0.99), kind
    level = R[:, :, 0] @ np.array([0, 1.0, 0])  # image x axis stays near level (no roll but shake)
    assert np.abs(level).max() < 0.2


def test_write_sequence_files_and_picture(tmp_path, joint_body):
    spec = SequenceSpec(seed=2, motion="jump", camera="static", num_frames=30, num_points=500)
    paths = write_sequence(tmp_path / "seq", spec, body=joint_body)
    obs = Observations.load(paths["observations"])
    gt = GroundTruth.load(paths["ground_truth"])
    assert obs.num_frames == 30 and gt.joints.shape == (30, 24, 3) and gt.motion_kind == "jump"
    with open(paths["preview"], "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    # same seed, same sequence
    again, _ = synthesize(spec, body=joint_body)
    np.testing.assert_array_equal(again.keypoints_2d, obs.keypoints_2d)


def test_bad_spec(joint_body):
    with pytest.raises(InputError, match="camera"):
        synthesize(SequenceSpec(camera="drone"), body=joint_body)
    with pytest.raises(InputError, match="keypoint format"):
        KeypointMap("h36m")


def test_points_behind_the_person_are_hidden(clean):
    from coin_warp.data.synth.simulate import _point_visibility

    _, gt = clean
    t = 10
    centre = gt.cam_to_world[t, :3, 3]
    spine = gt.joints[t, 6].astype(np.float64)
    ray = (spine - centre) / np.linalg.norm(spine - centre)
    points = np.stack(
        [spine + 1.0 * ray, spine - 1.0 * ray, spine + 1.0 * ray + [2.0, 0, 0]]
    )  # behind, in front, beside
    visible = _point_visibility(
        points,
        gt.cam_to_world[t : t + 1],
        gt.intrinsics,
        (1280, 720),
        gt.joints[t : t + 1].astype(np.float64),
        NoiseConfig.clean(),
        np.random.default_rng(0),
    )
    assert visible[0].tolist() == [False, True, True]


def test_person_boxes_of_frames_with_nothing_seen_are_zero_and_quiet():
    """A frame where the person is out of view gets a zero box, without numpy's all-NaN warning."""
    import warnings

    from coin_warp.data.synth.simulate import _boxes

    uv = np.array([[[10.0, 20.0], [30.0, 60.0]], [[0.0, 0.0], [0.0, 0.0]]])
    seen = np.array([[True, True], [False, False]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        box = _boxes(uv, seen, 640, 480)
    np.testing.assert_allclose(box[0], [8.0, 16.0, 32.0, 64.0])
    np.testing.assert_array_equal(box[1], 0.0)
