"""The objective of one step (COIN Eq. 7): the stage's terms, each weighted, from one camera view.

A step is one pass in one direction:

    motion    = variables.motion()                       world H (T, ...)
    distilled = sds.distill(motion)                      L_COIN-SDS and H~0 (stages that weigh it)
    contact   = H~0's contacts, else the motion's own     Lcontact's labels, passed on explicitly
    joints    = body(motion)                             world joints (+ keypoint vertices)
    view      = camera_view(variables)                   world <-> camera, once per step
    losses    = {name: weight x term(inputs)}            the stage's terms, nothing else

Terms with weight 0 in a stage are not evaluated at all. L2D, L3D, Lcontact and Lsmooth run as
one fused kernel pair (``BodyTerms``) with the stage's weights.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
import torch

from coin_warp.body import keypoints as kp
from coin_warp.fit import init as fit_init
from coin_warp.fit.config import FitConfig, Stage
from coin_warp.fit.outliers import joints3d_outliers
from coin_warp.fit.scene_front import seen_on_body
from coin_warp.fit.sds_term import Distillation, SDSTerm
from coin_warp.fit.terms import (
    BODY_TERMS,
    BetaTerm,
    BodyTerms,
    CameraAnchorTerm,
    CameraSmoothnessTerm,
    HSRFrontTerm,
    HSRTerm,
    JointSmoothnessTerm,
    LocalSmoothnessTerm,
    LossInputs,
)
from coin_warp.fit.variables import FitVariables
from coin_warp.fit.windows import WindowPlan
from coin_warp.geometry.rigid import invert_rigid, transform_points
from coin_warp.motion.representation import MotionParams
from coin_warp.phases import phase  # named ranges for profilers and bench fit's timers (free when off)

log = logging.getLogger(__name__)


@dataclass
class CameraView:
    """This step's cameras, computed once and read by every term.

    Attributes:
        R_slam, c_slam: (T, 3, 3), (T, 3) the corrected SLAM cameras (camera-to-SLAM) [SLAM units].
        R_c2w, centre: (T, 3, 3), (T, 3) the world cameras (camera-to-world) [m].
        R_w2c, t_w2c: (T, 3, 3), (T, 3) world-to-camera, for u = K (R X + t).
        centre_fixed_scale: (T, 3) the world camera centres with s a constant (up to the
            constant h0 up): camera smoothness reads these, so shrinking the whole trajectory
            is no way to lower it.
    """

    R_slam: torch.Tensor
    c_slam: torch.Tensor
    R_c2w: torch.Tensor
    centre: torch.Tensor
    R_w2c: torch.Tensor
    t_w2c: torch.Tensor
    centre_fixed_scale: torch.Tensor

    def to_camera(self, points_world: torch.Tensor) -> torch.Tensor:
        """(T, K, 3) world points -> each frame's metric camera [m] (the frame L_HSR measures in)."""
        return transform_points(self.R_w2c, self.t_w2c, points_world)


def camera_view(variables: FitVariables) -> CameraView:
    """The CameraView of the variables' current gauge and corrections."""
    R_slam, c_slam = variables.slam_cameras()
    R_c2w, centre = variables.world_cameras((R_slam, c_slam))
    R_w2c, t_w2c = invert_rigid(R_c2w, centre)
    R0 = variables.R0()
    fixed = variables.scale().detach() * c_slam @ R0.T.detach()
    return CameraView(R_slam, c_slam, R_c2w, centre, R_w2c, t_w2c, fixed)


