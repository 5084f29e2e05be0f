"""``coin-warp bench fit``: the whole fit of synthetic videos, timed end to end, fast against eager.

For each length T (``--frames``, default 160, 1,000 and 10,000 frames), a synthetic walk
(``coin_warp.data.synth``, seed ``--seed``, a tracking camera, ``--points`` scene points) is
fitted with the paper's schedule (3 stages of ``--steps`` Adam steps, default 500; every term;
COIN-SDS with 10 controlled DDIM steps), and then, in the same process, on the same sequence
and seed, by today's eager fitter (``eager_config``): the losses copied to the host after every
step and COIN-SDS's loop run eagerly. Each figure of the fast fit comes with its ratio to the
eager one (fast / eager), and both fits' metrics against the ground truth stand side by side.

What is timed (``TIMING_METHOD``; ``coin_warp.bench.fit_timing`` has the clock):

- ``fit_s``: ``fitter.fit`` end to end (checkpoints into a temporary folder, as a real fit writes
  them), synchronised. The body and the prior are loaded once per device (``load_s``).
- start-up, apart from the steps: ``setup_s`` (all before the first step: windows, the lifted
  init and initial scale, the objective) and ``warmup_s`` (each stage's first step beyond its
  median step: lazy kernel loads, cuDNN/cuBLAS choices, CUDA-graph capture). ``steps_s`` is the rest.
- per stage: wall time, median, mean and first step time; a step runs from its start to the
  next step's start, so it includes the host copy of the losses after it.
- the breakdown of a step into the phases the fitter marks (``coin_warp.phases``): the median
  over a block of ``--breakdown-steps`` steps in the middle of each stage; "host" is the rest.
  On CUDA from CUDA events (the device's timeline), with the host's wall time of each phase beside it.
- peak memory: the GPU allocator's peak (allocated and reserved) on CUDA, the process's peak
  resident set on the CPU, reset before each fit.

- arithmetic: COIN-SDS's denoiser passes a step counted in FLOPs from the model's shape
  (``coin_warp.prior.flops``), divided by the stage-3 step's ``coin_sds`` phase, beside the
  rate of one large float32 matrix product on the same device (``matmul_gflops``): where the two
  are close, the denoiser is compute-bound and only less arithmetic makes it faster.

Before the two fits of a length, a short fit of the same sequence (``WARMUP_STEPS`` steps a
stage, ``warmup_fit_s``) loads the kernels and makes the per-shape choices of the libraries
below (oneDNN, cuDNN, cuBLAS, the allocator's pools) once, so that the first of the two timed
fits does not pay for them alone; each timed fit still captures its own CUDA graphs.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import statistics
import tempfile
import time
from dataclasses import replace

import torch

from coin_warp.bench.common import device_name, median_time
from coin_warp.bench.fit_timing import StepTimer, peak_memory_mb, reset_peak_memory
from coin_warp.fit.config import FitConfig
from coin_warp.phases import STEP_PHASES, listening
from coin_warp.validate import InputError

DEFAULT_FRAMES = (160, 1000, 10000)
QUICK_FRAMES = (40,)
PAPER_STEPS = 500  # Adam steps per stage in the paper (appendix C)
QUICK_STEPS = 3
WARMUP_STEPS = 2  # steps a stage of the untimed fit before each length's two timed ones
TIMING_METHOD = (
    "one fit per configuration and length, timed end to end with time.perf_counter (CUDA synchronised "
    "at the end); a step runs from its start to the next step's start (the host copy of the losses "
    "included); start-up = all before the first step + each stage's first step beyond its median; "
    "phases: CUDA events on CUDA (device timeline), wall time on the CPU, median over a block of "
    "sampled steps in the middle of each stage; 'host' = the step's time outside the named phases"
)
# The metrics shown on screen (all of coin_warp.eval.evaluate's are in the JSON).
SHOWN_METRICS = (
    ("wa_mpjpe_mm", "WA-MPJPE [mm]"),
    ("w_mpjpe_mm", "W-MPJPE [mm]"),
    ("pa_mpjpe_mm", "PA-MPJPE [mm]"),
    ("scale_error_percent", "scale error [%]"),
    ("camera_ate_mm", "camera ATE [mm]"),
)


def fast_config(steps: int, device: str, seed: int = 0, overrides: list[str] | tuple = ()) -> FitConfig:
    """The fit as ``coin-warp fit`` runs it: the paper's three stages of ``steps`` steps, every term.

    ``overrides``: ``KEY=VALUE`` settings applied on top (``coin_warp.config.apply_overrides``).
    """
    config = FitConfig.paper(steps=(steps,) * 3, device=device, seed=seed)
    if overrides:
        from coin_warp.config import apply_overrides, from_data, to_data

        config = from_data(FitConfig, apply_overrides(to_data(config), list(overrides)), "config")
    config.check()
    return config


def eager_config(config: FitConfig) -> FitConfig:
    """Today's eager fitter on the same schedule: the losses reach the host after every step, COIN-SDS runs eagerly.

    Every switch that makes the fit fast is turned off here, so the eager run is the fitter before them.
    """
    return replace(config, sync_every=1, compile="eager", sds=replace(config.sds, cuda_graphs=False, bf16=False))


def synthetic_sequence(frames: int, *, seed: int = 0, points: int = 5000, body=None):
    """(Observations, GroundTruth) of the benchmark's walk: ``frames`` frames, a tracking camera."""
    from coin_warp.data.synth.world import SequenceSpec, synthesize

    return synthesize(SequenceSpec(seed=seed, num_frames=frames, num_points=points), body=body)


