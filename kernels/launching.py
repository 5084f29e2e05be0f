"""Launching generic Warp kernels on torch tensors with little Python overhead.

The loss kernels are written once over ``typing.Any`` scalars and arrays; this module
picks the float32 or float64 overload for a torch dtype (built once and cached, so a launch
skips Warp's per-call type inference), hands tensors over as C array descriptors (what
``wp.from_torch(..., return_ctype=True)`` returns, built directly; measured here a launch
of a generic kernel on full Warp arrays cost ~90 us of Python, this path ~20 us) and
launches on the stream torch is using, so no synchronisation is needed between torch ops
and kernels.
"""
from __future__ import annotations

import functools
from typing import Any, Sequence

import torch
import warp as wp

from coin_warp.validate import InputError
from coin_warp.warp_runtime import warp_device

SCALARS = {torch.float32: wp.float32, torch.float64: wp.float64}
# (scalar, vec3, mat33) for each torch float dtype the kernels are built for.
WARP_TYPES = {
    torch.float32: (wp.float32, wp.vec3, wp.mat33),
    torch.float64: (wp.float64, wp.vec3d, wp.mat33d),
}
# Trailing tensor dimensions each element kind folds into one Warp element.
_FOLDED = {"s": 0, "v": 1, "m": 2}
# kernel -> {argument label: "v" (vec3) or "m" (mat33)}; other ``Any`` arrays hold scalars.
_ELEMENT_KINDS: dict[wp.Kernel, dict[str, str]] = {}

try:  # the descriptor type behind wp.from_torch(..., return_ctype=True); not public API
    from warp._src.types import array_t as _array_t
except ImportError:  # another Warp layout: fall back to the public (slower) path
    _array_t = None


def element_kinds(kernel: wp.Kernel, **kinds: str) -> wp.Kernel:
    """Declare which ``Any`` arrays of ``kernel`` hold vec3 ("v") or mat33 ("m") elements.

    A (N, J, 3, 3) tensor passed for a ``wp.array2d`` of kind "m" becomes an (N, J) array of
    mat33; undeclared ``Any`` arrays hold scalars.  Returns the kernel (use at definition).
    """
    if any(k not in ("v", "m") for k in kinds.values()):
        raise ValueError(f"element kinds must be 'v' or 'm', got {kinds}")
    _ELEMENT_KINDS[kernel] = kinds
    return kernel


@functools.lru_cache(maxsize=None)
def specialise(kernel: wp.Kernel, torch_dtype: torch.dtype) -> wp.Kernel:
    """The overload of a generic ``kernel`` whose ``Any`` scalars and arrays use ``torch_dtype``."""
    scalar, vec, mat = WARP_TYPES[torch_dtype]
    by_kind = {"s": scalar, "v": vec, "m": mat}
    kinds = _ELEMENT_KINDS.get(kernel, {})
    types = {}
    for arg in kernel.adj.args:
        if wp.types.is_array(arg.type) and arg.type.dtype is Any:
            types[arg.label] = wp.array(dtype=by_kind[kinds.get(arg.label, "s")], ndim=arg.type.ndim)
        elif arg.type is Any:
            types[arg.label] = scalar
    return wp.overload(kernel, types)


@functools.lru_cache(maxsize=None)
def _folded_dims(kernel: wp.Kernel) -> tuple[int, ...]:
    """Per positional argument, how many trailing tensor dimensions form one element."""
    kinds = _ELEMENT_KINDS.get(kernel, {})
    return tuple(_FOLDED[kinds.get(arg.label, "s")] for arg in kernel.adj.args)


@functools.lru_cache(maxsize=None)
def _device(device: torch.device) -> wp.context.Device:
    return warp_device(device)


@functools.lru_cache(maxsize=64)
def _stream(device: torch.device, handle: int) -> wp.Stream:
    return wp.stream_from_torch(torch.cuda.current_stream(device))


def as_warp(tensor: torch.Tensor, folded: int = 0) -> wp.types.array_t:
    """A tensor as a Warp C array descriptor: no copy, no gradient, never touches ``tensor.grad``.

    The same descriptor ``wp.from_torch(t, return_ctype=True)`` builds, without its dtype
    mapping and gradient handling (the kernels' overload fixes the dtype), which is most of a
    launch's Python cost for kernels with many arguments.  ``folded`` trailing dimensions
    (contiguous: 1 for vec3, 2 for mat33) form one element.
    """
    ndim = tensor.dim() - folded
    if _array_t is None:
        scalar, vec, mat = WARP_TYPES.get(tensor.dtype, (None, None, None))
        dtype = (scalar, vec, mat)[folded] if scalar is not None else None
        return wp.from_torch(tensor.detach(), dtype=dtype, return_ctype=True)
    size = tensor.element_size()
    return _array_t(tensor.data_ptr(), 0, ndim, tensor.shape[:ndim], [st * size for st in tensor.stride()[:ndim]])


def launch(kernel: wp.Kernel, dim: int | Sequence[int], args: Sequence[object], like: torch.Tensor) -> None:
    """Launch the ``like.dtype`` overload of ``kernel`` over ``dim`` threads on ``like``'s device.

    Args:
        kernel: A generic kernel (``Any`` scalars/arrays) defined at module level.
        dim: Launch grid.
        args: Kernel arguments in order: tensors (passed as C descriptors; contiguous where
            they hold vec3/mat33 elements) or Python numbers.
        like: A tensor whose dtype picks the overload and whose device/stream runs the kernel.
    """
    if isinstance(dim, int):
        if dim == 0:
            return
    elif 0 in dim:
        return
    device = like.device
    stream = None
    if device.type == "cuda":
        stream = _stream(device, torch.cuda.current_stream(device).cuda_stream)
    wp.launch(
        specialise(kernel, like.dtype),
        dim=dim,
        inputs=[as_warp(a, f) if isinstance(a, torch.Tensor) else a for a, f in zip(args, _folded_dims(kernel))],
        device=_device(device),
        stream=stream,
    )


def check_float_like(name: str, x: torch.Tensor, like: torch.Tensor) -> None:
    """Raise InputError unless ``x`` has ``like``'s floating dtype (float32/float64) and device."""
    if like.dtype not in SCALARS:
        raise InputError(f"{name}: expected float32 or float64, got {like.dtype}")
    if x.dtype != like.dtype:
        raise InputError(f"{name}: expected dtype {like.dtype} (like the other inputs), got {x.dtype}")
    if x.device != like.device:
        raise InputError(f"{name}: expected a tensor on {like.device} (like the other inputs), got {x.device}")
