"""Loss terms of the global optimisation, one interface for all (COIN Sec. 3.3, appendix C).

A term has a ``name``, a default ``weight`` and ``evaluate(inputs)`` returning its unweighted
scalar value; calling the term returns ``weight * evaluate(inputs)``. A fitting stage is a
list of terms (with its own weights), so ablations drop terms instead of adding branches:

    stage = [ReprojectionTerm(weight=1e-3), Joints3DTerm(weight=10.0), HSRTerm(weight=1.0)]
    loss = sum(term(inputs) for term in stage)

``BodyTerms`` evaluates L2D, L3D, Lcontact and Lsmooth (joints) together in one fused kernel
pair, with a weight per term: the same values as the four separate terms, for a fraction of
the launches (what a GPU step is bound by).

Every term reads what it needs from one ``LossInputs`` per step, which the fitter fills
from its variables (body model output, cameras) and the observations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from coin_warp.body.skeleton import CONTACT_JOINTS
from coin_warp.fit.scene_front import FrontPairs, front_loss
from coin_warp.geometry.rigid import invert_rigid, transform_points
from coin_warp.kernels.body_losses import BODY_TERMS, body_losses
from coin_warp.kernels.contact import contact_loss
from coin_warp.kernels.joints3d import joints3d_loss
from coin_warp.kernels.reprojection import reprojection_loss
from coin_warp.kernels.scene import hsr_loss
from coin_warp.kernels.smoothness import camera_smoothness_loss, smoothness_loss
from coin_warp.validate import InputError


@dataclass
class LossInputs:
    """The current estimate and the observations, frames-first; F = (T,) or (B, T) windows.

    Attributes:
        joints_world: (*F, J, 3) body joints in the world [m].
        R_w2c: (*F, 3, 3) metric world-to-camera rotations.
        t_w2c: (*F, 3) metric world-to-camera translations [m].
        K: (3, 3) or (*F, 3, 3) intrinsics.
        keypoints_world: (*F, Kp, 3) points matched to ``keypoints2d`` (default: the joints).
        keypoints2d: (*F, Kp, 2) detected keypoints [px]; keypoints_conf (*F, Kp).
        joints3d: (*F, J, 3) detected camera-space 3D joints [m]; joints3d_conf (*F, J).
        contact: (*F, 4) contact probabilities of ``CONTACT_JOINTS``.
        betas: (..., 10) shape coefficients.
        points_slam: (P, 3) SLAM scene points [SLAM units]; seen (*F, P) bool.
        R_c2w_slam, t_c2w_slam: (*F, 3, 3), (*F, 3) SLAM camera-to-world trajectory.
        scale: () SLAM-to-metric scale s.
        person_box: optional (*F, 4) person boxes for HSR (default: the projected body).
    """

    joints_world: torch.Tensor
    R_w2c: torch.Tensor | None = None
    t_w2c: torch.Tensor | None = None
    K: torch.Tensor | None = None
    keypoints_world: torch.Tensor | None = None
    keypoints2d: torch.Tensor | None = None
    keypoints_conf: torch.Tensor | None = None
    joints3d: torch.Tensor | None = None
    joints3d_conf: torch.Tensor | None = None
    contact: torch.Tensor | None = None
    betas: torch.Tensor | None = None
    points_slam: torch.Tensor | None = None
    seen: torch.Tensor | None = None
    R_c2w_slam: torch.Tensor | None = None
    t_c2w_slam: torch.Tensor | None = None
    scale: torch.Tensor | None = None
    person_box: torch.Tensor | None = None
    joints_cam: torch.Tensor | None = None
    R_c2w: torch.Tensor | None = None
    centre: torch.Tensor | None = None
    cam_rotation: torch.Tensor | None = None
    cam_translation: torch.Tensor | None = None


def _need(inputs: LossInputs, term: str, *names: str) -> list[torch.Tensor]:
    values = [getattr(inputs, n) for n in names]
    missing = [n for n, v in zip(names, values, strict=False) if v is None]
    if missing:
        raise InputError(f"{term}: needs LossInputs.{', '.join(missing)}, got None")
    return values


@dataclass
class LossTerm:
    """A named, weighted loss term; subclasses implement ``evaluate``."""

    name: str = "term"
    weight: float = 1.0
    check_values: bool = False  # observations are validated once when loaded, not every step

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """The unweighted loss () of ``inputs``."""
        raise NotImplementedError

    def __call__(self, inputs: LossInputs) -> torch.Tensor:
        """The weighted loss (): ``weight`` times ``evaluate(inputs)``."""
        return self.weight * self.evaluate(inputs)


@dataclass
class ReprojectionTerm(LossTerm):
    """L2D: Geman-McClure reprojection of the keypoints (``kernels.reprojection``)."""

    name: str = "2d"
    sigma: float = 100.0
    conf_threshold: float = 0.3
    near: float = 0.05

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """Unweighted L2D () of the world keypoints (or joints) projected by each camera."""
        R, t, K, kp, conf = _need(inputs, self.name, "R_w2c", "t_w2c", "K", "keypoints2d", "keypoints_conf")
        points = inputs.keypoints_world if inputs.keypoints_world is not None else inputs.joints_world
        return reprojection_loss(
            points, R, t, K, kp, conf, sigma=self.sigma, conf_threshold=self.conf_threshold, near=self.near,
            check_values=self.check_values,
        )  # fmt: skip


@dataclass
class Joints3DTerm(LossTerm):
    """L3D: root-relative joints, rotated into the camera, against the detected 3D joints."""

    name: str = "3d"
    root: int = 0

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """Unweighted L3D () of the world joints rotated into the camera."""
        R, target, conf = _need(inputs, self.name, "R_w2c", "joints3d", "joints3d_conf")
        return joints3d_loss(
            inputs.joints_world, target, conf, rotation=R, root=self.root, check_values=self.check_values
        )


@dataclass
class ContactTerm(LossTerm):
    """Lcontact: no velocity of the contact joints while in contact."""

    name: str = "contact"

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """Unweighted Lcontact () of the world joints under the contact probabilities."""
        (contact,) = _need(inputs, self.name, "contact")
        return contact_loss(inputs.joints_world, contact, contact_joints=CONTACT_JOINTS, check_values=self.check_values)


@dataclass
class JointSmoothnessTerm(LossTerm):
    """Lsmooth of the world joints (squared accelerations)."""

    name: str = "smooth"

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """Unweighted Lsmooth () of the world joints, (T, J, 3) or (B, T, J, 3) windows."""
        joints = inputs.joints_world
        return smoothness_loss(joints, batched=joints.dim() == 4, check_values=self.check_values)


@dataclass
class LocalSmoothnessTerm(LossTerm):
    """Lsmooth of the joints relative to the root (not in the paper): smooths the local pose only.

    Lsmooth of the world joints also holds back the root's path (a turn, a start); this one
    leaves the path to the data terms and the prior.
    """

    name: str = "smooth_local"

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """Unweighted Lsmooth () of the root-relative joints 1..J-1, (T, J, 3) or (B, T, J, 3) windows."""
        joints = inputs.joints_world
        local = joints[..., 1:, :] - joints[..., :1, :]
        return smoothness_loss(local.contiguous(), batched=joints.dim() == 4, check_values=self.check_values)


@dataclass
class CameraSmoothnessTerm(LossTerm):
    """Lsmooth of the camera trajectory: camera centres and orientations (camera-to-world)."""

    name: str = "camera_smooth"
    rotation_weight: float = 1.0

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """Unweighted camera Lsmooth () of the camera-to-world poses."""
        if inputs.R_c2w is not None and inputs.centre is not None:
            R_c2w, centre = inputs.R_c2w, inputs.centre
        else:
            R_c2w, centre = invert_rigid(*_need(inputs, self.name, "R_w2c", "t_w2c"))
        return camera_smoothness_loss(
            R_c2w, centre, rotation_weight=self.rotation_weight, check_values=self.check_values
        )


@dataclass
class CameraAnchorTerm(LossTerm):
    """Stage 3's camera corrections stay small unless the evidence asks for them.

    Mean over frames of |correction rotation|^2 [rad^2] + |s x correction translation|^2 [m^2]
    (s a constant here): SLAM is good frame to frame, and smoothness alone would let the
    corrections drift together.
    """

    name: str = "camera_anchor"

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """Unweighted anchor (): mean over frames of |rotation|^2 + |s x translation|^2 of the corrections."""
        rotation, translation, scale = _need(inputs, self.name, "cam_rotation", "cam_translation", "scale")
        return (rotation.square().sum(-1) + (scale.detach() * translation).square().sum(-1)).mean()


@dataclass
class BetaTerm(LossTerm):
    """Lbeta: squared norm of the shape coefficients (mean over the leading dimensions)."""

    name: str = "beta"

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """Unweighted Lbeta ()."""
        (betas,) = _need(inputs, self.name, "betas")
        return (betas**2).sum(-1).mean()


@dataclass
class HSRTerm(LossTerm):
    """L_HSR: hidden scene points must lie behind the person (``kernels.scene``)."""

    name: str = "hsr"
    box_margin: float = 0.1
    image_size: tuple[float, float] | None = None
    near: float = 0.05

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """Unweighted L_HSR () of the hidden scene points against the camera-space joints."""
        points, seen, R_slam, t_slam, scale, K = _need(
            inputs, self.name, "points_slam", "seen", "R_c2w_slam", "t_c2w_slam", "scale", "K"
        )
        joints_cam = inputs.joints_cam
        if joints_cam is None:
            # The metric camera of a SLAM camera is the world camera it maps to, so the
            # world-to-camera transform gives the joints in the frame the points are measured in.
            R_w2c, t_w2c = _need(inputs, self.name, "R_w2c", "t_w2c")
            joints_cam = transform_points(R_w2c, t_w2c, inputs.joints_world)
        return hsr_loss(
            points, R_slam, t_slam, scale, joints_cam, K, seen, person_box=inputs.person_box,
            box_margin=self.box_margin, image_size=self.image_size, near=self.near, check_values=self.check_values,
        )  # fmt: skip


@dataclass
class HSRFrontTerm(LossTerm):
    """L_HSR's mirror: scene points seen on the body lie in front of it (``fit.scene_front``)."""

    name: str = "hsr_front"
    pairs: FrontPairs | None = None

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """Unweighted L_front () of ``pairs`` under the current cameras, scale and camera-space joints."""
        points, R_slam, t_slam, scale, K, joints_cam = _need(
            inputs, self.name, "points_slam", "R_c2w_slam", "t_c2w_slam", "scale", "K", "joints_cam"
        )
        if self.pairs is None:
            raise InputError(f"{self.name}: needs the (frame, point) pairs seen on the body (scene_front.seen_on_body)")
        # The pairs are chosen coarsely (a limb radius around the bones), so the term bounds the
        # scale and the cameras but must not bend the body: the joints are constants here.
        return front_loss(self.pairs, points, R_slam, t_slam, scale, joints_cam.detach(), K, points.shape[0])