MATMUL_SIZE = 2048


def matmul_gflops(device: str, size: int = MATMUL_SIZE, repeats: int = 5) -> float:
    """The device's float32 rate [GFLOP/s] on one (size x size) @ (size x size) product (median of ``repeats``)."""
    a = torch.randn(size, size, device=device)
    b = torch.randn(size, size, device=device)
    return 2 * size**3 / median_time(lambda: a @ b, device, warmup=1, repeats=repeats) / 1e9


def sds_gflop_per_step(config: FitConfig, prior, windows: int) -> float:
    """COIN-SDS's denoiser arithmetic [GFLOP] in one step of the fit's windows (0 without the term)."""
    from coin_warp.prior.flops import prior_pass_flops

    if not config.uses("coin_sds"):
        return 0.0
    if config.sds.variant == "vanilla":  # Eq. 3: one unconditioned denoiser call
        return prior_pass_flops(prior, windows, controlled=False) / 1e9
    return config.sds.ddim_steps * prior_pass_flops(prior, windows, controlled=config.sds.use_control) / 1e9


def arithmetic(gflop: float, run: dict | None, matmul: float) -> dict | None:
    """The achieved rate of COIN-SDS's denoiser in a measured run's last stage, beside the matmul rate."""
    if run is None:
        return None
    sds_ms = run["stages"][-1].get("breakdown_ms", {}).get("coin_sds")
    rate = gflop / (sds_ms / 1e3) if gflop and sds_ms else None
    return {"coin_sds_gflop_per_step": gflop, "coin_sds_gflops": rate, "matmul_gflops": matmul,
            "share_of_matmul_rate": rate / matmul if rate else None}  # fmt: skip


def _finite(values: dict) -> dict:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in values.items()}


def measure_fit(obs, truth, config: FitConfig, body, prior, *, breakdown_steps: int = 20) -> dict:
    """Fit ``obs`` with ``config`` and return its figures (times, breakdown, memory, metrics)."""
    from coin_warp.eval import evaluate
    from coin_warp.fit.fitter import fit

    device = config.device
    cuda = device.startswith("cuda")
    timer = StepTimer(device, [s.steps for s in config.stages], breakdown_steps)
    reset_peak_memory(device)
    with tempfile.TemporaryDirectory(prefix="coin-warp-bench-fit-") as work:
        if cuda:
            torch.cuda.synchronize()
        start = time.perf_counter()
        with listening(timer):
            result = fit(obs, config, out_dir=work, progress=False, prior=prior, body=body)
        if cuda:
            torch.cuda.synchronize()
        fit_s = time.perf_counter() - start
    memory = peak_memory_mb(device)
    stages = [{"name": s.name, **timing.summary()} for s, timing in zip(config.stages, timer.stages, strict=True)]
    setup_s = (timer.first_step_wall - start) if timer.first_step_wall is not None else fit_s
    warmup_s = sum(
        max(0.0, s["first_step_ms"] - s["median_step_ms"]) / 1e3 for s in stages if s["steps"] > 1
    )  # a one-step stage has no steady step to compare its first with
    steady = [ms for timing in timer.stages for ms in timing.step_ms[1:]]
    last = [r for stage in result.history.values() for r in stage][-1:] or [{"total": float("nan")}]
    return {
        "fit_s": fit_s,
        "setup_s": setup_s,
        "warmup_s": warmup_s,
        "startup_s": setup_s + warmup_s,
        "steps_s": fit_s - setup_s - warmup_s,
        "median_step_ms": statistics.median(steady) if steady else None,
        "stages": stages,
        "peak_memory_mb": memory,
        "metrics": {"init": _finite(evaluate(result.init, truth)), "result": _finite(evaluate(result, truth))},
        "scale": result.scale,
        "final_loss": last[0]["total"],
        "config": {
            "sync_every": config.sync_every, "sds.cuda_graphs": config.sds.cuda_graphs, "step": config.step_mode,
            "sds.bf16": config.sds_bf16,
        },  # fmt: skip
    }


