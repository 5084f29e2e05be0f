"""Camera trajectories: TUM text files (DROID-SLAM / DPVO tooling) and SLAHMR's ``cameras.npz``."""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np

from coin_warp.data.observations import check_rotations
from coin_warp.geometry.rigid import invert_rigid_matrix, rigid
from coin_warp.geometry.rotations import matrix_to_quaternion_xyzw as matrix_to_quaternion
from coin_warp.io.files import check_file
from coin_warp.io.npz import read_npz
from coin_warp.validate import InputError

log = logging.getLogger(__name__)


@dataclass
class CameraPoses:
    """timestamps: (N,) as the file gives them; cam_to_world: (N, 4, 4) in the file's frame and units.

    intrinsics (3, 3) and image_size (2,) (width, height) when the file holds them, else None.
    """

    timestamps: np.ndarray
    cam_to_world: np.ndarray
    intrinsics: np.ndarray | None = None
    image_size: np.ndarray | None = None


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (x, y, z, w), normalised here -> (N, 3, 3)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ],
        axis=1,
    ).reshape(-1, 3, 3)  # fmt: skip


def read_tum(path) -> CameraPoses:
    """A TUM trajectory: one line per pose, ``timestamp tx ty tz qx qy qz qw``, '#' comments.

    TUM poses are camera-to-world: (tx, ty, tz) is the camera centre, q its orientation.
    """
    check_file(path, "trajectory")
    rows = []
    try:
        with open(path, "rb") as f:
            text = f.read().decode("utf-8")
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not a TUM text file (byte {err.start} is not UTF-8 text: a binary file?)") from None
    if "\x00" in text:
        raise InputError(f"{path}: not a TUM text file (it holds NUL bytes: a binary file?)")
    for number, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise InputError(f"{path}:{number}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got {len(parts)}")
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise InputError(f"{path}:{number}: expected numbers, got {line!r:.80}") from None
    if not rows:
        raise InputError(f"{path}: no poses")
    data = np.array(rows)
    if not np.isfinite(data).all():
        raise InputError(f"{path}: non-finite values")
    norms = np.linalg.norm(data[:, 4:8], axis=1)
    if (np.abs(norms - 1) > 0.01).any():
        line = int(np.argmax(np.abs(norms - 1)))
        raise InputError(f"{path}: pose {line} has a quaternion of norm {norms[line]:.4f}, expected a unit quaternion")
    _warn_on_stamp_order(path, data[:, 0])
    return CameraPoses(timestamps=data[:, 0], cam_to_world=rigid(quaternion_to_matrix(data[:, 4:8]), data[:, 1:4]))


def _warn_on_stamp_order(path, stamps: np.ndarray) -> None:
    """Warn when a trajectory's timestamps repeat or go backwards (poses are sorted by time later)."""
    step = np.diff(stamps)
    if (step < 0).any():
        line = int(np.argmax(step < 0)) + 1
        message = (
            f"{path}: timestamps are not sorted (pose {line} at {stamps[line]:g} comes after {stamps[line - 1]:g}); "
            "poses are used in time order"
        )
        log.warning(message)
        warnings.warn(message, stacklevel=3)
    values, counts = np.unique(stamps, return_counts=True)
    if (counts > 1).any():
        message = (
            f"{path}: {int((counts > 1).sum())} timestamps repeat (first {values[counts > 1][0]:g}); "
            "the first pose of each is used"
        )
        log.warning(message)
        warnings.warn(message, stacklevel=3)


def write_tum(path, timestamps: np.ndarray, cam_to_world: np.ndarray) -> None:
    """Write (N,) timestamps and (N, 4, 4) camera-to-world poses as a TUM trajectory."""
    q = matrix_to_quaternion(cam_to_world[:, :3, :3])
    with open(path, "w") as f:
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        for t, p, qq in zip(timestamps, cam_to_world[:, :3, 3], q, strict=False):
            f.write(" ".join(f"{v:.9g}" for v in (t, *p, *qq)) + "\n")


