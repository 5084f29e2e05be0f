"""Every adapter on files written in its tool's format inside the test, and the assembled bundle."""

from __future__ import annotations

import json
import pickle
import sys
import types

import numpy as np
import pytest
import torch
import trimesh
from data_fixtures import run_command

from coin_warp.data import adapters
from coin_warp.data.adapters.trajectory import matrix_to_quaternion, poses_for_frames, quaternion_to_matrix
from coin_warp.data.synth.cameras import axis_angle_matrices
from coin_warp.data.synth.simulate import NoiseConfig
from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.geometry.rigid import invert_rigid_matrix, rigid
from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.validate import InputError


def _poses(n=5, seed=0):
    rng = np.random.default_rng(seed)
    return rigid(axis_angle_matrices(rng.normal(scale=0.5, size=(n, 3))), rng.normal(size=(n, 3)))


# ---------------------------------------------------------------- trajectories
def test_tum(tmp_path):
    M = _poses()
    q = matrix_to_quaternion(M[:, :3, :3])
    lines = ["# DPVO-style trajectory"] + [
        f"{i} {' '.join(map(str, M[i, :3, 3]))} {' '.join(map(str, q[i]))}" for i in range(5)
    ]
    (tmp_path / "traj.txt").write_text("\n".join(lines) + "\n")
    poses = adapters.read_tum(tmp_path / "traj.txt")
    np.testing.assert_allclose(poses.cam_to_world, M, atol=1e-9)
    np.testing.assert_array_equal(poses.timestamps, np.arange(5))
    adapters.write_tum(tmp_path / "again.txt", poses.timestamps, M)
    np.testing.assert_allclose(adapters.read_tum(tmp_path / "again.txt").cam_to_world, M, atol=1e-7)
    np.testing.assert_allclose(quaternion_to_matrix(q), M[:, :3, :3], atol=1e-12)


def test_tum_errors(tmp_path):
    (tmp_path / "a.txt").write_text("0 1 2 3 0 0 0\n")
    with pytest.raises(InputError, match="a.txt:1: expected 8 numbers"):
        adapters.read_tum(tmp_path / "a.txt")
    (tmp_path / "b.txt").write_text("0 1 2 3 0 0 0 2\n")
    with pytest.raises(InputError, match="unit quaternion"):
        adapters.read_tum(tmp_path / "b.txt")
    with pytest.raises(FileNotFoundError):
        adapters.read_tum(tmp_path / "none.txt")


def test_poses_for_frames_interpolates_and_rebases():
    M = _poses(3)
    poses = adapters.CameraPoses(timestamps=np.array([0.0, 2.0, 4.0]), cam_to_world=M)
    out, known = poses_for_frames(poses, 6, fps=30.0)
    np.testing.assert_allclose(out[[0, 2, 4]], M, atol=1e-9)
    np.testing.assert_array_equal(known, [1, 0, 1, 0, 1, 0])
    np.testing.assert_allclose(out[5], M[2], atol=1e-9)  # held past the end
    np.testing.assert_allclose(out[1, :3, 3], 0.5 * (M[0, :3, 3] + M[1, :3, 3]), atol=1e-9)
    seconds = adapters.CameraPoses(timestamps=np.array([10.0, 10 + 2 / 30, 10 + 4 / 30]), cam_to_world=M)
    np.testing.assert_allclose(poses_for_frames(seconds, 6, fps=30.0, time_unit="seconds")[0], out, atol=1e-9)
    from coin_warp.data.adapters.trajectory import rebase_to_first_camera

    rebased, _ = rebase_to_first_camera(out)
    np.testing.assert_allclose(rebased[0], np.eye(4), atol=1e-9)


def test_slahmr_cameras(tmp_path):
    M = _poses()
    np.savez(
        tmp_path / "cameras.npz", w2c=invert_rigid_matrix(M).astype(np.float32), height=480, width=640, focal=500.0
    )
    poses = adapters.read_slahmr_cameras(tmp_path / "cameras.npz")
    np.testing.assert_allclose(poses.cam_to_world, M, atol=1e-5)
    np.testing.assert_allclose(poses.intrinsics, [[500, 0, 320], [0, 500, 240], [0, 0, 1]])
    np.testing.assert_array_equal(poses.image_size, [640, 480])
    intrins = np.tile([510.0, 505.0, 330.0, 250.0], (5, 1))
    np.savez(tmp_path / "c2.npz", w2c=invert_rigid_matrix(M), height=480, width=640, focal=500.0, intrins=intrins)
    np.testing.assert_allclose(adapters.read_slahmr_cameras(tmp_path / "c2.npz").intrinsics[0], [510, 0, 330])
    np.savez(tmp_path / "c3.npz", w2c=invert_rigid_matrix(M))
    with pytest.raises(InputError, match="missing keys"):
        adapters.read_slahmr_cameras(tmp_path / "c3.npz")