# Counts, not measurements: left out of the ratios.
_NOT_FIGURES = ("config", "steps", "sampled_steps")


def flatten(figures: dict, prefix: str = "") -> dict[str, float]:
    """Every numeric figure of a run as ``{"a.b.c": value}`` (stages by name; counts and the config left out)."""
    out: dict[str, float] = {}
    for key, value in figures.items():
        if key in _NOT_FIGURES:
            continue
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        elif isinstance(value, list):
            for item in value:
                if isinstance(item, dict) and "name" in item:
                    out.update(flatten({k: v for k, v in item.items() if k != "name"}, f"{name}.{item['name']}."))
        elif isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            out[name] = float(value)
    return out


def ratios(fast: dict, eager: dict) -> dict[str, float | None]:
    """The ratio fast / eager of every numeric figure both runs have (None where the eager one is 0)."""
    a, b = flatten(fast), flatten(eager)
    return {k: (a[k] / b[k] if b[k] != 0 else None) for k in a if k in b}


# -- the table on screen ------------------------------------------------------------------------
def _fmt(value, digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, float) and not math.isfinite(value):
        return "nan"
    return f"{value:.{digits}f}"


def table_rows(fast: dict, eager: dict | None) -> list[tuple[str, str, str, str]]:
    """(label, fast, eager, fast/eager) rows of one length's table."""
    rows = []

    def add(label, get, digits=2):
        f = get(fast)
        e = get(eager) if eager is not None else None
        ratio = f / e if isinstance(f, (int, float)) and isinstance(e, (int, float)) and e else None
        rows.append((label, _fmt(f, digits), _fmt(e, digits), _fmt(ratio, 3)))

    add("fit, end to end [s]", lambda r: r["fit_s"])
    add("  start-up: before the first step [s]", lambda r: r["setup_s"])
    add("  start-up: first steps' excess [s]", lambda r: r["warmup_s"])
    add("  steps [s]", lambda r: r["steps_s"])
    add("median step, all stages [ms]", lambda r: r["median_step_ms"])
    for i, stage in enumerate(fast["stages"]):
        name = stage["name"]
        add(f"{name}: wall [s] ({stage['steps']} steps)", lambda r, i=i: r["stages"][i]["wall_s"])
        add(f"{name}: median step [ms]", lambda r, i=i: r["stages"][i]["median_step_ms"])
        add(f"{name}: first step [ms]", lambda r, i=i: r["stages"][i]["first_step_ms"])
    last = fast["stages"][-1]
    kinds = [("breakdown_ms", "")]
    if "host_breakdown_ms" in last and last.get("host_breakdown_ms") != last.get("breakdown_ms"):
        kinds.append(("host_breakdown_ms", ", host clock"))
    for key, note in kinds:
        for phase in (*STEP_PHASES, "host", "step"):
            if phase in last.get(key, {}):
                label = f"{last['name']} step{note}: {phase} [ms]"
                add(label, lambda r, key=key, phase=phase: r["stages"][-1].get(key, {}).get(phase), 3)
    for kind in fast["peak_memory_mb"]:
        add(f"peak memory, {kind.replace('_', ' ')} [MiB]", lambda r, kind=kind: r["peak_memory_mb"].get(kind), 0)
    for key, label in SHOWN_METRICS:
        init = fast["metrics"]["init"].get(key)
        add(f"{label} (init {_fmt(init, 1)})", lambda r, key=key: r["metrics"]["result"].get(key), 1)
    return rows


