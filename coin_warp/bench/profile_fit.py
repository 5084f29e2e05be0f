"""``coin-warp profile fit OBS --out DIR``: a few steps of a fit under torch.profiler: tables, a trace, a picture.

The fit runs one stage (``--stage``, default 3: every term, COIN-SDS and the cameras) for
``--warmup`` steps the profiler's schedule skips and then ``--steps`` steps it records. It writes

- ``DIR/kernels.md``: tables a person can read: the phases of a step (``coin_warp.phases``), the
  Warp kernels, on CUDA every GPU kernel, and the host's busiest operators; each with calls,
  total and mean time and its share of the step;
- ``DIR/trace.json``: the Chrome/Perfetto trace (``chrome://tracing``, https://ui.perfetto.dev);
- ``DIR/timeline.png``: one recorded step on a time axis: its phases, Warp launches, torch
  operators and (CUDA) GPU kernels.

Warp kernels are named: every launch is a ``warp:<kernel>`` range under the profiler
(``kernels/launching.py``), and on CUDA each kernel is also its own GPU row,
``<kernel>_<hash>_cuda_kernel_forward`` or ``..._backward``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass

import torch

from coin_warp.phases import STEP, STEP_PHASES, listening
from coin_warp.validate import InputError

KERNELS_FILE, TRACE_FILE, TIMELINE_FILE = "kernels.md", "trace.json", "timeline.png"
WARP_PREFIX = "warp:"
WARP_CUDA_SUFFIXES = ("_cuda_kernel_forward", "_cuda_kernel_backward")
# The profiler's own ranges around each scheduled step ("ProfilerStep#3"; averaged: "ProfilerStep*").
STEP_RANGE = "ProfilerStep"
HOST = "host (outside the phases)"
TOP = 25


class _Stepper:
    """A phases listener that advances the profiler's schedule at the start of every step but the first."""

    def __init__(self, profiler) -> None:
        self.profiler, self.started = profiler, False

    def enter(self, name: str) -> None:
        if name != STEP:
            return
        if self.started:
            self.profiler.step()
        self.started = True

    def exit(self, name: str) -> None:
        pass


@dataclass
class Row:
    """One line of a table: name, calls and times [ms]."""

    name: str
    calls: int
    total_ms: float
    device_ms: float = 0.0


def _attr(event, *names: str) -> float:
    for name in names:
        value = getattr(event, name, None)
        if value is not None:
            return float(value)
    return 0.0


def _device_total(e) -> float:
    return _attr(e, "device_time_total", "cuda_time_total") / 1e3


def _self_device(e) -> float:
    return _attr(e, "self_device_time_total", "self_cuda_time_total") / 1e3


def profile_config(stage: int, warmup: int, steps: int, device: str, overrides=()):
    """The paper's fit (``bench fit``'s) with only stage ``stage`` (1-3) run, for ``warmup + steps`` steps."""
    from dataclasses import replace

    from coin_warp.bench.fit import fast_config

    config = fast_config(1, device, 0, overrides)
    if config.compile == "auto":  # the step's phases and kernels in their own names: not inside one graph's replay
        config = replace(config, compile="eager")
    counts = [warmup + steps if i == stage - 1 else 0 for i in range(len(config.stages))]
    config = replace(config, stages=[replace(s, steps=n) for s, n in zip(config.stages, counts, strict=True)])
    config.check()
    return config


