"""A synthetic static scene as a point cloud: the ground plane, walls around the area, objects.

What a SLAM system would reconstruct: points on surfaces, denser on the ground. The walls
stand outside everything the person and the cameras visit; objects stand off the person's
path and away from the cameras, so nobody walks or films through them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GROUND, WALL, OBJECT = 0, 1, 2


@dataclass
class ScenePoints:
    """points: (P, 3) world positions [m]; labels: (P,) int (GROUND, WALL, OBJECT)."""

    points: np.ndarray
    labels: np.ndarray


def make_scene(
    rng: np.random.Generator,
    keep_clear: np.ndarray,
    num_points: int = 20000,
    *,
    person_path: np.ndarray | None = None,
    cameras: np.ndarray | None = None,
) -> ScenePoints:
    """A ground plane with walls and objects, as ``num_points`` surface points.

    Args:
        rng: the only source of randomness.
        keep_clear: (N, 3) world positions the scene must enclose (person and camera positions) [m].
        num_points: P, total points (about 55 % ground, 25 % walls, 20 % objects).
        person_path: (T, 3) pelvis positions objects keep 0.8 m away from (default: keep_clear).
        cameras: (T, 3) camera positions objects keep 0.6 m away from.
    """
    lo, hi = keep_clear.min(0), keep_clear.max(0)
    margin = rng.uniform(1.5, 3.5, size=4)  # per side: -x, +x, -z, +z
    x0, x1 = lo[0] - margin[0], hi[0] + margin[1]
    z0, z1 = lo[2] - margin[2], hi[2] + margin[3]
    wall_h = rng.uniform(2.5, 4.0)
    n_ground = int(0.55 * num_points)
    n_wall = int(0.25 * num_points)
    n_object = num_points - n_ground - n_wall

    ground = np.stack([rng.uniform(x0, x1, n_ground), np.zeros(n_ground), rng.uniform(z0, z1, n_ground)], 1)

    # 2 to 4 of the four sides carry a wall; points spread by wall area
    sides = rng.permutation(4)[: rng.integers(2, 5)]
    lengths = np.array([z1 - z0, z1 - z0, x1 - x0, x1 - x0])[sides]
    counts = rng.multinomial(n_wall, lengths / lengths.sum())
    walls = []
    for side, n in zip(sides, counts, strict=True):
        a, h = rng.random(n), rng.uniform(0, wall_h, n)
        if side < 2:
            x = np.full(n, x0 if side == 0 else x1)
            walls.append(np.stack([x, h, z0 + a * (z1 - z0)], 1))
        else:
            z = np.full(n, z0 if side == 2 else z1)
            walls.append(np.stack([x0 + a * (x1 - x0), h, z], 1))
    walls = np.concatenate(walls) if walls else np.zeros((0, 3))

    path = keep_clear if person_path is None else person_path
    objects = _objects(rng, n_object, (x0, x1, z0, z1), path, cameras)
    points = np.concatenate([ground, walls, objects])
    labels = np.concatenate([np.full(len(ground), GROUND), np.full(len(walls), WALL), np.full(len(objects), OBJECT)])
    return ScenePoints(points=points, labels=labels)


def _objects(rng, n_points: int, bounds, path, cameras) -> np.ndarray:
    """Points on 3-8 boxes placed inside ``bounds`` clear of ``path`` and ``cameras``."""
    x0, x1, z0, z1 = bounds
    boxes = []
    for _ in range(200):  # rejection sampling of positions; gives up quietly on crowded areas
        if len(boxes) >= rng.integers(3, 9):
            break
        size = rng.uniform([0.3, 0.3, 0.3], [1.2, 1.5, 1.2])
        centre = np.array([rng.uniform(x0 + 0.5, x1 - 0.5), size[1] / 2, rng.uniform(z0 + 0.5, z1 - 0.5)])
        reach = 0.5 * np.linalg.norm(size[[0, 2]])
        if np.linalg.norm(path[:, [0, 2]] - centre[[0, 2]], axis=1).min() < reach + 0.8:
            continue
        if cameras is not None and np.linalg.norm(cameras[:, [0, 2]] - centre[[0, 2]], axis=1).min() < reach + 0.6:
            continue
        boxes.append((centre, size))
    if not boxes:
        return np.zeros((0, 3))
    areas = np.array([2 * (s[0] * s[1] + s[1] * s[2] + s[0] * s[2]) for _, s in boxes])
    counts = rng.multinomial(n_points, areas / areas.sum())
    pts = []
    for (centre, size), n in zip(boxes, counts, strict=True):
        # uniform on the box surface: pick a face by area, then a point on it
        face_area = np.array(
            [
                size[1] * size[2],
                size[1] * size[2],
                size[0] * size[2],
                size[0] * size[2],
                size[0] * size[1],
                size[0] * size[1],
            ]
        )
        face = rng.choice(6, size=n, p=face_area / face_area.sum())
        u = rng.uniform(-0.5, 0.5, size=(n, 3)) * size
        axis = face // 2
        u[np.arange(n), axis] = np.where(face % 2 == 0, -0.5, 0.5) * size[axis]
        pts.append(centre + u)
    return np.concatenate(pts)
