"""The observation simulator: what HybrIK, ViTPose and DROID-SLAM would hand us for a synthetic world.

Given the ground truth (a world motion, its cameras and a scene) it produces an
``Observations`` bundle with the errors those tools make:

* camera-space SMPL (HybrIK-like): slowly varying pose and orientation errors plus jitter,
  per-frame shape noise, a depth error that grows with distance, and occasional bad frames
  (orientation flipped front-to-back, a large pose error, or a depth jump);
* 2D keypoints: pixel noise, confidences, occlusion gaps of several frames on a body part,
  confidence 0 out of the image or behind the camera;
* root-relative 3D joints of the estimated body, with extra noise;
* SLAM: the camera trajectory in the first camera's frame at an unknown scale drawn
  log-uniformly from ``scale_range``, with rotation drift and translation drift and noise;
* scene points in SLAM units with per-frame visibility: in view, not hidden behind the
  person (bones as capsules), thinned by random dropout and capped per frame.

The world must have the first camera above the origin (``recenter``), so that
X_world = R0 (s X_slam) + h0 * up holds with R0 the first camera's rotation and h0 its height.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch

from coin_warp.body import skeleton
from coin_warp.body.keypoints import KeypointMap
from coin_warp.data.observations import Observations, visibility_to_csr
from coin_warp.data.synth import curves
from coin_warp.data.synth.cameras import CameraTrack, axis_angle_matrices, project, to_camera
from coin_warp.data.synth.motions import MotionClip
from coin_warp.data.synth.scene import ScenePoints
from coin_warp.geometry.rigid import rigid
from coin_warp.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle


@dataclass
class NoiseConfig:
    """How wrong the simulated tools are (defaults: a plausible HybrIK + ViTPose + DROID-SLAM)."""

    pose_error_deg: float = 5.0  # slowly varying per-joint pose error (std)
    pose_jitter_deg: float = 1.5  # per-frame pose jitter (std)
    orient_error_deg: float = 4.0  # slowly varying camera-space root orientation error
    orient_jitter_deg: float = 1.0
    betas_error: float = 0.3  # constant shape offset (std)
    betas_jitter: float = 0.1  # per-frame shape noise (std)
    depth_error_per_m: float = 0.02  # relative depth error std per metre of distance (0.1 at 5 m)
    depth_jitter: float = 0.01  # per-frame relative depth jitter
    transl_jitter_m: float = 0.01  # per-frame lateral root jitter [m]
    bad_frame_rate: float = 0.02  # fraction of frames with a gross failure
    keypoint_noise_px: float = 3.0
    occlusion_rate: float = 0.03  # chance per frame that an occlusion gap starts
    occlusion_frames: tuple[int, int] = (5, 20)
    joints_3d_noise_m: float = 0.015
    slam_rotation_drift_deg: float = 0.3  # rotation random walk std per sqrt(second)
    slam_translation_drift_m: float = 0.02  # position random walk std per sqrt(second) [m]
    slam_translation_noise_m: float = 0.005  # per-frame position noise [m]
    scale_range: tuple[float, float] = (0.2, 5.0)
    point_noise_m: float = 0.01
    point_dropout: float = 0.4
    max_points_per_frame: int = 1500
    max_point_depth_m: float = 25.0
    person_radius_m: float = 0.12  # bones' capsule radius for hiding scene points

    @staticmethod
    def clean() -> NoiseConfig:
        """No errors at all (the scale stays unknown and random): for consistency checks."""
        errors = [f.name for f in fields(NoiseConfig) if f.name not in _NOT_ERRORS]
        return NoiseConfig(**{name: 0.0 for name in errors}, max_points_per_frame=10**9)


# NoiseConfig fields that set the simulated world's limits, not its errors
_NOT_ERRORS = ("occlusion_frames", "scale_range", "max_points_per_frame", "max_point_depth_m", "person_radius_m")


@dataclass
class GroundTruth:
    """What the synthetic world really was (T frames, K keypoints, P scene points).

    World SMPL: global_orient (T, 3), body_pose (T, 23, 3), transl (T, 3) [m], betas (10,);
    joints: (T, 24, 3) world [m]; contacts: (T, 4) for skeleton.CONTACT_JOINTS;
    cam_to_world: (T, 4, 4) world cameras; intrinsics (3, 3);
    slam_scale s, slam_rotation R0 (3, 3), slam_height h0 [m]: X_world = R0 (s X_slam) + h0 up;
    camera-space clean SMPL: cam_global_orient (T, 3), cam_transl (T, 3);
    keypoints_2d: (T, K, 2) clean projections [px]; keypoints_in_view: (T, K) bool;
    scene_points: (P, 3) world [m]; scene_labels: (P,); kinds of motion and camera; fps.
    """

    global_orient: np.ndarray
    body_pose: np.ndarray
    transl: np.ndarray
    betas: np.ndarray
    joints: np.ndarray
    contacts: np.ndarray
    cam_to_world: np.ndarray
    intrinsics: np.ndarray
    slam_scale: float
    slam_rotation: np.ndarray
    slam_height: float
    cam_global_orient: np.ndarray
    cam_transl: np.ndarray
    keypoints_2d: np.ndarray
    keypoints_in_view: np.ndarray
    scene_points: np.ndarray
    scene_labels: np.ndarray
    motion_kind: str
    camera_kind: str
    fps: float

    def save(self, path) -> None:
        """Write every field to the .npz file ``path``."""
        np.savez(path, **{k: np.asarray(v) for k, v in asdict(self).items()})

    @classmethod
    def load(cls, path) -> GroundTruth:
        """The ground truth that ``save`` wrote to ``path``."""
        with np.load(path, allow_pickle=False) as data:
            values = {f.name: data[f.name] for f in fields(cls)}
        for name in ("slam_scale", "slam_height", "fps"):
            values[name] = float(values[name])
        for name in ("motion_kind", "camera_kind"):
            values[name] = str(values[name])
        return cls(**values)

    def slam_to_world(self, points_slam: np.ndarray) -> np.ndarray:
        """(..., 3) SLAM-frame points -> world [m]."""
        return self.slam_scale * points_slam @ self.slam_rotation.T + self.slam_height * np.array([0.0, 1.0, 0.0])


def recenter(clip: MotionClip, camera: CameraTrack, scene: ScenePoints | None = None):
    """Shift the world horizontally so the first camera stands above the origin; returns new copies."""
    shift = np.array([camera.cam_to_world[0, 0, 3], 0.0, camera.cam_to_world[0, 2, 3]])
    clip = MotionClip(
        **{
            **clip.__dict__,
            "transl": (clip.transl - shift).astype(np.float32),
            "joints": None if clip.joints is None else (clip.joints - shift).astype(np.float32),
        }
    )
    cam = camera.cam_to_world.copy()
    cam[:, :3, 3] -= shift
    camera = CameraTrack(cam_to_world=cam, intrinsics=camera.intrinsics, image_size=camera.image_size, kind=camera.kind)
    if scene is not None:
        scene = ScenePoints(points=scene.points - shift, labels=scene.labels)
    return clip, camera, scene


def simulate_observations(
    clip: MotionClip,
    camera: CameraTrack,
    scene: ScenePoints | None,
    body,
    rng: np.random.Generator,
    *,
    noise: NoiseConfig | None = None,
    keypoint_format: str = "coco17",
    keypoint_map: KeypointMap | None = None,
) -> tuple[Observations, GroundTruth]:
    """Observations of ``clip`` filmed by ``camera`` in ``scene``, and the ground truth beside them.

    Args:
        clip: world motion; camera: its cameras (first one above the world origin, see ``recenter``).
        scene: world scene points or None (then the bundle has no point cloud).
        body: the BodyModel the clip was made with (poses the body and its keypoints).
        rng: the only source of randomness.
        noise: error levels (NoiseConfig(); NoiseConfig.clean() for none).
        keypoint_format: "coco17" or "smpl24".
        keypoint_map: a prepared KeypointMap of that format (built from ``body`` when None).
    """
    noise = noise or NoiseConfig()
    T, fps = clip.num_frames, clip.fps
    K = camera.intrinsics
    W, H = (int(v) for v in camera.image_size)
    c2w = camera.cam_to_world
    R_w2c = np.swapaxes(c2w[:, :3, :3], 1, 2)
    kmap = keypoint_map or KeypointMap(keypoint_format, body)
    as_t = lambda a: torch.as_tensor(np.asarray(a), dtype=body.v_template.dtype, device=body.v_template.device)  # noqa: E731
    to_np = lambda t: t.detach().double().cpu().numpy()  # noqa: E731

    # ---- ground truth in the camera frames
    betas = clip.betas.astype(np.float64)
    zeros = torch.zeros(1, 3, dtype=body.v_template.dtype, device=body.v_template.device)
    pelvis_rest = to_np(body.joints(as_t(betas[None]), zeros, zeros.new_zeros(1, 69), backend="torch"))[0, 0]
    R_go = to_np(axis_angle_to_matrix(as_t(clip.global_orient).double()))
    cam_go = to_np(matrix_to_axis_angle(torch.from_numpy(R_w2c @ R_go)))
    pelvis_world = clip.transl.astype(np.float64) + pelvis_rest
    pelvis_cam = np.einsum("tij,tj->ti", R_w2c, pelvis_world - c2w[:, :3, 3])
    cam_transl = pelvis_cam - pelvis_rest
    keypoints_world = to_np(
        kmap.from_body(
            body,
            as_t(betas[None]),
            as_t(clip.global_orient),
            as_t(clip.body_pose.reshape(T, -1)),
            as_t(clip.transl),
            backend="torch",
        )
    )
    keypoints_cam = to_camera(keypoints_world, c2w)
    uv_clean = project(keypoints_cam, K)
    in_view = (
        (keypoints_cam[..., 2] > 0.1)
        & (uv_clean[..., 0] >= 0)
        & (uv_clean[..., 0] < W)
        & (uv_clean[..., 1] >= 0)
        & (uv_clean[..., 1] < H)
    )
    uv_clean = np.where(keypoints_cam[..., 2:] > 0.1, uv_clean, 0.0)

    # ---- HybrIK-like camera-space SMPL
    bad = rng.random(T) < noise.bad_frame_rate
    bad_kind = rng.integers(0, 3, T)  # 0: front/back flip, 1: gross pose error, 2: depth jump
    d2r = np.deg2rad
    pose_err = _slow_vectors(rng, (T, 23, 3), fps, 1.5) * d2r(noise.pose_error_deg) + rng.normal(size=(T, 23, 3)) * d2r(
        noise.pose_jitter_deg
    )
    pose_err[bad & (bad_kind == 1)] += rng.normal(size=(int((bad & (bad_kind == 1)).sum()), 23, 3)) * d2r(25)
    body_pose = clip.body_pose.astype(np.float64) + pose_err
    orient_err = _slow_vectors(rng, (T, 3), fps, 1.5) * d2r(noise.orient_error_deg) + rng.normal(size=(T, 3)) * d2r(
        noise.orient_jitter_deg
    )
    flip = np.where((bad & (bad_kind == 0))[:, None], [0.0, np.pi, 0.0], 0.0)  # turned around the camera's vertical
    R_obs = axis_angle_matrices(flip) @ axis_angle_matrices(orient_err) @ axis_angle_matrices(cam_go)
    global_orient = to_np(matrix_to_axis_angle(torch.from_numpy(R_obs)))
    depth_scale = (
        1
        + noise.depth_error_per_m * pelvis_cam[:, 2] * curves.slow_noise(rng, T, fps, 2.0)
        + noise.depth_jitter * rng.normal(size=T)
    )
    depth_scale = np.where(bad & (bad_kind == 2), depth_scale * rng.uniform(0.6, 1.4, T), depth_scale)
    pelvis_obs = pelvis_cam * np.maximum(depth_scale, 0.2)[:, None] + rng.normal(
        size=(T, 3)
    ) * noise.transl_jitter_m * [1, 1, 0]
    transl = pelvis_obs - pelvis_rest
    smpl_betas = (
        betas
        + rng.normal(size=betas.shape) * noise.betas_error
        + rng.normal(size=(T, betas.shape[0])) * noise.betas_jitter
    )
    joints_obs = to_np(
        body.joints(as_t(smpl_betas), as_t(global_orient), as_t(body_pose.reshape(T, -1)), backend="torch")
    )
    joints_3d = joints_obs - joints_obs[:, :1] + rng.normal(size=joints_obs.shape) * noise.joints_3d_noise_m
    joints_3d[:, 0] = 0.0

    # ---- 2D keypoints
    Kp = uv_clean.shape[1]
    uv = uv_clean + rng.normal(size=uv_clean.shape) * noise.keypoint_noise_px
    conf = rng.uniform(0.7, 1.0, size=(T, Kp)) if noise.keypoint_noise_px > 0 else np.ones((T, Kp))
    occluded = _occlusion_gaps(rng, T, Kp, noise.occlusion_rate, noise.occlusion_frames)
    uv = np.where(occluded[..., None], uv + rng.normal(size=uv.shape) * 6 * max(noise.keypoint_noise_px, 1.0), uv)
    conf = np.where(occluded, rng.uniform(0.0, 0.3, size=conf.shape), conf)
    conf = np.where(in_view, conf, 0.0)
    uv = np.where(keypoints_cam[..., 2:] > 0.1, uv, 0.0)
    valid = in_view.sum(1) >= max(3, Kp // 3)
    boxes = _boxes(uv, conf > 0, W, H)

    # ---- SLAM
    lo, hi = np.log(noise.scale_range[0]), np.log(noise.scale_range[1])
    scale = float(np.exp(rng.uniform(lo, hi)))
    R0, c0 = c2w[0, :3, :3], c2w[0, :3, 3]
    drift = _random_walk(rng, T, fps, d2r(noise.slam_rotation_drift_deg))
    walk = _random_walk(rng, T, fps, noise.slam_translation_drift_m)
    jitter = rng.normal(size=(T, 3)) * noise.slam_translation_noise_m
    jitter[0] = 0.0
    R_noisy = axis_angle_matrices(drift) @ c2w[:, :3, :3]
    c_noisy = c2w[:, :3, 3] + walk + jitter
    slam = rigid(R0.T @ R_noisy, (c_noisy - c0) @ R0 / scale)

    obs_fields = dict(
        fps=fps,
        image_size=np.array([W, H]),
        intrinsics=K,
        valid=valid,
        smpl_global_orient=global_orient,
        smpl_body_pose=body_pose,
        smpl_betas=smpl_betas,
        smpl_transl=transl,
        keypoints_2d=uv,
        keypoints_2d_conf=conf,
        keypoints_2d_format=kmap.fmt,
        joints_3d=joints_3d,
        joints_3d_conf=np.full((T, 24), 0.9),
        slam_cam_to_world=slam,
        boxes=boxes,
    )
    scene_points = np.zeros((0, 3)) if scene is None else scene.points
    if scene is not None:
        noisy_points = scene.points + rng.normal(size=scene.points.shape) * noise.point_noise_m
        visible = _point_visibility(
            scene.points,
            c2w,
            K,
            (W, H),
            to_np(
                body.joints(
                    as_t(betas[None]),
                    as_t(clip.global_orient),
                    as_t(clip.body_pose.reshape(T, -1)),
                    as_t(clip.transl),
                    backend="torch",
                )
            ),
            noise,
            rng,
        )
        indptr, indices = visibility_to_csr(visible)
        obs_fields.update(
            scene_points=(noisy_points - c0) @ R0 / scale,
            scene_visibility_indptr=indptr,
            scene_visibility_indices=indices,
        )
    gt = GroundTruth(
        global_orient=clip.global_orient,
        body_pose=clip.body_pose,
        transl=clip.transl,
        betas=clip.betas,
        joints=clip.joints,
        contacts=clip.contacts,
        cam_to_world=c2w,
        intrinsics=K,
        slam_scale=scale,
        slam_rotation=R0,
        slam_height=float(c0[1]),
        cam_global_orient=cam_go,
        cam_transl=cam_transl,
        keypoints_2d=uv_clean,
        keypoints_in_view=in_view,
        scene_points=scene_points,
        scene_labels=np.zeros(0, np.int64) if scene is None else scene.labels,
        motion_kind=clip.kind,
        camera_kind=camera.kind,
        fps=fps,
    )
    return Observations(**obs_fields), gt


# ---------------------------------------------------------------------------- pieces
def _slow_vectors(rng, shape, fps, period) -> np.ndarray:
    """Array of ``shape`` (T, ...) whose every entry is unit-std slow noise over the frames."""
    T, rest = shape[0], int(np.prod(shape[1:]))
    out = np.stack([curves.slow_noise(rng, T, fps, period) for _ in range(rest)], 1)
    return out.reshape(shape)


def _random_walk(rng, T, fps, std_per_sqrt_s) -> np.ndarray:
    """(T, 3) random walk starting at 0 with the given std after one second."""
    steps = rng.normal(size=(T, 3)) * std_per_sqrt_s / np.sqrt(fps)
    steps[0] = 0.0
    return np.cumsum(steps, 0)


def _occlusion_gaps(rng, T, K, rate, length) -> np.ndarray:
    """(T, K) bool: runs of several frames where a few neighbouring keypoints are hidden."""
    out = np.zeros((T, K), dtype=bool)
    for start in np.nonzero(rng.random(T) < rate)[0]:
        n = rng.integers(length[0], length[1] + 1)
        first = rng.integers(0, K)
        part = (first + np.arange(rng.integers(1, 4))) % K  # a few keypoints of one region
        out[start : start + n, part] = True
    return out


def _boxes(uv, seen, W, H) -> np.ndarray:
    """(T, 4) person boxes around the seen keypoints, 10 % margin, clipped to the image; zeros when none."""
    big = np.where(seen[..., None], uv, np.nan)
    with warnings.catch_warnings():  # frames with no seen keypoint give NaN, replaced below
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = np.nanmin(big, 1), np.nanmax(big, 1)
    pad = 0.1 * (hi - lo)
    box = np.concatenate([lo - pad, hi + pad], 1)
    box = np.clip(box, 0, [W, H, W, H])
    return np.where(seen.any(1)[:, None], np.nan_to_num(box), 0.0)


def _point_visibility(points, c2w, K, size, joints_world, noise: NoiseConfig, rng) -> np.ndarray:
    """(T, P) bool: scene points in view, in range, not behind the person, thinned by dropout."""
    W, H = size
    T = c2w.shape[0]
    visible = np.zeros((T, points.shape[0]), dtype=bool)
    bones = [(j, int(p)) for j, p in enumerate(skeleton.PARENTS) if p >= 0]
    for t in range(T):
        cam = to_camera(points[None], c2w[t : t + 1])[0]
        uv = project(cam, K)
        ok = (cam[:, 2] > 0.2) & (cam[:, 2] < noise.max_point_depth_m)
        ok &= (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        joints_cam = to_camera(joints_world[t : t + 1], c2w[t : t + 1])[0]
        if (joints_cam[:, 2] > 0.1).all():
            ok &= ~_behind_person(uv, cam[:, 2], ok, joints_cam, bones, K, noise.person_radius_m)
        if noise.point_dropout > 0:
            ok &= rng.random(ok.shape) >= noise.point_dropout
        idx = np.nonzero(ok)[0]
        if len(idx) > noise.max_points_per_frame:
            idx = rng.choice(idx, noise.max_points_per_frame, replace=False)
        visible[t, idx] = True
    return visible


def _behind_person(uv, depth, candidates, joints_cam, bones, K, radius) -> np.ndarray:
    """(P,) bool: points whose pixel falls on a bone's projected capsule and lie farther than that bone."""
    ju = project(joints_cam, K)
    lo = ju.min(0) - K[0, 0] * radius / joints_cam[:, 2].min()
    hi = ju.max(0) + K[0, 0] * radius / joints_cam[:, 2].min()
    near = candidates & (uv[:, 0] > lo[0]) & (uv[:, 0] < hi[0]) & (uv[:, 1] > lo[1]) & (uv[:, 1] < hi[1])
    hidden = np.zeros(len(uv), dtype=bool)
    idx = np.nonzero(near)[0]
    if not len(idx):
        return hidden
    p = uv[idx]
    for j, parent in bones:
        a, b = ju[parent], ju[j]
        ab = b - a
        s = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-9), 0.0, 1.0)
        dist = np.linalg.norm(p - (a + s[:, None] * ab), axis=1)
        bone_depth = joints_cam[parent, 2] + s * (joints_cam[j, 2] - joints_cam[parent, 2])
        r_px = K[0, 0] * radius / bone_depth
        hidden[idx] |= (dist < r_px) & (depth[idx] > bone_depth)
    return hidden