def profile_fit(obs, config, body, prior, *, warmup: int, steps: int, out_dir: str, label: str = "") -> dict:
    """Run ``config``'s fit of ``obs`` under torch.profiler and write the three files into ``out_dir``."""
    from coin_warp.fit.fitter import fit

    cuda = config.device.startswith("cuda")
    activities = [torch.profiler.ProfilerActivity.CPU]
    if cuda:
        activities.append(torch.profiler.ProfilerActivity.CUDA)
        torch.cuda.synchronize()
    schedule = torch.profiler.schedule(wait=0, warmup=warmup, active=steps, repeat=1)
    start = time.perf_counter()
    with torch.profiler.profile(activities=activities, schedule=schedule) as prof:
        with listening(_Stepper(prof)):
            fit(obs, config, progress=False, prior=prior, body=body)
        if cuda:
            torch.cuda.synchronize()
    wall = time.perf_counter() - start
    os.makedirs(out_dir, exist_ok=True)
    trace_path = os.path.join(out_dir, TRACE_FILE)
    prof.export_chrome_trace(trace_path)
    averages = prof.key_averages()
    tables = _tables(averages, cuda)
    header = _header(obs, config, label, warmup, steps, wall, tables["step_ms"])
    with open(os.path.join(out_dir, KERNELS_FILE), "w") as f:
        f.write(_markdown(header, tables, cuda))
    draw_timeline(trace_path, os.path.join(out_dir, TIMELINE_FILE), cuda=cuda, title=label)
    return tables


def _tables(averages, cuda: bool) -> dict:
    by_name = {e.key: e for e in averages}
    step_events = [e for e in averages if e.key.startswith(STEP_RANGE)]
    steps = sum(e.count for e in step_events)  # one averaged row, or one row per step
    step_total = sum(e.cpu_time_total for e in step_events) / 1e3  # ms, the steps' host wall, start to start
    phases = [Row(n, by_name[n].count, by_name[n].cpu_time_total / 1e3, _device_total(by_name[n]))
              for n in STEP_PHASES if n in by_name]  # fmt: skip
    phases.append(Row(HOST, steps, max(0.0, step_total - sum(r.total_ms for r in phases))))
    warp_host = [Row(e.key[len(WARP_PREFIX):], e.count, e.cpu_time_total / 1e3, _device_total(e))
                 for e in averages if e.key.startswith(WARP_PREFIX)]  # fmt: skip
    warp_host.sort(key=lambda r: -r.total_ms)
    gpu = []
    if cuda:  # the device's own events: kernels, memcpy and memset, with their GPU time
        on_gpu = [e for e in averages if str(getattr(e, "device_type", "")).endswith("CUDA") and _self_device(e) > 0]
        if not on_gpu:  # another layout: the events with GPU time and no host time of their own
            on_gpu = [e for e in averages if _self_device(e) > 0 and e.self_cpu_time_total == 0]
        gpu = [Row(e.key, e.count, _self_device(e)) for e in on_gpu]
        gpu.sort(key=lambda r: -r.total_ms)
    skip = set(STEP_PHASES) | {STEP, "stage"}
    ours = (STEP_RANGE, WARP_PREFIX)
    ops = [Row(e.key, e.count, e.self_cpu_time_total / 1e3) for e in averages
           if e.key not in skip and not e.key.startswith(ours) and e.self_cpu_time_total > 0]  # fmt: skip
    ops.sort(key=lambda r: -r.total_ms)
    return {
        "steps": steps,
        "step_ms": step_total / steps if steps else 0.0,
        "step_total_ms": step_total,
        "phases": phases,
        "warp": warp_host,
        "warp_gpu": [r for r in gpu if r.name.endswith(WARP_CUDA_SUFFIXES)],
        "gpu": gpu[:TOP],
        "gpu_total_ms": sum(r.total_ms for r in gpu),
        "ops": ops[:TOP],
    }


def _header(obs, config, label, warmup, steps, wall, step_ms) -> str:
    import warp

    from coin_warp.bench.common import device_name

    stage = next(s for s in config.stages if s.steps)
    terms = ", ".join(stage.active_terms())
    return (
        f"# Profile of a fit step{(': ' + label) if label else ''}\n\n"
        f"- observations: {obs.num_frames} frames, {len(obs.scene_points) if obs.has_scene else 0} scene points\n"
        f"- device: {config.device} ({device_name(config.device)}); "
        f"torch {torch.__version__}, Warp {warp.__version__}\n"
        f"- {stage.name} ({terms}); COIN-SDS with {config.sds.ddim_steps} DDIM steps, CUDA graphs "
        f"{'on' if config.sds.cuda_graphs else 'off'}, its denoiser in {'bf16' if config.sds_bf16 else 'float32'}; "
        f"the step runs {config.step_mode}; losses to the host "
        f"every {config.sync_every} steps\n"
        f"- steps skipped (warm-up): {warmup}, recorded: {steps}; a recorded step took {step_ms:.2f} ms "
        f"(host wall, from its start to the next step's, under the profiler); the whole run {wall:.1f} s\n"
    )


