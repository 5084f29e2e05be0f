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

``CapturedBatchStep`` does the same for a batch of fits (``fit-dataset --batch N``,
coin_warp.fit.batch): every fit's forward, COIN-SDS's one denoising pass over all their windows,
the one backward and every fit's Adam update in one graph. A batch's membership is part of its
graph: when a fit leaves it (failed) or joins it (resumed further on), the batch makes a new one.
"""

from __future__ import annotations

import logging

import torch

from coin_warp.phases import phase
from coin_warp.validate import InputError

log = logging.getLogger(__name__)


class _Captured:
    """A step function run eagerly for ``warmup`` steps on a side stream, then captured once and replayed.

    Subclasses say what a step is: ``_eager`` (a whole step, eagerly), ``_draws_now`` (its random
    draws, made outside the graph), ``_record`` (the step on given draws, recorded by the
    capture; returns its losses), ``_optimizers`` and ``_generators``.
    """

    def __init__(self, name: str, device, warmup: int, strict: bool) -> None:
        self.name, self.device, self.warmup, self.strict = name, device, warmup, strict
        self.eager_steps = 0
        self.failed: str | None = None  # why the capture failed (the steps are then eager)
        self.graph: torch.cuda.CUDAGraph | None = None
        self._draws: list[torch.Tensor] = []  # the graph's draw inputs (copied into before each replay)
        self._losses = None  # the graph's loss outputs (overwritten by each replay)
        self._stream: torch.cuda.Stream | None = None

    def __call__(self):
        """One step; its weighted terms, detached and the caller's to keep."""
        if self.failed is not None:
            return self._eager()
        if self.graph is None and self.eager_steps < self.warmup:
            if self._stream is None:
                self._stream = torch.cuda.Stream(device=self.device)
            self._stream.wait_stream(torch.cuda.current_stream(self.device))
            with torch.cuda.stream(self._stream):
                losses = self._eager()
            torch.cuda.current_stream(self.device).wait_stream(self._stream)
            self.eager_steps += 1
            return losses
        if self.graph is None:
            states = [g.get_state() for g in self._generators()]  # a refused capture's draws are drawn again
            draws = self._draws_now()
            try:
                with torch.cuda.device(self.device):
                    self._capture(draws)
            except RuntimeError as error:  # _capture sets the graph and its outputs only when it succeeds
                for generator, state in zip(self._generators(), states, strict=True):
                    generator.set_state(state)
                reason = str(error).splitlines()[0] if str(error) else type(error).__name__
                if self.strict:
                    raise RuntimeError(
                        f"compile 'graph': {self.name}'s step could not be captured as a CUDA graph "
                        f"({reason}); run with --set compile=eager"
                    ) from error
                self.failed = reason
                log.warning("%s: the step could not be captured as a CUDA graph (%s); it runs eagerly",
                            self.name, reason)  # fmt: skip
                return self._eager()
        else:  # the graph's draw inputs hold the capture's own draws the first time, new ones after
            for static, new in zip(self._draws, _tensors(self._draws_now()), strict=True):
                static.copy_(new)
        with phase("replay"):
            self.graph.replay()
        return _cloned(self._losses)

    def _capture(self, draws) -> None:
        """Record the step (the capture runs nothing: the replay that follows takes the step)."""
        draws = _map(draws, torch.Tensor.clone)
        for optimizer in self._optimizers():  # the backward inside the capture makes them, graph-owned
            optimizer.zero_grad(set_to_none=True)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            losses = self._record(draws)
        self._draws, self._losses, self.graph = _tensors(draws), losses, graph

    def _draws_now(self):
        raise NotImplementedError

    def _eager(self):
        raise NotImplementedError

    def _record(self, draws):
        raise NotImplementedError

    def _optimizers(self) -> list:
        raise NotImplementedError

    def _generators(self) -> list:
        raise NotImplementedError


