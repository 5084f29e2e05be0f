"""Per-frame camera-space SMPL from WHAM (``wham_output.pkl``) and HybrIK (``res.pk``)."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

import numpy as np
import torch

from coin_warp.data.observations import check_rotations
from coin_warp.geometry.rotations import matrix_to_axis_angle
from coin_warp.io.files import check_file
from coin_warp.io.safe_pickle import load_pickle_file, to_array
from coin_warp.validate import InputError


@dataclass
class SmplTrack:
    """One person's per-frame camera-space SMPL (N frames as the file lists them).

    frames: (N,) int video frame of each row; global_orient: (N, 3), body_pose: (N, 23, 3)
    axis-angle [rad]; betas: (N, 10); transl: (N, 3) SMPL translation in the camera frame [m],
    or None when ``pelvis`` is given instead: (N, 3) the pelvis joint in the camera frame [m]
    (the translation then depends on the body model: transl = pelvis - rest pelvis);
    joint_conf: (N, 24) in [0, 1] or None; boxes: (N, 4) xyxy [px] or None.
    """

    frames: np.ndarray
    global_orient: np.ndarray
    body_pose: np.ndarray
    betas: np.ndarray
    transl: np.ndarray | None = None
    pelvis: np.ndarray | None = None
    joint_conf: np.ndarray | None = None
    boxes: np.ndarray | None = None


def _array(d: dict, key: str, path, shape_tail: tuple) -> np.ndarray:
    if key not in d:
        raise InputError(f"{path}: missing key {key!r} (has {sorted(map(str, d))})")
    a = _numbers(d[key], f"{path}: {key}")
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        raise InputError(f"{path}: {key}: expected shape (N, {', '.join(map(str, shape_tail))}), got {a.shape}")
    return a


def _numbers(value, what: str) -> np.ndarray:
    """A pickled value as a finite float64 array, or InputError naming ``what``."""
    try:
        a = np.asarray(to_array(value, what), dtype=np.float64)
    except InputError:
        raise
    except (TypeError, ValueError) as err:
        raise InputError(f"{what}: expected a numeric array, got {type(value).__name__} ({err})") from None
    if not np.isfinite(a).all():
        raise InputError(f"{what}: expected finite values, found NaN or inf")
    return a


def _integers(value, what: str) -> np.ndarray:
    a = _numbers(value, what).reshape(-1)
    if (a != np.round(a)).any() or (np.abs(a) > 2**40).any():
        raise InputError(f"{what}: expected integer frame numbers, got values in [{a.min()}, {a.max()}]")
    return a.astype(np.int64)


def _track_length(entry: dict) -> int:
    """How many frames a WHAM subject lists (0 when its frame_ids / pose are not arrays)."""
    value = entry.get("frame_ids", entry.get("pose"))
    if isinstance(value, np.ndarray):
        return int(value.shape[0]) if value.ndim >= 1 else 0
    return len(value) if isinstance(value, (list, tuple)) else 0


def read_wham(path, *, subject=None) -> SmplTrack:
    """WHAM's ``wham_output.pkl`` (joblib) as an SmplTrack.

    The file holds {subject id: {"pose" (N, 72), "trans" (N, 3), "betas" (N, 10), "frame_ids" (N,), ...}}.

    "pose" holds the camera-frame root orientation then the 23 body joints (axis-angle);
    "trans" is the SMPL translation in the camera frame ("trans_cam" minus WHAM's offset).
    World-frame keys ("pose_world", "trans_world") and "verts" are not read.

    Args:
        subject: which subject id to read (default: the one with the most frames).
    """
    check_file(path, "WHAM output")
    data = load_pickle_file(path)
    if not isinstance(data, dict) or not data:
        raise InputError(f"{path}: expected a dict of subjects {{id: {{'pose', 'trans', 'betas', 'frame_ids'}}}}")
    for key, entry in data.items():
        if not isinstance(entry, dict):
            raise InputError(
                f"{path}: subject {key}: expected a dict with 'pose', 'trans', 'betas', 'frame_ids', got "
                f"{type(entry).__name__}"
            )
    if subject is None:
        subject = max(data, key=lambda k: _track_length(data[k]))
    matches = [k for k in data if str(k) == str(subject)]
    if not matches:
        raise InputError(f"{path}: no subject {subject!r} (subjects: {sorted(map(str, data))})")
    d = data[matches[0]]
    pose = _array(d, "pose", path, (72,))
    N = len(pose)
    if N == 0:
        raise InputError(f"{path}: subject {matches[0]}: pose: expected at least one frame, got shape {pose.shape}")
    frames = _integers(d.get("frame_ids", d.get("frame_id", np.arange(N))), f"{path}: frame_ids")
    if len(frames) != N:
        raise InputError(f"{path}: frame_ids has {len(frames)} entries for {N} poses")
    if "betas" not in d:
        raise InputError(f"{path}: missing key 'betas' (has {sorted(map(str, d))})")
    if np.ndim(d["betas"]) == 2:
        betas = _array(d, "betas", path, (10,))
    else:  # one shape for the whole track
        one = _numbers(d["betas"], f"{path}: betas").reshape(1, -1)[:, :10]
        if one.shape[1] != 10:
            raise InputError(f"{path}: betas: expected 10 shape coefficients, got {one.shape[1]}")
        betas = np.tile(one, (N, 1))
    return SmplTrack(
        frames=frames,
        global_orient=pose[:, :3],
        body_pose=pose[:, 3:].reshape(N, 23, 3),
        betas=betas,
        transl=_array(d, "trans", path, (3,)),
    )


def read_hybrik(
    path, *, intrinsics: np.ndarray | None = None, hybrik_focal: float = 1000.0, hybrik_input_size: int = 256
) -> SmplTrack:
    """HybrIK's ``res.pk`` (scripts/demo_video.py --save_pk): a dict of per-frame stacked arrays.

    Keys read: "pred_thetas" (N, 216) local joint rotation matrices (24 x 3 x 3, root first),
    "pred_betas" (N, 10), "pred_cam_root" (N, 3) the pelvis in the camera frame [m],
    "bbox" (N, 4) xyxy [px], "pred_scores" (N, 29) joint confidences (first 24 used), and
    "img_path" (N,): frames are the trailing numbers of the image names minus one (the demo
    extracts frames with ffmpeg's 1-based ``name-%06d.png``; frames without a detection are
    missing), or 0..N-1 in name order when the names carry no number.

    HybrIK's demo places the body for a virtual camera of focal ``hybrik_focal`` on its
    ``hybrik_input_size`` crop, i.e. f = hybrik_focal * box width / hybrik_input_size on the
    image; with ``intrinsics`` given, the pelvis depth is rescaled to the real focal fx so the
    body projects the same way.
    """
    check_file(path, "HybrIK output")
    d = load_pickle_file(path)
    if not isinstance(d, dict):
        raise InputError(f"{path}: expected HybrIK's dict of arrays (pred_thetas, pred_betas, pred_cam_root, ...)")
    if "pred_thetas" not in d:
        raise InputError(f"{path}: missing key 'pred_thetas' (has {sorted(map(str, d))})")
    thetas = _numbers(d["pred_thetas"], f"{path}: pred_thetas")
    N = thetas.shape[0] if thetas.ndim >= 2 else 0
    if N == 0 or thetas.reshape(N, -1).shape[1] != 216:
        raise InputError(
            f"{path}: pred_thetas: expected (N, 216) or (N, 24, 3, 3) rotation matrices, got {thetas.shape}"
        )
    R = thetas.reshape(N, 24, 3, 3)
    try:  # a scaled, reflected or random matrix would be turned into some rotation below
        check_rotations("pred_thetas", R, unit="joint matrix (frame * 24 + joint)")
    except InputError as err:
        raise InputError(f"{path}: {err}") from None
    aa = matrix_to_axis_angle(torch.from_numpy(R)).numpy()
    betas = _array(d, "pred_betas", path, (10,))
    pelvis = _array(d, "pred_cam_root", path, (3,))
    boxes = _array(d, "bbox", path, (4,)) if "bbox" in d else None
    if intrinsics is not None:
        if boxes is None:
            raise InputError(f"{path}: 'bbox' is needed to rescale HybrIK's depth to the given intrinsics")
        focal_virtual = hybrik_focal * (boxes[:, 2] - boxes[:, 0]) / hybrik_input_size
        pelvis = pelvis * (float(intrinsics[0, 0]) / focal_virtual)[:, None]
    conf = None
    if "pred_scores" in d:
        scores = _numbers(d["pred_scores"], f"{path}: pred_scores")
        if scores.size < N * 24 or scores.size % N:
            raise InputError(
                f"{path}: pred_scores: expected (N, 29) joint scores for N = {N}, got shape {scores.shape}"
            )
        conf = np.clip(scores.reshape(N, -1)[:, :24], 0.0, 1.0)
    order, frames = np.arange(N), np.arange(N)
    if "img_path" in d:
        names = np.asarray(d["img_path"]).reshape(-1).astype(str)
        if len(names) != N:
            raise InputError(f"{path}: img_path: expected {N} names (one per pred_thetas row), got {len(names)}")
        order = np.argsort(names, kind="stable")
        frames = _frame_numbers(names[order], N)
    take = lambda a: None if a is None else a[order]  # noqa: E731
    return SmplTrack(
        frames=frames,
        global_orient=aa[order, 0],
        body_pose=aa[order, 1:],
        betas=betas[order],
        pelvis=pelvis[order],
        joint_conf=take(conf),
        boxes=take(boxes),
    )


def _frame_numbers(names: np.ndarray, N: int) -> np.ndarray:
    numbers = [re.search(r"(\d+)\D*$", os.path.basename(n)) for n in names]
    if all(numbers):
        return np.array([int(m.group(1)) - 1 for m in numbers], dtype=np.int64)
    return np.arange(N)
