r"""Throughput of ``coin-warp fit-dataset --batch N`` against one sequence at a time, in one process.

Writes the tiny benchmark set (8 sequences of 60 frames) or takes ``--data`` (e.g. the 24-sequence
benchmark of ``scripts/make_benchmark.py``), loads the body and prior once, fits one sequence for
a few steps untimed (kernel compilation, cuDNN/cuBLAS choices, CUDA-graph captures of both batch
sizes' first shapes), then times ``fit_dataset`` over all of them with ``batch=1`` and with
``batch=N``, alternating which goes first over ``--rounds``. Reports sequences per hour of each,
the ratio, and the largest metric difference between the two runs (they fit the same sequences
with the same seed: only float rounding of the batched denoiser separates them).

    python scripts/batch_throughput.py --steps 20 --batch 8 --device cpu --out docs/bench/batch-throughput-cpu.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

METRICS = ("w_mpjpe_mm", "wa_mpjpe_mm", "pa_mpjpe_mm", "scale_error_percent")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", help="a dataset folder (default: write the tiny benchmark set)")
    parser.add_argument("--steps", type=int, default=20, help="Adam steps of every stage (default 20)")
    parser.add_argument("--batch", type=int, default=8, help="sequences fitted at once in the batched run (default 8)")
    parser.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    parser.add_argument("--rounds", type=int, default=1, help="runs of each, alternating which goes first")
    parser.add_argument("--prior", help="a trained prior's folder (default: the shipped prior)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a fit setting, both runs")
    parser.add_argument("--work", help="folder for the data and the runs (default: a temporary one)")
    parser.add_argument("--out", required=True, help="the JSON of the figures")
    args = parser.parse_args(argv)
    from coin_warp.validate import InputError

    for name in ("steps", "batch", "rounds"):
        if getattr(args, name) < 1:
            raise InputError(f"--{name}: expected >= 1, got {getattr(args, name)}")
    return args


def fit_settings(config, settings: list[str]):
    """``config`` with the ``--set KEY=VALUE`` changes, as ``coin-warp fit --set`` makes them."""
    from coin_warp.config import apply_overrides, from_data, to_data
    from coin_warp.fit.config import FitConfig

    return from_data(FitConfig, apply_overrides(to_data(config), settings), "config")


def timed(data: Path, out: Path, config, prior, body, batch: int) -> dict:
    """One fit_dataset run over ``data``: its wall time, sequences per hour and rows."""
    import torch

    from coin_warp.run.dataset import fit_dataset

    if out.exists() and any(out.iterdir()):
        from coin_warp.validate import InputError

        raise InputError(f"--work: {out} is not empty (expected a fresh folder: a rerun would skip fits)")
    start = time.perf_counter()
    rows = fit_dataset(data, out, config, prior=prior, body=body, progress=False, batch=batch)
    if config.device.startswith("cuda"):
        torch.cuda.synchronize()
    wall = time.perf_counter() - start
    peak = torch.cuda.max_memory_allocated() / 2**20 if config.device.startswith("cuda") else None
    return {"batch": batch, "wall_s": round(wall, 2), "sequences_per_hour": round(3600 * len(rows) / wall, 1),
            "peak_gpu_mib": None if peak is None else round(peak, 1), "rows": rows}  # fmt: skip


def largest_differences(a: list[dict], b: list[dict]) -> dict:
    """Per metric, the largest |difference| between the two runs' rows of the same sequence."""
    other = {r["sequence"]: r for r in b}
    out = {}
    for metric in METRICS:
        gaps = [abs(r[metric] - other[r["sequence"]][metric]) for r in a
                if r.get(metric) is not None and other.get(r["sequence"], {}).get(metric) is not None]  # fmt: skip
        out[metric] = max(gaps) if gaps else None
    return out


