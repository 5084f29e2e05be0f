"""Observations: construction, validation errors, save/load round trip, sparse visibility."""

from __future__ import annotations

import numpy as np
import pytest
from data_fixtures import tiny_observation_fields

from coin_warp.data.observations import SCHEMA, Observations, visibility_to_csr
from coin_warp.validate import InputError


def test_round_trip(tmp_path):
    obs = Observations(**tiny_observation_fields(), video_path="clip.mp4")
    path = tmp_path / "obs.npz"
    obs.save(path)
    back = Observations.load(path)
    assert back.num_frames == 6 and back.num_keypoints == 17 and back.video_path == "clip.mp4"
    for name, (_, dtype, _) in SCHEMA.items():
        a, b = getattr(obs, name), getattr(back, name)
        if name == "masks":
            assert a is None and b is None
        elif dtype == "str" or name == "fps":
            assert a == b
        else:
            assert b.dtype == np.dtype(dtype), name
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_optional_parts_are_optional(tmp_path):
    fields = tiny_observation_fields(K=24)
    for name in ("scene_points", "scene_visibility_indptr", "scene_visibility_indices", "boxes"):
        del fields[name]
    obs = Observations(**fields)
    assert not obs.has_scene and obs.boxes is None and obs.masks is None
    obs.save(tmp_path / "o.npz")
    assert Observations.load(tmp_path / "o.npz").keypoints_2d_format == "smpl24"
    with pytest.raises(InputError, match="no scene"):
        obs.visible_points(0)


def test_masks(tmp_path):
    fields = tiny_observation_fields(T=3)
    fields["image_size"] = np.array([8, 5])
    obs = Observations(**fields, masks=np.zeros((3, 5, 8), dtype=bool))
    obs.save(tmp_path / "m.npz")
    assert Observations.load(tmp_path / "m.npz").masks.shape == (3, 5, 8)
    with pytest.raises(InputError, match=r"masks: expected shape \(3, 5, 8\)"):
        Observations(**fields, masks=np.zeros((3, 8, 5), dtype=bool))


def test_sparse_visibility():
    dense = np.random.default_rng(1).random((5, 9)) < 0.4
    indptr, indices = visibility_to_csr(dense)
    fields = tiny_observation_fields(T=5, P=9)
    fields.update(scene_visibility_indptr=indptr, scene_visibility_indices=indices)
    obs = Observations(**fields)
    np.testing.assert_array_equal(obs.visibility_dense(), dense)
    np.testing.assert_array_equal(obs.visible_points(3), np.nonzero(dense[3])[0])


def _broken(**changes):
    fields = tiny_observation_fields()
    fields.update(changes)
    return fields


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"smpl_transl": np.zeros((5, 3))}, r"smpl_transl: expected shape \(6, 3\), got \(5, 3\)"),
        ({"smpl_body_pose": np.zeros((6, 69))}, r"smpl_body_pose: expected shape \(6, 23, 3\)"),
        ({"keypoints_2d": np.zeros((6, 24, 2))}, r"keypoints_2d: expected shape \(6, 17, 2\)"),
        ({"keypoints_2d_format": "openpose25"}, "keypoint format"),
        ({"joints_3d_conf": np.full((6, 24), 1.5)}, r"joints_3d_conf: expected values in \[0.0, 1.0\]"),
        ({"keypoints_2d_conf": np.full((6, 17), -0.1)}, "keypoints_2d_conf: expected values in"),
        ({"smpl_betas": np.full((6, 10), np.nan)}, "smpl_betas: expected finite values"),
        ({"intrinsics": np.array([[-5.0, 0, 1], [0, 5, 1], [0, 0, 1]])}, "intrinsics"),
        ({"fps": 0.0}, "fps: expected a positive"),
        ({"image_size": np.array([640])}, r"image_size: expected shape \(2\), got \(1,\)"),
        ({"valid": np.ones((6, 2), bool)}, "valid: expected shape"),
        ({"valid": np.array([0.5] * 6)}, "valid: expected booleans"),
        ({"scene_visibility_indices": np.array([0, 99], dtype=np.int32)}, "scene_visibility"),
        ({"scene_points": None}, "give all three or none"),
        ({"boxes": np.tile([5.0, 5, 1, 1], (6, 1))}, "boxes: expected x0 <= x1"),
        ({"smpl_global_orient": "up"}, "smpl_global_orient: expected numbers"),
    ],
)
def test_validation_errors(changes, message):
    with pytest.raises(InputError, match=message):
        Observations(**_broken(**changes))


def test_non_rotation_is_refused():
    fields = tiny_observation_fields()
    fields["slam_cam_to_world"][2, :3, :3] *= 1.1  # scaled: not orthonormal
    with pytest.raises(InputError, match="slam_cam_to_world: expected rotation matrices.*frame 2"):
        Observations(**fields)
    fields = tiny_observation_fields()
    fields["slam_cam_to_world"][1, :3, 0] *= -1  # a reflection, det = -1
    with pytest.raises(InputError, match="frame 1.*det = -1"):
        Observations(**fields)
    fields = tiny_observation_fields()
    fields["slam_cam_to_world"][0, 3, 0] = 1.0
    with pytest.raises(InputError, match="last row"):
        Observations(**fields)


def test_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        Observations.load(tmp_path / "nope.npz")
    fields = tiny_observation_fields()
    del fields["joints_3d"]
    np.savez(tmp_path / "a.npz", **{k: np.asarray(v) for k, v in fields.items()})
    with pytest.raises(InputError, match=r"missing keys \['joints_3d'\]"):
        Observations.load(tmp_path / "a.npz")
    fields = tiny_observation_fields()
    np.savez(tmp_path / "b.npz", extra=np.zeros(2), **{k: np.asarray(v) for k, v in fields.items()})
    with pytest.raises(InputError, match="unknown keys"):
        Observations.load(tmp_path / "b.npz")
    fields["joints_3d"] = np.full((6, 24, 3), np.inf)
    np.savez(tmp_path / "c.npz", **{k: np.asarray(v) for k, v in fields.items()})
    with pytest.raises(InputError, match="c.npz: joints_3d: expected finite"):
        Observations.load(tmp_path / "c.npz")
    with pytest.raises(InputError, match="missing fields"):
        Observations.from_dict({"fps": 30.0})
    (tmp_path / "text.npz").write_text("not an archive")
    with pytest.raises(InputError, match="text.npz: not a readable .npz archive"):
        Observations.load(tmp_path / "text.npz")
    np.save(tmp_path / "array.npy", np.zeros(3))
    with pytest.raises(InputError, match="array.npy: expected a .npz archive"):
        Observations.load(tmp_path / "array.npy")