def print_table(title: str, fast: dict, eager: dict | None) -> None:
    """One length's figures, fast beside eager, aligned."""
    rows = table_rows(fast, eager)
    width = max(len(r[0]) for r in rows)
    print(f"\n{title}")
    print(f"{'figure':<{width}}  {'fast':>10}  {'eager':>10}  {'fast/eager':>10}")
    for label, f, e, ratio in rows:
        print(f"{label:<{width}}  {f:>10}  {e:>10}  {ratio:>10}")


# -- the command --------------------------------------------------------------------------------
def _devices(args) -> list[str]:
    from coin_warp.bench.common import wanted_devices
    from coin_warp.warp_runtime import resolve_device

    if args.device:
        return wanted_devices(args)
    return [resolve_device(None)]  # CUDA when present, else the CPU (a 10,000-frame CPU fit is not a default)


def _check(args, frames: list[int], steps: int) -> None:
    from coin_warp.fit.fitter import MIN_FRAMES

    bad = [f for f in frames if f < MIN_FRAMES]
    if bad:
        raise InputError(f"--frames: expected at least {MIN_FRAMES} frames, got {bad[0]}")
    if steps < 1:
        raise InputError(f"--steps: expected at least 1 step a stage, got {steps}")
    if args.eager_max_frames < 0:
        raise InputError(f"--eager-max-frames: expected >= 0, got {args.eager_max_frames}")
    if args.breakdown_steps < 0:
        raise InputError(f"--breakdown-steps: expected >= 0, got {args.breakdown_steps}")
    if args.points < 0:
        raise InputError(f"--points: expected >= 0 scene points, got {args.points}")


def _versions() -> dict:
    import warp

    import coin_warp
    from coin_warp.fit.provenance import git_commit

    return {"torch": torch.__version__, "warp": warp.__version__, "coin_warp": coin_warp.__version__,
            "git_commit": git_commit()}  # fmt: skip


def _write(path: str, record: dict) -> None:
    from coin_warp.atomic import atomic_path

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(record, f, indent=1, allow_nan=False)


def continued_record(path: str, record: dict) -> dict:
    """The record at ``path`` (``--append``) to add this run's lengths to; it must be of the same benchmark.

    Its machine, versions and schedule must match this run's, so that one JSON holds one comparison.
    """
    if not os.path.isfile(path):
        return record  # nothing yet: this run starts it
    with open(path) as f:
        try:
            earlier = json.load(f)
        except json.JSONDecodeError as err:
            raise InputError(f"--append: {path} is not a JSON record ({err})") from None
    if not isinstance(earlier, dict) or earlier.get("benchmark") != "fit":
        raise InputError(f"--append: {path} is not a bench fit record")
    for key in ("torch", "warp", "schedule", "sequence", "eager"):
        if earlier.get(key) != record[key]:
            raise InputError(f"--append: {path} has another {key} ({earlier.get(key)!r}, this run {record[key]!r})")
    earlier["date"] = f"{earlier.get('date')} .. {record['date']}"
    return earlier


