"""No silently wrong import and no traceback for corrupt input.

Rotations that are not rotations, unsorted time stamps, size caps, physically absurd values,
damaged files of every kind.
"""

from __future__ import annotations

import json
import pickle
import time
import warnings

import numpy as np
import pytest
import torch
import trimesh
from data_fixtures import tiny_observation_fields

from coin_warp.data import adapters
from coin_warp.data.adapters.trajectory import matrix_to_quaternion, poses_for_frames
from coin_warp.data.observations import Observations
from coin_warp.data.synth.cameras import axis_angle_matrices
from coin_warp.geometry.rigid import invert_rigid_matrix, rigid
from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.validate import InputError


def _poses(n=6, seed=0):
    rng = np.random.default_rng(seed)
    return rigid(axis_angle_matrices(rng.normal(scale=0.5, size=(n, 3))), rng.normal(size=(n, 3)))


def _not_rotations(R: np.ndarray, kind: str) -> np.ndarray:
    """R with its matrix 2 spoiled: scaled by 1.1, reflected (det -1) or random."""
    bad = R.copy()
    if kind == "scaled":
        bad[2] = 1.1 * bad[2]
    elif kind == "reflected":
        bad[2] = bad[2] @ np.diag([1.0, 1.0, -1.0])
    else:
        bad[2] = np.random.default_rng(5).normal(size=(3, 3))
    return bad


# ---------------------------------------------------------------- rotations that are not rotations
@pytest.mark.parametrize("kind", ["scaled", "reflected", "random"])
def test_slahmr_w2c_that_is_not_a_rotation_is_refused(tmp_path, kind):
    w2c = invert_rigid_matrix(_poses())
    w2c[:, :3, :3] = _not_rotations(w2c[:, :3, :3], kind)
    np.savez(tmp_path / "cameras.npz", w2c=w2c, height=480, width=640, focal=500.0)
    with pytest.raises(
        InputError, match=r"cameras.npz: w2c: expected rotation matrices .* camera 2 is off by .*tolerance 0.001"
    ):
        adapters.read_slahmr_cameras(tmp_path / "cameras.npz")


def test_slahmr_w2c_within_the_tolerance_is_read(tmp_path):
    w2c = invert_rigid_matrix(_poses())
    w2c[:, :3, :3] *= 1 + 1e-5  # float32 round-off of a real export
    np.savez(tmp_path / "cameras.npz", w2c=w2c, height=480, width=640, focal=500.0)
    assert adapters.read_slahmr_cameras(tmp_path / "cameras.npz").cam_to_world.shape == (6, 4, 4)


def _hybrik(tmp_path, R):
    N = R.shape[0]
    res = {
        "pred_thetas": R.reshape(N, 216),
        "pred_betas": np.zeros((N, 10)),
        "pred_cam_root": np.tile([0, 0, 5.0], (N, 1)),
    }
    with open(tmp_path / "res.pk", "wb") as f:
        pickle.dump(res, f)
    return tmp_path / "res.pk"


@pytest.mark.parametrize("kind", ["scaled", "reflected", "random"])
def test_hybrik_thetas_that_are_not_rotations_are_refused(tmp_path, kind):
    R = axis_angle_to_matrix(torch.as_tensor(np.random.default_rng(1).normal(scale=0.3, size=(3, 24, 3)))).numpy()
    flat = R.reshape(-1, 3, 3)
    flat = _not_rotations(flat, kind)
    with pytest.raises(
        InputError, match=r"res.pk: pred_thetas: expected rotation matrices .* 2 is off by .*tolerance 0.001"
    ):
        adapters.read_hybrik(_hybrik(tmp_path, flat.reshape(3, 24, 3, 3)))
    assert adapters.read_hybrik(_hybrik(tmp_path, R)).global_orient.shape == (3, 3)


# ---------------------------------------------------------------- TUM time stamps
def _write_tum(path, stamps, M):
    q = matrix_to_quaternion(M[:, :3, :3])
    lines = [f"{t} {' '.join(map(str, M[i, :3, 3]))} {' '.join(map(str, q[i]))}" for i, t in enumerate(stamps)]
    path.write_text("\n".join(lines) + "\n")


def test_tum_seconds_count_from_the_earliest_stamp_and_warn_when_unsorted(tmp_path):
    M = _poses(4)
    stamps = np.array([10.0, 10.1, 10.2, 10.3])
    _write_tum(tmp_path / "sorted.txt", stamps, M)
    order = [2, 0, 3, 1]
    _write_tum(tmp_path / "shuffled.txt", stamps[order], M[order])
    sorted_poses, _ = poses_for_frames(adapters.read_tum(tmp_path / "sorted.txt"), 10, fps=10.0, time_unit="seconds")
    with pytest.warns(UserWarning, match="timestamps are not sorted"):
        shuffled = adapters.read_tum(tmp_path / "shuffled.txt")
    got, known = poses_for_frames(shuffled, 10, fps=10.0, time_unit="seconds")
    np.testing.assert_allclose(got, sorted_poses, atol=1e-9)
    np.testing.assert_array_equal(np.nonzero(known)[0], [0, 1, 2, 3])


