"""The stand-in body's shape: a signed distance field of primitives along the rest skeleton.

The body is a smooth union of round cones (limbs, neck, feet), ellipsoids (pelvis, belly,
chest, head) and rounded boxes (mitten hands), placed on ``skeleton.REST_JOINTS`` (a 1.70 m
T-pose, Y up, facing +z, left side at +x, soles on y = 0).  Radii follow public
anthropometric averages (circumferences of thigh, calf, upper arm, forearm, wrist, neck;
hip, chest and shoulder breadths; head and foot sizes).  Gaps are kept wide enough (legs
apart below the crotch, arms out) that the smooth union never bridges them, so the surface
stays one genus-0 shell.

Every primitive names the joint whose bone it dresses: that label seeds the skinning weights.
All arithmetic is float64 numpy, so the field is the same on every machine.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from coin_warp.body.skeleton import JOINT_NAMES, REST_JOINTS

# Blend radius of the smooth union [m]: rounds the crotch, armpits and necks of the limbs
# without bridging gaps wider than about k / 2.
SMOOTH_K = 0.02


def _j(name: str) -> np.ndarray:
    return REST_JOINTS[JOINT_NAMES.index(name)]


@dataclass(frozen=True)
class RoundCone:
    """Spheres of radius ra at a and rb at b, and their tangent hull (Quilez's exact SDF).

    ``squash_x`` > 1 widens the cone along world x about its axis (flat, wide feet).
    """

    a: tuple
    b: tuple
    ra: float
    rb: float
    joint: int
    squash_x: float = 1.0

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) corners [m] of an axis-aligned box holding the primitive."""
        r = max(self.ra, self.rb) * np.array([self.squash_x, 1.0, 1.0])
        ends = np.array([self.a, self.b])
        return ends.min(axis=0) - r, ends.max(axis=0) + r

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) points [m] -> (N,) signed distances [m], negative inside (the class says how exact)."""
        a, b = np.asarray(self.a), np.asarray(self.b)
        if self.squash_x != 1.0:
            # Shrink x distances to the axis line (x is interpolated along it by z/y position).
            ba_ = b - a
            t = np.clip(((p - a) @ ba_) / (ba_ @ ba_), 0.0, 1.0)
            axis_x = a[0] + t * ba_[0]
            p = p.copy()
            p[:, 0] = axis_x + (p[:, 0] - axis_x) / self.squash_x
        ba = b - a
        l2 = ba @ ba
        rr = self.ra - self.rb
        a2 = l2 - rr * rr
        il2 = 1.0 / l2
        pa = p - a
        y = pa @ ba
        z = y - l2
        x2 = np.sum((pa * l2 - y[:, None] * ba) ** 2, axis=1)
        y2 = y * y * l2
        z2 = z * z * l2
        k = np.sign(rr) * rr * rr * x2
        d_mid = (np.sqrt(x2 * a2 * il2) + y * rr) * il2 - self.ra
        d_b = np.sqrt(x2 + z2) * il2 - self.rb
        d_a = np.sqrt(x2 + y2) * il2 - self.ra
        return np.where(np.sign(z) * a2 * z2 > k, d_b, np.where(np.sign(y) * a2 * y2 < k, d_a, d_mid))


@dataclass(frozen=True)
class Ellipsoid:
    """Axis-aligned ellipsoid (Quilez's smooth distance bound, exact on the surface)."""

    center: tuple
    radii: tuple
    joint: int

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) corners [m] of an axis-aligned box holding the primitive."""
        return np.asarray(self.center) - self.radii, np.asarray(self.center) + self.radii

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) points [m] -> (N,) signed distances [m], negative inside (the class says how exact)."""
        q = (p - np.asarray(self.center)) / np.asarray(self.radii)
        k0 = np.linalg.norm(q, axis=1)
        k1 = np.linalg.norm(q / np.asarray(self.radii), axis=1)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)


@dataclass(frozen=True)
class RoundBox:
    """Axis-aligned box of half extents ``half`` with its edges rounded by ``radius``."""

    center: tuple
    half: tuple
    radius: float
    joint: int

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) corners [m] of an axis-aligned box holding the primitive."""
        extent = np.asarray(self.half) + self.radius
        return np.asarray(self.center) - extent, np.asarray(self.center) + extent

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) points [m] -> (N,) signed distances [m], negative inside (the class says how exact)."""
        q = np.abs(p - np.asarray(self.center)) - np.asarray(self.half)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = np.minimum(q.max(axis=1), 0.0)
        return outside + inside - self.radius


