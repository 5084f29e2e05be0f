"""``coin-warp synth`` (a synthetic sequence with ground truth) and ``coin-warp import`` (a bundle from tools' files)."""
from __future__ import annotations

import logging

log = logging.getLogger(__name__)


def register(sub) -> None:
    from coin_warp.body.keypoints import KEYPOINT_FORMATS
    from coin_warp.data.synth.cameras import CAMERA_KINDS
    from coin_warp.data.synth.motions import MOTION_KINDS

    p = sub.add_parser("synth", help="make a synthetic sequence: observations, ground truth and a picture")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="fixes every random choice")
    p.add_argument("--motion", default="walk", choices=MOTION_KINDS, help="procedural motion kind")
    p.add_argument("--amass", help="an AMASS .npz to film instead of a procedural motion")
    p.add_argument("--camera", default="tracking", choices=CAMERA_KINDS, help="camera trajectory kind")
    p.add_argument("--frames", type=int, default=300, help="sequence length T (30 fps)")
    p.add_argument("--keypoints", default="coco17", choices=tuple(KEYPOINT_FORMATS), help="2D keypoint format")
    p.add_argument("--points", type=int, default=20000, help="scene points (0: no point cloud)")
    p.add_argument("--clean", action="store_true", help="simulate perfect tools (no noise; the SLAM scale stays unknown)")
    p.add_argument("--body", help="SMPL model file or folder (default: the built-in body)")
    p.add_argument("--no-picture", action="store_true", help="skip preview.png")
    p.set_defaults(run=_run_synth)


def _run_synth(args) -> int:
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.simulate import NoiseConfig
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    body = load_body_model(args.body)
    motion = None
    if args.amass:
        from coin_warp.data.amass import load_amass_motion

        motion = load_amass_motion(args.amass, body=body, max_frames=args.frames)
    spec = SequenceSpec(
        seed=args.seed, motion=args.motion if motion is None else "walk", camera=args.camera,
        num_frames=args.frames if motion is None else motion.num_frames, keypoint_format=args.keypoints,
        num_points=args.points,
    )  # fmt: skip
    paths = write_sequence(args.out, spec, body=body, noise=NoiseConfig.clean() if args.clean else None, motion=motion, picture=not args.no_picture)
    for name, path in paths.items():
        if path:
            print(f"{name}: {path}")
    return 0