# ---------------------------------------------------------------- point clouds
def test_ply_points(tmp_path):
    pts = np.random.default_rng(0).normal(size=(50, 3))
    trimesh.PointCloud(pts).export(tmp_path / "map.ply")
    np.testing.assert_allclose(adapters.read_ply_points(tmp_path / "map.ply"), pts, atol=1e-6)
    ascii_ply = (
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
        "0 1 2\n3 4 5\n"
    )
    (tmp_path / "a.ply").write_text(ascii_ply)
    np.testing.assert_allclose(adapters.read_ply_points(tmp_path / "a.ply"), [[0, 1, 2], [3, 4, 5]])
    (tmp_path / "bad.ply").write_text("not a ply")
    with pytest.raises(InputError):
        adapters.read_ply_points(tmp_path / "bad.ply")


def test_visibility_by_projection():
    K = np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]])
    pts = np.array([[0, 0, 2.0], [0, 0, -2.0], [5, 0, 2.0]])  # ahead, behind, outside the image
    vis = adapters.visibility_by_projection(pts, np.eye(4)[None], K, (100, 100))
    assert vis.tolist() == [[True, False, False]]


# ---------------------------------------------------------------- 2D keypoints
def _coco_person(image_id, xy, score, conf=0.9, track=None):
    kps = np.concatenate([xy, np.full((17, 1), conf)], 1).reshape(-1).tolist()
    out = {"image_id": image_id, "category_id": 1, "keypoints": kps, "score": score, "bbox": [1.0, 2.0, 30.0, 40.0]}
    if track is not None:
        out["track_id"] = track
    return out


def test_coco_results_list(tmp_path):
    rng = np.random.default_rng(0)
    a, b = rng.uniform(0, 100, (17, 2)), rng.uniform(0, 100, (17, 2))
    dets = [_coco_person(100, a, 0.9, track=1), _coco_person(100, b, 0.5, track=2), _coco_person(102, b, 0.8, track=2)]
    (tmp_path / "kp.json").write_text(json.dumps(dets))
    track = adapters.read_coco_keypoints(tmp_path / "kp.json")
    assert track.keypoints.shape == (3, 17, 2)
    np.testing.assert_allclose(track.keypoints[0], a)  # highest score wins
    np.testing.assert_array_equal(track.detected, [True, False, True])
    assert (track.conf[1] == 0).all()
    np.testing.assert_allclose(track.boxes[0], [1, 2, 31, 42])  # xywh -> xyxy
    by_track = adapters.read_coco_keypoints(tmp_path / "kp.json", track_id=2, first_frame=100)
    np.testing.assert_allclose(by_track.keypoints[0], b)


def test_coco_dataset_dict_with_visibility_flags(tmp_path):
    xy = np.arange(34, dtype=float).reshape(17, 2)
    ann = _coco_person(7, xy, 1.0, conf=2)
    ann["keypoints"][2] = 1  # nose labelled but hidden
    data = {"images": [{"id": 7, "frame_id": 1}, {"id": 3, "frame_id": 0}], "annotations": [ann]}
    (tmp_path / "coco.json").write_text(json.dumps(data))
    track = adapters.read_coco_keypoints(tmp_path / "coco.json")
    assert track.detected.tolist() == [False, True]  # image 7 is the second frame
    assert track.conf[1, 0] == 0.5 and track.conf[1, 1] == 1.0


def test_mmpose_predictions(tmp_path):
    xy = np.random.default_rng(1).uniform(0, 200, (17, 2))
    frames = [
        {
            "frame_id": f,
            "instances": [
                {"keypoints": xy.tolist(), "keypoint_scores": [0.8] * 17, "bbox": [[5, 6, 70, 80]], "bbox_score": 0.9}
            ],
        }
        for f in (1, 2)
    ]
    (tmp_path / "mm.json").write_text(json.dumps({"meta_info": {}, "instance_info": frames}))
    track = adapters.read_coco_keypoints(tmp_path / "mm.json")
    assert track.detected.all() and track.keypoints.shape == (2, 17, 2)
    np.testing.assert_allclose(track.boxes[1], [5, 6, 70, 80])
    (tmp_path / "bad.json").write_text(json.dumps([{"image_id": 0, "keypoints": [1, 2, 3]}]))
    with pytest.raises(InputError, match="expected 51 keypoint numbers"):
        adapters.read_coco_keypoints(tmp_path / "bad.json")


