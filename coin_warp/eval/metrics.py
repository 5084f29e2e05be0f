"""Metrics of a fit against ground truth, in the protocol of the global human motion literature.

Every function takes world joints or cameras in metres and returns the number its table
reports (mm, mm/frame^2, degrees or percent). Joints are SMPL's 24 in ``coin_warp.body.skeleton``
order, (T, 24, 3); cameras are camera-to-world (T, 4, 4). The estimate's world frame is only
defined up to a gauge (heading, origin and, for a scale-free method, size), so each metric
first aligns the estimate onto the truth with ``coin_warp.eval.align.umeyama``; the metrics
differ in what the alignment is fitted on:

==================  ============================================  =====================================
metric              alignment fitted on                           error
==================  ============================================  =====================================
W-MPJPE             similarity, all joints of frames 0 and 1      mean joint error, whole sequence [mm]
WA-MPJPE            similarity, all joints of all frames          mean joint error [mm]
W-/WA-MPJPE_100     the same, per 100-frame chunk                 mean joint error over all chunks [mm]
PA-MPJPE            similarity per frame (Procrustes)             mean joint error [mm]
W-RJE               as W-MPJPE                                    root (pelvis) joint error [mm]
ACCEL               as WA-MPJPE                                   joint acceleration error [mm/frame^2]
RTE                 rigid, root positions of all frames           root error / path length [%]
ROE                 the first cameras' rotation (else RTE's)     root orientation error [deg]
camera ATE          similarity, camera centres                    RMSE of centres [mm]
camera ATE-S        rigid, camera centres                         RMSE of centres [mm]
CAM ACCEL           as camera ATE                                 centre acceleration error [mm/frame^2]
scale error         none                                          |s - s_true| / s_true [%]
foot skating        none                                          foot speed in contact [mm/frame]
==================  ============================================  =====================================

Sources (docs/eval.md has the full account): W-MPJPE / WA-MPJPE / W-RJE as SLAHMR (Ye et al.,
CVPR 2023) defined them and WHAM's evaluation code (``first_align_joints``,
``global_align_joints``: a similarity on the first two frames / on all frames) computes them; the
100-frame chunks of the EMDB protocol as WHAM's ``evaluate_emdb.py`` cuts them (the last chunk
may be shorter); RTE as WHAM's ``compute_rte`` (rigid alignment of the root trajectory, error
normalised by the ground truth's path length, times 100); ACCEL as ``compute_error_accel``
(second differences, per frame); foot skating as WHAM's ``compute_foot_sliding`` (displacement
of the feet between consecutive frames where the truth is in contact); ATE as the TUM RGB-D
benchmark (Sturm et al., IROS 2012) and ``evo`` compute it (RMSE after a Sim(3) Umeyama fit);
ATE-S and CAM ACCEL as COIN (Li et al., ECCV 2024, Sec. 5) and PACE (Kocabas et al., CVPR 2024)
name them.
"""

from __future__ import annotations

import math

import numpy as np

from coin_warp.body import skeleton
from coin_warp.eval.align import apply, umeyama
from coin_warp.validate import InputError

MM = 1000.0  # metres -> the tables' millimetres
CHUNK_FRAMES = 100  # the EMDB protocol's chunk length
CONTACT_SPEED = 0.01  # [m/frame] below which a ground-truth foot counts as planted (WHAM's 1 cm)

# key -> the column label of the paper's tables; evaluate() returns every key
METRIC_LABELS = {
    "pa_mpjpe_mm": "PA-MPJPE [mm]",
    "w_mpjpe_mm": "W-MPJPE [mm]",
    "wa_mpjpe_mm": "WA-MPJPE [mm]",
    "w_rje_mm": "W-RJE [mm]",
    "accel_mm_per_frame2": "ACCEL [mm/frame^2]",
    "w_mpjpe_100_mm": "W-MPJPE_100 [mm]",
    "wa_mpjpe_100_mm": "WA-MPJPE_100 [mm]",
    "rte_percent": "RTE [%]",
    "roe_deg": "ROE [deg]",
    "camera_ate_mm": "ATE [mm]",
    "camera_ate_s_mm": "ATE-S [mm]",
    "camera_accel_mm_per_frame2": "CAM ACCEL [mm/frame^2]",
    "scale_error_percent": "scale error [%]",
    "foot_skating_mm_per_frame": "foot skating [mm/frame]",
}