def measure(args) -> dict:
    import torch

    from coin_warp.bench.common import device_name
    from coin_warp.body import load_body_model
    from coin_warp.fit.config import FitConfig
    from coin_warp.prior import load_default_prior
    from coin_warp.run.dataset import find_sequences, fit_dataset
    from coin_warp.warp_runtime import resolve_device

    device = resolve_device(args.device)
    config = fit_settings(FitConfig(device=device), args.set).with_steps(args.steps)
    body = load_body_model(device=device)
    if args.prior:
        from coin_warp.prior import load_prior

        prior = load_prior(args.prior, device=device)
    else:
        prior = load_default_prior(device=device)
    with tempfile.TemporaryDirectory(prefix="batch-throughput-") as scratch:
        work = Path(args.work or scratch)
        work.mkdir(parents=True, exist_ok=True)
        data = Path(args.data) if args.data else work / "data"
        if not args.data:
            from coin_warp.data.synth.benchmark import write_benchmark

            write_benchmark(data, "tiny", pictures=False)
        sequences = find_sequences(data)
        # warm-up, untimed: one sequence alone and a batch of two, a few steps
        warm = work / "warmup-data"
        for k, path in enumerate(sequences[:2]):
            (warm / str(k)).mkdir(parents=True, exist_ok=True)
            for f in path.parent.iterdir():
                target = warm / str(k) / f.name
                if not target.exists():
                    target.symlink_to(f.resolve())
        few = config.with_steps(2)
        fit_dataset(warm, work / "warmup-1", few, prior=prior, body=body, progress=False, batch=1)
        fit_dataset(warm, work / "warmup-2", few, prior=prior, body=body, progress=False, batch=2)
        runs = {1: [], args.batch: []}
        for round_ in range(args.rounds):
            order = (1, args.batch) if round_ % 2 == 0 else (args.batch, 1)
            for batch in order:
                if device.startswith("cuda"):
                    torch.cuda.reset_peak_memory_stats()
                runs[batch].append(timed(data, work / f"batch{batch}-{round_}", config, prior, body, batch))
        one, many = (min(runs[b], key=lambda r: r["wall_s"]) for b in (1, args.batch))
        return {
            "what": "coin-warp fit-dataset: --batch N (one optimisation, one COIN-SDS pass a step) vs one at a time",
            "device": device_name(device),  # coin_warp.bench.common's
            "torch": torch.__version__,
            "setup": {"sequences": len(sequences), "frames": sorted({r.get("frames") for r in one["rows"]} - {None}),
                      "steps_per_stage": args.steps, "batch": args.batch, "rounds": args.rounds,
                      "data": str(args.data) if args.data else "write_benchmark('tiny', pictures=False)",
                      "prior": str(args.prior) if args.prior else "shipped", "set": args.set,
                      "warmup": "2 steps a stage, one sequence alone and two batched, untimed"},
            "headline": "each run's fastest of its rounds",
            "one_at_a_time": {k: v for k, v in one.items() if k != "rows"},
            "batched": {k: v for k, v in many.items() if k != "rows"},
            "batched_over_one_at_a_time_throughput": round(many["sequences_per_hour"] / one["sequences_per_hour"], 3),
            "all_fitted": all(r["status"] == "fitted" for r in one["rows"] + many["rows"]),
            "max_abs_metric_difference": largest_differences(one["rows"], many["rows"]),
            "rounds": {str(b): [{k: v for k, v in r.items() if k != "rows"} for r in runs[b]] for b in runs},
            "rows": {"one_at_a_time": one["rows"], "batched": many["rows"]},
        }  # fmt: skip


def main(argv=None) -> int:
    args = parse_args(argv)
    report = measure(args)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(report, indent=1))
    a, b = report["one_at_a_time"], report["batched"]
    print(f"{report['device']}; {report['setup']['sequences']} sequences, {args.steps} steps a stage")
    print(f"{'run':<16}{'wall [s]':>10}{'seq/hour':>10}")
    print(f"{'one at a time':<16}{a['wall_s']:>10.1f}{a['sequences_per_hour']:>10.1f}")
    print(f"{'batch ' + str(args.batch):<16}{b['wall_s']:>10.1f}{b['sequences_per_hour']:>10.1f}")
    print(f"throughput ratio {report['batched_over_one_at_a_time_throughput']}; largest metric differences "
          f"{report['max_abs_metric_difference']}; wrote {args.out}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
