"""One place that starts Warp and maps torch devices to Warp devices.

Warp prints a banner and compiles kernels into a cache on first use; both are set here so
that every caller (library, tests, benchmarks, CLI) gets the same quiet, cached start.
The cache folder follows ``WARP_CACHE_PATH`` when set (CI keeps it in a known place).
"""

from __future__ import annotations

import functools
import os

import torch
import warp as wp


@functools.cache
def init_warp() -> None:
    """Initialise Warp once: quiet log, the kernel cache where WARP_CACHE_PATH says."""
    wp.config.log_level = wp.LOG_WARNING
    cache = os.environ.get("WARP_CACHE_PATH")
    if cache:
        wp.config.kernel_cache_dir = cache
    wp.init()


def warp_device(device: torch.device | str) -> wp.context.Device:
    """The Warp device for a torch device (``cpu`` or ``cuda[:i]``)."""
    init_warp()
    device = torch.device(device)
    if device.type == "cuda" and device.index is None:
        # a bare "cuda" is torch's current GPU; some Warp versions index their devices by it unchecked
        device = torch.device("cuda", torch.cuda.current_device())
    return wp.device_from_torch(device)


def cuda_available() -> bool:
    """True when both torch and Warp can run on CUDA here."""
    if not torch.cuda.is_available():
        return False
    init_warp()
    return wp.is_cuda_available()


def available_devices() -> list[str]:
    """Devices kernels can run on here: always ``cpu``, plus ``cuda`` when present."""
    return ["cpu"] + (["cuda"] if cuda_available() else [])


def resolve_device(requested: str | None, flag: str = "--device") -> str:
    """The device a ``--device`` flag asks for: ``cpu``, ``cuda`` or ``cuda:i``, checked to be here.

    None picks cuda when present, else cpu. An absent GPU is an InputError naming ``flag``.
    """
    from coin_warp.validate import InputError

    if requested is None:
        return "cuda" if cuda_available() else "cpu"
    try:
        device = torch.device(requested)
    except RuntimeError:
        raise InputError(f"{flag}: expected cpu, cuda or cuda:N, got {requested!r}") from None
    if device.type not in ("cpu", "cuda"):
        raise InputError(f"{flag}: expected cpu, cuda or cuda:N, got {requested!r}")
    if device.type == "cuda" and not cuda_available():
        seen_by = "torch sees no GPU" if not torch.cuda.is_available() else "Warp sees no CUDA device"
        raise InputError(f"{flag} {requested}: CUDA was asked for, but {seen_by} (use {flag} cpu)")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        count = torch.cuda.device_count()
        raise InputError(f"{flag} {requested}: there are {count} GPUs here (cuda:0 to cuda:{count - 1})")
    return requested