def _joints_pair(pred, gt, *, min_frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    if gt.ndim != 3 or gt.shape[-1] != 3 or pred.shape != gt.shape:
        raise InputError(
            f"joints: expected the estimate and the truth as (T, J, 3) arrays of one shape, got {pred.shape} and "
            f"{gt.shape}"
        )
    if len(gt) < min_frames:
        raise InputError(f"joints: expected at least {min_frames} frames, got {len(gt)}")
    if not (np.isfinite(pred).all() and np.isfinite(gt).all()):
        raise InputError("joints: expected finite values, found NaN or inf")
    return pred, gt


def _cameras_pair(pred, gt, *, min_frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    if gt.ndim != 3 or gt.shape[1:] != (4, 4) or pred.shape != gt.shape:
        raise InputError(
            f"cam_to_world: expected the estimate and the truth as (T, 4, 4) arrays, got {pred.shape} and {gt.shape}"
        )
    if len(gt) < min_frames:
        raise InputError(f"cam_to_world: expected at least {min_frames} frames, got {len(gt)}")
    return pred[:, :3, 3], gt[:, :3, 3]


def _mean_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=-1).mean())


def _first_two_aligned(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``pred`` moved by the similarity that best fits its first two frames' joints onto the truth's."""
    first = min(2, len(gt))
    c, R, t = umeyama(pred[:first].reshape(-1, 3), gt[:first].reshape(-1, 3))
    return apply(c, R, t, pred)


def _all_frames_aligned(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``pred`` moved by the similarity that best fits all its joints onto the truth's."""
    c, R, t = umeyama(pred.reshape(-1, 3), gt.reshape(-1, 3))
    return apply(c, R, t, pred)


def mpjpe(pred, gt) -> float:
    """Mean per-joint position error of (T, J, 3) joints [m] as they are, no alignment [mm]."""
    pred, gt = _joints_pair(pred, gt)
    return MM * _mean_error(pred, gt)


def w_mpjpe(pred, gt) -> float:
    """W-MPJPE: (T, J, 3) world joints [m] after the similarity fitted on frames 0 and 1 [mm].

    The alignment fixes only the gauge at the start; drift in position, heading or scale over
    the sequence stays in the error (RICH / HCM tables of SLAHMR, PACE, WHAM and COIN).
    """
    pred, gt = _joints_pair(pred, gt)
    return MM * _mean_error(_first_two_aligned(pred, gt), gt)


def wa_mpjpe(pred, gt) -> float:
    """WA-MPJPE: (T, J, 3) world joints [m] after one similarity fitted on all frames [mm]."""
    pred, gt = _joints_pair(pred, gt)
    return MM * _mean_error(_all_frames_aligned(pred, gt), gt)


def pa_mpjpe(pred, gt) -> float:
    """PA-MPJPE: (T, J, 3) joints [m] after a similarity (Procrustes) fitted per frame [mm].

    Only the body's articulation is left in the error: each frame's position, orientation and
    size are fitted away.
    """
    pred, gt = _joints_pair(pred, gt)
    c, R, t = umeyama(pred, gt)  # one problem per frame
    return MM * _mean_error(apply(c, R, t, pred), gt)


def w_rje(pred, gt) -> float:
    """W-RJE: the root (pelvis) joint's error after the W-MPJPE alignment [mm].

    Args:
        pred, gt: (T, 24, 3) world joints [m]; the alignment uses every joint, the error joint 0.
    """
    pred, gt = _joints_pair(pred, gt)
    aligned = _first_two_aligned(pred, gt)
    return MM * _mean_error(aligned[:, 0], gt[:, 0])


def _chunked(pred: np.ndarray, gt: np.ndarray, align, chunk: int) -> float:
    if chunk < 1:
        raise InputError(f"chunk: expected >= 1 frames, got {chunk}")
    per_frame = []
    for start in range(0, len(gt), chunk):
        p, g = pred[start : start + chunk], gt[start : start + chunk]
        per_frame.append(np.linalg.norm(align(p, g) - g, axis=-1).mean(-1))
    return MM * float(np.concatenate(per_frame).mean())  # every frame weighs the same


def w_mpjpe_chunked(pred, gt, chunk: int = CHUNK_FRAMES) -> float:
    """W-MPJPE_100 [mm]: W-MPJPE of each ``chunk``-frame piece, averaged over all frames.

    Each piece is aligned on its own first two frames. (T, J, 3) joints [m]; the EMDB protocol.
    """
    pred, gt = _joints_pair(pred, gt)
    return _chunked(pred, gt, _first_two_aligned, chunk)


def wa_mpjpe_chunked(pred, gt, chunk: int = CHUNK_FRAMES) -> float:
    """WA-MPJPE_100 [mm]: WA-MPJPE of each ``chunk``-frame piece, averaged over all frames.

    Each piece gets its own similarity. (T, J, 3) joints [m]; the EMDB protocol.
    """
    pred, gt = _joints_pair(pred, gt)
    return _chunked(pred, gt, _all_frames_aligned, chunk)


def acceleration_error(pred, gt) -> float:
    """ACCEL: joint acceleration error [mm/frame^2].

    The second difference ``x[t-1] - 2 x[t] + x[t+1]`` of every joint, estimate (after the
    WA-MPJPE similarity, so that the world's gauge does not count) minus truth, its norm
    averaged over the T - 2 inner frames and the joints.

    Args:
        pred, gt: (T, J, 3) world joints [m], T >= 3.
    """
    pred, gt = _joints_pair(pred, gt, min_frames=3)
    return MM * _mean_error(_second_difference(_all_frames_aligned(pred, gt)), _second_difference(gt))


def _second_difference(x: np.ndarray) -> np.ndarray:
    return x[:-2] - 2.0 * x[1:-1] + x[2:]


def path_length(points) -> float:
    """Length of a (T, 3) trajectory [its unit]: the sum of its steps."""
    points = np.asarray(points, np.float64)
    return float(np.linalg.norm(np.diff(points, axis=0), axis=-1).sum())


def _root_alignment(pred: np.ndarray, gt: np.ndarray):
    """The rigid motion fitting the estimate's root trajectory onto the truth's (WHAM's RTE)."""
    return umeyama(pred[:, 0], gt[:, 0], with_scale=False)


def root_translation_error(pred, gt) -> float:
    """RTE: root error after a rigid alignment of the trajectories, over the path length [%].

    The estimate's root (pelvis) trajectory is moved by the rotation and translation (no scale)
    that best fit it onto the truth's; the mean distance of the two roots is divided by the
    truth's path length. NaN where the truth's root does not move (no length to divide by).

    Args:
        pred, gt: (T, 24, 3) world joints [m] (joint 0 is used).
    """
    pred, gt = _joints_pair(pred, gt, min_frames=2)
    length = path_length(gt[:, 0])
    if length <= 1e-9:
        return math.nan
    c, R, t = _root_alignment(pred, gt)
    return 100.0 * _mean_error(apply(c, R, t, pred[:, 0]), gt[:, 0]) / length


def root_frames(joints) -> np.ndarray:
    """(T, 3, 3) orientation of the pelvis from (T, 24, 3) joints.

    Its columns are left (left hip minus right hip), up (pelvis to spine1, made orthogonal to
    left) and forward (left x up).

    The hips and spine1 are the pelvis's children, so this frame turns exactly with SMPL's
    global orientation (it is that rotation times a fixed rest frame of the body's shape); a
    result that carries only joints (the fit's initial state) gets an orientation too.
    """
    joints = np.asarray(joints, np.float64)
    left = joints[:, 1] - joints[:, 2]
    up = joints[:, 3] - joints[:, 0]
    left = left / np.linalg.norm(left, axis=-1, keepdims=True)
    up = up - (up * left).sum(-1, keepdims=True) * left
    up = up / np.linalg.norm(up, axis=-1, keepdims=True)
    return np.stack([left, up, np.cross(left, up)], axis=-1)


def rotation_angle_deg(R) -> np.ndarray:
    """Angle [deg] of (..., 3, 3) rotations: arccos((trace - 1) / 2)."""
    R = np.asarray(R, np.float64)
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def root_orientation_error(pred, gt, pred_cam_to_world=None, gt_cam_to_world=None) -> float:
    """ROE: mean angle between the estimate's and the truth's root orientations [deg].

    With the cameras (the COIN paper's "after aligning with the initial camera pose"): the
    estimate's world is turned by the rotation that takes its first camera onto the truth's,
    R_gt[0] R_est[0]^T, which is defined whatever the motion. Without them: the RTE
    alignment's rotation, which a root path that stays put or runs along a line leaves
    undetermined (its rotation about that line is free).

    Args:
        pred, gt: (T, 24, 3) world joints [m]; orientations from ``root_frames``.
        pred_cam_to_world, gt_cam_to_world: (T, 4, 4) camera-to-world matrices, or both None.
    """
    pred, gt = _joints_pair(pred, gt, min_frames=2)
    if (pred_cam_to_world is None) != (gt_cam_to_world is None):
        raise InputError("cam_to_world: expected the estimate's and the truth's cameras, or neither")
    if pred_cam_to_world is None:
        _, R, _ = _root_alignment(pred, gt)
    else:
        _cameras_pair(pred_cam_to_world, gt_cam_to_world, min_frames=1)
        est0 = np.asarray(pred_cam_to_world, np.float64)[0, :3, :3]
        R = np.asarray(gt_cam_to_world, np.float64)[0, :3, :3] @ est0.T
    relative = np.swapaxes(root_frames(gt), -1, -2) @ R @ root_frames(pred)
    return float(rotation_angle_deg(relative).mean())


def camera_ate(pred_cam_to_world, gt_cam_to_world) -> float:
    """Camera ATE: RMSE of camera centres after a Sim(3) Umeyama alignment [mm].

    Args:
        pred_cam_to_world, gt_cam_to_world: (T, 4, 4) camera-to-world matrices [m], T >= 3.
    """
    est, gt = _cameras_pair(pred_cam_to_world, gt_cam_to_world, min_frames=3)
    c, R, t = umeyama(est, gt)
    return MM * _rmse(apply(c, R, t, est), gt)


def camera_ate_s(pred_cam_to_world, gt_cam_to_world) -> float:
    """Camera ATE-S: RMSE of camera centres after an SE(3) alignment, the scale left as fitted [mm].

    Args:
        pred_cam_to_world, gt_cam_to_world: (T, 4, 4) camera-to-world matrices [m], T >= 3.
    """
    est, gt = _cameras_pair(pred_cam_to_world, gt_cam_to_world, min_frames=3)
    c, R, t = umeyama(est, gt, with_scale=False)
    return MM * _rmse(apply(c, R, t, est), gt)


def camera_acceleration_error(pred_cam_to_world, gt_cam_to_world) -> float:
    """CAM ACCEL: acceleration error of the camera centres after the ATE alignment [mm/frame^2].

    Args:
        pred_cam_to_world, gt_cam_to_world: (T, 4, 4) camera-to-world matrices [m], T >= 3.
    """
    est, gt = _cameras_pair(pred_cam_to_world, gt_cam_to_world, min_frames=3)
    c, R, t = umeyama(est, gt)
    return MM * _mean_error(_second_difference(apply(c, R, t, est)), _second_difference(gt))


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt((np.linalg.norm(a - b, axis=-1) ** 2).mean()))


