"""``Observations``: the one validated object through which a video's preprocessed data enters coin-warp.

A bundle holds, for one video and one person track of T frames: the camera intrinsics,
a per-frame camera-space SMPL estimate (HybrIK-like), 2D keypoints with confidences, root-
relative 3D joints with confidences, the SLAM camera-to-world trajectory (unknown scale),
optionally the SLAM point cloud with per-frame visibility, person boxes, masks and the
video's path, and a validity flag per frame. It is stored as one ``.npz`` file whose keys
are the field names below (docs/data.md has the table).

Conventions: OpenCV cameras (x right, y down, z forward); the SLAM frame is the first camera's
frame up to an unknown scale; pixels have their origin at the top-left image corner, at the
corner (not the centre) of the first pixel.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields

import numpy as np

from coin_warp.atomic import atomic_path
from coin_warp.body import keypoints as kp
from coin_warp.body import skeleton
from coin_warp.io.files import check_file
from coin_warp.io.npz import read_npz
from coin_warp.validate import InputError, check_finite, check_range, check_shape

FORMAT_VERSION = 1
ROTATION_TOLERANCE = 1e-3  # max |R^T R - I| entry and |det R - 1| accepted as a rotation
MAX_ABS_BETA = 10.0  # SMPL shapes live within a few units; estimators' outputs past this are broken
MIN_ROOT_DEPTH_M = 0.1  # a person's root nearer the camera than this is inside the camera

# field -> (shape with "T"/"K"/"P"/"N"/"H"/"W" symbols, numpy dtype, required)
SCHEMA: dict[str, tuple[tuple, str, bool]] = {
    "fps": ((), "float64", True),
    "image_size": ((2,), "int64", True),
    "intrinsics": ((3, 3), "float32", True),
    "valid": (("T",), "bool", True),
    "smpl_global_orient": (("T", 3), "float32", True),
    "smpl_body_pose": (("T", 23, 3), "float32", True),
    "smpl_betas": (("T", skeleton.NUM_BETAS), "float32", True),
    "smpl_transl": (("T", 3), "float32", True),
    "keypoints_2d": (("T", "K", 2), "float32", True),
    "keypoints_2d_conf": (("T", "K"), "float32", True),
    "keypoints_2d_format": ((), "str", True),
    "joints_3d": (("T", skeleton.NUM_JOINTS, 3), "float32", True),
    "joints_3d_conf": (("T", skeleton.NUM_JOINTS), "float32", True),
    "slam_cam_to_world": (("T", 4, 4), "float32", True),
    "scene_points": (("P", 3), "float32", False),
    "scene_visibility_indptr": (("T+1",), "int64", False),
    "scene_visibility_indices": (("N",), "int32", False),
    "boxes": (("T", 4), "float32", False),
    "masks": (("T", "H", "W"), "bool", False),
    "video_path": ((), "str", False),
}


@dataclass
class Observations:
    """One person track's preprocessed observations (see SCHEMA and docs/data.md).

    Attributes (T frames, K keypoints, P scene points, N visible (frame, point) pairs):
        fps: frame rate [1/s].
        image_size: (2,) int (width, height) [px].
        intrinsics: (3, 3) camera matrix K [px].
        valid: (T,) bool; False where the person track is missing or unusable.
        smpl_global_orient: (T, 3) root axis-angle in the camera frame [rad].
        smpl_body_pose: (T, 23, 3) body joints' axis-angle [rad].
        smpl_betas: (T, 10) per-frame shape estimates.
        smpl_transl: (T, 3) SMPL translation in the camera frame [m]: the camera-space body
            is the SMPL body posed with these parameters (translation added to its joints).
        keypoints_2d: (T, K, 2) pixel coordinates [px]; keypoints_2d_conf: (T, K) in [0, 1].
        keypoints_2d_format: "coco17" or "smpl24" (coin_warp.body.keypoints).
        joints_3d: (T, 24, 3) SMPL joints relative to the pelvis, camera axes [m];
            joints_3d_conf: (T, 24) in [0, 1].
        slam_cam_to_world: (T, 4, 4) camera-to-SLAM-frame rigid transforms [SLAM units].
        scene_points: (P, 3) SLAM point cloud [SLAM units], or None.
        scene_visibility_indptr: (T + 1,) and scene_visibility_indices: (N,): which points
            frame t sees, as ``indices[indptr[t]:indptr[t + 1]]`` (compressed sparse rows).
        boxes: (T, 4) person boxes (x0, y0, x1, y1) [px], or None.
        masks: (T, H, W) bool person masks (H, W = image height, width), or None.
        video_path: the source video, or None.
    """

    fps: float
    image_size: np.ndarray
    intrinsics: np.ndarray
    valid: np.ndarray
    smpl_global_orient: np.ndarray
    smpl_body_pose: np.ndarray
    smpl_betas: np.ndarray
    smpl_transl: np.ndarray
    keypoints_2d: np.ndarray
    keypoints_2d_conf: np.ndarray
    keypoints_2d_format: str
    joints_3d: np.ndarray
    joints_3d_conf: np.ndarray
    slam_cam_to_world: np.ndarray
    scene_points: np.ndarray | None = None
    scene_visibility_indptr: np.ndarray | None = None
    scene_visibility_indices: np.ndarray | None = None
    boxes: np.ndarray | None = None
    masks: np.ndarray | None = None
    video_path: str | None = field(default=None)

    def __post_init__(self) -> None:
        # store in the schema's dtypes, then check everything
        for name, (_, dtype, _) in SCHEMA.items():
            value = getattr(self, name)
            if value is None:
                continue
            if dtype == "str":
                value = np.asarray(value)
                if value.ndim != 0 or value.dtype.kind not in "US":
                    raise InputError(f"{name}: expected a string, got {value!r:.80}")
                setattr(self, name, str(value))
            elif name == "fps":
                setattr(self, name, _scalar(name, value))
            else:
                setattr(self, name, _as_dtype(name, value, dtype))
        self.validate()

    # ------------------------------------------------------------------ sizes
    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return int(self.valid.shape[0])

    @property
    def num_keypoints(self) -> int:
        """The number of 2D keypoints per frame."""
        return int(self.keypoints_2d.shape[1])

    @property
    def has_scene(self) -> bool:
        """Whether the observations carry SLAM scene points."""
        return self.scene_points is not None

    # ------------------------------------------------------------------ checks
    def validate(self) -> None:
        """Raise InputError naming the first field that is missing, mis-shaped or out of range."""
        T = int(np.asarray(self.valid).shape[0]) if np.ndim(self.valid) == 1 else -1
        if T < 1:
            raise InputError(f"valid: expected shape (T,) with T >= 1 frames, got {np.shape(self.valid)}")
        for name, (_, _, required) in SCHEMA.items():
            if required and getattr(self, name) is None:
                raise InputError(f"{name}: missing (required)")
        kp.check_format(self.keypoints_2d_format)
        K = kp.num_keypoints(self.keypoints_2d_format)
        scene_parts = [self.scene_points, self.scene_visibility_indptr, self.scene_visibility_indices]
        if any(p is not None for p in scene_parts) and any(p is None for p in scene_parts):
            raise InputError("scene_points, scene_visibility_indptr, scene_visibility_indices: give all three or none")
        check_shape("image_size", self.image_size, (2,))
        width, height = int(self.image_size[0]), int(self.image_size[1])
        sizes = {
            "T": T, "K": K, "T+1": T + 1, "H": height, "W": width,
            "P": None if self.scene_points is None else self.scene_points.shape[0],
            "N": None,
        }  # fmt: skip
        for name, (shape, dtype, _) in SCHEMA.items():
            value = getattr(self, name)
            if value is None or dtype == "str" or name == "fps":
                continue
            check_shape(name, value, [sizes[s] if isinstance(s, str) else s for s in shape])
            if value.dtype.kind == "f":
                check_finite(name, value)
        if not (self.fps > 0 and np.isfinite(self.fps)):
            raise InputError(f"fps: expected a positive frame rate, got {self.fps}")
        if width < 1 or height < 1:
            raise InputError(f"image_size: expected positive (width, height), got {tuple(self.image_size)}")
        _check_intrinsics(self.intrinsics)
        check_range("keypoints_2d_conf", self.keypoints_2d_conf, 0.0, 1.0)
        check_range("joints_3d_conf", self.joints_3d_conf, 0.0, 1.0)
        _check_rigid("slam_cam_to_world", self.slam_cam_to_world)
        _check_physical(self)
        if self.has_scene:
            _check_csr(self.scene_visibility_indptr, self.scene_visibility_indices, self.scene_points.shape[0])
        if (
            self.boxes is not None
            and ((self.boxes[:, 2] < self.boxes[:, 0]) | (self.boxes[:, 3] < self.boxes[:, 1])).any()
        ):
            t = int(np.argmax((self.boxes[:, 2] < self.boxes[:, 0]) | (self.boxes[:, 3] < self.boxes[:, 1])))
            raise InputError(f"boxes: expected x0 <= x1 and y0 <= y1, got {self.boxes[t].tolist()} at frame {t}")

    # ------------------------------------------------------------------ scene visibility
    def visible_points(self, t: int) -> np.ndarray:
        """(n,) int32 indices of the scene points frame ``t`` sees."""
        if not self.has_scene:
            raise InputError("visible_points: these observations have no scene point cloud")
        return self.scene_visibility_indices[self.scene_visibility_indptr[t] : self.scene_visibility_indptr[t + 1]]

    def visibility_dense(self) -> np.ndarray:
        """(T, P) bool visibility matrix (memory T * P bytes)."""
        if not self.has_scene:
            raise InputError("visibility_dense: these observations have no scene point cloud")
        dense = np.zeros((self.num_frames, self.scene_points.shape[0]), dtype=bool)
        rows = np.repeat(np.arange(self.num_frames), np.diff(self.scene_visibility_indptr))
        dense[rows, self.scene_visibility_indices] = True
        return dense

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> None:
        """Write one ``.npz`` (uncompressed, keys = field names, plus ``format_version``)."""
        arrays = {"format_version": np.int64(FORMAT_VERSION)}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                arrays[f.name] = np.asarray(value)
        with atomic_path(path) as tmp:  # a reader never sees a half-written bundle
            np.savez(tmp, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Observations:
        """Read and validate a bundle written by ``save`` (or by anything following the schema)."""
        check_file(path, "observations")
        data = read_npz(path, what="observations")
        keys = set(data)
        try:
            version = int(data["format_version"]) if "format_version" in keys else FORMAT_VERSION
        except (TypeError, ValueError):
            raise InputError(
                f"{path}: format_version: expected an integer, got {data['format_version']!r:.40}"
            ) from None
        if version > FORMAT_VERSION:
            raise InputError(f"{path}: format_version {version} is newer than this coin-warp reads ({FORMAT_VERSION})")
        missing = [name for name, (_, _, req) in SCHEMA.items() if req and name not in keys]
        if missing:
            raise InputError(f"{path}: missing keys {missing}")
        unknown = sorted(keys - set(SCHEMA) - {"format_version"})
        if unknown:
            raise InputError(f"{path}: unknown keys {unknown} (expected only {sorted(SCHEMA)})")
        values = {name: data[name] for name in SCHEMA if name in keys}
        try:
            return cls(**values)
        except InputError as err:
            raise InputError(f"{path}: {err}") from None

    @classmethod
    def from_dict(cls, values: dict) -> Observations:
        """Build from a dict of schema names (extra keys refused, as ``load`` does)."""
        unknown = sorted(set(values) - set(SCHEMA))
        if unknown:
            raise InputError(f"unknown fields {unknown} (expected {sorted(SCHEMA)})")
        missing = [name for name, (_, _, req) in SCHEMA.items() if req and name not in values]
        if missing:
            raise InputError(f"missing fields {missing}")
        return cls(**values)


def visibility_to_csr(visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, P) bool matrix -> (T + 1,) int64 indptr and (N,) int32 point indices."""
    visible = np.asarray(visible, dtype=bool)
    if visible.ndim != 2:
        raise InputError(f"visibility: expected a (T, P) bool matrix, got shape {visible.shape}")
    if visible.shape[1] > np.iinfo(np.int32).max + 1:  # indices are stored as int32
        raise InputError(f"visibility: {visible.shape[1]} points do not fit int32 point indices")
    rows, cols = np.nonzero(visible)
    indptr = np.zeros(visible.shape[0] + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=visible.shape[0]), out=indptr[1:])
    return indptr, cols.astype(np.int32)


