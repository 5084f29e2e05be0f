r"""Throughput of ``coin-warp fit-dataset``: one local process vs Ray on the same cores.

Writes the tiny benchmark set (8 sequences of 60 frames; or takes ``--data``), then runs
``coin-warp fit-dataset`` over it twice with the same settings, each into its own folder:

- local: one process, as fit-dataset runs by default: one fit at a time, torch's threads over
  all the cores it is given;
- ray: ``--ray`` on a local Ray instance with ``--cpus`` CPUs: as many one-CPU workers, each
  fitting one sequence at a time on one thread (Ray sets ``OMP_NUM_THREADS`` to a worker's CPUs).

That is the "same cores" comparison, each path as it runs by default. With ``--cpus`` equal to
the machine's core count the Ray run is the plain command (``fit-dataset --ray`` starts an
instance with ``os.cpu_count()`` CPUs); with fewer, the Ray instance is started with
``ray.init(num_cpus=K)`` in the command's process, which fit-dataset then uses, and the local run
gets ``OMP_NUM_THREADS=K``.

    python scripts/ray_throughput.py --steps 10 --cpus 2 --out docs/bench/ray-throughput-cpu.json

On a GPU machine, ``--device cuda --gpus-per-fit 0.25`` compares the local run (one fit at a
time on the GPU) with Ray keeping four fits a GPU going, on all the machine's cores:

    python scripts/ray_throughput.py --data BENCH --steps 30 --device cuda --gpus-per-fit 0.25 --out ray-cuda.json

Each run is timed end to end (the command's wall time, Python start, model loading and, for
Ray, the instance's start and stop included); the JSON also holds the summed per-sequence fit
seconds of summary.json and the time until the first sequence's result was written. Both
summaries must list the same sequences, all fitted, with metrics that agree up to float noise.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

METRICS = ("w_mpjpe_mm", "wa_mpjpe_mm")  # compared between the two runs
# fit-dataset in a process that first starts Ray with K CPUs: the command finds Ray connected
# and uses that instance (coin_warp.run.ray_backend._connected), which ends with the process.
_RAY_WITH_CPUS = (
    "import sys, ray; ray.init(num_cpus=int(sys.argv[1]), num_gpus=0, include_dashboard=False); "
    "from coin_warp.cli import main; sys.exit(main(sys.argv[2:]))"
)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", help="a dataset folder to fit (default: write the tiny benchmark set)")
    parser.add_argument("--only", nargs="+", metavar="PREFIX", help="write only these tiny sequences (name prefixes)")
    parser.add_argument("--work", help="folder for the data and the two runs' outputs (default: a temporary one)")
    parser.add_argument("--steps", type=int, default=10, help="Adam steps of every stage (default 10)")
    parser.add_argument("--cpus", type=int, default=os.cpu_count(), help="cores of both runs (default: all)")
    parser.add_argument("--device", default="cpu", help="the fits' device: cpu (default) or cuda")
    parser.add_argument("--gpus-per-fit", type=float, help="with --device cuda: a Ray fit's GPUs (0.25: four a GPU)")
    parser.add_argument("--rounds", type=int, default=1, help="runs of each path, alternating which goes first")
    parser.add_argument("--prior", help="a trained prior's folder (default: the shipped prior)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a fit setting, both runs")
    parser.add_argument("--out", required=True, help="the JSON of the figures")
    args = parser.parse_args(argv)
    from coin_warp.validate import InputError

    if not 1 <= args.cpus <= os.cpu_count():
        raise InputError(f"--cpus: expected 1 to {os.cpu_count()} (this machine's cores), got {args.cpus}")
    if args.rounds < 1:
        raise InputError(f"--rounds: expected >= 1, got {args.rounds}")
    if args.steps < 1:
        raise InputError(f"--steps: expected >= 1, got {args.steps}")
    if args.device not in ("cpu", "cuda"):
        raise InputError(f"--device: expected cpu or cuda, got {args.device!r}")
    if args.gpus_per_fit is not None and args.device != "cuda":
        raise InputError("--gpus-per-fit: only with --device cuda (a CPU fit asks for one CPU)")
    if args.device == "cuda" and args.cpus != os.cpu_count():
        raise InputError("--cpus: with --device cuda both runs use the whole machine (leave --cpus out)")
    return args


def machine() -> dict:
    """The CPU model and core count, the Ray and torch versions, torch's default thread count, the GPU."""
    import ray
    import torch

    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model, "cores": os.cpu_count(), "python": platform.python_version(), "ray": ray.__version__,
        "torch": torch.__version__, "torch_threads_default": torch.get_num_threads(),
        "gpu": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }  # fmt: skip


