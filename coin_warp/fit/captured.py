"""A stage's whole Adam step captured as one CUDA graph and replayed (``FitConfig.compile = "graph"``).

On a GPU a fitting step is host-bound: the forward (COIN-SDS's denoising loop, the body model,
the Warp loss kernels), autograd's backward and Adam's update are several thousand small
launches from Python. Here the whole step, the update included, is recorded once per stage with
``torch.cuda.graph`` and each later step is one replay; no compiler is involved, the kernels
are the eager ones (``torch.compile``'s CUDA-graph modes are ``coin_warp.fit.compiled``).

What makes the step capturable (each kept so, and tested on the CPU where it can be):

- nothing in it waits for the host or copies host data to the device: the losses stay on the
  device (the fitter copies them out every ``sync_every`` steps), the window plan's tables and
  every other constant are built before the step (``WindowPlan.prepare``, the objective's);
- Warp launches on the stream torch runs on (``kernels/launching.py``), the capture's stream
  while capturing;
- Adam is made ``capturable`` (its step counts on the device) and the gradients are the graph's
  own buffers: they are not freed between replays, each replay overwrites them;
- COIN-SDS's draws of t and noise are made outside the graph, from the fit's generator in the
  order an eager step takes them (``Objective.draws``), and copied into the graph's inputs, so a
  captured fit takes an eager fit's numbers;
- the first ``warmup`` steps of a stage run eagerly on a side stream, so that Adam's moments,
  cuBLAS's workspaces and the autograd engine's state exist before the capture; COIN-SDS's own
  graphed loop steps aside inside the capture (it is part of this graph then).

The step's parameters, Adam's state and the static inputs must keep their storage for the stage:
the fitter changes them only in place between steps.

A step that cannot be captured (something in it the capture refuses: a host copy, a sync) raises
with the stage named where "graph" was asked for; where "auto" chose it, the stage goes on with
eager steps (the capture ran nothing, so no step is lost or taken twice) and a warning says why.
"""

from __future__ import annotations

import logging

import torch

from coin_warp.phases import phase
from coin_warp.validate import InputError

log = logging.getLogger(__name__)


class CapturedStep:
    """One stage's optimisation step: eager for ``warmup`` steps, then replays of one CUDA graph.

    Args:
        run: the fitter's Run (its objective and generator).
        stage: the Stage (an Adam stage).
        optimizer: the stage's ``torch.optim.Adam``, made with ``capturable=True``.
        warmup: eager steps before the capture (at least 1).
        strict: raise where the step cannot be captured (else warn and take eager steps).
    """

    def __init__(self, run, stage, optimizer, warmup: int = 3, *, strict: bool = True) -> None:
        if warmup < 1:
            raise InputError(f"warmup: expected at least 1 eager step before the capture, got {warmup}")
        if optimizer is None:
            raise InputError("optimizer: a captured step needs the stage's optimiser (the stage has no parameters)")
        if not all(group.get("capturable", False) for group in optimizer.param_groups):
            raise InputError("optimizer: expected torch.optim.Adam(..., capturable=True) for a captured step")
        self.run, self.stage, self.optimizer, self.warmup, self.strict = run, stage, optimizer, warmup, strict
        self.device = optimizer.param_groups[0]["params"][0].device
        self.eager_steps = 0
        self.failed: str | None = None  # why the capture failed (the stage then steps eagerly)
        self.graph: torch.cuda.CUDAGraph | None = None
        self._draws = None  # the graph's draw inputs (copied into before each replay)
        self._losses: dict[str, torch.Tensor] = {}  # the graph's loss outputs (overwritten by each replay)
        self._stream: torch.cuda.Stream | None = None

    def __call__(self) -> dict[str, torch.Tensor]:
        """One step; the stage's weighted terms, detached and the caller's to keep."""
        from coin_warp.fit.fitter import optimisation_step

        if self.failed is not None:
            return optimisation_step(self.run, self.stage, self.optimizer)
        if self.graph is None and self.eager_steps < self.warmup:
            if self._stream is None:
                self._stream = torch.cuda.Stream(device=self.device)
            self._stream.wait_stream(torch.cuda.current_stream(self.device))
            with torch.cuda.stream(self._stream):
                losses = optimisation_step(self.run, self.stage, self.optimizer)
            torch.cuda.current_stream(self.device).wait_stream(self._stream)
            self.eager_steps += 1
            return losses
        if self.graph is None:
            state = self.run.generator.get_state()  # the draws of a step whose capture fails are drawn again
            draws = self.run.objective.draws(self.stage)
            try:
                with torch.cuda.device(self.device):
                    self._capture(draws)
            except RuntimeError as error:  # _capture sets the graph and its outputs only when it succeeds
                self.run.generator.set_state(state)
                reason = str(error).splitlines()[0] if str(error) else type(error).__name__
                if self.strict:
                    raise RuntimeError(
                        f"compile 'graph': {self.stage.name}'s step could not be captured as a CUDA graph "
                        f"({reason}); run with --set compile=eager"
                    ) from error
                self.failed = reason
                log.warning("%s: the step could not be captured as a CUDA graph (%s); it runs eagerly",
                            self.stage.name, reason)  # fmt: skip
                return optimisation_step(self.run, self.stage, self.optimizer)
        else:  # the graph's draw inputs hold the capture's own draws the first time, new ones after
            draws = self.run.objective.draws(self.stage)
            if draws is not None:
                for static, new in zip(self._draws, draws, strict=True):
                    static.copy_(new)
        with phase("replay"):
            self.graph.replay()
        return {k: t.clone() for k, t in self._losses.items()}

    def _capture(self, draws) -> None:
        """Record the step (the capture runs nothing: the replay that follows takes the step)."""
        self._draws = None if draws is None else tuple(t.clone() for t in draws)
        self.optimizer.zero_grad(set_to_none=True)  # the backward inside the capture makes them, graph-owned
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            losses = self.run.objective(self.stage, draws=self._draws)
            if losses:
                total = sum(losses.values())
                if total.requires_grad:
                    total.backward()
                    self.optimizer.step()
        self._losses = {k: t.detach() for k, t in losses.items()}
        self.graph = graph


__all__ = ["CapturedStep"]
