"""The ``fit``, ``fit-dataset`` and ``export`` commands.

``coin-warp fit OBS.npz --out DIR``: run the three-stage fitter on one observations bundle;
``coin-warp fit-dataset ROOT --out DIR``: on every bundle below a folder (coin_warp.run.dataset; with
``--ray``, on a Ray cluster: coin_warp.run.ray_backend);
``coin-warp export RESULT.npz --out DIR``: its motion, cameras, meshes, video, glTF and Rerun recording
(coin_warp.export).
"""

from __future__ import annotations

import argparse
import json
import math
import os

from coin_warp.atomic import atomic_path
from coin_warp.validate import InputError


def register(sub) -> None:
    """Add the ``fit``, ``fit-dataset`` and ``export`` subcommands."""
    parser = sub.add_parser("fit", help="fit world motion and cameras to an observations bundle (COIN's 3 stages)")
    parser.add_argument("observations", help="an observations .npz (coin_warp.data.observations)")
    parser.add_argument("--out", required=True, help="folder for result.npz, losses.png, checkpoints, metrics.json")
    parser.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    parser.add_argument(
        "--force",
        action="store_true",
        help="start afresh in an --out that holds a result or a checkpoint (replacing them)",
    )
    parser.add_argument("--truth", help="a synthetic sequence's ground_truth.npz: writes metrics.json")
    _add_fit_options(parser)
    parser.set_defaults(run=run)

    many = sub.add_parser(
        "fit-dataset", help="fit every observations bundle below a folder (resumable, with a summary)"
    )
    many.add_argument("root", help="a folder with one observations.npz per sequence folder (any depth)")
    many.add_argument("--out", required=True, help="folder for one result folder per sequence and summary.json/.csv")
    many.add_argument(
        "--retry-failed", action="store_true", help="fit again the sequences an earlier run recorded as failed"
    )
    add_batch_option(many)
    _add_fit_options(many)
    add_ray_options(many)
    many.set_defaults(run=run_dataset, resume_hint=DATASET_RESUME_HINT)

    export = sub.add_parser(
        "export", help="write a fit's SMPL motion, TUM cameras, meshes, video, glTF, Rerun recording (coin_warp.export)"
    )
    export.add_argument("result", help="a fit's result.npz")
    export.add_argument(
        "--out", required=True, help="folder for smpl_world.npz, cameras_world.tum and the outputs asked for"
    )
    export.add_argument(
        "--fps",
        type=float,
        help="frame rate of timestamps, videos and animations (default: the observations', else 30)",
    )
    export.add_argument(
        "--observations",
        metavar="OBS.npz",
        help="the fit's observations: camera intrinsics, 2D keypoints, video, scene points",
    )
    export.add_argument("--body", help="an SMPL model file for the meshes and the glTF (default: the built-in body)")
    export.add_argument(
        "--meshes", type=int, default=0, metavar="EVERY", help="an OBJ mesh of every EVERY-th frame (0: none)"
    )
    export.add_argument("--no-video", action="store_true", help="skip motion.mp4 and motion.png")
    export.add_argument(
        "--gltf", action="store_true", help="motion.glb: the animated, skinned body, ground and camera (Blender, ...)"
    )
    export.add_argument(
        "--rerun",
        action="store_true",
        help="motion.rrd: a Rerun recording (needs rerun-sdk: pip install 'coin-warp[viz]')",
    )
    export.add_argument(
        "--overlay", action="store_true",
        help="overlay.mp4: the fitted body over the observations' video, beside a world view (needs --observations)",
    )  # fmt: skip
    export.set_defaults(run=run_export)


def run_export(args) -> int:
    """``coin-warp export``: write the outputs its flags ask for."""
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


# What an interrupted fit-dataset should do next (coin_warp.cli prints it on Ctrl-C).
DATASET_RESUME_HINT = (
    "run the same command again with the same --out: finished sequences are skipped and the "
    "interrupted one resumes from its checkpoint"
)
# Files of one fit in its --out folder that a fresh start (--force) replaces.
FIT_OUTPUTS = ("result.npz", "metrics.json", "losses.png", "checkpoint.safetensors", "checkpoint.json")


def _add_fit_options(parser, *, with_method: bool = True) -> None:
    from coin_warp.fit.methods import METHODS

    parser.add_argument(
        "--config",
        metavar="FILE",
        help="a YAML/JSON fit config, or a run's config.json to reproduce it (default: the paper's schedule)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one setting, e.g. --set stages.0.steps=10 --set stages.2.terms.hsr=0 (repeatable)",
    )
    if with_method:
        parser.add_argument(
            "--method",
            choices=sorted(METHODS),
            help="a row of the paper's tables (coin_warp.fit.methods; default: the config's, coin)",
        )
    parser.add_argument("--steps", type=int, help="Adam steps of every stage (default 500 each)")
    parser.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when present, else cpu")
    parser.add_argument(
        "--init-denoise",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="start from the controlled denoiser's sample of the lifted motion (the paper's init; the "
        "default) or, with --no-init-denoise, from the lifted motion itself",
    )
    parser.add_argument(
        "--prior", help="a trained prior's folder (coin-warp train-prior --out); default: the shipped prior"
    )
    parser.add_argument("--seed", type=int, help="the draws of COIN-SDS and the init (default 0)")
    parser.add_argument(
        "--eager-sds",
        action="store_true",
        help="on CUDA, run COIN-SDS's denoising loop eagerly instead of as a CUDA graph (for timing)",
    )