def parallel_fits(args) -> int:
    """How many fits the Ray run keeps going at once (``ray_backend.fit_slots`` of its instance)."""
    import torch

    from coin_warp.run.ray_backend import fit_resources, fit_slots

    gpus = torch.cuda.device_count() if args.device == "cuda" else 0
    return fit_slots({"CPU": args.cpus, "GPU": gpus}, fit_resources(args.device, args.gpus_per_fit))


def ray_setup(args) -> str:
    """The Ray run's setup, in words."""
    if args.device == "cpu":
        return (
            f"local Ray instance with {args.cpus} CPUs: {args.cpus} one-CPU workers, one fit each at a "
            "time, one torch thread each (Ray sets OMP_NUM_THREADS to the worker's CPUs)"
        )
    return (
        f"local Ray instance with all {os.cpu_count()} CPUs and the GPUs: workers of one CPU and "
        f"{args.gpus_per_fit or 1} GPU, {parallel_fits(args)} fits at once"
    )


def fit_command(data: Path, out: Path, args, *, ray: bool) -> tuple[list[str], dict]:
    """The fit-dataset command line of one run and its environment."""
    options = ["fit-dataset", str(data), "--out", str(out), "--steps", str(args.steps), "--device", args.device]
    if args.prior:
        options += ["--prior", str(args.prior)]
    for item in args.set:
        options += ["--set", item]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    env.pop("RAY_ADDRESS", None)  # always a local instance
    all_cores = args.cpus == os.cpu_count()
    if not ray:
        if not all_cores:
            env.update(OMP_NUM_THREADS=str(args.cpus), MKL_NUM_THREADS=str(args.cpus))
        return [sys.executable, "-m", "coin_warp.cli", *options], env
    if args.gpus_per_fit is not None:
        options += ["--gpus-per-fit", str(args.gpus_per_fit)]
    if all_cores:
        return [sys.executable, "-m", "coin_warp.cli", *options, "--ray"], env
    return [sys.executable, "-c", _RAY_WITH_CPUS, str(args.cpus), *options, "--ray"], env


def timed_run(command: list[str], env: dict, out: Path, log: Path) -> dict:
    """Run one fit-dataset command; its wall time, its rows and when its first result appeared."""
    start_wall = time.time()
    start = time.perf_counter()
    with open(log, "w") as f:
        done = subprocess.run(command, env=env, stdout=f, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command[:4])} ... exited {done.returncode}; see {log}")
    rows = json.loads((out / "summary.json").read_text())
    results = [p.stat().st_mtime for p in out.glob("*/result.npz")]
    fit_seconds = [r["seconds"] for r in rows if "seconds" in r]
    return {
        "wall_s": round(wall, 2),
        "fit_seconds_sum": round(sum(fit_seconds), 2),
        "fit_seconds_max": round(max(fit_seconds), 2) if fit_seconds else None,
        "first_result_s": round(min(results) - start_wall, 2) if results else None,
        "sequences_per_hour": round(3600 * len(rows) / wall, 1),
        "rows": rows,
    }


def compare(local: list[dict], ray: list[dict]) -> dict:
    """Same sequences, all fitted, in both; the largest difference of each metric between them."""
    names_local, names_ray = [r["sequence"] for r in local], [r["sequence"] for r in ray]
    by_name = {r["sequence"]: r for r in ray}
    differences = {}
    for metric in METRICS:
        gaps = [
            abs(r[metric] - by_name[r["sequence"]][metric])
            for r in local
            if r["sequence"] in by_name and r.get(metric) is not None and by_name[r["sequence"]].get(metric) is not None
        ]
        differences[f"max_abs_diff_{metric}"] = max(gaps) if gaps else None
    return {
        "same_sequences": names_local == names_ray,
        "all_fitted": all(r["status"] == "fitted" for r in local + ray),
        **differences,
    }


def _max_known(values):
    """The largest of the values that are not None (None when none is)."""
    return max((v for v in values if v is not None), default=None)


