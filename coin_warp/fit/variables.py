"""The fitter's variables as torch parameters, with the cameras they imply.

They are the world motion H, shape beta, the SLAM-to-world gauge (s, h0, R0) and per-frame
camera corrections.

World from SLAM (ARCHITECTURE.md): X_world = R0 (s X_slam) + h0 up. A SLAM camera-to-world
pose (R_slam, c_slam) therefore becomes the world camera (R0 R_slam, R0 s c_slam + h0 up).
Stage 3 refines each SLAM camera by a small rotation and translation applied in the SLAM
frame (R_slam <- exp(dr) R_slam, c_slam <- c_slam + dc), so every term, HSR included, sees
the same corrected trajectory.

The motion is one per-frame sequence (T, ...), not one copy per window: the windows the
prior sees are gathered from it (``windows.batch``), so overlapping windows agree by
construction and their COIN-SDS gradients add up on the shared frames.

Two parametrisations of the person's root pose (``FitConfig.parametrization``):

- "world" (the default): root orientation and translation are free world variables. A change of s, R0 or
  h0 then moves the cameras but not the person, so the image terms hold the gauge where the
  init put it, and s can move only as fast as every frame's translation follows it.
- "camera": root orientation and translation are the person's pose in its own
  (uncorrected) SLAM camera, metric, the way the camera-space estimate gives them; the world
  pose is that camera's, mapped by the gauge:

      R_world_i = R0 R_slam_i L_i,
      transl_world_i = R0 (s c_slam_i + R_slam_i (x_i + p)) + h0 up - p

  (p: the rest pelvis of the initial shape, so the body turns about its pelvis as SMPL's
  transl convention needs). The same set of motions, a different landscape: s, R0 and h0
  carry the person with the cameras, the image terms no longer pin them, and the scale is
  decided by what depends on it in the world (feet that stay planted, smooth motion, the
  prior, L_HSR). Stage 3's camera corrections still move the cameras alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from coin_warp.body import keypoints as kp
from coin_warp.body.skeleton import CONTACT_JOINTS
from coin_warp.geometry.rigid import invert_rigid
from coin_warp.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from coin_warp.motion.representation import MotionParams

UP = (0.0, 1.0, 0.0)
# Parameter names of each group, in the order stages add them (paper appendix C).
GROUPS = {
    "gauge": ("log_scale", "h0", "r0"),  # stage 1 on
    "shape": ("betas",),  # stage 1 on
    "motion": ("root_orient", "body_pose", "root_transl", "contact_logits"),  # stage 2 on
    "cameras": ("cam_rotation", "cam_translation"),  # stage 3
}


@dataclass
class SlamTrack:
    """The fixed SLAM trajectory (camera-to-SLAM): R (T, 3, 3), c (T, 3) [SLAM units]."""

    R: torch.Tensor
    c: torch.Tensor


class FitVariables:
    """All optimised variables of one fit (T frames), each a leaf tensor with requires_grad.

    Attributes (parameters):
        root_orient (T, 3), root_transl (T, 3): the root pose [rad, m], in the world or in each
            frame's SLAM camera (``parametrization``); ``motion()`` gives the world motion.
        body_pose (T, 23, 3): SMPL's body joint rotations [rad].
        contact_logits (T, 4): foot contacts of CONTACT_JOINTS, as logits (sigmoid -> [0, 1]).
        betas (10,): one shape for the whole sequence.
        log_scale (): log s, so s stays positive.
        h0 (): height of the first SLAM camera's origin above the ground [m].
        r0 (3,): R0 as axis-angle.
        cam_rotation (T, 3), cam_translation (T, 3): stage 3's SLAM-frame corrections
            [rad, SLAM units], zero at the start.
    """

    def __init__(
        self,
        slam: SlamTrack,
        values: dict[str, torch.Tensor],
        *,
        parametrization: str = "world",
        pelvis: torch.Tensor | None = None,
    ) -> None:
        """Copy ``values`` into leaf parameters beside ``slam``, in ``parametrization`` ("world" or "camera").

        ``values``: every parameter, with the root pose as world ``global_orient`` and ``transl``
        (T, 3); ``pelvis``: (3,) the rest pelvis [m] ("camera" needs it).
        """
        if parametrization not in ("world", "camera"):
            raise ValueError(f"parametrization: expected 'world' or 'camera', got {parametrization!r}")
        self.slam = slam
        self.parametrization = parametrization
        self.scale_source = "given"  # how the initial s was found: "ground", "scene", "feet" (fit.init.lift) or "given"
        # whether the scene's visibility hid points behind the person at some scale (None: not asked)
        self.scene_hides: bool | None = None
        # (T, 24, 3) the camera-space estimate's joints [m] with the lift's median shape (None: not lifted)
        self.joints_cam: np.ndarray | None = None
        self.pelvis = torch.zeros(3).to(slam.R) if pelvis is None else pelvis.detach().to(slam.R)
        self.params: dict[str, torch.Tensor] = {}
        world = {"root_orient": values["global_orient"], "root_transl": values["transl"]}
        for group in GROUPS.values():
            for name in group:
                value = world[name] if name in world else values[name]
                self.params[name] = value.detach().clone().to(slam.R).requires_grad_(True)
        if parametrization == "camera":  # express the world root pose in the cameras, at this gauge
            self.set_motion(
                MotionParams(
                    values["global_orient"],
                    values["body_pose"],
                    values["transl"],
                    torch.sigmoid(values["contact_logits"]),
                )
            )

    def __getattr__(self, name: str) -> torch.Tensor:
        params = self.__dict__.get("params", {})
        if name in params:
            return params[name]
        raise AttributeError(name)

    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return int(self.slam.R.shape[0])

    def group(self, name: str) -> list[torch.Tensor]:
        """The parameters of optimiser group ``name`` (``GROUPS``)."""
        return [self.params[n] for n in GROUPS[name]]

    # ------------------------------------------------------------------ the gauge
    def scale(self) -> torch.Tensor:
        """() s, the SLAM-to-world scale."""
        return self.log_scale.exp()

    def R0(self) -> torch.Tensor:
        """(3, 3) R0, the SLAM-to-world rotation."""
        return axis_angle_to_matrix(self.r0)

    def t0(self) -> torch.Tensor:
        """(3,) h0 up: where the SLAM origin sits in the world [m]."""
        # the up axis is +y (UP): built from h0 itself, not from host numbers (a copy to the device
        # each step, which a captured CUDA graph cannot hold)
        zero = torch.zeros_like(self.h0)
        return torch.stack([zero, self.h0, zero])

    # ------------------------------------------------------------------ cameras
    def slam_cameras(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Corrected SLAM camera-to-world (T, 3, 3), (T, 3) [SLAM units]."""
        R = axis_angle_to_matrix(self.cam_rotation) @ self.slam.R
        return R, self.slam.c + self.cam_translation

    def world_cameras(self, slam: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """World camera-to-world R_c2w (T, 3, 3) and centres (T, 3) [m].

        ``slam``: this step's ``slam_cameras()`` when the caller already has them.
        """
        R_slam, c_slam = self.slam_cameras() if slam is None else slam
        R0 = self.R0()
        return R0 @ R_slam, self.scale() * c_slam @ R0.T + self.t0()

    def world_to_camera(
        self, slam: tuple[torch.Tensor, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """World-to-camera R_w2c (T, 3, 3), t_w2c (T, 3), for projection u = K (R X + t)."""
        return invert_rigid(*self.world_cameras(slam))

    def cam_to_world_matrices(self) -> torch.Tensor:
        """(T, 4, 4) world camera-to-world transforms."""
        R, c = self.world_cameras()
        out = torch.zeros(R.shape[0], 4, 4, dtype=R.dtype, device=R.device)
        out[:, :3, :3], out[:, :3, 3], out[:, 3, 3] = R, c, 1.0
        return out

    # ------------------------------------------------------------------ motion
    def _root_frames(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The uncorrected SLAM cameras in the world at the current gauge: (T, 3, 3), (T, 3)."""
        R0 = self.R0()
        return R0 @ self.slam.R, self.scale() * self.slam.c @ R0.T + self.t0()

    def motion(self) -> MotionParams:
        """(T, ...) world motion with contact probabilities."""
        contacts = torch.sigmoid(self.contact_logits)
        if self.parametrization == "world":
            return MotionParams(self.root_orient, self.body_pose, self.root_transl, contacts)
        R, c = self._root_frames()
        p = self.pelvis
        global_orient = matrix_to_axis_angle(R @ axis_angle_to_matrix(self.root_orient))
        transl = torch.einsum("tij,tj->ti", R, self.root_transl + p) + c - p
        return MotionParams(global_orient, self.body_pose, transl, contacts)

    def set_motion(self, motion: MotionParams) -> None:
        """Make ``motion()`` the given world motion, in place; in "camera", at the current gauge.

        The same leaf tensors are kept, so optimisers stay valid.
        """
        with torch.no_grad():
            if self.parametrization == "world":
                orient, transl = motion.global_orient, motion.transl
            else:
                R, c = self._root_frames()
                p = self.pelvis
                orient = matrix_to_axis_angle(R.transpose(-1, -2) @ axis_angle_to_matrix(motion.global_orient.to(R)))
                transl = torch.einsum("tji,tj->ti", R, motion.transl.to(R) + p - c) - p
            self.root_orient.copy_(orient)
            self.body_pose.copy_(motion.body_pose)
            self.root_transl.copy_(transl)
            self.contact_logits.copy_(torch.logit(motion.contacts.clamp(0.02, 0.98)))

    def state(self) -> dict[str, torch.Tensor]:
        """A detached copy of every parameter, by name."""
        return {name: p.detach().clone() for name, p in self.params.items()}

    def load_state(self, values: dict[str, torch.Tensor]) -> None:
        """Set every parameter, in place, to the values ``state`` returned."""
        with torch.no_grad():
            for name, p in self.params.items():
                p.copy_(values[name])


# ---------------------------------------------------------------------------- init
def joint_confidences(obs) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame (T,) trajectory and per-joint (T, 24) rotation confidences from the 2D keypoints.

    COCO-17 has no keypoint for 12 of SMPL's joints (spine, neck, collars, head, hands, feet):
    they take the frame's mean keypoint confidence. The pelvis (root orientation and the
    trajectory) takes the mean of the two hips. Invalid frames get 0 everywhere.
    """
    conf = obs.keypoints_2d_conf.astype(np.float32)
    valid = obs.valid.astype(np.float32)
    T = conf.shape[0]
    if obs.keypoints_2d_format == "smpl24":
        joints = conf.copy()
    else:
        joints = np.repeat(conf.mean(1, keepdims=True), 24, axis=1)
        body_start = len(kp.FACE_KEYPOINTS)
        for k, joint in enumerate(kp.COCO17_BODY_JOINTS):
            joints[:, joint] = conf[:, body_start + k]
        joints[:, 0] = 0.5 * (joints[:, 1] + joints[:, 2])
    joints = joints * valid[:, None]
    return joints[:, 0].reshape(T).copy(), joints


def foot_speeds(joints_cam: np.ndarray, slam: SlamTrack, scale: float) -> np.ndarray:
    """(T - 1, 4) speeds [m/frame] of the contact joints when lifted with SLAM scale ``scale``.

    R0 and h0 move every frame alike, so they do not change speeds: only s matters here.
    """
    R, c = slam.R.double().cpu().numpy(), slam.c.double().cpu().numpy()
    feet = np.einsum("tij,tkj->tki", R, joints_cam[:, list(CONTACT_JOINTS)]) + scale * c[:, None]
    return np.linalg.norm(np.diff(feet, axis=0), axis=-1)


def initial_scale(joints_cam: np.ndarray, slam: SlamTrack, valid: np.ndarray, grid=None) -> float:
    """The SLAM scale at which the lifted stance foot is stillest (the paper is silent).

    A person on the ground has a planted foot most of the time; with the wrong s, the
    camera's motion (scaled wrongly) leaks into the lifted feet. We sweep s over a log grid
    and take the s minimising the median over frames of the slowest contact joint's speed.
    With a static camera every s scores the same and the sweep returns the grid's middle, 1.
    """
    grid = np.geomspace(1e-2, 1e2, 161) if grid is None else np.asarray(grid)
    pair_valid = valid[1:] & valid[:-1]
    if pair_valid.sum() < 2:
        return 1.0
    scores = np.array([np.median(foot_speeds(joints_cam, slam, s).min(1)[pair_valid]) for s in grid])
    best = np.flatnonzero(scores <= scores.min() * (1 + 1e-6))
    return float(grid[best[len(best) // 2]])


# The scene's scale bound: the count of penalised pairs must fall to this fraction of its peak
# (depth noise and stray unseen points leave violators at any s).  Picked on 25 synthetic
# sequences (seeds 0-9 tracking, 0-2 x five other cameras): 0.01 / 0.05 / 0.1 / 0.2 gave
# median |error| 14 / 5 / 5 / 13 %, worst 149 / 42 / 27 / 38 %; 0.1 errs low, and L_HSR
# itself pushes a too-small s up (it never pulls a too-large one down).
SCENE_SCALE_TOLERANCE = 0.1
_SCENE_SCALE_FRAMES = 256  # frames sampled for the sweep: the scale needs no more


def scene_scale(
    joints_cam: np.ndarray, slam: SlamTrack, valid: np.ndarray, obs, *, tolerance: float = SCENE_SCALE_TOLERANCE,
    device="cpu",
) -> float | None:  # fmt: skip
    """The smallest s at which the scene agrees with the person: L_HSR's own cue (Sec. 3.3).

    Hidden scene points that project onto the person must lie behind their nearest joint;
    their SLAM depths scale with s, the person's camera-space depths do not, so the number
    of violating (frame, point) pairs falls to ~0 as s grows past the true scale (the
    background just behind the person - the ground around the feet, a wall - makes the
    bound tight). Returns the s where that count first drops to ``tolerance`` x its peak
    (a log sweep, then bisection), or None when the scene hides nothing behind the person.
    """
    from coin_warp.kernels.scene import hsr_violations, visibility_from_pairs

    if not obs.has_scene or len(obs.scene_points) == 0:
        return None
    frames = np.flatnonzero(valid)
    if len(frames) > _SCENE_SCALE_FRAMES:
        frames = frames[np.linspace(0, len(frames) - 1, _SCENE_SCALE_FRAMES).round().astype(int)]
    as_t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=device)  # noqa: E731
    indptr, indices = obs.scene_visibility_indptr, obs.scene_visibility_indices
    rows = np.concatenate([np.full(indptr[f + 1] - indptr[f], i) for i, f in enumerate(frames)])
    cols = np.concatenate([indices[indptr[f] : indptr[f + 1]] for f in frames])
    points = as_t(obs.scene_points)
    seen = visibility_from_pairs(torch.as_tensor(rows), torch.as_tensor(cols), len(frames), points.shape[0]).to(device)
    args = (points, as_t(slam.R.cpu().numpy()[frames]), as_t(slam.c.cpu().numpy()[frames]))
    rest = (as_t(joints_cam[frames]), as_t(obs.intrinsics), seen)
    image_size = tuple(float(v) for v in obs.image_size)
    count = lambda s: hsr_violations(*args, float(s), *rest, image_size=image_size, check_values=False)  # noqa: E731
    grid = np.geomspace(1e-2, 1e2, 41)
    counts = np.array([count(g) for g in grid])
    peak = int(counts.argmax())
    if counts[peak] == 0:
        return None
    limit = tolerance * counts[peak]
    after = np.flatnonzero(counts[peak:] <= limit)
    if len(after) == 0:
        return float(grid[-1])
    hi = peak + int(after[0])
    lo_s, hi_s = grid[hi - 1], grid[hi]
    for _ in range(12):  # bisect in log s between the last grid point above the limit and the first below
        mid = float(np.sqrt(lo_s * hi_s))
        lo_s, hi_s = (mid, hi_s) if count(mid) > limit else (lo_s, mid)
    return float(hi_s)


def initial_up_rotation(global_orient_cam: np.ndarray, slam: SlamTrack, valid: np.ndarray) -> np.ndarray:
    """R0 (3, 3): the smallest rotation taking the person's mean up axis (in SLAM axes) to +Y.

    The body's up axis (its root rotation applied to +Y) averaged over the valid frames is
    the gravity direction for people who mostly stand upright; R0's yaw is a free gauge
    (world heading), fixed here by the minimal rotation.
    """
    R_go = axis_angle_to_matrix(torch.as_tensor(global_orient_cam, dtype=torch.float64)).numpy()
    up_slam = (slam.R.double().cpu().numpy() @ R_go @ np.array(UP))[valid]
    u = up_slam.mean(0)
    u = u / max(np.linalg.norm(u), 1e-9)
    return rotation_between(u, np.array(UP))


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector a to unit vector b (3, 3)."""
    axis = np.cross(a, b)
    sin, cos = np.linalg.norm(axis), float(np.dot(a, b))
    if sin < 1e-9:
        if cos > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 0.0, 1.0])  # a half turn about any normal
        return axis_angle_to_matrix(torch.as_tensor(np.pi * perp / np.linalg.norm(perp))).numpy()
    return axis_angle_to_matrix(torch.as_tensor(axis / sin * np.arctan2(sin, cos))).numpy()


def nearest_valid(valid: np.ndarray) -> np.ndarray:
    """(T,) index of the nearest valid frame for every frame (itself where valid)."""
    frames = np.flatnonzero(valid)
    t = np.arange(len(valid))
    pos = np.clip(np.searchsorted(frames, t), 1, max(len(frames) - 1, 1))
    left, right = frames[pos - 1], frames[np.minimum(pos, len(frames) - 1)]
    return np.where(np.abs(t - left) <= np.abs(right - t), left, right)
