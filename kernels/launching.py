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
import math
import threading
from collections.abc import Sequence
from typing import Any

import torch
import torch.autograd.profiler as _profiler
import warp as wp

from coin_warp.validate import InputError
from coin_warp.warp_runtime import init_warp, warp_device

# Every kernel module launches through here: initialise Warp (log level, kernel cache) before
# the first stream lookup, which needs Warp's runtime.
init_warp()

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
# Tests switch this on (tests/kernels/conftest.py, tests/losses/conftest.py): every launch then
# fills its ``outputs`` with NaN first (integer ones with their dtype's lowest value), so an
# element a kernel should write but never does fails the test's comparison by construction,
# instead of passing with whatever the allocator's memory held.  Off at run time: one fill
# launch per output.
FILL_OUTPUTS_WITH_NAN = False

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


@functools.cache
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


@functools.cache
def _folded_dims(kernel: wp.Kernel) -> tuple[int, ...]:
    """Per positional argument, how many trailing tensor dimensions form one element."""
    kinds = _ELEMENT_KINDS.get(kernel, {})
    return tuple(_FOLDED[kinds.get(arg.label, "s")] for arg in kernel.adj.args)


@functools.cache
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


def launch(
    kernel: wp.Kernel,
    dim: int | Sequence[int],
    inputs: Sequence[object],
    like: torch.Tensor,
    *,
    outputs: Sequence[torch.Tensor] = (),
    accumulators: Sequence[torch.Tensor] = (),
    tile_block: int | None = None,
) -> None:
    """Launch the ``like.dtype`` overload of ``kernel`` over ``dim`` threads on ``like``'s device.

    The kernel's arguments are ``inputs``, then ``outputs``, then ``accumulators``, in its
    signature's order (as ``wp.launch(kernel, dim, inputs=..., outputs=...)`` lays them out).

    Args:
        kernel: A generic kernel (``Any`` scalars/arrays) defined at module level.
        dim: Launch grid.
        inputs: The arguments the kernel reads: tensors (passed as C descriptors; contiguous
            where they hold vec3/mat33 elements) or Python numbers.  A buffer the kernel reads
            and then overwrites (an upstream gradient it sums into in place) is an input.
        like: A tensor whose dtype picks the overload and whose device/stream runs the kernel.
        outputs: Tensors the kernel writes in full, every element, without reading them.
            With ``FILL_OUTPUTS_WITH_NAN`` on they are NaN-filled first (tests do this).
        accumulators: Tensors the kernel adds into (zero on entry: atomics, or a thread's own
            ``+=``); never pre-filled.
        tile_block: For a block-cooperative (tile) kernel: threads per block, appended to
            ``dim`` as ``wp.launch_tiled`` does.  On the CPU a block is one thread (Warp's
            default there), so such kernels must loop over ``wp.block_dim()``.
    """
    dims = (dim,) if isinstance(dim, int) else tuple(dim)
    if 0 in dims:
        return
    if FILL_OUTPUTS_WITH_NAN:
        for out in outputs:
            out.fill_(math.nan if out.is_floating_point() else torch.iinfo(out.dtype).min)
    args = [*inputs, *outputs, *accumulators]
    device = like.device
    if tile_block is not None:
        tile_block = tile_block if device.type == "cuda" else 1
        dims = (*dims, tile_block)
    stream = None
    if device.type == "cuda":
        stream = _stream(device, torch.cuda.current_stream(device).cuda_stream)
    overload = specialise(kernel, like.dtype)
    cache = _LAUNCHES.__dict__.setdefault("by_key", {})
    key = (overload, device, dims)
    recorded = cache.get(key)
    if recorded is None:
        if len(cache) >= _MAX_RECORDED:
            cache.clear()
        if tile_block is not None:
            block = tile_block
        else:
            block = _block_dim(math.prod(dims), device) if device.type == "cuda" else None
        recorded = cache[key] = _RecordedLaunch(overload, dims, args, _folded_dims(kernel), _device(device), block)
    else:
        recorded.update(args)
    if _profiler.__dict__.get("_is_profiler_enabled"):
        # Under torch.profiler (coin-warp profile fit) each launch is a range named after its
        # kernel, so Warp's work is named on the CPU too (on CUDA the kernel is also its own row).
        with torch.profiler.record_function(f"warp:{kernel.key}"):
            recorded.command.launch(stream)
        return
    recorded.command.launch(stream)


