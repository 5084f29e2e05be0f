"""Named phases of a fit's step, for profilers and timers; next to free when nobody listens.

The fitter marks the parts of one optimisation step (``coin_warp/fit/fitter.py``,
``coin_warp/fit/objective.py``):

    stage                       one stage of Adam (around its steps and its last host copy)
      step                      one optimisation step (the host copy of the losses lies between steps)
        variables               the world motion from the optimised variables
        coin_sds                COIN-SDS: the denoising loop, its loss, H~0's contact labels
        body                    the body model: world joints (and keypoint vertices)
        losses                  the camera view and every other weighted term (Warp loss kernels)
        backward                autograd's backward pass of the step's total
        optimizer               Adam's update
        replay                  the whole step replayed as one CUDA graph (FitConfig.compile = "graph":
                                the phases above then run inside it, unseen)

    with phase("body"):
        joints = ...

``phase(name)`` costs one check when nothing listens. Under ``torch.profiler`` each phase is a
``record_function`` range of that name (``coin-warp profile fit`` reads them); with
``COIN_WARP_NVTX=1`` also an NVTX range (Nsight Systems); and a listener installed with
``listening(listener)`` (``coin-warp bench fit``'s timers) is told of every phase's start and end.
Inside a CUDA graph's capture, phases are only marked: what is captured is replayed later, outside them.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Protocol

import torch
import torch.autograd.profiler as _autograd_profiler

# The phases inside a step, in the order a step runs them (a step's remaining time is host work).
STEP_PHASES = ("variables", "coin_sds", "body", "losses", "backward", "optimizer", "replay")
STAGE, STEP = "stage", "step"


class Listener(Protocol):
    """Told of each phase's start and end (``coin_warp.bench.fit`` times them)."""

    def enter(self, name: str) -> None:
        """The phase ``name`` starts."""

    def exit(self, name: str) -> None:
        """The phase ``name`` ends."""


_listener: Listener | None = None
_nvtx = os.environ.get("COIN_WARP_NVTX", "") not in ("", "0")
_NOTHING = contextlib.nullcontext()


def profiler_active() -> bool:
    """Whether torch.profiler (or the autograd profiler) is recording now."""
    flag = getattr(_autograd_profiler, "_is_profiler_enabled", None)
    if flag is None:  # another torch layout: ask the C++ side (~0.4 us)
        return bool(torch._C._autograd._profiler_enabled())
    return bool(flag)


class _Phase:
    __slots__ = ("name", "_range", "_nvtx")

    def __init__(self, name: str) -> None:
        self.name = name
        self._range = None
        self._nvtx = False

    # The listener is told outside the ranges: a listener may step torch.profiler's schedule
    # (coin-warp profile fit), which must not happen inside an open range.
    def __enter__(self) -> None:
        if _listener is not None:
            _listener.enter(self.name)
        if profiler_active():
            self._range = torch.profiler.record_function(self.name)
            self._range.__enter__()
        if _nvtx and torch.cuda.is_available():
            torch.cuda.nvtx.range_push(self.name)
            self._nvtx = True

    def __exit__(self, *exc) -> None:
        if self._nvtx:
            torch.cuda.nvtx.range_pop()
        if self._range is not None:
            self._range.__exit__(*exc)
        if _listener is not None:
            _listener.exit(self.name)


def phase(name: str):
    """A context manager marking the phase ``name`` (see the module docstring); a no-op when nobody listens."""
    if _listener is None and not _nvtx and not profiler_active():
        return _NOTHING
    return _Phase(name)


@contextlib.contextmanager
def listening(listener: Listener) -> Iterator[Listener]:
    """Tell ``listener`` of every phase while the block runs (one listener at a time)."""
    global _listener
    if _listener is not None:
        raise RuntimeError("phases: a listener is already installed")
    _listener = listener
    try:
        yield listener
    finally:
        _listener = None


__all__ = ["STAGE", "STEP", "STEP_PHASES", "Listener", "listening", "phase", "profiler_active"]