def _scalar(name: str, value) -> float:
    arr = np.asarray(value)
    if arr.size != 1 or arr.dtype.kind not in "iuf":
        raise InputError(f"{name}: expected a number, got {value!r:.80}")
    return float(arr.reshape(()))


def _as_dtype(name: str, value, dtype: str) -> np.ndarray:
    arr = np.asarray(value)
    kind = arr.dtype.kind
    if dtype == "bool":
        if kind == "b":
            return arr
        if kind in "iu" and np.isin(arr, (0, 1)).all():
            return arr.astype(bool)
        raise InputError(f"{name}: expected booleans, got dtype {arr.dtype}")
    if dtype.startswith("int"):
        if kind in "iu" or (kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr))):
            info = np.iinfo(dtype)
            if arr.size and (arr.min() < info.min or arr.max() > info.max):  # astype would wrap them around
                raise InputError(
                    f"{name}: expected values that fit {dtype} ([{info.min}, {info.max}]), got [{arr.min()}, "
                    f"{arr.max()}]"
                )
            return arr.astype(dtype)
        raise InputError(f"{name}: expected integers, got dtype {arr.dtype}")
    if kind not in "iuf":
        raise InputError(f"{name}: expected numbers, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=dtype)


def _check_intrinsics(K: np.ndarray) -> None:
    if not (K[0, 0] > 0 and K[1, 1] > 0) or not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0 or K[2, 0] != 0:
        raise InputError(
            f"intrinsics: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {K.tolist()}"
        )


def _check_physical(obs: Observations) -> None:
    """Refuse values no real person or tool gives (they would be fitted to, silently)."""
    big = np.abs(obs.smpl_betas)
    if big.size and big.max() > MAX_ABS_BETA:
        t, k = (int(i) for i in np.unravel_index(np.argmax(big), big.shape))
        raise InputError(
            f"smpl_betas: expected |beta| <= {MAX_ABS_BETA} (SMPL shapes span a few units), got "
            f"{obs.smpl_betas[t, k]:.4g} "
            f"at frame {t}, coefficient {k}"
        )
    depth = np.where(obs.valid, obs.smpl_transl[:, 2], np.inf)
    if depth.size and depth.min() < MIN_ROOT_DEPTH_M:
        t = int(np.argmin(depth))
        raise InputError(
            f"smpl_transl: valid frame {t} puts the person's root at depth {depth[t]:.3g} m, below {MIN_ROOT_DEPTH_M} "
            "m "
            f"(at or behind the camera centre); mark such frames invalid"
        )
    if obs.valid.any() and not (obs.keypoints_2d_conf[obs.valid] > 0).any():
        raise InputError("keypoints_2d_conf: every confidence on the valid frames is 0, so no 2D keypoint can be used")


def check_rotations(name: str, R: np.ndarray, *, tolerance: float = ROTATION_TOLERANCE, unit: str = "frame") -> None:
    """Raise InputError unless every (..., 3, 3) matrix is a rotation (R^T R = I, det R = +1) within ``tolerance``.

    The one tolerance for every rotation read from a file (SLAM poses, SLAHMR ``w2c``,
    HybrIK ``pred_thetas``): a scaled, reflected or random matrix is refused, never
    silently projected onto some rotation.
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    if R.shape[0] == 0:
        return
    ortho = np.abs(np.einsum("tji,tjk->tik", R, R) - np.eye(3)).max((1, 2))
    det = np.abs(np.linalg.det(R) - 1.0)
    bad = np.where(np.isfinite(ortho + det), np.maximum(ortho, det), np.inf)
    if (bad > tolerance).any():
        t = int(np.argmax(bad))
        raise InputError(
            f"{name}: expected rotation matrices (R^T R = I, det R = +1), {unit} {t} is off by {bad[t]:.3g} "
            f"(tolerance {tolerance}); det = {np.linalg.det(R[t]):.4f}"
        )


def _check_rigid(name: str, M: np.ndarray) -> None:
    """Each (4, 4) must be [R t; 0 0 0 1] with R a rotation (orthonormal, det +1)."""
    bottom = np.abs(M[:, 3] - np.array([0, 0, 0, 1], dtype=M.dtype)).max(1)
    if (bottom > 1e-6).any():
        t = int(np.argmax(bottom))
        raise InputError(f"{name}: expected a last row [0, 0, 0, 1], got {M[t, 3].tolist()} at frame {t}")
    check_rotations(name, M[:, :3, :3])


def _check_csr(indptr: np.ndarray, indices: np.ndarray, num_points: int) -> None:
    if indptr[0] != 0 or indptr[-1] != len(indices) or (np.diff(indptr) < 0).any():
        raise InputError(
            f"scene_visibility_indptr: expected non-decreasing offsets from 0 to {len(indices)} "
            f"(the number of indices), got {indptr[0]} .. {indptr[-1]}"
        )
    if len(indices) and (indices.min() < 0 or indices.max() >= num_points):
        raise InputError(
            f"scene_visibility_indices: expected point indices in [0, {num_points}), got [{indices.min()}, "
            f"{indices.max()}]"
        )