# A launch through wp.launch re-packs every argument (~5 us each here; the loss kernels take
# ~20).  So each (overload, device, grid) is recorded once as a wp.Launch and later calls
# only rewrite the pointers, shapes and numbers that changed in its parameter block; CUDA
# copies the block when the kernel is enqueued and a CPU launch runs synchronously, so
# rewriting it after ``launch`` returns is safe.  One cache per thread: torch runs CUDA
# backward passes on a worker thread of its own.
_LAUNCHES = threading.local()
_MAX_RECORDED = 512
# the element strides of an element kind's trailing dimensions when they are packed
_PACKED_STRIDES = {0: (), 1: (1,), 2: (3, 1)}


@functools.cache
def _multiprocessors(device: torch.device) -> int:
    return torch.cuda.get_device_properties(device).multi_processor_count


def _block_dim(threads: int, device: torch.device) -> int:
    """Threads per CUDA block: Warp's 256, unless that leaves multiprocessors idle.

    Many kernels here run a thread per frame: 1024 threads are 4 blocks of 256, i.e. 4 of an
    H100's 132 multiprocessors, and such latency-bound threads then queue on those few.  The
    largest of 256/128/64/32 that still gives every multiprocessor a block spreads them out
    (only these four sizes: Warp builds a module per block size).
    """
    sms = _multiprocessors(device)
    for block in (256, 128, 64):
        if -(-threads // block) >= sms:
            return block
    return 32


class _RecordedLaunch:
    def __init__(
        self, overload: wp.Kernel, dims: tuple, args: Sequence[object], folded: tuple, device, block_dim: int | None
    ) -> None:
        if len(args) != len(overload.adj.args):
            raise RuntimeError(f"{overload.key}: expected {len(overload.adj.args)} arguments, got {len(args)}")
        self.folded = folded
        self.ndims = tuple(a.type.ndim if wp.types.is_array(a.type) else None for a in overload.adj.args)
        inputs = [as_warp(a, f) if isinstance(a, torch.Tensor) else a for a, f in zip(args, folded, strict=True)]
        self.command = wp.launch(overload, dim=dims, inputs=inputs, device=device, record_cmd=True, block_dim=block_dim)
        self.seen = [self._layout(a, i) if isinstance(a, torch.Tensor) else a for i, a in enumerate(args)]

    def _layout(self, tensor: torch.Tensor, index: int) -> tuple:
        """(pointer, shape, strides) of ``tensor``, checked against the kernel's argument."""
        ndim = tensor.dim() - self.folded[index]
        label = self.command.kernel.adj.args[index].label
        if ndim != self.ndims[index]:
            raise RuntimeError(
                f"{self.command.kernel.key}: argument {label!r} expects {self.ndims[index]} dimension(s), got {ndim}"
            )
        if tensor.stride()[ndim:] != _PACKED_STRIDES[self.folded[index]]:
            raise RuntimeError(
                f"{self.command.kernel.key}: argument {label!r} needs its vec3/mat33 elements packed (contiguous)"
            )
        return tensor.data_ptr(), tensor.shape, tensor.stride()

    def update(self, args: Sequence[object]) -> None:
        params = self.command.params
        seen = self.seen
        for i, a in enumerate(args):
            if isinstance(a, torch.Tensor):
                old = seen[i]
                if not isinstance(old, tuple):
                    raise RuntimeError(f"{self.command.kernel.key}: argument {i} was a number, now a tensor")
                ptr, shape, strides = a.data_ptr(), a.shape, a.stride()
                if ptr == old[0] and shape == old[1] and strides == old[2]:
                    continue  # the common case in a loop: same buffers as last time
                layout = self._layout(a, i)
                slot = params[i + 1]
                slot.data = ptr
                if shape != old[1] or strides != old[2]:
                    size = a.element_size()
                    for d in range(self.ndims[i]):
                        slot.shape[d] = shape[d]
                        slot.strides[d] = strides[d] * size
                seen[i] = layout
            elif a != seen[i] or type(a) is not type(seen[i]):
                self.command.set_param_at_index(i, a)
                seen[i] = a


def check_float_like(name: str, x: torch.Tensor, like: torch.Tensor) -> None:
    """Raise InputError unless ``x`` has ``like``'s floating dtype (float32/float64) and device."""
    if like.dtype not in SCALARS:
        raise InputError(f"{name}: expected float32 or float64, got {like.dtype}")
    if x.dtype != like.dtype:
        raise InputError(f"{name}: expected dtype {like.dtype} (like the other inputs), got {x.dtype}")
    if x.device != like.device:
        raise InputError(f"{name}: expected a tensor on {like.device} (like the other inputs), got {x.device}")
