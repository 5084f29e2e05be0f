"""Least-squares similarity and rigid alignment of point sets (Umeyama 1991), in numpy.

The one home of the alignment that every metric uses: ``umeyama`` fits (c, R, t) minimising
``sum_i |c R x_i + t - y_i|^2`` over corresponding points, batched over leading axes, and
``apply`` applies it. ``with_scale=False`` fixes c = 1 (SE(3), a rigid motion).

Reference: S. Umeyama, "Least-squares estimation of transformation parameters between two
point patterns", IEEE TPAMI 13(4), 1991 (Eqs. 40-42: the SVD of the cross-covariance, the sign
correction that keeps R a rotation, and the scale from the singular values).
"""

from __future__ import annotations

import numpy as np

from coin_warp.validate import InputError


def umeyama(source, target, *, with_scale: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The similarity (or rigid motion) taking ``source`` points onto ``target`` points.

    Args:
        source: (..., N, 3) points to move (any unit).
        target: (..., N, 3) corresponding points, same shape.
        with_scale: fit the scale c; False fixes c = 1.

    Returns:
        c (...,) scales, R (..., 3, 3) rotations (det +1), t (..., 3) translations, with
        ``target ~ c R source + t``. Leading axes are independent problems (e.g. one per frame).
        A degenerate source (all points equal) gets c = 1.
    """
    x, y = np.asarray(source, np.float64), np.asarray(target, np.float64)
    if x.shape != y.shape or x.ndim < 2 or x.shape[-1] != 3 or x.shape[-2] < 1:
        raise InputError(
            f"source, target: expected two (..., N, 3) arrays of the same shape, got {x.shape} and {y.shape}"
        )
    n = x.shape[-2]
    mu_x, mu_y = x.mean(-2), y.mean(-2)
    xc, yc = x - mu_x[..., None, :], y - mu_y[..., None, :]
    cov = np.einsum("...ni,...nj->...ij", yc, xc) / n  # Sigma_xy of Umeyama's Eq. 38
    U, D, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    S = np.ones(D.shape)
    S[..., 2] = np.where(sign < 0, -1.0, 1.0)  # a rotation, never a reflection
    R = np.einsum("...ij,...j,...jk->...ik", U, S, Vt)
    var_x = (xc**2).sum((-1, -2)) / n
    if with_scale:
        c = np.where(var_x > 0, (D * S).sum(-1) / np.where(var_x > 0, var_x, 1.0), 1.0)
    else:
        c = np.ones(var_x.shape)
    t = mu_y - c[..., None] * np.einsum("...ij,...j->...i", R, mu_x)
    return c, R, t


def apply(c, R, t, points) -> np.ndarray:
    """``c R p + t`` for (..., K, 3) points with transforms broadcast over the leading axes.

    Args:
        c: (...,) scales; R: (..., 3, 3); t: (..., 3), as ``umeyama`` returns them.
        points: (..., K, 3) points; a single transform (c a scalar) applies to every point.
    """
    c, R, t = np.asarray(c, np.float64), np.asarray(R, np.float64), np.asarray(t, np.float64)
    return c[..., None, None] * np.einsum("...ij,...kj->...ki", R, np.asarray(points, np.float64)) + t[..., None, :]