@dataclass
class BodyTerms(LossTerm):
    """L2D + L3D + Lcontact + Lsmooth (joints), fused (``kernels.body_losses``), weighted per term.

    ``weights`` maps the names in ``BODY_TERMS`` ("2d", "3d", "contact", "smooth") to weights;
    a missing name weighs 0. ``weight`` scales the whole sum.
    """

    name: str = "body"
    weights: dict = field(default_factory=lambda: {name: 1.0 for name in BODY_TERMS})
    sigma: float = 100.0
    conf_threshold: float = 0.3
    near: float = 0.05
    root: int = 0
    strategy: str | None = None  # the kernels' thread layout (kernels.body_losses.STRATEGIES; None: by device)

    def __post_init__(self) -> None:
        unknown = set(self.weights) - set(BODY_TERMS)
        if unknown:
            raise InputError(f"weights: expected names among {BODY_TERMS}, got {sorted(unknown)}")
        self._weight_vectors: dict = {}

    def values(self, inputs: LossInputs) -> torch.Tensor:
        """The (4,) unweighted values in ``BODY_TERMS`` order."""
        R, t, K, kp, kp_conf, j3d, j3d_conf, contact = _need(
            inputs, self.name, "R_w2c", "t_w2c", "K", "keypoints2d", "keypoints_conf", "joints3d", "joints3d_conf",
            "contact",
        )  # fmt: skip
        return body_losses(
            inputs.joints_world, R, t, K, kp, kp_conf, j3d, j3d_conf, contact, keypoints_world=inputs.keypoints_world,
            sigma=self.sigma, conf_threshold=self.conf_threshold, near=self.near, root=self.root,
            contact_joints=CONTACT_JOINTS, check_values=self.check_values, strategy=self.strategy,
        )  # fmt: skip

    def evaluate(self, inputs: LossInputs) -> torch.Tensor:
        """The four fused terms, each times its entry in ``weights``, summed ()."""
        values = self.values(inputs)
        key = (values.dtype, values.device)
        if key not in self._weight_vectors:  # built once: no host-to-device copy per step
            vector = [float(self.weights.get(name, 0.0)) for name in BODY_TERMS]
            self._weight_vectors[key] = torch.tensor(vector, dtype=values.dtype, device=values.device)
        return (self._weight_vectors[key] * values).sum()
