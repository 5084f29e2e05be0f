r"""The fit's metrics after each stage: where the local pose or the global motion is won or lost.

For each synthetic sequence (our own seeds) it runs the fitter's stages one at a time
(``coin_warp.fit.fitter``: prepare, initialise, run_stage) and evaluates the motion at the
init and after every stage against the ground truth (PA-MPJPE, W-MPJPE, WA-MPJPE [mm], ROE),
with figures of the first two frames, which W-MPJPE's alignment is fitted on
(``first_frames``): how far that alignment turns and tips from WA-MPJPE's, and the root's
heading, lean and trunk errors at frames 0-1 against their medians over the sequence; the 3D
detector's own trunk error (``detector``) beside them.
``--method`` picks a method preset (the paper's rows, ``coin_warp.fit.methods``; default coin),
``--set`` changes the fit as ``coin-warp fit --set`` does; ``--scale-error F`` gives the fit the
true SLAM scale times 1 + F and holds it (``init.scale``); one JSON line per sequence.

    python scripts/stage_study.py --cases 806:walk:tracking,807:side_step:panning --steps 100 \
        --set stages.1.lr=0.001 --out stage-study.jsonl
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

METRICS = ("pa_mpjpe_mm", "w_mpjpe_mm", "wa_mpjpe_mm", "roe_deg", "accel_mm_per_frame2")
CAMERA_METRICS = ("camera_ate_s_mm", "camera_ate_mm", "scale_error_percent")  # where the sequence has them


def first_frames(pred, gt) -> dict:
    """How the first two frames' orientation enters W-MPJPE, for (T, 24, 3) world joints [m].

    - ``start_turn_deg``: the angle between the rotation of W-MPJPE's alignment (a similarity on
      frames 0 and 1) and that of WA-MPJPE's (on all frames). A trajectory right in shape but
      started turned shows as a large angle with a small WA-MPJPE.
    - ``start_tilt_deg``: how far that relative rotation tips the vertical (its part that is not
      a turn about the vertical): a start leaning too far tilts the whole trajectory.
    - ``heading_f01_deg``, ``heading_median_deg``: the root's heading error (its forward axis
      about the vertical, ``coin_warp.eval.metrics.root_frames``) after WA-MPJPE's alignment,
      mean over frames 0-1 and median over all frames, in absolute value.
    - ``lean_f01_deg``, ``lean_median_deg``: how far the root's rotation error (the same
      alignment) tips the vertical, frames 0-1 and the median frame: a lean, not a turn.
    - ``spine_f01_deg``, ``spine_median_deg``: the angle between the pelvis-to-neck vectors
      (same alignment), frames 0-1 and the median frame: the trunk's error, root and spine pose
      together, which is what W-MPJPE's alignment on the joints of frames 0-1 reads.
    """
    import numpy as np
    import torch

    from coin_warp.eval.align import apply, umeyama
    from coin_warp.eval.metrics import root_frames, rotation_angle_deg
    from coin_warp.motion.canonical import heading

    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    c, R_all, t = umeyama(pred.reshape(-1, 3), gt.reshape(-1, 3))
    _, R_start, _ = umeyama(pred[:2].reshape(-1, 3), gt[:2].reshape(-1, 3))
    yaw = lambda joints: np.degrees(heading(torch.from_numpy(root_frames(joints))).numpy())  # noqa: E731
    aligned = apply(c, R_all, t, pred)
    error = np.abs((yaw(aligned) - yaw(gt) + 180.0) % 360.0 - 180.0)
    up = np.array([0.0, 1.0, 0.0])
    tipped = (R_start @ R_all.T) @ up
    # the relative rotation of each root in the world, less its turn about the vertical
    relative = root_frames(gt) @ np.swapaxes(root_frames(aligned), -1, -2)
    lean = np.degrees(np.arccos(np.clip((relative @ up) @ up, -1.0, 1.0)))
    spine = trunk_angle_deg(aligned, gt)
    return {
        "start_turn_deg": round(float(rotation_angle_deg(R_start @ R_all.T)), 2),
        "start_tilt_deg": round(float(np.degrees(np.arccos(np.clip(tipped @ up, -1.0, 1.0)))), 2),
        "lean_f01_deg": round(float(lean[:2].mean()), 2),
        "lean_median_deg": round(float(np.median(lean)), 2),
        "spine_f01_deg": round(float(spine[:2].mean()), 2),
        "spine_median_deg": round(float(np.median(spine)), 2),
        "heading_f01_deg": round(float(error[:2].mean()), 2),
        "heading_median_deg": round(float(np.median(error)), 2),
    }


def trunk_angle_deg(a, b):
    """(T,) angle [deg] between the pelvis-to-neck vectors of two (T, 24, 3) joint sets."""
    import numpy as np

    u, v = a[:, 12] - a[:, 0], b[:, 12] - b[:, 0]
    cos = (u * v).sum(-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def detector_trunk(obs, truth) -> dict:
    """The 3D detector's trunk error: its root-relative joints against the true ones in the true cameras."""
    import numpy as np

    c2w = np.asarray(truth.cam_to_world, np.float64)
    joints = np.asarray(truth.joints, np.float64)
    in_camera = np.einsum("tji,tkj->tki", c2w[:, :3, :3], joints - c2w[:, None, :3, 3])
    angle = trunk_angle_deg(np.asarray(obs.joints_3d, np.float64), in_camera)
    return {"spine_f01_deg": round(float(angle[:2].mean()), 2), "spine_median_deg": round(float(np.median(angle)), 2)}


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", default="806:walk:tracking,807:side_step:panning",
                        help="comma-separated SEED:MOTION:CAMERA; MOTION@F plays the motion F times as fast "
                        "(default: %(default)s)")  # fmt: skip
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--points", type=int, default=3000)
    parser.add_argument("--steps", type=int, default=100, help="Adam steps of every stage (default 100)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--prior", help="a trained prior's folder (default: the shipped prior)")
    parser.add_argument("--method", default="coin", help="a method preset (coin_warp.fit.methods), default coin")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a fit setting")
    parser.add_argument("--scale-error", type=float, default=None, metavar="F",
                        help="give the fit s = (1 + F) x the true scale, held (init.scale), e.g. -0.25")  # fmt: skip
    parser.add_argument("--out", required=True, help="JSON lines, one per sequence")
    return parser.parse_args(argv)


