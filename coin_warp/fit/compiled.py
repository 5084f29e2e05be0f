"""An Adam step's objective traced and compiled whole (``FitConfig.compile``).

The objective of a stage (forward: COIN-SDS's denoising loop, the body model, the loss
kernels as custom operators; and through AOTAutograd its backward) is one program for
``torch.compile``: a stage-3 step traces as one graph (scripts/graph_breaks.py). Two things
keep it so:

- The step's random draws (COIN-SDS's t and noise) come from the fit's ``torch.Generator``,
  which dynamo cannot trace; they are drawn before the compiled call, from the same generator
  in the same order (``Objective.draws``), and passed in as its arguments, so a compiled fit
  takes the numbers an eager one takes. (Handed over through an attribute that the traced call
  cleared, they died before dynamo built its guards on them: "reduce-overhead" on an H100.)
- Under "reduce-overhead" (inductor) and "cudagraphs" (the eager kernels) the step replays
  CUDA graphs, whose outputs the next replay overwrites: the step's losses are copied out
  before they are kept (``keeps_outputs``), and each step is marked as a new one for the graph
  trees. COIN-SDS's own captured denoising loop (``SDSConfig.cuda_graphs``) steps aside while
  dynamo traces.
"""

from __future__ import annotations

import torch

from coin_warp.fit.config import REPLAYING_MODES, TRACING_MODES
from coin_warp.validate import InputError


class CompiledObjective:
    """``objective(stage)`` compiled as ``how`` says (a ``TRACING_MODES`` entry)."""

    def __init__(self, objective, how: str) -> None:
        if how not in TRACING_MODES:
            raise InputError(f"compile: expected one of {TRACING_MODES}, got {how!r}")
        self.objective, self.how = objective, how
        # Each fit traces its own objective (its shapes and tables differ). The code cache is
        # cleared first, or a process fitting many sequences would reach dynamo's recompile
        # limit and fall back to eager without saying so.
        torch._dynamo.reset()
        if how in ("aot_eager", "cudagraphs"):
            self._fn = torch.compile(objective.__call__, backend=how)
        else:
            self._fn = torch.compile(objective.__call__, mode=how)

    @property
    def keeps_outputs(self) -> bool:
        """Whether the returned losses live in buffers the next step overwrites (copy them to keep them)."""
        return self.how in REPLAYING_MODES

    def __call__(self, stage) -> dict[str, torch.Tensor]:
        """The stage's weighted loss terms, as ``Objective.__call__`` returns them."""
        draws = self.objective.draws(stage)
        if self.keeps_outputs:
            torch.compiler.cudagraph_mark_step_begin()
        return self._fn(stage, draws=draws)


def compiled_objective(objective, how: str) -> CompiledObjective | None:
    """The compiled step objective, or None where ``how`` does not trace ("eager"; "graph" captures the eager step)."""
    return CompiledObjective(objective, how) if how in TRACING_MODES else None


__all__ = ["CompiledObjective", "compiled_objective"]
