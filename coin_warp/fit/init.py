"""The fitter's starting point (paper Sec. 3.3 and appendix C).

1. Lift the camera-space SMPL estimate to the world with the SLAM cameras at an initial
   gauge. Where SLAM reconstructed the floor (``fit.ground``): R0 takes its normal to +Y and
   s is the camera's height above it in metres (from the body's soles) over its height in
   SLAM units. Else R0 from the person's mean up axis, and s from the scene points' bound
   (``variables.scene_scale``: hidden points on the person lie behind it) or, without a
   scene, the stillest-stance-foot sweep (``variables.initial_scale``). h0 puts the feet on
   the ground (y = 0).
2. Denoise the lifted motion once with the controlled denoiser: sample from Gaussian noise
   with control c = the lifted motion and mask M from the 2D keypoint confidences (> 0.3).
   The paper runs DDPM; we default to DDIM with 50 steps (``FitConfig.init_sampling``), which
   is ~20x cheaper on a 1000-step schedule and deterministic given the noise.
"""

from __future__ import annotations

import logging

import numpy as np
import torch

from coin_warp.body.keypoints import KeypointMap
from coin_warp.body.skeleton import CONTACT_JOINTS
from coin_warp.fit.depth import depth_factors, smoothed_factors
from coin_warp.fit.ground import GROUND_SECONDS, fit_ground_plane, ground_scale
from coin_warp.fit.variables import (
    SCENE_SCALE_TOLERANCE,
    UP,
    FitVariables,
    SlamTrack,
    initial_scale,
    initial_up_rotation,
    joint_confidences,
    nearest_valid,
    rotation_between,
    scene_scale,
)  # fmt: skip
from coin_warp.fit.windows import WindowPlan, batch, blend, motion_windows
from coin_warp.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_rot6d, rot6d_to_matrix
from coin_warp.motion.representation import MotionParams
from coin_warp.prior.sds_evidence import evidence_from_confidences
from coin_warp.validate import InputError

log = logging.getLogger(__name__)

# The lifted motion's initial contact labels. Looser than the synthetic world's ground-truth
# labels (coin_warp.data.synth.motions.CONTACT_SPEED / CONTACT_HEIGHT): a lifted foot carries
# the camera-space estimate's jitter.
PLANTED_SPEED = 0.02  # [m/frame] (0.6 m/s at 30 fps): slower than this, a foot near the ground is planted
PLANTED_HEIGHT = 0.1  # [m] above its standing height