def scale_error(scale: float, true_scale: float) -> float:
    """|s - s_true| / s_true of the SLAM-to-metric scale [%]."""
    if not true_scale > 0:
        raise InputError(f"true_scale: expected > 0, got {true_scale}")
    return 100.0 * abs(float(scale) - float(true_scale)) / float(true_scale)


def foot_skating(pred, gt=None, *, contacts=None, threshold: float = CONTACT_SPEED) -> float:
    """Foot skating: mean displacement per frame of the feet while they are in contact [mm/frame].

    The feet are ``skeleton.CONTACT_JOINTS`` (ankles and toes). A foot is in contact between
    frames t and t+1 where ``contacts`` marks it at both, or, without labels, where the truth's
    foot moves less than ``threshold`` [m] between them (WHAM's 1 cm rule). The estimate's
    displacement over those steps is averaged; no alignment (a speed does not depend on the
    world's heading or origin). NaN where no foot is ever in contact.

    Args:
        pred: (T, 24, 3) estimated world joints [m].
        gt: (T, 24, 3) true joints [m]; needed when ``contacts`` is None.
        contacts: (T, 4) contact labels of the four contact joints (> 0.5: in contact).
    """
    feet = list(skeleton.CONTACT_JOINTS)
    pred = np.asarray(pred, np.float64)
    if pred.ndim != 3 or pred.shape[1:] != (skeleton.NUM_JOINTS, 3) or len(pred) < 2:
        raise InputError(f"pred: expected (T, {skeleton.NUM_JOINTS}, 3) joints with T >= 2, got {pred.shape}")
    if contacts is not None:
        labels = np.asarray(contacts) > 0.5
        if labels.shape != (len(pred), len(feet)):
            raise InputError(f"contacts: expected shape ({len(pred)}, {len(feet)}), got {labels.shape}")
        planted = labels[:-1] & labels[1:]
    elif gt is not None:
        pred, gt = _joints_pair(pred, gt, min_frames=2)
        planted = np.linalg.norm(np.diff(gt[:, feet], axis=0), axis=-1) < threshold
    else:
        raise InputError("foot_skating: expected contacts or the true joints gt, got neither")
    if not planted.any():
        return math.nan
    steps = np.linalg.norm(np.diff(pred[:, feet], axis=0), axis=-1)
    return MM * float(steps[planted].mean())