def measure(args) -> dict:
    """Both runs over the data; the report (see the module doc)."""
    with tempfile.TemporaryDirectory(prefix="ray-throughput-") as scratch:
        work = Path(args.work or scratch)
        work.mkdir(parents=True, exist_ok=True)
        data = Path(args.data) if args.data else work / "data"
        if not args.data:
            from coin_warp.data.synth.benchmark import write_benchmark

            write_benchmark(data, "tiny", pictures=False, only=args.only)
        runs = {"local": [], "ray": []}
        for round_ in range(args.rounds):
            # alternate which goes first, so that neither always meets a cold file cache or the same neighbours
            order = (("local", False), ("ray", True)) if round_ % 2 == 0 else (("ray", True), ("local", False))
            for name, on_ray in order:
                out = work / (name if args.rounds == 1 else f"{name}-{round_}")
                if out.exists() and any(out.iterdir()):
                    from coin_warp.validate import InputError

                    raise InputError(f"--work: {out} is not empty (expected a fresh folder: a rerun would skip fits)")
                command, env = fit_command(data, out, args, ray=on_ray)
                runs[name].append(timed_run(command, env, out, out.with_suffix(".log")))
        # the headline: each path's fastest round (the one least slowed by other work on the machine)
        local, ray = (min(runs[name], key=lambda r: r["wall_s"]) for name in ("local", "ray"))
        agreement = [compare(a["rows"], b["rows"]) for a in runs["local"] for b in runs["ray"]]
        report = {
            "what": f"coin-warp fit-dataset on {args.device}: one local process vs --ray",
            "machine": machine(),
            "setup": {
                "steps_per_stage": args.steps,
                "device": args.device,
                "gpus_per_fit": args.gpus_per_fit,
                "cpus": args.cpus,
                "sequences": len(local["rows"]),
                "frames": sorted({r.get("frames") for r in local["rows"]} - {None}),
                "data": str(args.data) if args.data else "write_benchmark('tiny', pictures=False)",
                "prior": str(args.prior) if args.prior else "shipped",
                "set": args.set,
                "local": f"one process, one fit at a time, torch threads: "
                f"{'default (all cores)' if args.cpus == os.cpu_count() else args.cpus}",
                "ray": ray_setup(args),
            },  # fmt: skip
            "headline": "each path's fastest of its rounds",
            "local": {k: v for k, v in local.items() if k != "rows"},
            "ray": {k: v for k, v in ray.items() if k != "rows"},
            "rounds": {name: [{k: v for k, v in r.items() if k != "rows"} for r in runs[name]] for name in runs},
            "ray_over_local_throughput": round(ray["sequences_per_hour"] / local["sequences_per_hour"], 3),
            "ray_wall_minus_ideal_s": round(ray["wall_s"] - ray["fit_seconds_sum"] / parallel_fits(args), 2),
            "agreement": {
                "same_sequences": all(a["same_sequences"] for a in agreement),
                "all_fitted": all(a["all_fitted"] for a in agreement),
                **{f"max_abs_diff_{m}": _max_known(a[f"max_abs_diff_{m}"] for a in agreement) for m in METRICS},
            },
        }
    return report


def print_table(report: dict) -> None:
    keys = ("wall_s", "sequences_per_hour", "fit_seconds_sum", "fit_seconds_max", "first_result_s")
    print(f"{'run':<10}" + "".join(f"{k:>20}" for k in keys))
    for run in ("local", "ray"):
        for i, figures in enumerate(report["rounds"][run]):
            print(f"{f'{run} {i}':<10}" + "".join(f"{figures[k] if figures[k] is not None else '-':>20}" for k in keys))
    agreement = report["agreement"]
    print(
        f"{report['headline']}: ray / local throughput: {report['ray_over_local_throughput']}; "
        f"ray wall - summed fit s / cpus: "
        f"{report['ray_wall_minus_ideal_s']} s; same sequences: {agreement['same_sequences']}, all fitted: "
        f"{agreement['all_fitted']}; max |diff| W-MPJPE {agreement['max_abs_diff_w_mpjpe_mm']}, "
        f"WA-MPJPE {agreement['max_abs_diff_wa_mpjpe_mm']} mm"
    )


def main(argv=None) -> int:
    args = parse_args(argv)
    report = measure(args)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    print_table(report)
    print(f"wrote {out}")
    ok = report["agreement"]["same_sequences"] and report["agreement"]["all_fitted"]
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
