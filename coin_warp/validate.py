"""Input checks with errors a person can act on.

Every public entry point checks its inputs here before any kernel runs, so bad input gives
an error naming the argument, what was seen and what was expected -- never a traceback from
inside a kernel and never a silently wrong answer.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch


class InputError(ValueError):
    """An argument or a file field does not have the expected shape, type or values."""


def _shape_text(shape: Sequence[int | None | str]) -> str:
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"


def check_shape(name: str, x, shape: Sequence[int | None]) -> None:
    """Raise InputError unless ``x.shape`` matches ``shape`` (None matches any size)."""
    seen = tuple(x.shape)
    if len(seen) != len(shape) or any(s is not None and s != d for s, d in zip(shape, seen, strict=True)):
        raise InputError(f"{name}: expected shape {_shape_text(shape)}, got {seen}")


def check_finite(name: str, x) -> None:
    """Raise InputError if ``x`` holds NaN or inf, saying where the first one is."""
    if isinstance(x, torch.Tensor):
        bad = ~torch.isfinite(x.detach())
        if bool(bad.any()):
            where = tuple(int(i) for i in torch.nonzero(bad)[0].tolist())
            raise InputError(f"{name}: expected finite values, found {x.detach()[where].item()} at index {where}")
    else:
        arr = np.asarray(x)
        bad = ~np.isfinite(arr)
        if bad.any():
            where = tuple(int(i) for i in np.argwhere(bad)[0])
            raise InputError(f"{name}: expected finite values, found {arr[where]} at index {where}")


def check_tensor(
    name: str,
    x,
    shape: Sequence[int | None],
    *,
    finite: bool = True,
    floating: bool = True,
) -> torch.Tensor:
    """Check a tensor argument's type, shape and values; return it unchanged."""
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{name}: expected a torch.Tensor of shape {_shape_text(shape)}, got {type(x).__name__}")
    if floating and not x.is_floating_point():
        raise InputError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
    check_shape(name, x, shape)
    if finite:
        check_finite(name, x)
    return x


def check_all_finite(tensors: dict[str, torch.Tensor]) -> None:
    """Check several tensors for NaN/inf with a single device sync (cheap in hot loops on CUDA)."""
    if not tensors:
        return
    flags = torch.stack([torch.isfinite(t.detach()).all() for t in tensors.values()])
    if not bool(flags.all()):
        for name, t in tensors.items():
            check_finite(name, t)


def check_range(name: str, x, low: float, high: float) -> None:
    """Raise InputError unless every value of ``x`` lies in [low, high]."""
    arr = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    if arr.size and (arr.min() < low or arr.max() > high):
        raise InputError(f"{name}: expected values in [{low}, {high}], got values in [{arr.min()}, {arr.max()}]")
