"""``coin-warp fit OBS.npz --out DIR``: run the three-stage fitter on one observations bundle;
``coin-warp fit-dataset ROOT --out DIR``: on every bundle below a folder (coin_warp.fit.dataset);
``coin-warp export RESULT.npz --out DIR``: its motion, cameras, meshes, video, glTF and Rerun recording
(coin_warp.export)."""
from __future__ import annotations

import json
import math
import os

from coin_warp.validate import InputError


def register(sub) -> None:
    parser = sub.add_parser("fit", help="fit world motion and cameras to an observations bundle (COIN's 3 stages)")
    parser.add_argument("observations", help="an observations .npz (coin_warp.data.observations)")
    parser.add_argument("--out", required=True, help="folder for result.npz, losses.png, checkpoints, metrics.json")
    parser.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    parser.add_argument("--truth", help="a synthetic sequence's ground_truth.npz: writes metrics.json")
    _add_fit_options(parser)
    parser.set_defaults(run=run)

    many = sub.add_parser("fit-dataset", help="fit every observations bundle below a folder (resumable, with a summary)")
    many.add_argument("root", help="a folder with one observations.npz per sequence folder (any depth)")
    many.add_argument("--out", required=True, help="folder for one result folder per sequence and summary.json/.csv")
    _add_fit_options(many)
    many.set_defaults(run=run_dataset)

    export = sub.add_parser("export", help="write a fit's SMPL motion, TUM cameras, meshes, video, glTF, Rerun recording (coin_warp.export)")
    export.add_argument("result", help="a fit's result.npz")
    export.add_argument("--out", required=True, help="folder for smpl_world.npz, cameras_world.tum and the outputs asked for")
    export.add_argument("--fps", type=float, help="frame rate of timestamps, videos and animations (default: the observations', else 30)")
    export.add_argument("--observations", metavar="OBS.npz", help="the fit's observations: camera intrinsics, 2D keypoints, video, scene points")
    export.add_argument("--body", help="an SMPL model file for the meshes and the glTF (default: the built-in body)")
    export.add_argument("--meshes", type=int, default=0, metavar="EVERY", help="an OBJ mesh of every EVERY-th frame (0: none)")
    export.add_argument("--no-video", action="store_true", help="skip motion.mp4 and motion.png")
    export.add_argument("--gltf", action="store_true", help="motion.glb: the animated, skinned body, ground and camera (Blender, ...)")
    export.add_argument("--rerun", action="store_true", help="motion.rrd: a Rerun recording (needs rerun-sdk: pip install 'coin-warp[viz]')")
    export.add_argument(
        "--overlay", action="store_true",
        help="overlay.mp4: the fitted body over the observations' video, beside a world view (needs --observations)",
    )  # fmt: skip
    export.set_defaults(run=run_export)


def run_export(args) -> int:
    from coin_warp.export import export_result

    written = export_result(
        args.result, args.out, fps=args.fps, mesh_every=args.meshes, body_path=args.body,
        observations_path=args.observations, video=not args.no_video, gltf=args.gltf, rerun=args.rerun,
        overlay=args.overlay,
    )  # fmt: skip
    meshes = sum(1 for p in written if p.suffix == ".obj")
    others = [p.name for p in written if p.suffix != ".obj"]
    print(f"wrote {', '.join(others)}" + (f" and {meshes} meshes" if meshes else "") + f" to {args.out}")
    return 0


def _add_fit_options(parser, *, with_method: bool = True) -> None:
    from coin_warp.fit.methods import METHODS

    parser.add_argument("--config", metavar="FILE",
                        help="a YAML/JSON fit config, or a run's config.json to reproduce it (default: the paper's schedule)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override one setting, e.g. --set stages.0.steps=10 --set stages.2.terms.hsr=0 (repeatable)")
    if with_method:
        parser.add_argument("--method", choices=sorted(METHODS),
                            help="a row of the paper's tables (coin_warp.fit.methods; default: the config's, coin)")
    parser.add_argument("--steps", type=int, help="Adam steps of every stage (default 500 each)")
    parser.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when present, else cpu")
    parser.add_argument("--init-denoise", action="store_true", help="initialise with the controlled denoiser (the paper's init)")
    parser.add_argument("--prior", help="a trained prior's folder (coin-warp train-prior --out); default: the shipped prior")
    parser.add_argument("--seed", type=int, help="the draws of COIN-SDS and the init (default 0)")
    parser.add_argument("--eager-sds", action="store_true",
                        help="on CUDA, run COIN-SDS's denoising loop eagerly instead of as a CUDA graph (for timing)")