@dataclass(frozen=True)
class Loft:
    """A vertical trunk of elliptical cross-sections, rounded at both ends.

    ``profile`` rows are (y, half width, half depth, z of the centre) [m], interpolated by a
    monotone cubic (C1, no overshoot), so the torso has no waists between its control heights.
    The field is the 2-D ellipse distance (Quilez's bound) of the section at the point's
    height, for the profile shrunk by ``rounding`` and then grown back (rounded caps).
    ``joint_heights`` split the trunk into the parts of joints: the joint of row i below
    height i + 1.
    """

    profile: tuple
    rounding: float
    joints: tuple
    joint_heights: tuple

    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) corners [m] of an axis-aligned box holding the primitive."""
        prof = np.asarray(self.profile)
        r = prof[:, 1:3].max(axis=0)
        return (
            np.array([-r[0], prof[0, 0], prof[:, 3].min() - r[1]]),
            np.array([r[0], prof[-1, 0], prof[:, 3].max() + r[1]]),
        )

    @functools.cached_property
    def _sections(self) -> PchipInterpolator:
        prof = np.asarray(self.profile)
        return PchipInterpolator(prof[:, 0], prof[:, 1:])

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) points [m] -> (N,) signed distances [m], negative inside (the class says how exact)."""
        prof = np.asarray(self.profile)
        y0, y1 = prof[0, 0] + self.rounding, prof[-1, 0] - self.rounding
        width, depth, zc = self._sections(np.clip(p[:, 1], prof[0, 0], prof[-1, 0])).T
        radii = np.stack([width, depth], axis=1) - self.rounding
        q = np.stack([p[:, 0], p[:, 2] - zc], axis=1) / radii
        k0 = np.linalg.norm(q, axis=1)
        k1 = np.linalg.norm(q / radii, axis=1)
        across = k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)
        along = np.maximum(y0 - p[:, 1], p[:, 1] - y1)
        outside = np.sqrt(np.maximum(across, 0.0) ** 2 + np.maximum(along, 0.0) ** 2)
        return outside + np.minimum(np.maximum(across, along), 0.0) - self.rounding

    def labels(self, p: np.ndarray) -> np.ndarray:
        """(N, 3) points [m] -> (N,) the joint of the torso section at each point's height."""
        return np.asarray(self.joints)[np.searchsorted(np.asarray(self.joint_heights), p[:, 1])]


def _side(name: str, sign: float) -> str:
    return ("left_" if sign > 0 else "right_") + name