class Objective:
    """The loss of one step for any stage of a fit.

    Built once per fit from the observations (as device tensors), the config and the models;
    ``objective(stage)`` returns the stage's weighted terms as a dict of scalars.
    """

    def __init__(
        self,
        obs,
        config: FitConfig,
        variables: FitVariables,
        body,
        prior,
        plan: WindowPlan,
        generator: torch.Generator,
        sds=None,
        initial_motion: MotionParams | None = None,
    ) -> None:
        """Move the observations onto the config's device as tensors and build the loss terms.

        ``sds``: the configured ``coin_warp.prior.sds.CoinSDS`` (None when no stage weighs it);
        ``initial_motion``: the init's world motion (the fixed control of "w/o dynamic control").
        """
        dev = config.device

        def as_t(a):
            return torch.as_tensor(np.asarray(a), dtype=torch.float32, device=dev)

        self.variables, self.body = variables, body
        valid = as_t(obs.valid)
        self.K = as_t(obs.intrinsics)
        self.keypoints2d = as_t(obs.keypoints_2d)
        self.keypoints_conf = as_t(obs.keypoints_2d_conf) * valid[:, None]  # invalid frames do not count
        self.joints3d = as_t(obs.joints_3d)
        self.joints3d_conf = as_t(obs.joints_3d_conf) * valid[:, None]
        if config.body.joints3d_outlier > 0:  # the detector's gross failures do not count in L3D
            failed = joints3d_outliers(obs.joints_3d, obs.valid, config.body.joints3d_outlier)
            if failed.any():
                log.info("L3D: %d of %d frames dropped as 3D detection failures", int(failed.sum()), len(failed))
                self.joints3d_conf = self.joints3d_conf * as_t(~failed)[:, None]
        self.boxes = as_t(obs.boxes) if obs.boxes is not None else None
        self.keypoint_map = kp.KeypointMap(obs.keypoints_2d_format, body)
        self.keypoint_map.prepare(dev)  # before any traced or captured step
        self.face = None
        body.prepare_skeleton()  # before any traced step (FitConfig.compile)
        if self.keypoint_map.vertex_ids is not None:
            self.face = body.vertex_subset(torch.as_tensor(self.keypoint_map.vertex_ids, device=dev))
            body.prepare_skinning(self.face)  # before any traced step (FitConfig.compile)
        settings = config.body
        self._body_settings = dict(sigma=settings.sigma, conf_threshold=settings.conf_threshold, near=settings.near)
        self.smooth_scale = settings.smooth_scale
        self.smoothness = JointSmoothnessTerm(weight=1.0)
        self._body_terms: dict[tuple, BodyTerms] = {}
        self.terms = {
            "beta": BetaTerm(weight=1.0),
            "camera_smooth": CameraSmoothnessTerm(weight=1.0),
            "camera_anchor": CameraAnchorTerm(weight=1.0),
            "smooth_local": LocalSmoothnessTerm(weight=1.0),
        }
        self.points = self.seen = None
        self.hsr_joints_gradient = config.hsr.joints_gradient
        if obs.has_scene and len(obs.scene_points) and config.uses("hsr"):
            image_size = tuple(float(v) for v in obs.image_size)
            self.terms["hsr"] = HSRTerm(
                weight=1.0, box_margin=config.hsr.box_margin, near=config.hsr.near, image_size=image_size
            )
            self.points = as_t(obs.scene_points)
            self.seen = torch.as_tensor(obs.visibility_dense(), device=dev)
        if obs.has_scene and len(obs.scene_points) and config.uses("hsr_front"):
            if variables.scene_hides is False:
                # The scene hid nothing behind the person at any scale: its visibility is not
                # occlusion-aware (every point in view marked seen), so "seen on the body" would
                # include points behind it. L_front would then only shrink s.
                log.info("hsr_front: the scene's visibility hides nothing behind the person; the term is off")
            else:
                self.points = as_t(obs.scene_points)
                lifted = variables.joints_cam
                pairs = seen_on_body(obs, _camera_joints(obs, body) if lifted is None else lifted, device=dev)
                self.terms["hsr_front"] = HSRFrontTerm(weight=1.0, pairs=pairs)
        self.sds = None
        if sds is not None and config.uses("coin_sds"):
            confidence, mask = fit_init.evidence(obs, plan, device=dev)
            fixed = initial_motion if not config.sds.dynamic_control else None
            self.sds = SDSTerm(sds, plan, confidence, mask, generator=generator, fixed_control=fixed)
            sds.prepare(dev)  # its step tables, before any traced step

    def draws(self, stage: Stage):
        """This step's random draws, made now (``SDSTerm.draw``) for a call that traces without a generator.

        None where the stage does not weigh COIN-SDS.
        """
        if self.sds is not None and "coin_sds" in stage.active_terms():
            return self.sds.draw()
        return None

    def __call__(
        self, stage: Stage, motion: MotionParams | None = None, distilled: Distillation | None = None, draws=None
    ) -> dict[str, torch.Tensor]:
        """The stage's active loss terms, each weighted, as a dict of scalars.

        ``motion``: the (T, ...) world motion to score (the diffusion baselines' sampled motion,
        coin_warp.fit.baselines); None: the variables' own. ``distilled``: this step's COIN-SDS
        of that motion when already evaluated (a batch of fits shares one denoising pass:
        coin_warp.fit.batch); None: evaluated here. ``draws``: COIN-SDS's draws made before the
        call (``draws``; a compiled step passes them in), None to draw them here.
        """
        active = stage.active_terms()
        if motion is None:
            with phase("variables"):
                motion = self.variables.motion()
        losses: dict[str, torch.Tensor] = {}
        contact = motion.contacts.detach()
        if self.sds is not None and "coin_sds" in active:
            with phase("coin_sds"):
                distilled = self.sds.distill(motion, draws) if distilled is None else distilled
                losses["coin_sds"] = active["coin_sds"] * distilled.loss
                contact = self.sds.contact_labels(distilled)  # Lcontact's labels: H~0's (Sec. 3.3)
        with phase("body"):
            joints, keypoints = self.pose(motion)
        with phase("losses"):
            inputs = self.inputs(joints, keypoints, camera_view(self.variables), contact)
            if not self.smooth_scale and "smooth" in active:
                smooth = {k: w for k, w in active.items() if k != "smooth"}
                losses.update(self.body_losses(smooth, inputs))
                losses["smooth"] = active["smooth"] * self.smoothness.evaluate(
                    replace(inputs, joints_world=self._fixed_scale(joints))
                )
            else:
                losses.update(self.body_losses(active, inputs))
            for name, term in self.terms.items():
                if name in active:
                    losses[name] = active[name] * term.evaluate(inputs)
        return losses

    def _fixed_scale(self, joints: torch.Tensor) -> torch.Tensor:
        """The world joints with s a constant (the same values).

        In the camera parametrisation s enters them only as s R0 c_slam, so that part's gradient is
        removed.
        """
        v = self.variables
        if v.parametrization == "world":
            return joints
        s = v.scale()
        return joints - ((s - s.detach()) * v.slam.c @ v.R0().T)[:, None, :]

    def pose(self, motion: MotionParams) -> tuple[torch.Tensor, torch.Tensor | None]:
        """World joints (T, 24, 3) and the keypoints L2D reads (None: the joints)."""
        v = self.variables
        T = v.num_frames
        betas = v.betas[None].expand(T, -1)
        pose = motion.body_pose.reshape(T, 69)
        if self.face is None:
            return self.body.joints(betas, motion.global_orient, pose, motion.transl, check_values=False), None
        out = self.body.forward(
            betas, motion.global_orient, pose, motion.transl, vertex_ids=self.face, check_values=False
        )
        return out.joints, self.keypoint_map.combine(out.joints, out.vertices)

    def inputs(self, joints, keypoints, view: CameraView, contact: torch.Tensor) -> LossInputs:
        """The ``LossInputs`` of this step: the given estimate, its cameras and the observations."""
        v = self.variables
        return LossInputs(
            joints_world=joints, R_w2c=view.R_w2c, t_w2c=view.t_w2c, K=self.K, keypoints_world=keypoints,
            keypoints2d=self.keypoints2d, keypoints_conf=self.keypoints_conf, joints3d=self.joints3d,
            joints3d_conf=self.joints3d_conf, contact=contact, betas=v.betas, points_slam=self.points, seen=self.seen,
            R_c2w_slam=view.R_slam, t_c2w_slam=view.c_slam, scale=v.scale(), person_box=self.boxes,
            joints_cam=self._scene_joints(joints, view) if {"hsr", "hsr_front"} & set(self.terms) else None,
            R_c2w=view.R_c2w,
            centre=view.centre_fixed_scale, cam_rotation=v.cam_rotation, cam_translation=v.cam_translation,
        )  # fmt: skip

    def _scene_joints(self, joints: torch.Tensor, view: CameraView) -> torch.Tensor:
        """The joints in each metric camera, for the scene terms.

        Unless ``hsr.joints_gradient``, the body's gradient is cut, so that L_HSR moves only the
        scale, the gauge and the cameras.
        """
        if self.hsr_joints_gradient:
            return view.to_camera(joints)
        if self.variables.parametrization == "world":
            return view.to_camera(joints.detach())  # the cameras still move under the fixed joints
        return view.to_camera(joints).detach()  # "camera": the camera-space body holds no gauge

    def body_losses(self, active: dict[str, float], inputs: LossInputs) -> dict[str, torch.Tensor]:
        """The stage's L2D, L3D, Lcontact, Lsmooth from one fused evaluation, each weighted."""
        weights = {name: active[name] for name in BODY_TERMS if name in active}
        if not weights:
            return {}
        key = tuple(sorted(weights.items()))
        if key not in self._body_terms:
            self._body_terms[key] = BodyTerms(weights=weights, **self._body_settings)
        terms = self._body_terms[key]
        values = terms.values(inputs)
        losses = {}
        for i in range(len(BODY_TERMS)):  # not enumerate() in a comprehension: dynamo cannot step through that
            if BODY_TERMS[i] in weights:
                losses[BODY_TERMS[i]] = weights[BODY_TERMS[i]] * values[i]
        return losses


@torch.no_grad()
def _camera_joints(obs, body) -> np.ndarray:
    """(T, 24, 3) the camera-space estimate's joints [m], with the median shape (as the lift uses)."""
    return body.joints(*fit_init.estimated_pose(obs, device=body.v_template.device)).double().cpu().numpy()


__all__ = ["CameraView", "Objective", "camera_view"]