def run(args) -> int:
    """Fit each length fast and (where allowed) eager on each device; print tables; write the JSON after each length."""
    from coin_warp.body import load_body_model
    from coin_warp.fit.windows import plan_windows
    from coin_warp.prior import load_default_prior, load_prior

    quick = bool(args.quick)
    frames = list(args.frames or (QUICK_FRAMES if quick else DEFAULT_FRAMES))
    steps = args.steps if args.steps is not None else (QUICK_STEPS if quick else PAPER_STEPS)
    _check(args, frames, steps)
    if args.threads is not None:
        if args.threads < 1:
            raise InputError(f"--threads: expected at least 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    if args.prior and not os.path.isdir(args.prior):
        raise FileNotFoundError(f"--prior: no folder {args.prior}")
    devices = _devices(args)
    synth_body = load_body_model()  # the synthetic sequences are made on the CPU
    record = {
        "benchmark": "fit",
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "devices": {},
        **_versions(),
        "timing": TIMING_METHOD,
        "schedule": {
            "steps_per_stage": steps,
            "paper_steps_per_stage": PAPER_STEPS,
            "stages": 3,
            "ddim_steps": fast_config(steps, devices[0], args.seed, args.set).sds.ddim_steps,
            "terms": "every term of FitConfig.paper",
            "overrides": list(args.set),
        },  # fmt: skip
        "sequence": {"motion": "walk", "camera": "tracking", "seed": args.seed, "points": args.points},
        "eager": {
            "enabled": bool(args.eager),
            "max_frames": args.eager_max_frames,
            "config": "sync_every=1, sds.cuda_graphs=False, sds.bf16=False, compile=eager",
        },  # fmt: skip
        "runs": [],
    }
    if args.append:
        record = continued_record(args.out, record)
    for device in devices:
        name = device_name(device)
        if record["devices"].get(device, name) != name:
            raise InputError(f"--append: {args.out} was measured on {record['devices'][device]}, this is {name}")
        record["devices"][device] = name
        print(f"bench fit on {device}: {record['devices'][device]}; {steps} steps a stage (the paper: {PAPER_STEPS})")
        start = time.perf_counter()
        body = load_body_model(device=device)
        prior = load_prior(args.prior, device=device) if args.prior else load_default_prior(device=device)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        load_s = time.perf_counter() - start
        print(f"body and prior loaded in {load_s:.2f} s")
        matmul = matmul_gflops(device)
        print(f"float32 matrix product ({MATMUL_SIZE}^2) on {device}: {matmul:.0f} GFLOP/s")
        for T in frames:
            start = time.perf_counter()
            obs, truth = synthetic_sequence(T, seed=args.seed, points=args.points, body=synth_body)
            synth_s = time.perf_counter() - start
            # untimed: kernel loads and per-shape library choices, once before both timed fits
            start = time.perf_counter()
            short = min(WARMUP_STEPS, steps)
            measure_fit(obs, truth, fast_config(short, device, args.seed, args.set), body, prior, breakdown_steps=0)
            warmup = time.perf_counter() - start
            config = fast_config(steps, device, args.seed, args.set)
            windows = plan_windows(T, prior.window, config.overlap).num_windows
            fast = measure_fit(obs, truth, config, body, prior, breakdown_steps=args.breakdown_steps)
            eager, why = None, None
            if not args.eager:
                why = "--no-eager"
            elif T > args.eager_max_frames:
                why = f"{T} frames > --eager-max-frames {args.eager_max_frames}"
            else:
                eager = measure_fit(obs, truth, eager_config(config), body, prior, breakdown_steps=args.breakdown_steps)
            points = len(obs.scene_points) if obs.has_scene else 0
            entry = {
                "device": device, "frames": T, "windows": windows, "points": points,
                "steps_per_stage": steps, "synth_s": synth_s, "load_s": load_s,
                "warmup_fit_s": warmup, "fast": fast, "eager": eager,
                "eager_skipped": why, "fast_over_eager": ratios(fast, eager) if eager else None,
            }  # fmt: skip
            gflop = sds_gflop_per_step(config, prior, windows)
            entry["arithmetic"] = {"fast": arithmetic(gflop, fast, matmul), "eager": arithmetic(gflop, eager, matmul)}
            record["runs"].append(entry)
            title = (f"T={T} frames ({windows} window{'s' * (windows != 1)}, {points} scene points), {device}: "
                     f"{record['devices'][device]}; {steps} steps a stage")  # fmt: skip
            title += f"; untimed warm-up fit ({short} steps a stage) {warmup:.1f} s"
            print_table(title + (f"; eager skipped: {why}" if why else ""), fast, eager)
            for kind, figures in entry["arithmetic"].items():
                if figures and figures["coin_sds_gflops"]:
                    print(f"COIN-SDS's denoiser, {kind}: {gflop:.1f} GFLOP a step, {figures['coin_sds_gflops']:.0f} "
                          f"GFLOP/s in the last stage ({100 * figures['share_of_matmul_rate']:.0f} % of the matrix "
                          f"product's {matmul:.0f})")  # fmt: skip
            _write(args.out, record)
    if not record["runs"]:
        _write(args.out, record)
    print(f"wrote {args.out}")
    return 0


__all__ = [
    "arithmetic",
    "continued_record",
    "eager_config",
    "fast_config",
    "flatten",
    "matmul_gflops",
    "measure_fit",
    "ratios",
    "run",
    "sds_gflop_per_step",
    "synthetic_sequence",
]