def fit_config(args, method: str | None = None):
    """The FitConfig that --config, --method, --set, --steps, --device, ... ask for: the file (or
    the defaults), then the method's preset, then --set, then the single-purpose flags."""
    from dataclasses import replace

    from coin_warp.config import apply_overrides, from_data, read_file, to_data
    from coin_warp.fit.config import FitConfig
    from coin_warp.fit.methods import method_config
    from coin_warp.warp_runtime import cuda_available

    if args.steps is not None and args.steps < 0:
        raise InputError(f"--steps: expected >= 0, got {args.steps}")
    data = to_data(FitConfig())
    if args.config:
        data.update(read_file(args.config))
    config = from_data(FitConfig, data, "config")
    method = method or getattr(args, "method", None)
    if method:
        config = method_config(method, config)
    config = from_data(FitConfig, apply_overrides(to_data(config), args.set), "config")
    if args.steps is not None:
        config = config.with_steps(args.steps)
    changes = {}
    if args.device or not args.config:
        changes["device"] = args.device or ("cuda" if cuda_available() else "cpu")
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.init_denoise:
        changes["init"] = replace(config.init, denoise=True)
    if args.eager_sds:
        changes["sds"] = replace(config.sds, cuda_graphs=False)
    config = replace(config, **changes)
    config.check()
    return config


def _config_and_prior(args):
    """The FitConfig and prior (None: the shipped one) that the options ask for."""
    config = fit_config(args)
    device = config.device
    prior = None
    if args.prior:
        from coin_warp.prior import load_prior

        if not os.path.isdir(args.prior):
            raise FileNotFoundError(f"--prior: no folder {args.prior}")
        prior = load_prior(args.prior, device=device)
    return config, prior


def run_dataset(args) -> int:
    from coin_warp.fit.dataset import fit_dataset, print_summary

    config, prior = _config_and_prior(args)
    rows = fit_dataset(args.root, args.out, config, prior=prior)
    print_summary(rows)
    print(f"wrote {os.path.join(args.out, 'summary.json')} and summary.csv")
    return 1 if any(r["status"] == "failed" for r in rows) else 0


def fit_and_write(
    obs, out_dir, config, *, prior=None, body=None, resume=False, truth=None, progress=True, observations_path=None,
    prior_path=None,
):  # fmt: skip
    """Fit ``obs`` into ``out_dir``: result.npz, losses.png (and the fitter's checkpoints) and,
    given a synthetic sequence's ground truth, metrics.json.  Returns (result, metrics or None).
    The ground truth is checked against the observations before any step is taken."""
    from coin_warp.eval import evaluate
    from coin_warp.fit.fitter import fit

    out_dir = os.fspath(out_dir)
    if truth is not None and truth.joints.shape[0] != obs.num_frames:
        raise InputError(f"--truth: {truth.joints.shape[0]} frames, the observations have {obs.num_frames}")
    result = fit(
        obs, config, out_dir=out_dir, resume=resume, prior=prior, body=body, progress=progress,
        observations_path=observations_path, prior_path=prior_path,
    )  # fmt: skip
    result.save(os.path.join(out_dir, "result.npz"))
    plot_losses(result.history, os.path.join(out_dir, "losses.png"))
    if truth is None:
        return result, None
    metrics = {"init": evaluate(result.init, truth), "result": evaluate(result, truth)}  # coin_warp.eval's keys
    strict = {part: {k: (None if math.isnan(v) else v) for k, v in values.items()} for part, values in metrics.items()}
    with open(os.path.join(out_dir, "metrics.json"), "w") as f:
        json.dump(strict, f, indent=1, allow_nan=False)  # an undefined metric (NaN) is null
    return result, metrics


def run(args) -> int:
    from coin_warp.data.observations import Observations

    config, prior = _config_and_prior(args)
    truth = None
    if args.truth:
        from coin_warp.data.synth.simulate import GroundTruth

        if not os.path.isfile(args.truth):
            raise FileNotFoundError(f"ground truth file not found: {args.truth}")
        truth = GroundTruth.load(args.truth)
    obs = Observations.load(args.observations)
    result, metrics = fit_and_write(
        obs, args.out, config, prior=prior, resume=args.resume, truth=truth, observations_path=args.observations,
        prior_path=args.prior,
    )  # fmt: skip
    print(f"wrote {os.path.join(args.out, 'result.npz')} and losses.png; scale s = {result.scale:.4f}")
    if metrics is not None:
        print(f"{'metric':<28}{'init':>10}{'result':>10}")
        for name in metrics["init"]:
            print(f"{name:<28}{metrics['init'][name]:>10.2f}{metrics['result'][name]:>10.2f}")
    return 0


def plot_losses(history: dict, path: str) -> None:
    """Total and per-term weighted losses over the steps of all stages (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = [r for stage in history.values() for r in stage]
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    names = sorted({k for r in records for k in r})
    for name in names:
        steps = [i for i, r in enumerate(records) if name in r]
        ax.plot(steps, [max(records[i][name], 1e-12) for i in steps], lw=2.0 if name == "total" else 1.0, label=name)
    edge = 0
    for stage in list(history.values())[:-1]:
        edge += len(stage)
        ax.axvline(edge, color="k", ls="--", lw=0.8)
    ax.set(yscale="log", xlabel="step (all stages)", ylabel="weighted loss", title="fit losses (dashed: stage boundaries)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