def read_slahmr_cameras(path) -> CameraPoses:
    """SLAHMR's ``cameras.npz`` as CameraPoses.

    The file holds ``w2c`` (N, 4, 4) world-to-camera, ``height``, ``width``, ``focal``, and optionally
    ``intrins`` (N, 4) or (4,) as (fx, fy, cx, cy) (then ``focal`` is not used).

    Frames are numbered 0..N-1 (SLAHMR writes one camera per video frame).
    """
    check_file(path, "cameras")
    data = read_npz(path, what="SLAHMR cameras")
    missing = [k for k in ("w2c", "height", "width", "focal") if k not in data]
    if missing:
        raise InputError(f"{path}: missing keys {missing} (SLAHMR cameras.npz has w2c, height, width, focal, intrins)")
    numbers = {}
    for key in ("w2c", "height", "width", "focal") + (("intrins",) if "intrins" in data else ()):
        if data[key].dtype.kind not in "iuf" or not np.isfinite(data[key]).all():
            raise InputError(f"{path}: {key}: expected finite numbers, got {data[key].dtype} {data[key].shape}")
        if key != "w2c" and key != "intrins" and data[key].size != 1:
            raise InputError(f"{path}: {key}: expected one number, got shape {data[key].shape}")
        numbers[key] = np.asarray(data[key], dtype=np.float64)
    w2c = numbers["w2c"]
    width, height, focal = int(numbers["width"].item()), int(numbers["height"].item()), float(numbers["focal"].item())
    intrins = numbers.get("intrins")
    if w2c.ndim != 3 or w2c.shape[1:] != (4, 4) or len(w2c) == 0:
        raise InputError(f"{path}: w2c: expected shape (N, 4, 4) with N >= 1, got {w2c.shape}")
    if width < 1 or height < 1 or not focal > 0:
        raise InputError(f"{path}: width, height, focal: expected positive values, got {width}, {height}, {focal}")
    bottom = np.abs(w2c[:, 3] - [0, 0, 0, 1]).max(1)
    if (bottom > 1e-6).any():
        raise InputError(
            f"{path}: w2c: expected a last row [0, 0, 0, 1], got {w2c[int(np.argmax(bottom)), 3].tolist()} at camera "
            f"{int(np.argmax(bottom))}"
        )
    try:
        check_rotations("w2c", w2c[:, :3, :3], unit="camera")
    except InputError as err:
        raise InputError(f"{path}: {err}") from None
    if intrins is not None and intrins.size % 4 != 0 or intrins is not None and intrins.size == 0:
        raise InputError(f"{path}: intrins: expected (N, 4) or (4,) values (fx, fy, cx, cy), got shape {intrins.shape}")
    if intrins is None:
        fx = fy = focal
        cx, cy = width / 2, height / 2
    else:
        # one camera for the whole video: coin-warp's Observations hold one K
        first = intrins.reshape(-1, 4)
        if np.abs(first - first[0]).max() > 1e-3 * max(1.0, abs(first[0, 0])):
            raise InputError(f"{path}: intrins change over the video; coin-warp needs one camera matrix")
        fx, fy, cx, cy = first[0]
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    return CameraPoses(
        timestamps=np.arange(len(w2c), dtype=np.float64),
        cam_to_world=invert_rigid_matrix(w2c),
        intrinsics=K,
        image_size=np.array([width, height]),
    )


def rebase_to_first_camera(cam_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Express poses in the first camera's frame (coin-warp's SLAM frame).

    Returns:
        (T, 4, 4) rebased poses (the first is the identity) and the (4, 4) transform applied
        on the left (apply it to the SLAM point cloud too).
    """
    to_first = invert_rigid_matrix(cam_to_world[:1])[0]
    return to_first @ cam_to_world, to_first


def poses_for_frames(
    poses: CameraPoses, num_frames: int, *, fps: float, time_unit: str = "index"
) -> tuple[np.ndarray, np.ndarray]:
    """One pose per video frame 0..T-1 from timestamped poses.

    Args:
        time_unit: "index" (timestamps are frame numbers, as DPVO/DROID-SLAM demo tooling
            writes) or "seconds" (frame = round((t - t_first) * fps)).

    Returns:
        (T, 4, 4) poses, interpolated (slerp + lerp) between known frames and held beyond
        the ends, and (T,) bool: True where the frame had its own pose.
    """
    if time_unit not in ("index", "seconds"):
        raise InputError(f"time_unit: expected 'index' or 'seconds', got {time_unit!r}")
    t = poses.timestamps if time_unit == "index" else (poses.timestamps - poses.timestamps.min()) * fps
    frames = np.round(t).astype(np.int64)
    order = np.argsort(frames, kind="stable")
    frames, M = frames[order], poses.cam_to_world[order]
    keep = np.concatenate([[True], np.diff(frames) > 0])
    frames, M = frames[keep], M[keep]
    inside = (frames >= 0) & (frames < num_frames)
    if not inside.any():
        raise InputError(
            f"trajectory: no pose falls on frames 0..{num_frames - 1} (timestamps {t.min():g}..{t.max():g}, unit "
            f"{time_unit})"
        )
    q = matrix_to_quaternion(M[:, :3, :3])
    q[1:] *= np.sign(np.sum(q[1:] * q[:-1], axis=1, keepdims=True) + 1e-12).cumprod(0)  # same hemisphere
    target = np.arange(num_frames)
    idx = np.clip(np.searchsorted(frames, target, side="right") - 1, 0, len(frames) - 1)
    nxt = np.clip(idx + 1, 0, len(frames) - 1)
    span = np.maximum(frames[nxt] - frames[idx], 1)
    w = np.clip((target - frames[idx]) / span, 0.0, 1.0)
    w[target < frames[0]] = 0.0
    out_q = _slerp(q[idx], q[nxt], w)
    out_t = (1 - w)[:, None] * M[idx, :3, 3] + w[:, None] * M[nxt, :3, 3]
    known = np.zeros(num_frames, dtype=bool)
    known[frames[inside]] = True
    return rigid(quaternion_to_matrix(out_q), out_t), known


def _slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    dot = np.clip(np.sum(q0 * q1, axis=1), -1.0, 1.0)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(dot)
    small = theta < 1e-6
    s = np.sin(np.where(small, 1.0, theta))
    a = np.where(small, 1 - w, np.sin((1 - w) * theta) / s)
    b = np.where(small, w, np.sin(w * theta) / s)
    q = a[:, None] * q0 + b[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)