# ---------------------------------------------------------------- per-frame SMPL
def _wham_dict(N=6, seed=0):
    rng = np.random.default_rng(seed)
    return {
        0: {"pose": rng.normal(scale=0.2, size=(N, 72)).astype(np.float32),
            "trans": rng.normal(size=(N, 3)).astype(np.float32),
            "pose_world": np.zeros((N, 72), np.float32), "trans_world": np.zeros((N, 3), np.float32),
            "betas": rng.normal(size=(N, 10)).astype(np.float32), "frame_ids": np.arange(2, 2 + N)},
        3: {"pose": np.zeros((2, 72)), "trans": np.zeros((2, 3)), "betas": np.zeros((2, 10)),
            "frame_ids": np.array([0, 1])},
    }  # fmt: skip


def test_wham_pickle(tmp_path):
    data = _wham_dict()
    with open(tmp_path / "wham_output.pkl", "wb") as f:
        pickle.dump(data, f, protocol=4)
    track = adapters.read_wham(tmp_path / "wham_output.pkl")
    np.testing.assert_array_equal(track.frames, np.arange(2, 8))  # the longest subject
    np.testing.assert_allclose(track.global_orient, data[0]["pose"][:, :3])
    np.testing.assert_allclose(track.body_pose.reshape(6, 69), data[0]["pose"][:, 3:])
    np.testing.assert_allclose(track.transl, data[0]["trans"])
    assert len(adapters.read_wham(tmp_path / "wham_output.pkl", subject=3).frames) == 2


class _JoblibLikePickler(pickle._Pickler):
    """Writes arrays the way joblib.dump does: a NumpyArrayWrapper, then padding and raw bytes."""

    def save(self, obj, save_persistent_id=True):
        if isinstance(obj, np.ndarray) and not obj.dtype.hasobject:
            wrapper = sys.modules["joblib.numpy_pickle"].NumpyArrayWrapper()
            wrapper.__dict__.update(
                subclass=np.ndarray,
                shape=obj.shape,
                order="C",
                dtype=obj.dtype,
                allow_mmap=True,
                numpy_array_alignment_bytes=16,
            )
            super().save(wrapper)
            self.framer.commit_frame(force=True)
            pos = self._joblib_file.tell() + 1
            padding = 16 - pos % 16
            self._joblib_file.write(bytes([padding]) + b"\xff" * padding)
            self._joblib_file.write(np.ascontiguousarray(obj).tobytes())
            return
        super().save(obj, save_persistent_id)


def test_wham_joblib_file(tmp_path, monkeypatch):
    joblib_mod, numpy_pickle = types.ModuleType("joblib"), types.ModuleType("joblib.numpy_pickle")
    wrapper = type("NumpyArrayWrapper", (), {"__module__": "joblib.numpy_pickle"})
    numpy_pickle.NumpyArrayWrapper = wrapper
    joblib_mod.numpy_pickle = numpy_pickle
    monkeypatch.setitem(sys.modules, "joblib", joblib_mod)
    monkeypatch.setitem(sys.modules, "joblib.numpy_pickle", numpy_pickle)
    data = _wham_dict()
    with open(tmp_path / "wham_output.pkl", "wb") as f:
        pickler = _JoblibLikePickler(f, protocol=4)
        pickler._joblib_file = f
        pickler.dump(data)
    monkeypatch.delitem(sys.modules, "joblib.numpy_pickle")
    track = adapters.read_wham(tmp_path / "wham_output.pkl")
    np.testing.assert_allclose(track.transl, data[0]["trans"])
    np.testing.assert_array_equal(track.frames, data[0]["frame_ids"])


def test_real_joblib_if_installed(tmp_path):
    joblib = pytest.importorskip("joblib")
    data = _wham_dict()
    joblib.dump(data, tmp_path / "wham_output.pkl")
    np.testing.assert_allclose(adapters.read_wham(tmp_path / "wham_output.pkl").transl, data[0]["trans"])


