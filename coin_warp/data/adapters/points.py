"""SLAM point clouds from PLY files, and per-frame visibility from projecting them."""

from __future__ import annotations

import numpy as np

from coin_warp.data.synth.cameras import project, to_camera
from coin_warp.io.files import check_file
from coin_warp.validate import InputError

MAX_POINTS = 2_000_000
_MAX_HEADER_BYTES = 1 << 16


def ply_vertex_count(path) -> int:
    """The vertex count a PLY file's header declares (read before the body, to bound it)."""
    with open(path, "rb") as f:
        head = f.read(_MAX_HEADER_BYTES)
    if not head.startswith(b"ply"):
        raise InputError(f"{path}: not a PLY file (it does not start with 'ply')")
    end = head.find(b"end_header")
    if end < 0:
        raise InputError(f"{path}: PLY header has no 'end_header' in its first {_MAX_HEADER_BYTES} bytes (truncated?)")
    for line in head[:end].decode("ascii", errors="replace").splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element" and parts[1] == "vertex":
            try:
                return int(parts[2])
            except ValueError:
                raise InputError(f"{path}: PLY header: vertex count {parts[2]!r:.20} is not an integer") from None
    raise InputError(f"{path}: PLY header declares no 'element vertex'")


def read_ply_points(path, *, max_points: int = MAX_POINTS) -> np.ndarray:
    """(P, 3) float64 vertex positions of a PLY point cloud or mesh (read with trimesh; faces ignored).

    The header's vertex count is checked against ``max_points`` before the body is read, and
    the vertices read must be as many as it declares (a truncated file is refused, not read
    as the few points that survived).
    """
    check_file(path, "point cloud")
    declared = ply_vertex_count(path)
    if declared > max_points:
        raise InputError(f"{path}: declares {declared} vertices, more than max_points = {max_points} (--max-points)")
    if declared < 1:
        raise InputError(f"{path}: declares {declared} vertices, expected at least one point")
    import trimesh

    try:
        loaded = trimesh.load(path, file_type="ply", process=False)
    except MemoryError:
        raise
    except Exception as err:  # trimesh raises many types for bad files
        raise InputError(f"{path}: not a readable PLY file ({type(err).__name__}: {err})") from None
    points = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise InputError(f"{path}: expected vertices (P, 3) with P >= 1, got {points.shape}")
    if len(points) != declared:
        raise InputError(
            f"{path}: the header declares {declared} vertices but {len(points)} were read (a truncated file?)"
        )
    if not np.isfinite(points).all():
        raise InputError(f"{path}: vertex positions hold NaN or inf")
    return points


def visibility_by_projection(
    points: np.ndarray,
    cam_to_world: np.ndarray,
    intrinsics: np.ndarray,
    image_size,
    *,
    max_per_frame: int | None = 2000,
    seed: int = 0,
) -> np.ndarray:
    """(T, P) bool: points in front of each camera and inside its image.

    A SLAM map's visibility when the tool did not save it. Capped at ``max_per_frame`` random
    points per frame.

    Args:
        points: (P, 3) in the trajectory's frame; cam_to_world: (T, 4, 4); intrinsics: (3, 3) [px].
    """
    W, H = image_size
    rng = np.random.default_rng(seed)
    visible = np.zeros((cam_to_world.shape[0], points.shape[0]), dtype=bool)
    for t in range(cam_to_world.shape[0]):
        cam = to_camera(points[None], cam_to_world[t : t + 1])[0]
        uv = project(cam, intrinsics)
        idx = np.nonzero((cam[:, 2] > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H))[0]
        if max_per_frame is not None and len(idx) > max_per_frame:
            idx = rng.choice(idx, max_per_frame, replace=False)
        visible[t, idx] = True
    return visible