def cases(text: str) -> list[tuple[int, str, str]]:
    from coin_warp.validate import InputError

    out = []
    for item in text.split(","):
        parts = item.split(":")
        if len(parts) != 3 or not parts[0].isdigit():
            raise InputError(f"--cases: expected SEED:MOTION:CAMERA items, got {item!r}")
        out.append((int(parts[0]), parts[1], parts[2]))
    return out


def tempo_motion(kind: str, spec, tempo: float, body):
    """The generator's motion of ``kind`` made at fps / tempo and played at fps: ``tempo`` times as fast."""
    from dataclasses import replace as with_fields

    from coin_warp.data.synth.motions import generate_motion
    from coin_warp.data.synth.world import random_streams
    from coin_warp.validate import InputError

    if not tempo > 0:
        raise InputError(f"--cases: expected a tempo > 0 after '@', got {tempo}")
    motion_rng = random_streams(spec.seed)[0]  # synthesize's own motion stream
    clip = generate_motion(kind, spec.num_frames, motion_rng, body=body, fps=spec.fps / tempo)
    return with_fields(clip, fps=spec.fps)


def study(seed: int, motion: str, camera: str, args, body, prior) -> dict:
    """One sequence: the metrics at the init and after each stage."""
    from tqdm.auto import tqdm

    from coin_warp.config import apply_overrides, from_data, to_data
    from coin_warp.data.synth.world import SequenceSpec, synthesize
    from coin_warp.eval.metrics import evaluate
    from coin_warp.fit import fitter
    from coin_warp.fit.config import FitConfig
    from coin_warp.fit.methods import method_config

    kind, _, tempo = motion.partition("@")
    spec = SequenceSpec(seed=seed, motion=kind, camera=camera, num_frames=args.frames, num_points=args.points)
    if tempo:
        # the motion played faster (or slower): cadence and speed out of the generator's (and the
        # shipped prior's) range, a probe of how the fit does on motion the prior has not seen
        obs, truth = synthesize(spec, body=body, motion=tempo_motion(kind, spec, float(tempo), body))
    else:
        obs, truth = synthesize(spec, body=body)
    base = method_config(args.method, FitConfig(device=args.device, seed=seed)).with_steps(args.steps)
    if args.scale_error is not None:
        base.init = replace(base.init, scale=float(truth.slam_scale) * (1.0 + args.scale_error))
    config = from_data(FitConfig, apply_overrides(to_data(base), args.set), "config")
    run = fitter.prepare(obs, config, body, prior)
    state = fitter.initialise(run)
    run.objective = fitter.build_objective(run)

    def metrics() -> dict:
        result = fitter.result(run, state)
        values = evaluate(result, truth)
        camera = {k: round(values[k], 2) for k in CAMERA_METRICS if values.get(k) is not None}
        return {**{k: round(values[k], 2) for k in METRICS}, **camera, **first_frames(result.joints, truth.joints)}

    row = {"seed": seed, "motion": motion, "camera": camera, "method": args.method, "set": args.set}
    row["steps"] = args.steps
    if args.scale_error is not None:
        row["scale_error"] = args.scale_error
    row["detector"] = detector_trunk(obs, truth)
    row["init"] = metrics()

    for index, stage in enumerate(config.stages):
        fitter.run_stage(run, index, state, tqdm(disable=True), None)
        row[stage.name] = metrics()
    return row


def main(argv=None) -> int:
    args = parse_args(argv)
    from coin_warp.body import load_body_model
    from coin_warp.fit.methods import parse_methods
    from coin_warp.prior import load_default_prior, load_prior
    from coin_warp.validate import InputError

    # the arguments checked before the models load
    if args.scale_error is not None and not args.scale_error > -1:
        raise InputError(f"--scale-error: expected a fraction > -1, got {args.scale_error}")
    studied = cases(args.cases)
    parse_methods(args.method)  # a known name, or a clear error before the models load
    body = load_body_model(device=args.device)
    prior = load_prior(args.prior, device=args.device) if args.prior else load_default_prior(device=args.device)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "a") as f:
        for seed, motion, camera in studied:
            row = study(seed, motion, camera, args, body, prior)
            f.write(json.dumps(row) + "\n")
            f.flush()  # a long study's finished sequences are on disk as it goes
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
