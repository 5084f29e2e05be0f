"""Timing a fit from inside: its stages, steps and the phases of a step (``coin_warp.phases``).

``StepTimer`` listens to the phases the fitter marks. Every step's start is stamped, so a
step's time is the interval from its start to the next step's start (or to the stage's end):
it includes the host copy of the losses that follows a step, which is where an eager fit
waits for the device. The phases inside a step are timed only on a block of sampled steps in
the middle of each stage (``sample_steps`` of them), so the other steps carry one stamp each.

On the CPU a stamp is ``time.perf_counter``: the CPU runs everything synchronously, so the
phases' wall times are their costs. On CUDA a stamp is also a ``torch.cuda.Event`` recorded on
the current stream (no synchronisation in the step); the events are read after the stage
ends (one synchronisation), giving each phase's span on the device's timeline. Whatever the
device did not spend inside a named phase (zero_grad, Python between phases, the host copy)
is the step's "host" remainder. The host's own wall time of each phase is kept beside it.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, field

import torch

from coin_warp.phases import STAGE, STEP, STEP_PHASES

HOST = "host"  # a step's time outside its named phases


@dataclass
class _Stamp:
    wall: float
    event: torch.cuda.Event | None


@dataclass
class _Step:
    start: _Stamp
    sampled: bool
    phases: list[tuple[str, _Stamp, _Stamp | None]] = field(default_factory=list)


@dataclass
class StageTiming:
    """One stage's measured times.

    Attributes:
        steps: steps run.
        wall_s: the stage's host wall time, from its first step to its end, synchronised [s].
        step_ms: each step's time, start to next start (device timeline on CUDA) [ms].
        host_step_ms: the same on the host's clock [ms] (equal to ``step_ms`` on the CPU).
        phase_ms: per sampled step, {phase: time, "host": the rest, "step": the whole} [ms]
            (device timeline on CUDA).
        host_phase_ms: the same on the host's clock [ms].
        two_clocks: whether the device's clock differs from the host's (CUDA).
    """

    steps: int = 0
    wall_s: float = 0.0
    step_ms: list[float] = field(default_factory=list)
    host_step_ms: list[float] = field(default_factory=list)
    phase_ms: list[dict[str, float]] = field(default_factory=list)
    host_phase_ms: list[dict[str, float]] = field(default_factory=list)
    two_clocks: bool = False

    def summary(self) -> dict:
        """Median and mean step times, the first step's, and the median of each phase over the sampled steps.

        On CUDA also the host's own times (on the CPU they are the same figures).
        """
        steady = self.step_ms[1:] or self.step_ms
        host_steady = self.host_step_ms[1:] or self.host_step_ms
        out = {
            "steps": self.steps,
            "wall_s": self.wall_s,
            "first_step_ms": self.step_ms[0] if self.step_ms else None,
            "median_step_ms": statistics.median(steady) if steady else None,
            "mean_step_ms": 1e3 * self.wall_s / self.steps if self.steps else None,
            "sampled_steps": len(self.phase_ms),
            "breakdown_ms": _medians(self.phase_ms),
        }
        if self.two_clocks:
            out["host_median_step_ms"] = statistics.median(host_steady) if host_steady else None
            out["host_breakdown_ms"] = _medians(self.host_phase_ms)
        return out


def _medians(rows: list[dict[str, float]]) -> dict[str, float]:
    names = [*STEP_PHASES, HOST, STEP]
    return {n: statistics.median(r.get(n, 0.0) for r in rows) for n in names if rows and any(n in r for r in rows)}


class StepTimer:
    """A ``coin_warp.phases`` listener timing a fit's stages, steps and (on sampled steps) phases.

    Args:
        device: the fit's device ("cpu", "cuda", "cuda:N").
        stage_steps: the steps of each stage, in order (to place the sampled block).
        sample_steps: steps per stage whose phases are timed (a block in the stage's middle).
    """

    def __init__(self, device: str, stage_steps: list[int], sample_steps: int = 20) -> None:
        self.cuda = str(device).startswith("cuda")
        self.stage_steps = list(stage_steps)
        self.sample_steps = int(sample_steps)
        self.stages: list[StageTiming] = []
        self.first_step_wall: float | None = None  # host clock at the fit's first step
        self._steps: list[_Step] = []
        self._stage_start: float | None = None
        self._open: dict[str, int] = {}

    # -- stamps ---------------------------------------------------------------------------------
    def _stamp(self) -> _Stamp:
        event = None
        if self.cuda:
            event = torch.cuda.Event(enable_timing=True)
            event.record()
        return _Stamp(time.perf_counter(), event)

    def _capturing(self) -> bool:
        # Inside a CUDA graph's capture nothing runs now: an event recorded there would be captured.
        return self.cuda and torch.cuda.is_current_stream_capturing()

    def _sampled(self, index: int) -> bool:
        stage = len(self.stages)
        steps = self.stage_steps[stage] if stage < len(self.stage_steps) else 0
        if self.sample_steps <= 0 or steps <= 0:
            return False
        if steps == 1:
            return True
        # a block in the middle of the stage, after its first (warm-up) step
        first = max(1, steps // 2 - self.sample_steps // 2)
        return first <= index < first + self.sample_steps

    # -- the listener ---------------------------------------------------------------------------
    def enter(self, name: str) -> None:
        """A phase starts (``coin_warp.phases.Listener``)."""
        if self._capturing():
            return
        if name == STAGE:
            self._steps, self._open = [], {}
            self._stage_start = time.perf_counter()
        elif name == STEP:
            stamp = self._stamp()
            if self.first_step_wall is None:
                self.first_step_wall = stamp.wall
            self._steps.append(_Step(stamp, self._sampled(len(self._steps))))
        elif name in STEP_PHASES and self._steps and self._steps[-1].sampled:
            step = self._steps[-1]
            self._open[name] = len(step.phases)
            step.phases.append((name, self._stamp(), None))

    def exit(self, name: str) -> None:
        """A phase ends."""
        if self._capturing():
            return
        if name == STAGE:
            self._close_stage()
        elif name in self._open and self._steps:
            i = self._open.pop(name)
            step = self._steps[-1]
            phase, start, _ = step.phases[i]
            step.phases[i] = (phase, start, self._stamp())

    def _close_stage(self) -> None:
        end = self._stamp()
        if self.cuda:
            torch.cuda.synchronize()
        wall_end = time.perf_counter()
        timing = StageTiming(steps=len(self._steps), two_clocks=self.cuda)
        timing.wall_s = wall_end - (self._steps[0].start.wall if self._steps else self._stage_start or wall_end)
        starts = [s.start for s in self._steps] + [end]
        for k, step in enumerate(self._steps):
            nxt = starts[k + 1]
            host = 1e3 * (nxt.wall - step.start.wall)
            device = self._elapsed(step.start, nxt) if self.cuda else host
            timing.step_ms.append(device)
            timing.host_step_ms.append(host)
            if step.sampled:
                on_device, on_host = {}, {}
                for phase, a, b in step.phases:
                    if b is None:
                        continue
                    spent = 1e3 * (b.wall - a.wall)
                    on_host[phase] = on_host.get(phase, 0.0) + spent
                    on_device[phase] = on_device.get(phase, 0.0) + (self._elapsed(a, b) if self.cuda else spent)
                for row, total in ((on_device, device), (on_host, host)):
                    row[HOST] = max(0.0, total - sum(row.values()))
                    row[STEP] = total
                timing.phase_ms.append(on_device)
                timing.host_phase_ms.append(on_host)
        self.stages.append(timing)
        self._steps, self._open = [], {}

    @staticmethod
    def _elapsed(a: _Stamp, b: _Stamp) -> float:
        return float(a.event.elapsed_time(b.event))


# -- memory -------------------------------------------------------------------------------------
def reset_peak_memory(device: str) -> None:
    """Start a fresh peak: the GPU allocator's on CUDA, the process's resident set (VmHWM) on the CPU."""
    if str(device).startswith("cuda"):
        torch.cuda.synchronize(device)
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)
        return
    try:  # Linux: writing 5 resets the process's peak resident set size
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass  # the peak is then the process's since it started


def peak_memory_mb(device: str) -> dict[str, float]:
    """The peak since ``reset_peak_memory`` [MiB]: GPU allocated and reserved on CUDA, resident set on the CPU."""
    if str(device).startswith("cuda"):
        torch.cuda.synchronize(device)
        return {
            "gpu_allocated": torch.cuda.max_memory_allocated(device) / 2**20,
            "gpu_reserved": torch.cuda.max_memory_reserved(device) / 2**20,
        }
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return {"rss": int(line.split()[1]) / 1024}
    except OSError:
        pass
    import resource

    return {"rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}  # KiB on Linux


__all__ = ["HOST", "StageTiming", "StepTimer", "peak_memory_mb", "reset_peak_memory"]