def _table(title: str, rows: list[Row], step_total: float, note: str = "", device: bool = False) -> str:
    lines = [f"\n## {title}\n"]
    if note:
        lines.append(note + "\n")
    extra = " device ms |" if device else ""
    lines.append(f"| name | calls | total ms | mean ms | share of the step |{extra}")
    lines.append("|---|---:|---:|---:|---:|" + ("---:|" if device else ""))
    for r in rows:
        share = 100 * r.total_ms / step_total if step_total else 0.0
        mean = r.total_ms / r.calls if r.calls else 0.0
        dev = f" {r.device_ms:.3f} |" if device else ""
        lines.append(f"| `{r.name}` | {r.calls} | {r.total_ms:.3f} | {mean:.3f} | {share:.1f} % |{dev}")
    if not rows:
        lines.append("| (none) | | | | |" + (" |" if device else ""))
    return "\n".join(lines) + "\n"


def _markdown(header: str, t: dict, cuda: bool) -> str:
    total = t["step_total_ms"]
    text = header
    text += _table(
        "Phases of a step", t["phases"], total, device=cuda,
        note="Host wall time of each phase's range (`coin_warp.phases`) over the recorded steps"
        + ("; device ms: the GPU time of the kernels launched inside it" if cuda else "")
        + f"; '{HOST}' is the rest of the step (zero_grad, Python between phases, the host copy of the losses).",
    )  # fmt: skip
    text += _table(
        "Warp kernels (launches)", t["warp"], total,
        note="Each Warp launch's range (`warp:<kernel>`): on the CPU the kernel runs inside it; on CUDA it is the "
        "host's launch cost (the kernel's GPU time is in the next table).",
    )  # fmt: skip
    if cuda:
        text += _table("Warp kernels on the GPU", t["warp_gpu"], total, note="GPU time of Warp's CUDA kernels.")
        text += _table(
            f"GPU kernels (top {TOP} by time)", t["gpu"], total,
            note=f"Every kernel's own GPU time; all kernels together: {t['gpu_total_ms']:.2f} ms of "
            f"{total:.2f} ms of recorded steps ({100 * t['gpu_total_ms'] / total if total else 0:.0f} %).",
        )  # fmt: skip
    text += _table(
        f"Host operators (top {TOP} by own time)", t["ops"], total,
        note="torch operators' own (self) host time: on the CPU their compute, on CUDA their launch cost.",
    )  # fmt: skip
    return text


# -- the picture --------------------------------------------------------------------------------
def _trace_events(path: str) -> list[dict]:
    with open(path) as f:
        data = json.load(f)
    events = data["traceEvents"] if isinstance(data, dict) else data
    return [e for e in events if e.get("ph") == "X" and "dur" in e and "ts" in e]