def _field(source, name: str):
    """``source.name`` or ``source[name]``: a FitResult / GroundTruth, an npz or a dict."""
    if hasattr(source, name):
        return getattr(source, name)
    try:
        return source[name]
    except (KeyError, TypeError, IndexError):
        raise InputError(f"{name}: expected it among the arrays, it is missing") from None


def evaluate(result, truth, *, chunk: int = CHUNK_FRAMES) -> dict[str, float]:
    """Every metric of METRIC_LABELS for one estimate against one ground truth.

    Args:
        result: a FitResult, its ``init`` dict, a result.npz or any mapping/object with
            ``joints`` (T, 24, 3) world joints [m], ``cam_to_world`` (T, 4, 4) [m] and
            ``scale`` (the SLAM-to-metric s).
        truth: a GroundTruth, a ground_truth.npz or a mapping with ``joints``, ``cam_to_world``,
            ``slam_scale`` and ``contacts`` (T, 4) foot-contact labels.
        chunk: frames of the W-/WA-MPJPE_100 chunks.

    Returns:
        {key: value} in the units METRIC_LABELS names; NaN where a metric is undefined on this
        sequence (RTE of a root that never moves, foot skating without contacts).
    """
    joints, gt = _joints_pair(_field(result, "joints"), _field(truth, "joints"), min_frames=3)
    if gt.shape[1] != skeleton.NUM_JOINTS:
        raise InputError(f"joints: expected SMPL's {skeleton.NUM_JOINTS} joints, got {gt.shape[1]}")
    cams, gt_cams = _field(result, "cam_to_world"), _field(truth, "cam_to_world")
    metrics = {
        "pa_mpjpe_mm": pa_mpjpe(joints, gt),
        "w_mpjpe_mm": w_mpjpe(joints, gt),
        "wa_mpjpe_mm": wa_mpjpe(joints, gt),
        "w_rje_mm": w_rje(joints, gt),
        "accel_mm_per_frame2": acceleration_error(joints, gt),
        "w_mpjpe_100_mm": w_mpjpe_chunked(joints, gt, chunk),
        "wa_mpjpe_100_mm": wa_mpjpe_chunked(joints, gt, chunk),
        "rte_percent": root_translation_error(joints, gt),
        "roe_deg": root_orientation_error(joints, gt, cams, gt_cams),
        "camera_ate_mm": camera_ate(cams, gt_cams),
        "camera_ate_s_mm": camera_ate_s(cams, gt_cams),
        "camera_accel_mm_per_frame2": camera_acceleration_error(cams, gt_cams),
        "scale_error_percent": scale_error(float(_field(result, "scale")), float(_field(truth, "slam_scale"))),
        "foot_skating_mm_per_frame": foot_skating(joints, gt, contacts=_field(truth, "contacts")),
    }
    return metrics
