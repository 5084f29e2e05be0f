"""Skinning weights and the joint regressor of the stand-in body.

Weights: each vertex starts on the joint whose primitive is nearest (the part that dresses
that joint's bone), then the labels diffuse over the mesh graph -- over the surface, not
through space, so the inner thighs and the arms' undersides never borrow each other's
weights -- and each vertex keeps its four largest, renormalised (as SMPL's do).

Regressor: each joint is a weighted mean of the vertices around it (a Gaussian in distance
over the nearest shell of the surface), the weights then corrected multiplicatively, in the
least-change sense, so that they sum to one and their centroid is exactly the rest joint.
"""

from __future__ import annotations

import numpy as np

from coin_warp.body import skeleton
from coin_warp.body.standin.shape import BodySDF
from coin_warp.body.standin.surface import adjacency

DIFFUSION_STEPS = 24  # each mixes a vertex half-way to the mean of its neighbours
WEIGHTS_PER_VERTEX = 4


def skinning_weights(sdf: BodySDF, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 24) nonnegative weights, rows summing to one, at most four nonzero per row."""
    V = len(verts)
    weights = np.zeros((V, skeleton.NUM_JOINTS))
    weights[np.arange(V), sdf.parts(verts)] = 1.0
    A = adjacency(faces, V)
    inv_deg = 1.0 / np.asarray(A.sum(axis=1)).ravel()
    for _ in range(DIFFUSION_STEPS):
        weights = 0.5 * weights + 0.5 * (A @ weights) * inv_deg[:, None]
    # Keep the four largest (ties broken by joint index, so the choice is reproducible).
    order = np.argsort(-weights, axis=1, kind="stable")
    keep = np.zeros_like(weights, dtype=bool)
    np.put_along_axis(keep, order[:, :WEIGHTS_PER_VERTEX], True, axis=1)
    weights = np.where(keep, weights, 0.0)
    return weights / weights.sum(axis=1, keepdims=True)


def joint_regressor(verts: np.ndarray, joints: np.ndarray = skeleton.REST_JOINTS) -> np.ndarray:
    """(24, V) rows summing to one with ``regressor @ verts == joints`` (to round-off).

    Each row covers the vertices within 1.6 x the joint's distance to the surface, so the
    support surrounds the joint (a ring around a limb, a cap around the head).
    """
    regressor = np.zeros((len(joints), len(verts)))
    for j, joint in enumerate(joints):
        dist = np.linalg.norm(verts - joint, axis=1)
        d0 = dist.min()
        support = np.flatnonzero(dist < 1.6 * d0 + 0.01)
        w0 = np.exp(-2.0 * (dist[support] / (d0 + 0.01)) ** 2)
        w0 /= w0.sum()
        # w = w0 * (mu0 + mu . (v - joint)): four unknowns, four constraints
        # (sum w = 1, sum w (v - joint) = 0); the smallest relative change of w0 that meets them.
        basis = np.concatenate([np.ones((len(support), 1)), verts[support] - joint], axis=1)
        moments = (basis * w0[:, None]).T @ basis
        mu = np.linalg.solve(moments, np.array([1.0, 0.0, 0.0, 0.0]))
        regressor[j, support] = w0 * (basis @ mu)
    return regressor
