"""Stick-figure pictures of motions: an image strip per motion and an mp4 video.

Deliberately simple (orthographic views of the built-in skeleton's joints drawn with
OpenCV) so a person can judge sampled motions at a glance without any renderer.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from coin_warp.body import skeleton

_LEFT = {1, 4, 7, 10, 13, 16, 18, 20, 22}
_COLORS = {"left": (60, 120, 230), "right": (230, 120, 60), "centre": (80, 80, 80)}  # BGR


def _bone_color(j: int) -> tuple[int, int, int]:
    if j in _LEFT:
        return _COLORS["left"]
    if j in {2, 5, 8, 11, 14, 17, 19, 21, 23}:
        return _COLORS["right"]
    return _COLORS["centre"]


def draw_skeleton(canvas: np.ndarray, points: np.ndarray, contacts: np.ndarray | None = None) -> None:
    """Draw one pose. points: (24, 2) pixel coordinates; contacts: (4,) 0..1 (red dots)."""
    for j, p in enumerate(skeleton.PARENTS):
        if p >= 0:
            a, b = tuple(int(v) for v in points[p]), tuple(int(v) for v in points[j])
            cv2.line(canvas, a, b, _bone_color(j), 2, cv2.LINE_AA)
    if contacts is not None:
        for c, j in zip(contacts, skeleton.CONTACT_JOINTS, strict=False):
            if c > 0.5:
                cv2.circle(canvas, tuple(int(v) for v in points[j]), 4, (0, 0, 220), -1, cv2.LINE_AA)


def side_view(joints: np.ndarray, size: int, centre_x: float, scale: float) -> np.ndarray:
    """(…, 24, 3) [m] -> (…, 24, 2) pixels of the view from +x (z to the right, y up)."""
    u = (joints[..., 2] - centre_x) * scale + size / 2
    v = size * 0.9 - joints[..., 1] * scale
    return np.stack([u, v], -1)


def image_strip(
    joints: np.ndarray, contacts: np.ndarray | None, path: Path, *, frames: int = 8, size: int = 200
) -> None:
    """A (num motions) x ``frames`` grid of side views at evenly spaced frames.

    joints: (N, T, 24, 3) [m]; contacts: (N, T, 4) or None.
    """
    N, T = joints.shape[:2]
    picks = np.linspace(0, T - 1, frames).round().astype(int)
    rows = []
    for i in range(N):
        tiles = []
        for t in picks:
            tile = np.full((size, size, 3), 255, np.uint8)
            cv2.line(tile, (0, int(size * 0.9)), (size, int(size * 0.9)), (190, 190, 190), 1)
            # Each tile follows the body: centre on the root, show the frame number.
            pts = side_view(joints[i, t], size, float(joints[i, t, 0, 2]), size / 2.2)
            draw_skeleton(tile, pts, None if contacts is None else contacts[i, t])
            cv2.putText(tile, f"#{i} t={t}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
            tiles.append(tile)
        rows.append(np.concatenate(tiles, 1))
    cv2.imwrite(str(path), np.concatenate(rows, 0))


def video(joints: np.ndarray, contacts: np.ndarray | None, path: Path, *, fps: float = 30.0, size: int = 320) -> None:
    """mp4 of N motions side by side, from (N, T, 24, 3) joints.

    Top, the side view (z right, y up) over a fixed ground; bottom, the top view (x, z) with the
    root's trail.
    """
    N, T = joints.shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (N * size, 2 * size))
    extent = max(2.0, float(np.abs(joints[..., [0, 2]]).max()) * 1.1)
    top_scale = size / (2 * extent)
    for t in range(T):
        panels = []
        for i in range(N):
            side = np.full((size, size, 3), 255, np.uint8)
            cv2.line(side, (0, int(size * 0.9)), (size, int(size * 0.9)), (190, 190, 190), 1)
            draw_skeleton(
                side,
                side_view(joints[i, t], size, float(joints[i, t, 0, 2]), size / 2.4),
                None if contacts is None else contacts[i, t],
            )
            top = np.full((size, size, 3), 245, np.uint8)
            trail = np.stack([joints[i, : t + 1, 0, 0], joints[i, : t + 1, 0, 2]], -1) * top_scale + size / 2
            cv2.polylines(top, [trail.astype(np.int32)], False, (150, 150, 150), 1, cv2.LINE_AA)
            plan = np.stack([joints[i, t, :, 0], joints[i, t, :, 2]], -1) * top_scale + size / 2
            draw_skeleton(top, plan)
            cv2.putText(
                side, f"sample {i}  frame {t}", (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
            )
            panels.append(np.concatenate([side, top], 0))
        writer.write(np.concatenate(panels, 1))
    writer.release()