def body_primitives() -> list:
    """The primitives of the 1.70 m rest body, left and right sides mirrored in x."""
    J = JOINT_NAMES.index
    prims: list = [
        # torso, crotch to the base of the neck: (height, half width, half depth, z centre)
        Loft(
            profile=(
                (0.830, 0.140, 0.090, -0.010),
                (0.920, 0.165, 0.105, -0.012),
                (1.000, 0.158, 0.102, -0.006),
                (1.080, 0.138, 0.098, 0.000),
                (1.160, 0.140, 0.100, 0.002),
                (1.240, 0.150, 0.106, 0.002),
                (1.320, 0.160, 0.110, 0.000),
                (1.400, 0.152, 0.098, -0.010),
                (1.470, 0.100, 0.070, -0.018),
            ),
            rounding=0.05,
            joints=(J("pelvis"), J("spine1"), J("spine2"), J("spine3")),
            joint_heights=tuple(REST_JOINTS[[J("spine1"), J("spine2"), J("spine3")], 1]),
        ),
        # neck and head (with a nose, so the face reads as +z in pictures)
        RoundCone((0.0, 1.40, -0.02), (0.0, 1.53, 0.0), 0.060, 0.052, J("neck")),
        Ellipsoid((0.0, 1.598, 0.015), (0.077, 0.102, 0.097), J("head")),
        Ellipsoid((0.0, 1.585, 0.110), (0.014, 0.024, 0.018), J("head")),
    ]
    for s in (1.0, -1.0):
        hip, knee, ankle, shoulder, elbow, wrist = (
            tuple(_j(_side(n, s))) for n in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")
        )
        mx = lambda x, y, z, s=s: (s * x, y, z)  # noqa: E731  (mirror a left-side point)
        prims += [
            Ellipsoid(mx(0.070, 0.895, -0.060), (0.075, 0.085, 0.065), J("pelvis")),  # buttock
            # leg: thigh, calf (knee -> calf bulge -> ankle)
            RoundCone((hip[0], hip[1] - 0.02, hip[2]), knee, 0.082, 0.054, J(_side("hip", s))),
            RoundCone(knee, mx(0.097, 0.350, -0.018), 0.054, 0.056, J(_side("knee", s))),
            RoundCone(mx(0.097, 0.350, -0.018), ankle, 0.056, 0.034, J(_side("knee", s))),
            # foot: heel to ball (ankle's bone), ball to toes (foot's bone); soles on y = 0
            RoundCone(mx(0.100, 0.034, -0.062), mx(0.110, 0.030, 0.100), 0.034, 0.030,
                      J(_side("ankle", s)), squash_x=1.35),
            RoundCone(mx(0.110, 0.030, 0.100), mx(0.115, 0.020, 0.165), 0.030, 0.020,
                      J(_side("foot", s)), squash_x=1.55),
            # shoulder girdle (collar bone), upper arm, forearm
            RoundCone(mx(0.035, 1.395, -0.020), shoulder, 0.060, 0.055, J(_side("collar", s))),
            RoundCone(shoulder, elbow, 0.050, 0.038, J(_side("shoulder", s))),
            RoundCone(elbow, wrist, 0.039, 0.027, J(_side("elbow", s))),
            # mitten hand, palm down: palm (wrist's bone), fingers (hand's bone), thumb forward
            RoundBox(mx(0.740, 1.405, -0.012), (0.035, 0.004, 0.030), 0.012, J(_side("wrist", s))),
            RoundBox(mx(0.820, 1.403, -0.015), (0.040, 0.001, 0.028), 0.011, J(_side("hand", s))),
            RoundCone(mx(0.725, 1.398, 0.020), mx(0.775, 1.392, 0.055), 0.014, 0.012, J(_side("wrist", s))),
        ]  # fmt: skip
    return prims


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum: min(a, b) rounded where |a - b| < k."""
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k * 0.25


class BodySDF:
    """The signed distance (approximately, negative inside) of the stand-in body [m].

    The body is cut flat by the ground (y >= 0): the smooth union would otherwise bulge the
    soles a few mm below the floor where the heel and toe cones meet.  The field is exact
    within ``FAR`` of the surface and clamped to ``FAR`` beyond it, which lets each primitive
    be evaluated only inside its bounding box grown by ``FAR`` (a large saving on the grid).
    """

    FAR = 0.06  # [m]

    def __init__(self, primitives: list | None = None, k: float = SMOOTH_K) -> None:
        self.primitives = body_primitives() if primitives is None else primitives
        self.k = k
        self.boxes = [prim.box() for prim in self.primitives]

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points [m] -> (N,) signed distances [m]."""
        points = np.asarray(points, dtype=np.float64)
        d = np.full(len(points), 1e3)
        for prim, (lo, hi) in zip(self.primitives, self.boxes, strict=True):
            near = np.all((points > lo - self.FAR) & (points < hi + self.FAR), axis=1)
            d[near] = smooth_min(d[near], prim.sdf(points[near]), self.k)
        return np.maximum(np.minimum(d, self.FAR), -points[:, 1])

    def parts(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N,) the joint whose primitive is nearest each point."""
        dists = np.stack([prim.sdf(points) for prim in self.primitives], axis=1)
        labels = np.stack(
            [
                prim.labels(points) if hasattr(prim, "labels") else np.full(len(points), prim.joint)
                for prim in self.primitives
            ],
            axis=1,
        )
        return np.take_along_axis(labels, np.argmin(dists, axis=1)[:, None], axis=1)[:, 0]

    def gradient(self, points: np.ndarray, eps: float = 1e-6) -> np.ndarray:
        """(N, 3) central-difference gradient of the field."""
        grad = np.empty_like(points, dtype=np.float64)
        for axis in range(3):
            step = np.zeros(3)
            step[axis] = eps
            grad[:, axis] = (self(points + step) - self(points - step)) / (2.0 * eps)
        return grad

    def project(self, points: np.ndarray, iterations: int = 3) -> np.ndarray:
        """Move points onto the zero level set by Newton steps along the gradient."""
        p = np.array(points, dtype=np.float64)
        for _ in range(iterations):
            g = self.gradient(p)
            p -= (self(p) / np.maximum(np.sum(g * g, axis=1), 1e-12))[:, None] * g
        return p
