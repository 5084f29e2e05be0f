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


@functools.lru_cache(maxsize=None)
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
    return wp.device_from_torch(torch.device(device))


def cuda_available() -> bool:
    """True when both torch and Warp can run on CUDA here."""
    if not torch.cuda.is_available():
        return False
    init_warp()
    return wp.is_cuda_available()


def available_devices() -> list[str]:
    """Devices kernels can run on here: always ``cpu``, plus ``cuda`` when present."""
    return ["cpu"] + (["cuda"] if cuda_available() else [])


# (scalar, vec3, mat33) Warp types for each torch float dtype the kernels are built for.
WARP_TYPES = {
    torch.float32: (wp.float32, wp.vec3, wp.mat33),
    torch.float64: (wp.float64, wp.vec3d, wp.mat33d),
}


def overload_for_floats(kernel, signature: dict[str, tuple[str, int]]) -> dict[torch.dtype, "wp.Kernel"]:
    """A generic kernel's float32 and float64 overloads, by torch dtype.

    Launching the concrete overload skips Warp's per-launch argument-type inference, which
    costs more than the launch itself for small kernels.

    Args:
        kernel: a @wp.kernel whose float arrays are declared ``dtype=Any``.
        signature: argument name -> (kind, ndim), kind "s" scalar, "v" vec3, "m" mat33.
    """
    overloads = {}
    for dtype, (scalar, vec, mat) in WARP_TYPES.items():
        types = {"s": scalar, "v": vec, "m": mat}
        overloads[dtype] = wp.overload(kernel, {name: wp.array(dtype=types[k], ndim=nd) for name, (k, nd) in signature.items()})
    return overloads


def to_warp(t: torch.Tensor, kind: str = "s"):
    """View a contiguous torch tensor as a Warp array argument, without copying.

    ``kind`` "s" keeps scalars; "v" and "m" fold the trailing (3,) or (3, 3) into vec3/mat33.
    Returns the light ctypes form that wp.launch accepts (several times cheaper to make than
    a wp.array), so the tensor must stay alive until the launch is queued.  The tensor is
    detached: wp.from_torch on a tensor that requires grad would allocate its .grad behind
    our back (WARP-NOTES); our bridges return gradients themselves.
    """
    t = t.detach()
    if not t.is_contiguous():
        raise ValueError("to_warp needs a contiguous tensor (call .contiguous() and keep it alive)")
    if t.dtype == torch.int32:
        return wp.from_torch(t, dtype=wp.int32, return_ctype=True)
    scalar, vec, mat = WARP_TYPES[t.dtype]
    return wp.from_torch(t, dtype={"s": scalar, "v": vec, "m": mat}[kind], return_ctype=True)


def torch_stream_scope(device: torch.device):
    """Run Warp launches on torch's current CUDA stream so the two stay ordered."""
    import contextlib

    if device.type != "cuda":
        return contextlib.nullcontext()
    return wp.ScopedStream(wp.stream_from_torch(torch.cuda.current_stream(device)))