def add_ray_options(parser) -> None:
    """``--ray [ADDRESS]`` and ``--gpus-per-fit``: run the fits on a Ray cluster (coin_warp.run.ray_backend)."""
    parser.add_argument(
        "--ray",
        nargs="?",
        const="",
        metavar="ADDRESS",
        help="fit on a Ray cluster: join ADDRESS (or $RAY_ADDRESS), else start one on this machine "
        '(needs pip install "coin-warp[ray]")',
    )
    parser.add_argument(
        "--gpus-per-fit",
        type=float,
        metavar="N",
        help="with --ray on CUDA: GPUs one fit asks for (default 1; 0.25 lets four fits share a GPU)",
    )


def add_batch_option(parser) -> None:
    """``--batch N``: N sequences fitted at once in one optimisation (coin_warp.fit.batch)."""
    parser.add_argument(
        "--batch", type=int, default=1, metavar="N",
        help="fit N sequences at once in one optimisation (one COIN-SDS pass over all their windows; default 1). "
        "On CUDA each of a batch's steps replays as one CUDA graph, as a fit alone's does",
    )  # fmt: skip


def batch_request(args, address) -> int:
    """The ``--batch`` asked for, checked against ``--ray``."""
    if args.batch < 1:
        raise InputError(f"--batch: expected a number of sequences >= 1, got {args.batch}")
    if address is not None and args.batch > 1:
        raise InputError("--batch: applies to a run on this machine; with --ray each fit is its own task "
                         "(use --gpus-per-fit to share a GPU)")  # fmt: skip
    return args.batch


def ray_request(args):
    """(address, gpus_per_fit) of ``--ray``/``--gpus-per-fit``; address None without ``--ray``.

    Ray's absence is reported here, before any work.
    """
    if args.ray is None:
        if args.gpus_per_fit is not None:
            raise InputError(f"--gpus-per-fit: applies to fits on Ray (--ray), got {args.gpus_per_fit} without it")
        return None, None
    from coin_warp.run.ray_backend import import_ray

    import_ray()
    if args.prior and not os.path.isdir(args.prior):
        raise FileNotFoundError(f"--prior: no folder {args.prior}")
    return args.ray, args.gpus_per_fit


def fit_config(args, method: str | None = None):
    """The FitConfig that --config, --method, --set, --steps, --device, ... ask for.

    In order: the file (or the defaults), the method's preset, --set, the single-purpose flags.
    """
    from dataclasses import replace

    from coin_warp.config import apply_overrides, from_data, read_file, to_data
    from coin_warp.fit.config import FitConfig
    from coin_warp.fit.methods import method_config
    from coin_warp.warp_runtime import resolve_device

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
        changes["device"] = resolve_device(args.device)
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.init_denoise is not None:
        changes["init"] = replace(config.init, denoise=args.init_denoise)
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
    """``coin-warp fit-dataset``: fit every bundle below ROOT; exit 1 when any sequence failed."""
    from coin_warp.run.dataset import failed_rows, fit_dataset, print_summary

    address, gpus_per_fit = ray_request(args)
    batch = batch_request(args, address)
    if address is None:
        config, prior = _config_and_prior(args)
        check_out_folder(args.out)
        rows = fit_dataset(args.root, args.out, config, prior=prior, retry_failed=args.retry_failed, batch=batch)
    else:  # each Ray worker loads the prior itself
        from pathlib import Path

        from coin_warp.run.ray_backend import Run, fit_runs

        config = fit_config(args)
        check_out_folder(args.out)
        (rows,) = fit_runs(
            args.root, [Run(Path(args.out), config)], address=address, prior_path=args.prior,
            gpus_per_fit=gpus_per_fit, retry_failed=args.retry_failed,
        )  # fmt: skip
    print_summary(rows)
    print(f"wrote {os.path.join(args.out, 'summary.json')} and summary.csv")
    failed = failed_rows(rows)
    if failed:
        retry = "" if args.retry_failed else "; --retry-failed fits them again"
        print(f"{len(failed)} of {len(rows)} sequences failed (their errors are in summary.json{retry})")
    return 1 if failed else 0


def check_out_folder(out: str) -> None:
    """Refuse, before any work, an ``--out`` that is a file or a folder that cannot be written.

    A folder that does not exist yet must be creatable: the nearest existing folder above it writable.
    """
    if os.path.exists(out) and not os.path.isdir(out):
        raise InputError(f"--out: expected a folder, {out} is a file")
    existing = out
    while not os.path.exists(existing):
        existing = os.path.dirname(os.path.abspath(existing))
    if not os.access(existing, os.W_OK | os.X_OK):
        raise PermissionError(f"--out: cannot write into {existing}")