def draw_timeline(trace_path: str, out_path: str, *, cuda: bool = False, title: str = "") -> None:
    """One recorded step of the trace (the last) on a time axis: phases, Warp launches, operators, GPU kernels."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    events = _trace_events(trace_path)
    steps = sorted((e for e in events if str(e.get("name", "")).startswith(STEP_RANGE)), key=lambda e: e["ts"])
    if not steps:
        raise InputError("profile: the trace holds no recorded step (too few steps for the profiler's schedule?)")
    step = steps[-1]
    t0, t1 = float(step["ts"]), float(step["ts"]) + float(step["dur"])

    def inside(e) -> bool:
        return float(e["ts"]) < t1 and float(e["ts"]) + float(e["dur"]) > t0

    names = set(STEP_PHASES)
    lanes = [
        ("phases", [e for e in events if e.get("name") in names and inside(e)]),
        ("Warp launches", [e for e in events if str(e.get("name", "")).startswith(WARP_PREFIX) and inside(e)]),
        (
            "torch operators",
            [
                e
                for e in events
                if e.get("cat") == "cpu_op" and inside(e) and not str(e.get("name", "")).startswith(WARP_PREFIX)
            ],
        ),  # fmt: skip
    ]
    if cuda:
        lanes.append(("GPU kernels", [e for e in events if e.get("cat") == "kernel" and inside(e)]))
    colours = dict(zip(STEP_PHASES, plt.get_cmap("tab10").colors, strict=False))
    fig, ax = plt.subplots(figsize=(13, 1.2 + 0.8 * len(lanes)), dpi=110)
    for y, (lane, items) in enumerate(reversed(lanes)):
        bars: dict[object, list[tuple[float, float]]] = {}  # one broken_barh per colour: thousands of operators
        for e in items:
            start = (float(e["ts"]) - t0) / 1e3
            width = max(float(e["dur"]) / 1e3, 1e-4)
            colour = colours.get(e.get("name"), "0.55" if lane != "GPU kernels" else "tab:green")
            bars.setdefault(colour, []).append((start, width))
            if lane == "phases" and width > 0.02 * (t1 - t0) / 1e3:
                ax.text(start + width / 2, y, e["name"], ha="center", va="center", fontsize=8)
        for colour, spans in bars.items():
            ax.broken_barh(spans, (y - 0.35, 0.7), facecolors=colour, edgecolors="none", alpha=0.9)
    from matplotlib.patches import Patch

    shown = [n for n in STEP_PHASES if any(e.get("name") == n for e in lanes[0][1])]
    if shown:
        ax.legend(handles=[Patch(color=colours[n], label=n) for n in shown], loc="upper right", fontsize=7,
                  ncol=len(shown), framealpha=0.8)  # fmt: skip
    ax.set_yticks(range(len(lanes)), [name for name, _ in reversed(lanes)])
    ax.set_xlim(0, (t1 - t0) / 1e3)
    ax.set_xlabel("time from the step's start [ms]")
    ax.set_title(f"one fit step on the {'GPU' if cuda else 'CPU'}" + (f": {title}" if title else "") +
                 f" ({(t1 - t0) / 1e3:.1f} ms)", fontsize=10)  # fmt: skip
    fig.tight_layout()
    fig.savefig(out_path)
    plt.close(fig)


# -- the command --------------------------------------------------------------------------------
def run(args) -> int:
    """``coin-warp profile fit``: load, check, profile, write the three files."""
    from coin_warp.body import load_body_model
    from coin_warp.data.observations import Observations
    from coin_warp.fit.cli import check_out_folder, load_bundle
    from coin_warp.prior import load_default_prior, load_prior
    from coin_warp.warp_runtime import resolve_device

    if args.steps < 1:
        raise InputError(f"--steps: expected at least 1 recorded step, got {args.steps}")
    if args.warmup < 0:
        raise InputError(f"--warmup: expected >= 0 steps, got {args.warmup}")
    if args.stage not in (1, 2, 3):
        raise InputError(f"--stage: expected 1, 2 or 3, got {args.stage}")
    check_out_folder(args.out)
    if args.prior and not os.path.isdir(args.prior):
        raise FileNotFoundError(f"--prior: no folder {args.prior}")
    device = resolve_device(args.device)
    obs = load_bundle(args.observations, "observations", Observations.load)
    config = profile_config(args.stage, args.warmup, args.steps, device, args.set)
    body = load_body_model(device=device)
    prior = load_prior(args.prior, device=device) if args.prior else load_default_prior(device=device)
    label = os.path.basename(os.path.dirname(os.path.abspath(args.observations))) or args.observations
    tables = profile_fit(obs, config, body, prior, warmup=args.warmup, steps=args.steps, out_dir=args.out, label=label)
    print(_markdown("", {**tables, "ops": tables["ops"][:10], "gpu": tables["gpu"][:10]}, device.startswith("cuda")))
    print(f"wrote {', '.join(os.path.join(args.out, f) for f in (KERNELS_FILE, TRACE_FILE, TIMELINE_FILE))}")
    return 0


__all__ = ["draw_timeline", "profile_config", "profile_fit", "run"]
