"""Readers for what users have: SLAM trajectories, point clouds, 2D keypoints, per-frame SMPL.

Each reader returns plain numpy arrays in coin-warp's conventions; ``assemble`` turns them
into one validated ``Observations``. docs/data.md lists the exact keys each reader uses.
"""

from coin_warp.data.adapters.assemble import assemble_observations
from coin_warp.data.adapters.keypoints_json import read_coco_keypoints
from coin_warp.data.adapters.points import read_ply_points, visibility_by_projection
from coin_warp.data.adapters.smpl_outputs import SmplTrack, read_hybrik, read_wham
from coin_warp.data.adapters.trajectory import CameraPoses, read_slahmr_cameras, read_tum, write_tum
from coin_warp.data.adapters.visibility import estimate_visibility, read_observed_points

__all__ = [
    "CameraPoses", "SmplTrack", "assemble_observations", "estimate_visibility", "read_coco_keypoints", "read_hybrik",
    "read_observed_points", "read_ply_points", "read_slahmr_cameras", "read_tum", "read_wham",
    "visibility_by_projection", "write_tum",
]  # fmt: skip
