"""``coin-warp synth`` (a synthetic sequence with ground truth) and ``coin-warp import`` (a bundle from files)."""

from __future__ import annotations

import logging

from coin_warp.validate import InputError

log = logging.getLogger(__name__)


def register(sub) -> None:
    """Add the ``synth`` and ``import`` subcommands."""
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
    p.add_argument(
        "--clean", action="store_true", help="simulate perfect tools (no noise; the SLAM scale stays unknown)"
    )
    p.add_argument("--body", help="SMPL model file or folder (default: the built-in body)")
    p.add_argument("--no-picture", action="store_true", help="skip preview.png")
    # --video: the sequence filmed by its camera (Warp rasterizer), named in the observations' video_path
    p.add_argument(
        "--video", action="store_true", help="also render video.mp4 (the person over a checkerboard and sky)"
    )
    p.add_argument(
        "--video-size",
        type=int,
        nargs=2,
        metavar=("W", "H"),
        default=None,
        help="with --video: the image size [px], which the observations take too (default 480 270)",
    )
    p.set_defaults(run=_run_synth)
    register_import(sub)


def _run_synth(args) -> int:
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.simulate import NoiseConfig
    from coin_warp.data.synth.world import SequenceSpec, write_sequence
    from coin_warp.validate import InputError

    if args.frames < 2:
        raise InputError(f"--frames: expected at least 2 frames, got {args.frames}")
    body = load_body_model(args.body)
    motion = None
    if args.amass:
        from coin_warp.data.amass import load_amass_motion

        motion = load_amass_motion(args.amass, body=body, max_frames=args.frames)
    spec = SequenceSpec(
        seed=args.seed, motion=args.motion if motion is None else "amass", camera=args.camera,
        num_frames=args.frames if motion is None else motion.num_frames, keypoint_format=args.keypoints,
        num_points=args.points,
    )  # fmt: skip
    if args.video_size is not None and not args.video:
        raise InputError("--video-size: only with --video")
    if args.video:  # the observations describe the video, so they take its (small) size
        from coin_warp.data.synth.video import DEFAULT_VIDEO_SIZE

        spec.image_size = tuple(args.video_size or DEFAULT_VIDEO_SIZE)
        if min(spec.image_size) < 16:
            width, height = spec.image_size
            raise InputError(f"--video-size: expected at least 16 x 16 pixels, got {width} x {height}")
    paths = write_sequence(
        args.out, spec, body=body, noise=NoiseConfig.clean() if args.clean else None, motion=motion,
        picture=not args.no_picture, video=args.video,
    )  # fmt: skip
    for name, path in paths.items():
        if path:
            print(f"{name}: {path}")
    return 0


def check_bundle_path(out: str, flag: str = "--out") -> None:
    """Refuse, before any work, a bundle path that cannot be written.

    That is one not ending in ``.npz`` (numpy would add the suffix itself and write elsewhere), a
    folder, or one in a folder that is missing or not writable.
    """
    import os

    if not out.endswith(".npz"):
        raise InputError(f"{flag}: expected a file name ending in .npz, got {out!r}")
    if os.path.isdir(out):
        raise InputError(f"{flag}: expected a .npz file to write, {out} is a folder")
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent):
        raise FileNotFoundError(f"{flag}: no folder {parent} to write {os.path.basename(out)} into")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PermissionError(f"{flag}: cannot write into {parent}")


