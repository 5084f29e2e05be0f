"""One synthetic sequence end to end: motion, camera, scene, simulated observations, ground truth, files."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass

import numpy as np

from coin_warp.data.observations import Observations
from coin_warp.data.synth.cameras import CAMERA_KINDS, make_camera
from coin_warp.data.synth.motions import MOTION_KINDS, MotionClip, generate_motion
from coin_warp.data.synth.scene import make_scene
from coin_warp.data.synth.simulate import GroundTruth, NoiseConfig, recenter, simulate_observations
from coin_warp.validate import InputError

OBSERVATIONS_FILE = "observations.npz"
GROUND_TRUTH_FILE = "ground_truth.npz"
SPEC_FILE = "sequence.json"
PREVIEW_FILE = "preview.png"


@dataclass
class SequenceSpec:
    """Everything that defines a synthetic sequence (with the seed, it is reproducible)."""

    seed: int = 0
    motion: str = "walk"  # MOTION_KINDS (any label, e.g. "amass", when a motion is passed in)
    camera: str = "tracking"  # CAMERA_KINDS
    num_frames: int = 300
    keypoint_format: str = "coco17"
    num_points: int = 20000  # scene points; 0 for none
    image_size: tuple[int, int] = (1280, 720)
    fps: float = 30.0

    def check(self, *, motion_given: bool = False) -> None:
        """Raise InputError for an unknown motion (unless ``motion_given``) or camera kind, or impossible counts."""
        if not motion_given and self.motion not in MOTION_KINDS:
            raise InputError(f"motion: expected one of {MOTION_KINDS}, got {self.motion!r}")
        if self.camera not in CAMERA_KINDS:
            raise InputError(f"camera: expected one of {CAMERA_KINDS}, got {self.camera!r}")
        if self.num_frames < 2:
            raise InputError(f"num_frames: expected at least 2 frames, got {self.num_frames}")
        if self.num_points < 0:
            raise InputError(f"num_points: expected >= 0 scene points, got {self.num_points}")


def random_streams(seed: int) -> tuple[np.random.Generator, ...]:
    """The motion's, camera's, scene's and simulator's random streams of ``seed``, in that order.

    Independent: changing the camera kind does not change the motion, and so on.
    """
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4))


def synthesize(
    spec: SequenceSpec, *, body=None, noise: NoiseConfig | None = None, motion: MotionClip | None = None
) -> tuple[Observations, GroundTruth]:
    """Build the sequence ``spec`` describes.

    Args:
        spec: what to build; its seed fixes every random choice.
        body: the BodyModel (None: the built-in body).
        noise: the simulated tools' error levels (None: NoiseConfig()).
        motion: a world motion to film instead of a generated one (e.g. from AMASS);
            it must have been made with ``body`` (its ``joints`` are used).
    """
    spec.check(motion_given=motion is not None)
    if body is None:
        from coin_warp.body import load_body_model

        body = load_body_model()
    motion_rng, camera_rng, scene_rng, sim_rng = random_streams(spec.seed)
    clip = motion or generate_motion(spec.motion, spec.num_frames, motion_rng, body=body, fps=spec.fps)
    if clip.joints is None:
        raise InputError("motion: expected a MotionClip with world joints")
    camera = make_camera(
        spec.camera, clip.joints[:, 0].astype(np.float64), camera_rng, fps=clip.fps, image_size=spec.image_size
    )
    centres = camera.cam_to_world[:, :3, 3]
    scene = None
    if spec.num_points > 0:
        pelvis = clip.joints[:, 0].astype(np.float64)
        scene = make_scene(
            scene_rng, np.concatenate([pelvis, centres]), spec.num_points, person_path=pelvis, cameras=centres
        )
    clip, camera, scene = recenter(clip, camera, scene)
    return simulate_observations(clip, camera, scene, body, sim_rng, noise=noise, keypoint_format=spec.keypoint_format)


def write_sequence(
    out_dir,
    spec: SequenceSpec,
    *,
    body=None,
    noise: NoiseConfig | None = None,
    motion=None,
    picture: bool = True,
    video: bool = False,
) -> dict:
    """Synthesize and write observations.npz, ground_truth.npz, sequence.json (and preview.png) to ``out_dir``.

    With ``video``, also video.mp4: the sequence filmed by its camera at ``spec.image_size``
    (coin_warp.data.synth.video); the observations name it in ``video_path``, relative to
    their own folder (so the folder can move).

    Returns:
        {"observations": path, "ground_truth": path, "spec": path, "preview": path or None,
         "video": path or None}
    """
    obs, gt = synthesize(spec, body=body, noise=noise, motion=motion)
    os.makedirs(out_dir, exist_ok=True)
    paths = {
        name: os.path.join(out_dir, f)
        for name, f in (("observations", OBSERVATIONS_FILE), ("ground_truth", GROUND_TRUTH_FILE), ("spec", SPEC_FILE))
    }
    paths["video"] = None
    if video:  # before the observations, so that they never name a video that is not there
        from coin_warp.data.synth.video import VIDEO_FILE, render_video

        if body is None:
            from coin_warp.body import load_body_model

            body = load_body_model()
        paths["video"] = render_video(os.path.join(out_dir, VIDEO_FILE), gt, body, obs.image_size, fps=obs.fps)
        obs.video_path = VIDEO_FILE
    obs.save(paths["observations"])
    gt.save(paths["ground_truth"])
    with open(paths["spec"], "w") as f:
        json.dump(
            {"spec": asdict(spec), "noise": asdict(noise or NoiseConfig()), "slam_scale": gt.slam_scale}, f, indent=2
        )
    paths["preview"] = None
    if picture:
        from coin_warp.data.synth.preview import save_preview

        paths["preview"] = os.path.join(out_dir, PREVIEW_FILE)
        save_preview(paths["preview"], obs, gt)
    return paths