def test_hybrik_res_pk(tmp_path):
    rng = np.random.default_rng(2)
    N = 4
    aa = rng.normal(scale=0.3, size=(N, 24, 3))
    R = axis_angle_to_matrix(torch.as_tensor(aa)).numpy()
    bbox = np.tile([100.0, 50.0, 356.0, 500.0], (N, 1))  # 256 px wide: HybrIK's virtual focal is 1000 px
    res = {
        "pred_thetas": R.reshape(N, 216).astype(np.float32), "pred_betas": rng.normal(size=(N, 10)).astype(np.float32),
        "pred_cam_root": np.tile([0.1, 0.2, 5.0], (N, 1)).astype(np.float32), "bbox": bbox,
        "pred_scores": np.full((N, 29), 0.8), "transl": np.zeros((N, 3)),
        # the first frame had no box, and the order is shuffled
        "img_path": np.array([f"out/raw_images/clip-{i:06d}.png" for i in (4, 1, 2, 3)]),
    }  # fmt: skip
    with open(tmp_path / "res.pk", "wb") as f:
        pickle.dump(res, f)
    track = adapters.read_hybrik(tmp_path / "res.pk")
    np.testing.assert_array_equal(track.frames, [0, 1, 2, 3])
    np.testing.assert_allclose(track.global_orient, aa[[1, 2, 3, 0], 0], atol=1e-5)
    np.testing.assert_allclose(track.body_pose, aa[[1, 2, 3, 0], 1:], atol=1e-5)
    np.testing.assert_allclose(track.joint_conf, 0.8)
    K = np.array([[2000.0, 0, 640], [0, 2000.0, 360], [0, 0, 1]])
    np.testing.assert_allclose(adapters.read_hybrik(tmp_path / "res.pk", intrinsics=K).pelvis[:, 2], 10.0, rtol=1e-5)


# ---------------------------------------------------------------- assembled from the tools' files
def test_import_from_tool_files_reproduces_the_bundle(tmp_path, joint_body, monkeypatch):
    """Write a synthetic sequence as WHAM + ViTPose + DPVO + PLY files, import them, get the same bundle."""
    spec = SequenceSpec(seed=1, motion="walk", camera="tracking", num_frames=20, num_points=300)
    obs, _ = synthesize(spec, body=joint_body, noise=NoiseConfig.clean())
    T = obs.num_frames
    pose = np.concatenate([obs.smpl_global_orient, obs.smpl_body_pose.reshape(T, 69)], 1)
    with open(tmp_path / "wham_output.pkl", "wb") as f:
        pickle.dump(
            {0: {"pose": pose, "trans": obs.smpl_transl, "betas": obs.smpl_betas, "frame_ids": np.arange(T)}}, f
        )
    dets = [_coco_person(t + 1, obs.keypoints_2d[t], 0.9, conf=0.9) for t in range(T)]
    (tmp_path / "vitpose.json").write_text(json.dumps(dets))
    # the tool's trajectory lives in some other frame and scale: transform it and its point cloud alike
    other = rigid(axis_angle_matrices(np.array([[0.3, -1.0, 0.2]])), np.array([[4.0, -2.0, 1.0]]))[0]
    adapters.write_tum(tmp_path / "traj.txt", np.arange(T), other @ obs.slam_cam_to_world.astype(np.float64))
    trimesh.PointCloud(obs.scene_points @ other[:3, :3].T + other[:3, 3]).export(tmp_path / "map.ply")

    import coin_warp.body

    monkeypatch.setattr(coin_warp.body, "load_body_model", lambda path=None, **kw: joint_body)
    K = obs.intrinsics
    argv = [
        "import",
        "--out",
        str(tmp_path / "bundle.npz"),
        "--smpl",
        str(tmp_path / "wham_output.pkl"),
        "--keypoints",
        str(tmp_path / "vitpose.json"),
        "--trajectory",
        str(tmp_path / "traj.txt"),
        "--points",
        str(tmp_path / "map.ply"),
        "--intrinsics",
        str(K[0, 0]),
        str(K[1, 1]),
        str(K[0, 2]),
        str(K[1, 2]),
        "--image-size",
        *map(str, obs.image_size),
    ]
    assert run_command(argv) == 0
    back = type(obs).load(tmp_path / "bundle.npz")
    np.testing.assert_allclose(back.slam_cam_to_world, obs.slam_cam_to_world, atol=1e-4)
    np.testing.assert_allclose(back.scene_points, obs.scene_points, atol=1e-4)
    np.testing.assert_allclose(back.keypoints_2d, obs.keypoints_2d, atol=1e-3)
    np.testing.assert_allclose(back.smpl_transl, obs.smpl_transl, atol=1e-6)
    np.testing.assert_allclose(back.joints_3d, obs.joints_3d, atol=1e-4)
    assert back.valid.all() and back.keypoints_2d_format == "coco17"
    # visibility by projection: every point it lists projects into the image
    assert all(len(back.visible_points(t)) > 0 for t in range(T))


def test_tum_quaternions_survive_half_turns_about_tilted_axes():
    from coin_warp.data.adapters.trajectory import matrix_to_quaternion, quaternion_to_matrix

    axes = np.array([[1.0, 1.0, 0.0], [0.3, -0.8, 0.5], [0.0, 0.0, 1.0], [1.0, -1.0, 1.0]])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R = axis_angle_matrices(np.pi * axes)  # w = 0: the signs of x, y, z must come from the off-diagonals
    np.testing.assert_allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R, atol=1e-9)