def estimated_pose(obs, *, device="cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The camera-space estimate as body-model inputs, float32 on ``device``.

    betas (T, 10): the valid frames' median shape in every frame; global_orient (T, 3),
    body_pose (T, 69), transl (T, 3): as estimated.
    """
    as_t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=device)  # noqa: E731
    T = obs.num_frames
    betas = as_t(np.median(obs.smpl_betas[np.asarray(obs.valid, dtype=bool)], axis=0))
    return (betas[None].expand(T, -1), as_t(obs.smpl_global_orient), as_t(obs.smpl_body_pose).reshape(T, 69),
            as_t(obs.smpl_transl))  # fmt: skip


def lift(
    obs, body, *, device="cpu", use_scene: bool = True, parametrization: str = "world",
    scene_tolerance: float = SCENE_SCALE_TOLERANCE, use_ground: bool = True, check_scene: bool = True,
    ground_seconds: float = GROUND_SECONDS, depth_from_keypoints: bool = True, scale: float | None = None,
) -> FitVariables:  # fmt: skip
    """FitVariables of ``obs`` lifted to the world (cameras uncorrected, no denoising).

    ``use_ground``: R0 and s from the scene's floor where one is found (``fit.ground``), s from
    the first ``ground_seconds`` of the video (0: all of it).
    ``use_scene``: else the initial s from the scene points (``scene_scale``, with
    ``scene_tolerance``) when there are any; False (or no scene): from the stillest stance foot
    (``initial_scale``). ``check_scene``: sweep that bound even when the floor gives s, to
    record whether the scene's visibility hides anything (``scene_hides``, which only the
    front term reads; else it stays None).
    ``parametrization``: how the variables hold the root pose (``FitVariables``).
    ``depth_from_keypoints``: move the camera-space body along its viewing ray to the depth
    where it fits the 2D keypoints best, frame by frame (``fit.depth``), before anything else.
    ``scale``: s given (source "given"), not estimated; the floor, where found, still gives R0.
    """
    valid = np.asarray(obs.valid, dtype=bool)
    if not valid.any():
        raise InputError("valid: expected at least one valid frame to initialise from, got none")
    as_t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=device)  # noqa: E731
    T = obs.num_frames
    slam = SlamTrack(R=as_t(obs.slam_cam_to_world[:, :3, :3]), c=as_t(obs.slam_cam_to_world[:, :3, 3]))
    cam_transl = np.asarray(obs.smpl_transl, dtype=np.float64)
    pose = estimated_pose(obs, device=device)
    betas = pose[0][0].clone()  # (10,): the shape the fit starts from
    with torch.no_grad():
        if not depth_from_keypoints:
            joints_cam = body.joints(*pose).double().cpu().numpy()
        else:
            joints, keypoints = KeypointMap(obs.keypoints_2d_format, body).joints_and_keypoints(body, *pose)
            joints_cam, keypoints = joints.double().cpu().numpy(), keypoints.double().cpu().numpy()
            pelvis = joints_cam[:, 0]
            factors = depth_factors(keypoints, pelvis, obs.keypoints_2d, obs.keypoints_2d_conf, obs.intrinsics, valid)
            factors = smoothed_factors(pelvis, factors, valid)
            shift = (factors - 1.0)[:, None] * pelvis
            cam_transl = cam_transl + shift
            joints_cam = joints_cam + shift[:, None]
            picked = factors[valid]
            log.info("depth from the keypoints: the estimate's depth x %.3f median (%.3f-%.3f)",
                     float(np.median(picked)), float(picked.min()), float(picked.max()))  # fmt: skip
        zeros = torch.zeros(1, 3, device=device)
        rest = body.forward(betas[None], zeros, zeros.new_zeros(1, 69), vertices=True)
    pelvis_rest = rest.joints[0, 0].double().cpu().numpy()
    # height of each contact joint above the sole when standing: the gap to keep from the ground
    clearance = (rest.joints[0, list(CONTACT_JOINTS), 1] - rest.vertices[0, :, 1].min()).double().cpu().numpy()

    # the floor's gauge where SLAM reconstructed one; else the scene's bound where the scene
    # hides points behind the person; else the feet
    R0 = initial_up_rotation(obs.smpl_global_orient, slam, valid)
    plane = floor = None
    if use_ground and obs.has_scene and len(obs.scene_points):
        c_slam = obs.slam_cam_to_world[:, :3, 3]
        plane = fit_ground_plane(obs.scene_points, c_slam, R0.T @ np.array(UP))
    if plane is not None:
        R0 = rotation_between(plane.normal, np.array(UP))
        early = max(1, round(ground_seconds * obs.fps)) if ground_seconds > 0 else None
        floor = ground_scale(
            plane, joints_cam, obs.slam_cam_to_world[:, :3, :3], c_slam, valid, CONTACT_JOINTS, clearance, early
        )
    swept = use_scene and ((floor is None and scale is None) or check_scene)
    hidden = scene_scale(joints_cam, slam, valid, obs, device=device, tolerance=scene_tolerance) if swept else None
    if plane is not None:
        shown = lambda v: "n/a" if v is None else f"{v:.4g}"  # noqa: E731
        log.info(
            "floor: %d scene points (%.0f %%); s %s from it, %s from L_HSR's bound",
            plane.inliers, 100 * plane.fraction, shown(floor), shown(hidden) if swept else "not swept",
        )  # fmt: skip
    if scale is not None:
        scale, source = float(scale), "given"
    elif floor is not None:
        scale, source = floor, "ground"
    elif hidden is not None:
        scale, source = hidden, "scene"
    else:
        scale, source = initial_scale(joints_cam, slam, valid), "feet"
    R_w = R0 @ slam.R.double().cpu().numpy()  # (T, 3, 3) world camera-to-world
    c_w = scale * slam.c.double().cpu().numpy() @ R0.T
    joints_w = np.einsum("tij,tkj->tki", R_w, joints_cam) + c_w[:, None]
    ground = (joints_w[:, list(CONTACT_JOINTS), 1] - clearance).min(1)
    h0 = -float(np.median(ground[valid]))  # the median: robust to jumps and bad frames
    up = np.array(UP)

    R_go = axis_angle_to_matrix(torch.as_tensor(obs.smpl_global_orient, dtype=torch.float64)).numpy()
    global_orient = matrix_to_axis_angle(torch.as_tensor(R_w @ R_go)).numpy()
    transl = np.einsum("tij,tj->ti", R_w, cam_transl + pelvis_rest) + c_w - pelvis_rest + h0 * up
    joints_w = joints_w + h0 * up
    fill = nearest_valid(valid)  # invalid frames hold their nearest valid frame (M = 0 there)
    global_orient, transl, joints_w = global_orient[fill], transl[fill], joints_w[fill]
    body_pose = obs.smpl_body_pose[fill]

    feet = joints_w[:, list(CONTACT_JOINTS)]
    speed = np.linalg.norm(np.diff(feet, axis=0), axis=-1)
    speed = np.concatenate([speed[:1], speed], 0)  # frame t's speed: from t - 1 (t = 0: from 1)
    planted = (speed < PLANTED_SPEED) & (feet[..., 1] - clearance < PLANTED_HEIGHT)
    contacts = np.where(planted, 0.9, 0.1)

    values = {
        "global_orient": as_t(global_orient), "body_pose": as_t(body_pose), "transl": as_t(transl),
        "contact_logits": torch.logit(as_t(contacts)), "betas": betas, "log_scale": as_t(np.log(scale)),
        "h0": as_t(h0), "r0": as_t(matrix_to_axis_angle(torch.as_tensor(R0)).numpy()),
        "cam_rotation": torch.zeros(T, 3, device=device), "cam_translation": torch.zeros(T, 3, device=device),
    }  # fmt: skip
    variables = FitVariables(slam, values, parametrization=parametrization, pelvis=as_t(pelvis_rest))
    variables.scale_source = source
    variables.joints_cam = joints_cam  # the front term's body region reads them
    variables.scene_hides = hidden is not None if swept else None  # the front term trusts only such a scene
    return variables


def evidence(obs, plan: WindowPlan, *, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """COIN-SDS's S and M (B, window, F) for the windows of ``plan`` (from 2D keypoint confidences).

    Padded slots (repeats of the last frame in a sequence shorter than a window) observe
    nothing: S = M = 0 there, so the denoiser fills them in rather than copying a held pose.
    """
    trajectory, joints = joint_confidences(obs)
    slot = plan.slot_valid(device).to(torch.float32)
    trajectory = batch(plan, torch.as_tensor(trajectory, device=device)) * slot
    joints = batch(plan, torch.as_tensor(joints, device=device)) * slot[..., None]
    return evidence_from_confidences(trajectory, joints)


def blend_motion(plan: WindowPlan, windows: MotionParams) -> MotionParams:
    """(B, window, ...) windows -> (T, ...): the windows blended into one motion.

    Positions and contacts are blended linearly, rotations as matrices projected back onto
    rotations (Gram-Schmidt of the 6D part).
    """

    def rotations(aa: torch.Tensor) -> torch.Tensor:
        return matrix_to_axis_angle(rot6d_to_matrix(matrix_to_rot6d(blend(plan, axis_angle_to_matrix(aa)))))

    return MotionParams(
        rotations(windows.global_orient), rotations(windows.body_pose), blend(plan, windows.transl),
        blend(plan, windows.contacts).clamp(0.0, 1.0),
    )  # fmt: skip


@torch.no_grad()
def denoise(
    prior, plan: WindowPlan, motion: MotionParams, mask: torch.Tensor, *, method: str = "ddim", steps: int = 50,
    generator: torch.Generator | None = None,
) -> MotionParams:  # fmt: skip
    """The controlled denoiser's motion for control = ``motion`` (T, ...), sampled from noise.

    Args:
        mask: (B, window, F) M of the windows (``evidence``).
    Returns: the (T, ...) world motion, windows cross-faded.
    """
    from coin_warp.prior.sampling import sample

    features, frame = prior.encode_world(motion_windows(plan, motion))
    x = sample(
        prior.denoiser, prior.schedule, tuple(features.shape), method=method, steps=steps, control=features,
        mask=mask.to(features), generator=generator, device=features.device,
    )  # fmt: skip
    return blend_motion(plan, prior.decode_world(x, frame))