class CapturedStep(_Captured):
    """One stage's optimisation step of one fit: eager for ``warmup`` steps, then replays of one CUDA graph.

    Args:
        run: the fitter's Run (its objective and generator).
        stage: the Stage (an Adam stage).
        optimizer: the stage's ``torch.optim.Adam``, made with ``capturable=True``.
        warmup: eager steps before the capture (at least 1).
        strict: raise where the step cannot be captured (else warn and take eager steps).
    """

    def __init__(self, run, stage, optimizer, warmup: int = 3, *, strict: bool = True) -> None:
        _check(optimizer, warmup)
        self.run, self.stage, self.optimizer = run, stage, optimizer
        super().__init__(stage.name, optimizer.param_groups[0]["params"][0].device, warmup, strict)

    def _eager(self) -> dict[str, torch.Tensor]:
        from coin_warp.fit.fitter import optimisation_step

        return optimisation_step(self.run, self.stage, self.optimizer)

    def _draws_now(self):
        return self.run.objective.draws(self.stage)

    def _record(self, draws) -> dict[str, torch.Tensor]:
        losses = self.run.objective(self.stage, draws=draws)
        if losses:
            total = sum(losses.values())
            if total.requires_grad:
                total.backward()
                self.optimizer.step()
        return {k: t.detach() for k, t in losses.items()}

    def _optimizers(self) -> list:
        return [self.optimizer]

    def _generators(self) -> list:
        return [self.run.generator]


class CapturedBatchStep(_Captured):
    """One stage's step of a batch of fits (coin_warp.fit.batch) as one CUDA graph.

    Args:
        loops: the members' ``StageLoop`` s by member index, every one taking this step (the
            graph holds exactly them: another membership needs another CapturedBatchStep).
        stage: the Stage (an Adam stage).
        eager: the batch's eager step (``batch._step_together`` with its failure handling),
            called with no arguments for the warm-up steps and after a refused capture.
        record: the same step on given draws (each member's, by index), errors raised: what
            the capture records.
        warmup, strict: as for ``CapturedStep``.

    A step returns each member's weighted terms by member index.
    """

    def __init__(self, loops: dict, stage, eager, record, warmup: int = 3, *, strict: bool = True) -> None:
        if not loops:
            raise InputError("loops: a captured batch step needs at least one fit")
        optimizers = [loop.optimizer for loop in loops.values() if loop.optimizer is not None]
        if len(optimizers) != len(loops):
            raise InputError("loops: every fit of a captured batch step needs its stage's optimiser")
        for optimizer in optimizers:
            _check(optimizer, warmup)
        self.loops, self.stage, self.eager, self.record = dict(loops), stage, eager, record
        self.members = tuple(self.loops)
        super().__init__(stage.name, optimizers[0].param_groups[0]["params"][0].device, warmup, strict)

    def _eager(self) -> dict[int, dict[str, torch.Tensor]]:
        return self.eager()

    def _draws_now(self):
        return {i: loop.run.objective.draws(self.stage) for i, loop in self.loops.items()}

    def _record(self, draws) -> dict[int, dict[str, torch.Tensor]]:
        return self.record(draws)

    def _optimizers(self) -> list:
        return [loop.optimizer for loop in self.loops.values()]

    def _generators(self) -> list:
        return [loop.run.generator for loop in self.loops.values()]


def _check(optimizer, warmup: int) -> None:
    if warmup < 1:
        raise InputError(f"warmup: expected at least 1 eager step before the capture, got {warmup}")
    if optimizer is None:
        raise InputError("optimizer: a captured step needs the stage's optimiser (the stage has no parameters)")
    if not all(group.get("capturable", False) for group in optimizer.param_groups):
        raise InputError("optimizer: expected torch.optim.Adam(..., capturable=True) for a captured step")


def _map(value, fn):
    """``fn`` on every tensor of a nest of tuples, lists and dicts (None and other leaves kept)."""
    if isinstance(value, torch.Tensor):
        return fn(value)
    if isinstance(value, (tuple, list)):
        return type(value)(_map(v, fn) for v in value)
    if isinstance(value, dict):
        return {k: _map(v, fn) for k, v in value.items()}
    return value


def _tensors(value) -> list[torch.Tensor]:
    """The tensors of a nest, in order."""
    found: list[torch.Tensor] = []
    _map(value, found.append)
    return found


def _cloned(value):
    return _map(value, torch.Tensor.clone)


__all__ = ["CapturedBatchStep", "CapturedStep"]
