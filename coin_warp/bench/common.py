"""Timing, tables and JSON records shared by every benchmark.

A benchmark measures a callable's median wall time per call over repeats (after warm-up,
with CUDA synchronised; see TIMING_METHOD), prints a table and writes a JSON record naming
the device it ran on.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import torch


def device_name(device: str) -> str:
    """A human name for the device: the GPU's name, or the CPU model and core count."""
    if device.startswith("cuda"):
        return torch.cuda.get_device_name(torch.device(device))
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model} ({os.cpu_count()} cores, torch threads {torch.get_num_threads()})"


def wanted_devices(args) -> list[str]:
    """The devices ``--device`` names (default: every one present), each checked to be here."""
    from coin_warp.validate import InputError
    from coin_warp.warp_runtime import available_devices, resolve_device

    present = available_devices()
    wanted = args.device or present
    for dev in wanted:
        resolve_device(dev)  # names an absent GPU as such
        if dev not in present:
            raise InputError(f"--device: {dev!r} is not available here (present: {', '.join(present)})")
    return wanted


# How every benchmark times a case (written into each JSON record).
TIMING_METHOD = (
    "median over repeats; a repeat runs the case k times back to back and then synchronises "
    "CUDA (k chosen once so that a repeat lasts >= batch_s, 2 ms by default), and counts a "
    "call as the repeat's time / k: the steady cost of a fitting loop, not one call's latency"
)


def median_time(
    fn: Callable[[], object],
    device: str,
    *,
    warmup: int = 2,
    repeats: int = 7,
    max_seconds: float = 20.0,
    batch_s: float = 2e-3,
    max_batch: int = 100,
) -> float:
    """Median seconds per call of ``fn()`` (see TIMING_METHOD; fewer repeats past ``max_seconds``).

    Sub-millisecond GPU cases timed one call at a time measure launch latency and the
    synchronisation, not what a loop of them costs; ``batch_s`` and ``max_batch`` bound the
    back-to-back calls per repeat (``batch_s=0``: one call per repeat).
    """
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    for _ in range(warmup):
        fn()
    sync()
    t0 = time.perf_counter()
    fn()
    sync()
    single = time.perf_counter() - t0
    calls = max(1, min(max_batch, int(batch_s / max(single, 1e-9)) + 1)) if batch_s > 0 else 1
    times: list[float] = []
    start_all = time.perf_counter()
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        sync()
        times.append((time.perf_counter() - t0) / calls)
        if time.perf_counter() - start_all > max_seconds and len(times) >= 3:
            break
    return statistics.median(times)


@dataclass
class BenchRow:
    """One measured case: ``ours`` and ``reference`` are median seconds."""

    case: str
    device: str
    size: dict
    ours_s: float
    reference_s: float
    reference_name: str

    @property
    def speedup(self) -> float:
        """Reference time over ours (inf when ours took no measurable time)."""
        return self.reference_s / self.ours_s if self.ours_s > 0 else float("inf")


@dataclass
class BenchReport:
    """A benchmark's rows, printed as they come and written as JSON with the machine's description."""

    name: str
    rows: list[BenchRow] = field(default_factory=list)
    devices: dict = field(default_factory=dict)

    def add(self, row: BenchRow) -> None:
        """Record ``row`` and print it as a table line."""
        self.devices.setdefault(row.device, device_name(row.device))
        self.rows.append(row)
        print(self._format(row), flush=True)

    def header(self) -> None:
        """Print the table's header line."""
        print(f"{'case':<34} {'device':<6} {'size':<22} {'ours ms':>10} {'ref ms':>10} {'speedup':>8}  reference")

    @staticmethod
    def _format(row: BenchRow) -> str:
        size = " ".join(f"{k}={v}" for k, v in row.size.items())
        return (
            f"{row.case:<34} {row.device:<6} {size:<22} {row.ours_s * 1e3:>10.3f} {row.reference_s * 1e3:>10.3f}"
            f" {row.speedup:>7.1f}x  {row.reference_name}"
        )

    def write_json(self, path: str) -> None:
        """Write every row, the devices, versions and timing method to ``path``."""
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        record = {
            "benchmark": self.name,
            "devices": self.devices,
            "torch": torch.__version__,
            "timing": TIMING_METHOD,
            "rows": [dict(asdict(r), speedup=r.speedup) for r in self.rows],
        }
        with open(path, "w") as f:
            json.dump(record, f, indent=2)
        print(f"wrote {path}")