def check_input_file(path: str, what: str) -> None:
    """A file to read must be one: a folder is named as a folder, not as missing."""
    if os.path.isdir(path):
        raise IsADirectoryError(f"{what}: {path} is a folder, expected a .npz file")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{what}: file not found: {path}")


def load_bundle(path, what: str, loader):
    """``loader(path)`` (Observations.load, GroundTruth.load), naming a truncated or bit-flipped archive.

    zipfile's and zlib's own errors say neither which file it is nor what is wrong with it.
    """
    import zipfile
    import zlib

    check_input_file(os.fspath(path), what)
    try:
        return loader(path)
    except (zipfile.BadZipFile, zlib.error, EOFError) as err:
        raise InputError(f"{what}: {path} is truncated or corrupt, not a readable .npz archive ({err})") from None


def check_fit_out(out: str, *, resume: bool, force: bool) -> None:
    """``fit --out`` onto an earlier fit needs ``--resume`` (continue it) or ``--force`` (replace it).

    Checked before any work; ``clear_fit_outputs`` does the replacing.
    """
    check_out_folder(out)
    if resume and force:
        raise InputError("--resume and --force: expected one of them (continue the earlier fit, or replace it)")
    earlier = [name for name in ("result.npz", "checkpoint.safetensors") if os.path.isfile(os.path.join(out, name))]
    if earlier and not (resume or force):
        what = "a result" if "result.npz" in earlier else "an interrupted fit's checkpoint"
        raise InputError(f"--out: {out} already holds {what} ({', '.join(earlier)}); "
                         "pass --resume to continue that fit or --force to replace it")  # fmt: skip


def clear_fit_outputs(out: str) -> None:
    """Remove an earlier fit's files from ``out`` (``--force``).

    The folder then never mixes them with the new run's: an old checkpoint would otherwise be
    resumed by a later ``--resume``.
    """
    for name in FIT_OUTPUTS:
        path = os.path.join(out, name)
        if os.path.isfile(path):
            os.remove(path)


def fit_and_write(
    obs, out_dir, config, *, prior=None, body=None, resume=False, truth=None, progress=True, observations_path=None,
    prior_path=None, callback=None,
):  # fmt: skip
    """Fit ``obs`` into ``out_dir``; returns (result, metrics or None).

    Writes result.npz, losses.png (and the fitter's checkpoints) and, given a synthetic
    sequence's ground truth, metrics.json. The ground truth is checked against the
    observations before any step is taken. ``callback``: the fitter's per-step callback.
    """
    from coin_warp.fit.fitter import fit

    out_dir = os.fspath(out_dir)
    check_truth(truth, obs)
    result = fit(
        obs, config, out_dir=out_dir, resume=resume, prior=prior, body=body, progress=progress,
        observations_path=observations_path, prior_path=prior_path, callback=callback,
    )  # fmt: skip
    return result, write_fit_outputs(result, out_dir, truth)


def check_truth(truth, obs) -> None:
    """A ground truth (or None) must describe the observations' frames."""
    if truth is not None and truth.joints.shape[0] != obs.num_frames:
        raise InputError(f"--truth: {truth.joints.shape[0]} frames, the observations have {obs.num_frames}")


def write_fit_outputs(result, out_dir, truth=None):
    """Write a finished fit's result.npz, losses.png and (given the ground truth) metrics.json.

    Returns the metrics, None without a ground truth.
    """
    from coin_warp.eval import evaluate

    out_dir = os.fspath(out_dir)
    # An earlier fit's metrics describe its result, not this one: gone before the new result lands.
    metrics_path = os.path.join(out_dir, "metrics.json")
    if os.path.isfile(metrics_path):
        os.remove(metrics_path)
    result.save(os.path.join(out_dir, "result.npz"))
    plot_losses(result.history, os.path.join(out_dir, "losses.png"))
    if truth is None:
        return None
    metrics = {"init": evaluate(result.init, truth), "result": evaluate(result, truth)}  # coin_warp.eval's keys
    strict = {part: {k: (None if math.isnan(v) else v) for k, v in values.items()} for part, values in metrics.items()}
    with atomic_path(metrics_path) as tmp, open(tmp, "w") as f:
        json.dump(strict, f, indent=1, allow_nan=False)  # an undefined metric (NaN) is null
    return metrics


def run(args) -> int:
    """``coin-warp fit``: one bundle, with metrics when a ground truth is given."""
    from coin_warp.data.observations import Observations

    config, prior = _config_and_prior(args)
    check_fit_out(args.out, resume=args.resume, force=args.force)
    truth = None
    if args.truth:
        from coin_warp.data.synth.simulate import GroundTruth

        truth = load_bundle(args.truth, "--truth", GroundTruth.load)
    obs = load_bundle(args.observations, "observations", Observations.load)
    if args.force:
        clear_fit_outputs(args.out)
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
    ax.set(
        yscale="log", xlabel="step (all stages)", ylabel="weighted loss", title="fit losses (dashed: stage boundaries)"
    )
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