def register_import(sub) -> None:
    """Add the ``import`` subcommand: observations from real tools' output files."""
    p = sub.add_parser(
        "import", help="assemble an observations bundle from WHAM/HybrIK, ViTPose/mmpose and SLAM outputs"
    )
    p.add_argument("--out", required=True, help="bundle to write (.npz)")
    p.add_argument("--smpl", required=True, help="per-frame SMPL: WHAM wham_output.pkl or HybrIK res.pk")
    p.add_argument("--smpl-format", choices=("wham", "hybrik"), help="default: hybrik for .pk, wham otherwise")
    p.add_argument("--subject", help="WHAM subject id (default: the longest track)")
    p.add_argument(
        "--keypoints", required=True, help="COCO-17 keypoints JSON (COCO results list or mmpose predictions)"
    )
    p.add_argument("--track-id", help="keep the detections of this track id")
    p.add_argument("--first-frame", type=int, help="image/frame id of video frame 0 (default: the smallest)")
    p.add_argument("--trajectory", required=True, help="SLAM cameras: TUM text file or SLAHMR cameras.npz")
    p.add_argument("--trajectory-format", choices=("tum", "slahmr"), help="default: slahmr for .npz, tum otherwise")
    p.add_argument(
        "--time-unit", choices=("index", "seconds"), default="index", help="TUM timestamps: frame numbers or seconds"
    )
    p.add_argument("--points", help="SLAM point cloud (.ply) in the trajectory's frame")
    p.add_argument(
        "--observed-points",
        help="per-frame observed points of that cloud "
        "(.npz: indptr+indices, frame_ids+point_ids or visibility; docs/data.md)",
    )
    p.add_argument(
        "--visibility", choices=("occlusion", "projection"), default="occlusion",
        help="without --observed-points: estimate which points each frame saw with the person hiding its region "
        "(occlusion, default) or count every point in view as seen (projection)",
    )  # fmt: skip
    p.add_argument(
        "--person-region", choices=("box", "silhouette"), default="box",
        help="with --visibility occlusion: the person's region is the detector box, else the SMPL joints' box (box), "
        "or the SMPL estimate's bones drawn 15 cm thick (silhouette)",
    )  # fmt: skip
    p.add_argument("--max-frames", type=int, default=100_000, help="refuse inputs of more frames (default 100000)")
    p.add_argument(
        "--max-points", type=int, default=2_000_000, help="refuse point clouds of more points (default 2000000)"
    )
    p.add_argument(
        "--max-gap", type=int, default=3000, help="refuse keypoint tracks with a larger gap between detected frames"
    )
    p.add_argument(
        "--intrinsics",
        type=float,
        nargs=4,
        metavar=("FX", "FY", "CX", "CY"),
        help="camera [px] (SLAHMR files carry it)",
    )
    p.add_argument(
        "--image-size", type=int, nargs=2, metavar=("W", "H"), help="image size [px] (SLAHMR files carry it)"
    )
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--frames", type=int, help="number of frames T (default: what the files cover)")
    p.add_argument("--video", help="the source video's path, stored in the bundle")
    p.add_argument("--body", help="SMPL model file or folder (default: the built-in body)")
    p.set_defaults(run=_run_import)


def _run_import(args) -> int:
    import numpy as np

    from coin_warp.body import load_body_model
    from coin_warp.data import adapters

    check_bundle_path(args.out)
    smpl_format = args.smpl_format or ("hybrik" if args.smpl.endswith(".pk") else "wham")
    traj_format = args.trajectory_format or ("slahmr" if args.trajectory.endswith(".npz") else "tum")
    poses = (
        adapters.read_slahmr_cameras(args.trajectory) if traj_format == "slahmr" else adapters.read_tum(args.trajectory)
    )
    if args.intrinsics is not None:
        fx, fy, cx, cy = args.intrinsics
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    elif poses.intrinsics is not None:
        K = poses.intrinsics
    else:
        raise InputError("--intrinsics FX FY CX CY is needed (a TUM trajectory carries no camera matrix)")
    size = args.image_size if args.image_size is not None else poses.image_size
    if size is None:
        raise InputError("--image-size W H is needed (a TUM trajectory carries no image size)")
    if smpl_format == "wham":
        smpl = adapters.read_wham(args.smpl, subject=args.subject)
    else:
        smpl = adapters.read_hybrik(args.smpl, intrinsics=K)
    for name in ("max_frames", "max_points", "max_gap"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name.replace('_', '-')}: expected a positive number, got {getattr(args, name)}")
    if args.frames is not None and not 1 <= args.frames <= args.max_frames:
        raise InputError(f"--frames: expected 1..{args.max_frames} (--max-frames), got {args.frames}")
    if args.observed_points and not args.points:
        raise InputError("--observed-points: needs --points (the cloud its indices refer to)")
    keypoints = adapters.read_coco_keypoints(
        args.keypoints,
        num_frames=args.frames,
        track_id=args.track_id,
        first_frame=args.first_frame,
        max_frames=args.max_frames,
        max_gap=args.max_gap,
    )  # fmt: skip
    points = adapters.read_ply_points(args.points, max_points=args.max_points) if args.points else None
    T = args.frames if args.frames is not None else max(int(smpl.frames.max()) + 1, len(keypoints.conf))
    if T > args.max_frames:
        raise InputError(
            f"{args.smpl}: frame ids reach {int(smpl.frames.max())}, more than --max-frames {args.max_frames}"
        )
    observed = None
    if args.observed_points:
        observed = adapters.read_observed_points(args.observed_points, num_frames=T, num_points=len(points))
    obs = adapters.assemble_observations(
        smpl, keypoints, poses, body=load_body_model(args.body), intrinsics=K, image_size=size, fps=args.fps,
        num_frames=T, time_unit=args.time_unit, points=points, observed=observed, visibility_mode=args.visibility,
        person_region=args.person_region,
        video_path=args.video, max_frames=args.max_frames,
    )  # fmt: skip
    obs.save(args.out)
    print(f"observations: {args.out} ({obs.num_frames} frames, {int(obs.valid.sum())} valid)")
    return 0