def test_tum_duplicate_stamps_warn(tmp_path, caplog):
    M = _poses(3)
    _write_tum(tmp_path / "dup.txt", [0, 1, 1], M)
    with pytest.warns(UserWarning, match="1 timestamps repeat"):
        adapters.read_tum(tmp_path / "dup.txt")
    assert any("repeat" in r.message for r in caplog.records)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a clean file warns about nothing
        _write_tum(tmp_path / "ok.txt", [0, 1, 2], M)
        adapters.read_tum(tmp_path / "ok.txt")


def test_binary_tum_and_json_are_input_errors(tmp_path):
    (tmp_path / "traj.txt").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(InputError, match="traj.txt: not a TUM text file"):
        adapters.read_tum(tmp_path / "traj.txt")
    (tmp_path / "nul.txt").write_bytes(b"0 0 0 0 0 0 0 1\n\x00\x00")
    with pytest.raises(InputError, match="NUL bytes"):
        adapters.read_tum(tmp_path / "nul.txt")
    (tmp_path / "kp.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match="kp.json: not a JSON text file"):
        adapters.read_coco_keypoints(tmp_path / "kp.json")


@pytest.mark.parametrize(
    "reader", [adapters.read_tum, adapters.read_coco_keypoints, adapters.read_ply_points, adapters.read_wham,
               adapters.read_hybrik, adapters.read_slahmr_cameras, Observations.load],
)  # fmt: skip
def test_a_directory_is_reported_as_a_directory(tmp_path, reader):
    with pytest.raises(IsADirectoryError, match="is a directory, expected a file"):
        reader(tmp_path)
    with pytest.raises(FileNotFoundError):
        reader(tmp_path / "missing")


# ---------------------------------------------------------------- COCO size caps and gaps
def _det(image_id):
    return {"image_id": image_id, "category_id": 1, "keypoints": [10.0, 10.0, 0.9] * 17, "score": 0.9}


def test_one_stray_image_id_is_refused_before_allocating(tmp_path):
    (tmp_path / "kp.json").write_text(json.dumps([_det(i) for i in range(50)] + [_det(3_000_000)]))
    start = time.perf_counter()
    with pytest.raises(InputError, match=r"detections jump from image/frame id 49 to 3000000"):
        adapters.read_coco_keypoints(tmp_path / "kp.json")
    with pytest.raises(InputError, match=r"spans 3000001 frames \(ids 0..3000000\), more than max_frames = 100000"):
        adapters.read_coco_keypoints(tmp_path / "kp.json", max_gap=10**9)
    assert time.perf_counter() - start < 1.0


def test_max_frames_and_gaps_are_settable(tmp_path):
    (tmp_path / "kp.json").write_text(json.dumps([_det(i) for i in (0, 1, 2, 40)]))
    with pytest.raises(InputError, match="jump from image/frame id 2 to 40 .* max_gap = 10"):
        adapters.read_coco_keypoints(tmp_path / "kp.json", max_gap=10)
    with pytest.raises(InputError, match="max_frames = 20"):
        adapters.read_coco_keypoints(tmp_path / "kp.json", max_frames=20)
    assert adapters.read_coco_keypoints(tmp_path / "kp.json").conf.shape == (41, 17)


@pytest.mark.parametrize(
    "content, message",
    [
        ([1, 2, 3], "each annotation: expected a dict"),
        ({"annotations": 5, "images": []}, "'annotations' and 'images': expected lists"),
        ([{"category_id": 1, "keypoints": [0.0] * 51}], "has no 'image_id'"),
        ([{"image_id": "three", "keypoints": [0.0] * 51}], "image_id: expected an integer id"),
        ([{"image_id": 1.5, "keypoints": [0.0] * 51}], "image_id: expected an integer id"),
        ([{"image_id": 1, "keypoints": ["a"] * 51}], "not a COCO results list"),
        ({"instance_info": [{"frame_id": 0, "instances": [{"keypoints": 7}]}]}, "expected 17 keypoints"),
        ({"instance_info": [{"instances": [{"keypoints": [[0.0, 0.0]] * 17}]}]}, "missing key 'frame_id'"),
        ({"images": [{"idx": 1}], "annotations": []}, "missing key 'id'"),
        ([{"image_id": 0, "keypoints": [0.0] * 51, "score": float("nan")}], "score: expected a finite number"),
        ([{"image_id": 0, "keypoints": [0.0] * 51, "bbox": [0, 0, float("inf"), 1]}], "bbox: expected finite"),
        ("a string", "expected a COCO results list"),
    ],
)
def test_malformed_coco_structures_are_input_errors(tmp_path, content, message):
    (tmp_path / "kp.json").write_text(json.dumps(content))
    with pytest.raises(InputError, match=message):
        adapters.read_coco_keypoints(tmp_path / "kp.json")


@pytest.mark.parametrize(
    "content, message",
    [
        ({0: 5}, "subject 0: expected a dict"),
        ({0: {"pose": "abc", "trans": np.zeros((1, 3)), "betas": np.zeros(10)}}, "pose: expected a numeric array"),
        ({0: {"pose": np.zeros((0, 72)), "trans": np.zeros((0, 3)), "betas": np.zeros(10)}}, "at least one frame"),
        ({0: {"pose": np.zeros((2, 72)), "trans": np.zeros((2, 3)), "betas": np.zeros(3)}}, "10 shape coefficients"),
        (
            {0: {"pose": np.zeros((2, 72)), "trans": np.zeros((2, 3)), "betas": np.zeros(10), "frame_ids": [0.5, 1]}},
            "integer frame",
        ),
        ({0: {"pose": np.full((2, 72), np.nan), "trans": np.zeros((2, 3)), "betas": np.zeros(10)}}, "finite"),
        ([1, 2], "expected a dict of subjects"),
    ],
)
def test_malformed_wham_structures_are_input_errors(tmp_path, content, message):
    with open(tmp_path / "wham_output.pkl", "wb") as f:
        pickle.dump(content, f)
    with pytest.raises(InputError, match=message):
        adapters.read_wham(tmp_path / "wham_output.pkl")


# ---------------------------------------------------------------- point clouds
def test_truncated_ply_is_not_read_as_a_few_points(tmp_path):
    trimesh.PointCloud(np.random.default_rng(0).random((50, 3))).export(tmp_path / "map.ply", encoding="ascii")
    raw = (tmp_path / "map.ply").read_bytes()
    end = raw.index(b"end_header") + len(b"end_header\n")
    (tmp_path / "cut.ply").write_bytes(raw[: end + 40])  # the header and about one vertex
    with pytest.raises(
        InputError, match="cut.ply: the header declares 50 vertices but 1 were read|cut.ply: not a readable PLY"
    ):
        adapters.read_ply_points(tmp_path / "cut.ply")
    assert adapters.read_ply_points(tmp_path / "map.ply").shape == (50, 3)
    with pytest.raises(InputError, match="declares 50 vertices, more than max_points = 10"):
        adapters.read_ply_points(tmp_path / "map.ply", max_points=10)
    (tmp_path / "junk.ply").write_bytes(b"\x00" * 100)
    with pytest.raises(InputError, match="not a PLY file"):
        adapters.read_ply_points(tmp_path / "junk.ply")


# ---------------------------------------------------------------- physically absurd bundles
@pytest.mark.parametrize(
    "change, message",
    [
        (lambda f: f["smpl_betas"].__setitem__((2, 0), 1e6), r"smpl_betas: expected \|beta\| <= 10.*frame 2"),
        (lambda f: f["smpl_transl"].__setitem__((1, 2), 0.02), "valid frame 1 puts the person's root at depth 0.02 m"),
        (lambda f: f["keypoints_2d_conf"].fill(0.0), "keypoints_2d_conf: every confidence on the valid frames is 0"),
        (
            lambda f: f.update(
                scene_visibility_indices=np.where(
                    f["scene_visibility_indices"] == 0, 2**32, f["scene_visibility_indices"]
                ).astype(np.int64)
            ),
            "scene_visibility_indices: expected values that fit int32",
        ),
    ],
    ids=["betas", "camera-centre", "zero-confidences", "int32-wrap"],
)
def test_physically_absurd_bundles_are_refused(change, message):
    fields = tiny_observation_fields()
    fields["scene_visibility_indices"] = fields["scene_visibility_indices"].astype(np.int64)
    assert (fields["scene_visibility_indices"] == 0).any()
    Observations(**{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in fields.items()})
    change(fields)
    with pytest.raises(InputError, match=message):
        Observations(**fields)


def test_invalid_frames_may_hold_anything_physical():
    fields = tiny_observation_fields()
    fields["smpl_transl"][1, 2] = -3.0
    fields["valid"][1] = False
    assert not Observations(**fields).valid[1]


# ---------------------------------------------------------------- damaged bundles
def _bundle_bytes(tmp_path) -> bytes:
    Observations(**tiny_observation_fields()).save(tmp_path / "good.npz")
    return (tmp_path / "good.npz").read_bytes()


def test_empty_truncated_and_bit_flipped_bundles_are_input_errors(tmp_path):
    raw = _bundle_bytes(tmp_path)
    rng = np.random.default_rng(0)
    cases = {"empty": b"", "half": raw[: len(raw) // 2], "tail-cut": raw[:-30], "head": raw[:100]}
    for i in range(20):
        flipped = bytearray(raw)
        for at in rng.integers(0, len(raw), 3):
            flipped[at] ^= 1 << int(rng.integers(0, 8))
        cases[f"flip{i}"] = bytes(flipped)
    for name, content in cases.items():
        path = tmp_path / f"{name}.npz"
        path.write_bytes(content)
        try:
            obs = Observations.load(path)
        except InputError as err:
            assert str(path) in str(err)
        else:  # a flip in a value that stays valid: the bundle loads with finite values
            assert np.isfinite(obs.smpl_transl).all()
