"""Write the corpus of bad input files under tests/data/fixtures/ (run: python tests/data/make_fixtures.py).

Each is a small file of one kind of damage or nonsense seen in practice; ``CASES`` says which
reader reads it and what its InputError must say. test_data_fuzz.py reads every one.
"""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from coin_warp.data import adapters  # noqa: E402
from coin_warp.data.observations import Observations  # noqa: E402

FIXTURES = Path(__file__).parent / "fixtures"


def _load(path):
    return Observations.load(path)


def _observed(path):
    return adapters.read_observed_points(path, num_frames=4, num_points=6)


CASES = {
    "bundle_empty.npz": (_load, "not a readable .npz archive"),
    "bundle_truncated.npz": (_load, "not a readable .npz archive|cannot be read"),
    "bundle_bitflip.npz": (_load, "cannot be read|truncated or corrupt"),
    "bundle_betas_1e6.npz": (_load, r"smpl_betas: expected \|beta\| <= 10"),
    "bundle_camera_centre.npz": (_load, "puts the person's root at depth"),
    "bundle_zero_confidences.npz": (_load, "every confidence on the valid frames is 0"),
    "bundle_int32_wrap.npz": (_load, "scene_visibility_indices: expected values that fit int32"),
    "traj_binary.txt": (adapters.read_tum, "not a TUM text file"),
    "traj_nan.txt": (adapters.read_tum, "non-finite values"),
    "keypoints_binary.json": (adapters.read_coco_keypoints, "not a JSON text file"),
    "keypoints_stray_id.json": (adapters.read_coco_keypoints, "detections jump from image/frame id 2 to 3000000"),
    "keypoints_not_dicts.json": (adapters.read_coco_keypoints, "each annotation: expected a dict"),
    "keypoints_mmpose_bad.json": (adapters.read_coco_keypoints, "expected 17 keypoints"),
    "wham_not_dicts.pkl": (adapters.read_wham, "subject 0: expected a dict"),
    "wham_billion_laughs.pkl": (adapters.read_wham, "expands to more than max_bytes"),
    "wham_code.pkl": (adapters.read_wham, "refused to load the global (os|posix).system"),
    "hybrik_scaled.pk": (adapters.read_hybrik, "pred_thetas: expected rotation matrices"),
    "slahmr_reflected.npz": (adapters.read_slahmr_cameras, "w2c: expected rotation matrices"),
    "map_truncated.ply": (adapters.read_ply_points, "header declares 20 vertices but"),
    "observed_out_of_range.npz": (_observed, "point indices: expected values in"),
}


def _bundle_fields() -> dict:
    from data_fixtures import tiny_observation_fields

    return tiny_observation_fields(T=3, P=8)


def _save_raw(path: Path, fields: dict) -> None:
    """Write fields as a bundle without validating them (as a broken tool would)."""
    np.savez(path, **{k: np.asarray(v) for k, v in fields.items()})


class _System:
    def __reduce__(self):
        import os

        return os.system, ("echo this must not run",)


def write_all() -> None:
    FIXTURES.mkdir(exist_ok=True)
    Observations(**_bundle_fields()).save(FIXTURES / "good.npz")
    good = (FIXTURES / "good.npz").read_bytes()
    (FIXTURES / "good.npz").unlink()
    (FIXTURES / "bundle_empty.npz").write_bytes(b"")
    (FIXTURES / "bundle_truncated.npz").write_bytes(good[: len(good) // 2])
    flipped = bytearray(good)
    start = good.index(b"smpl_transl.npy") + 200  # inside a member's data: its CRC no longer matches
    for at in range(start, start + 8):
        flipped[at] ^= 0xFF
    (FIXTURES / "bundle_bitflip.npz").write_bytes(bytes(flipped))
    for name, change in {
        "bundle_betas_1e6.npz": lambda f: f["smpl_betas"].__setitem__((0, 0), 1e6),
        "bundle_camera_centre.npz": lambda f: f["smpl_transl"].__setitem__((1, 2), 0.0),
        "bundle_zero_confidences.npz": lambda f: f["keypoints_2d_conf"].fill(0.0),
        "bundle_int32_wrap.npz": lambda f: f.update(
            scene_visibility_indices=f["scene_visibility_indices"].astype(np.int64) + 2**32
        ),
    }.items():
        fields = _bundle_fields()
        change(fields)
        _save_raw(FIXTURES / name, fields)
    (FIXTURES / "traj_binary.txt").write_bytes(bytes(range(128, 256)))
    (FIXTURES / "traj_nan.txt").write_text("0 nan 0 0 0 0 0 1\n")
    (FIXTURES / "keypoints_binary.json").write_bytes(b"\xff\xfe\x00\x01garbage")
    det = lambda i: {"image_id": i, "category_id": 1, "keypoints": [1.0, 2.0, 0.9] * 17, "score": 0.9}  # noqa: E731
    (FIXTURES / "keypoints_stray_id.json").write_text(json.dumps([det(0), det(1), det(2), det(3_000_000)]))
    (FIXTURES / "keypoints_not_dicts.json").write_text(json.dumps([1, 2, 3]))
    (FIXTURES / "keypoints_mmpose_bad.json").write_text(
        json.dumps({"instance_info": [{"frame_id": 0, "instances": [{"keypoints": [[1, 2]]}]}]})
    )
    (FIXTURES / "wham_not_dicts.pkl").write_bytes(pickle.dumps({0: [1, 2, 3]}))
    laughs: list = [0.0] * 10
    for _ in range(9):
        laughs = [laughs] * 10
    (FIXTURES / "wham_billion_laughs.pkl").write_bytes(pickle.dumps({0: {"pose": laughs}}, protocol=4))
    (FIXTURES / "wham_code.pkl").write_bytes(pickle.dumps({0: _System()}))
    R = np.tile(np.eye(3), (2, 24, 1, 1)) * 1.2
    hybrik = {
        "pred_thetas": R.reshape(2, 216),
        "pred_betas": np.zeros((2, 10)),
        "pred_cam_root": np.tile([0, 0, 4.0], (2, 1)),
    }
    (FIXTURES / "hybrik_scaled.pk").write_bytes(pickle.dumps(hybrik))
    w2c = np.tile(np.eye(4), (3, 1, 1))
    w2c[1, 2, 2] = -1.0
    np.savez(FIXTURES / "slahmr_reflected.npz", w2c=w2c, height=480, width=640, focal=500.0)
    header = (
        "ply\nformat ascii 1.0\nelement vertex 20\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    )
    (FIXTURES / "map_truncated.ply").write_text(header + "0.1 0.2 0.3\n")
    np.savez(FIXTURES / "observed_out_of_range.npz", frame_ids=np.array([0, 1]), point_ids=np.array([0, 60]))


if __name__ == "__main__":
    write_all()
    print(f"wrote {len(CASES)} fixtures to {FIXTURES}")
