"""A picture of a synthetic sequence, so a person can check it at a glance.

Top: the world from above (scene points, the person's path with planted feet, the cameras
and where they look). Bottom: a few frames as the camera saw them, with the clean keypoint
projections, the simulated detections (faded by confidence) and the visible scene points.
"""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from coin_warp.body import keypoints as kp
from coin_warp.data.observations import Observations
from coin_warp.data.synth.cameras import project, to_camera
from coin_warp.data.synth.simulate import GroundTruth

_LABEL_COLOURS = ("#b0b0b0", "#8c6d46", "#4f7fbf")  # ground, walls, objects


def save_preview(path, obs: Observations, gt: GroundTruth, *, num_views: int = 4, max_points: int = 4000) -> None:
    """Write a PNG of the sequence (top view plus ``num_views`` camera frames) to ``path``."""
    fig = Figure(figsize=(4 * num_views, 9), dpi=90)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, num_views, height_ratios=[1.4, 1])
    top = fig.add_subplot(grid[0, :])
    rng = np.random.default_rng(0)
    if len(gt.scene_points):
        pick = rng.choice(len(gt.scene_points), min(max_points, len(gt.scene_points)), replace=False)
        colours = np.array(_LABEL_COLOURS)[gt.scene_labels[pick]]
        top.scatter(gt.scene_points[pick, 0], gt.scene_points[pick, 2], s=1, c=colours, alpha=0.5, linewidths=0)
    pelvis = gt.joints[:, 0]
    top.plot(pelvis[:, 0], pelvis[:, 2], color="tab:blue", lw=1.5, label="person (pelvis)")
    feet = gt.joints[:, [7, 8, 10, 11]]
    planted = gt.contacts > 0
    top.scatter(feet[planted][:, 0], feet[planted][:, 2], s=3, color="tab:green", label="planted foot joints")
    centres, forward = gt.cam_to_world[:, :3, 3], gt.cam_to_world[:, :3, 2]
    top.plot(centres[:, 0], centres[:, 2], color="tab:red", lw=1.2, label=f"camera ({gt.camera_kind})")
    step = max(1, len(centres) // 12)
    top.quiver(
        centres[::step, 0],
        centres[::step, 2],
        forward[::step, 0],
        forward[::step, 2],
        color="tab:red",
        width=0.002,
        scale=25,
    )
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x [m]")
    top.set_ylabel("z [m]")
    top.set_title(
        f"{gt.motion_kind} / {gt.camera_kind}: {obs.num_frames} frames at {obs.fps:g} fps, "
        f"SLAM scale s = {gt.slam_scale:.3f}, {int((~obs.valid).sum())} invalid frames"
    )
    top.legend(loc="best", fontsize=8)

    W, H = (int(v) for v in obs.image_size)
    limbs = kp.edges(obs.keypoints_2d_format)
    for i, t in enumerate(np.linspace(0, obs.num_frames - 1, num_views).round().astype(int)):
        ax = fig.add_subplot(grid[1, i])
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        ax.set_aspect("equal")
        ax.set_facecolor("#f4f4f4")
        if obs.has_scene:
            seen = obs.visible_points(int(t))
            world = gt.slam_to_world(obs.scene_points[seen])
            uv = project(to_camera(world[None], gt.cam_to_world[t : t + 1])[0], gt.intrinsics)
            ax.scatter(uv[:, 0], uv[:, 1], s=1, color="grey", alpha=0.5, linewidths=0)
        clean, seen_kp = gt.keypoints_2d[t], gt.keypoints_in_view[t]
        det, conf = obs.keypoints_2d[t], obs.keypoints_2d_conf[t]
        for a, b in limbs:
            if seen_kp[a] and seen_kp[b]:
                ax.plot(clean[[a, b], 0], clean[[a, b], 1], color="tab:green", lw=1)
        ax.scatter(det[:, 0], det[:, 1], s=10, c="tab:red", alpha=np.clip(conf, 0.05, 1.0), linewidths=0)
        ax.set_title(f"frame {t}{'' if obs.valid[t] else ' (invalid)'}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path)
