"""Several fits as one optimisation (``coin-warp fit-dataset --batch N``).

N sequences under one FitConfig step in lockstep. Each step evaluates every fit's terms, runs
COIN-SDS's denoising loop once over all their windows (``sds_term.distill_together``: the
denoiser is the step's cost, and one pass over the union of windows replaces N smaller ones),
takes one backward pass through the sum of their losses, then each fit's own Adam step. On CUDA
(``compile`` "auto" or "graph") that whole step is one CUDA graph per stage and membership
(``captured.CapturedBatchStep``), replayed; elsewhere it runs eagerly.

The fits share no variable and Adam works per element, so each fit takes the path it takes
alone: the same draws (each from its own generator, in its own order), the same steps, the same
checkpoints in its own folder; only the batched denoiser's float rounding differs. A fit
resumed from a checkpoint further on sits out the steps it has already taken. A fit that fails
on its own (a loss turned non-finite, a bad bundle) leaves the batch with its error and the
others go on; an error in the shared denoising pass or backward fails the fits that were in it.

Stages that sample instead of taking Adam steps (``guided-sampling``, ``noise-optimization``)
are not batched: their sampler owns the step.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from tqdm.auto import tqdm

from coin_warp.fit import fitter as single
from coin_warp.fit.config import FitConfig, Stage
from coin_warp.fit.fitter import FitResult, Progress, Run, StageLoop
from coin_warp.fit.sds_term import distill_together
from coin_warp.phases import phase
from coin_warp.validate import InputError

log = logging.getLogger(__name__)


@dataclass
class BatchItem:
    """One sequence of a batch: its observations, its output folder and whether to resume there."""

    observations: object  # an Observations
    out_dir: str | None = None
    resume: bool = False
    observations_path: str | None = None


@dataclass
class _Member:
    index: int  # the item's position in the batch
    run: Run
    state: Progress


def sampled_stages(config: FitConfig) -> list[str]:
    """The names of the stages that sample (and so cannot be batched)."""
    return [s.name for s in config.stages if s.kind != "adam"]


def fit_batch(
    items: list[BatchItem],
    config: FitConfig | None = None,
    *,
    prior=None,
    body=None,
    progress: bool = True,
    prior_path=None,
) -> list[FitResult | BaseException]:
    """Fit every item's observations under one ``config`` in one optimisation.

    Returns, in the items' order, each fit's FitResult or the exception that ended it (the
    others are not stopped by it). Interrupts (Ctrl-C) are not caught. Raises
    ``memory.BatchTooLarge`` before any work when the device cannot hold the batch. ``prior``, ``body``:
    loaded once when None; ``progress``: one bar over the schedule's steps.
    """
    config = config or FitConfig()
    if not isinstance(config, FitConfig):
        raise InputError(f"config: expected a FitConfig, got {type(config).__name__}")
    config.check()
    sampled = sampled_stages(config)
    if sampled:
        raise InputError(
            f"config: the stages {sampled} sample with the prior instead of taking Adam steps; such methods "
            "fit one sequence at a time (without --batch)"
        )
    if not items:
        return []
    if len(items) > 1:  # one alone is checked as any fit is
        _check_memory(items, config, prior)
    outcomes: list[FitResult | BaseException | None] = [None] * len(items)
    members = []
    for i, item in enumerate(items):
        try:
            member = _start(i, item, config, body, prior, prior_path)
            body, prior = member.run.body, member.run.prior  # loaded once, by the first
            members.append(member)
        except Exception as error:  # this sequence cannot start: the others still fit
            log.warning("batch: sequence %d failed to start: %s: %s", i, type(error).__name__, error)
            outcomes[i] = error
    bar = tqdm(total=config.total_steps, desc=f"fit {len(members)} sequences", unit="step", disable=not progress,
               leave=False)  # fmt: skip
    try:
        for index, stage in enumerate(config.stages):
            members = _run_stage(members, index, stage, outcomes, bar)
    finally:
        bar.close()
    for member in members:
        outcomes[member.index] = single.result(member.run, member.state)
    return outcomes


def _check_memory(items: list[BatchItem], config: FitConfig, prior) -> None:
    """Refuse, before any work, a batch the device cannot hold (``memory.BatchTooLarge``).

    Each fit's own check (``fitter.prepare``) still runs; this one adds them up. Items that hold
    no Observations are left to fail on their own, when they start.
    """
    from coin_warp.data.observations import Observations
    from coin_warp.fit.memory import check_batch_memory, prior_sizes

    fits = [(obs.num_frames, len(obs.scene_points) if obs.has_scene else 0)
            for obs in (item.observations for item in items) if isinstance(obs, Observations)]  # fmt: skip
    sizes = prior_sizes(prior) if prior is not None else {}
    check_batch_memory(fits, config.device, overlap=config.overlap, **sizes)


def _start(i: int, item: BatchItem, config: FitConfig, body, prior, prior_path) -> _Member:
    """The prepared run of one item, resumed or initialised (the denoised init included)."""
    checked = single._checked(item.observations, config, item.out_dir, item.resume)
    body, prior = single._models(checked, body, prior, fps=item.observations.fps)
    run = single.prepare(item.observations, checked, body, prior, item.out_dir, item.observations_path, prior_path)
    state = single.resume_from_checkpoint(run) if item.resume else None
    if state is None:
        state = single.initialise(run)
    single._write_config(run)
    run.objective = single.build_objective(run)
    return _Member(i, run, state)


def _run_stage(members: list[_Member], index: int, stage: Stage, outcomes: list, bar) -> list[_Member]:
    """Stage ``index`` for every member at it; returns the members still fitting."""
    loops: dict[int, StageLoop] = {}
    alive = {m.index: m for m in members}

    def fail(member_index: int, error: BaseException) -> None:
        log.warning("batch: sequence %d failed: %s: %s", member_index, type(error).__name__, error)
        outcomes[member_index] = error
        alive.pop(member_index, None)
        loops.pop(member_index, None)

    for m in members:
        if m.state.stage != index:
            continue  # resumed past this stage
        try:
            loops[m.index] = StageLoop(m.run, index, m.state, tqdm(disable=True), None)  # the batch has the bar
        except Exception as error:
            fail(m.index, error)
    graph_mode = bool(members) and members[0].run.config.step_mode == "graph"
    captured = None  # the CapturedBatchStep of the members now taking steps (compile "graph")
    for step in range(stage.steps):
        taking = [(i, loop) for i, loop in loops.items() if step >= loop.first]
        if taking:
            if graph_mode and all(loop.optimizer is not None for _, loop in taking):
                if captured is None or captured.members != tuple(i for i, _ in taking):
                    captured = _captured(taking, stage, fail)  # a fit left or joined: another graph
                step_fn = captured
            else:
                step_fn = lambda taking=taking: _step_together(taking, stage, fail)  # noqa: E731
            with phase("step"):
                losses = step_fn()
            for i, loop in taking:
                if i not in loops or i not in losses:
                    continue
                try:
                    loop.done(step, losses[i])
                except Exception as error:  # a non-finite loss: this fit ends, its last checkpoint kept
                    fail(i, error)
        bar.update(1)
        bar.set_postfix_str(f"{stage.name}, {len(loops)} fitting")
    for i, loop in list(loops.items()):
        try:
            loop.finish()
        except Exception as error:
            fail(i, error)
    return [m for m in members if m.index in alive]


def _captured(taking: list[tuple[int, StageLoop]], stage: Stage, fail):
    """The captured step of these members ("auto" chose it: a refused capture falls back to eager steps).

    The graph records the eager step itself on the draws made outside it, with no failure
    isolation: an error there is the capture's (the warm-up steps have already isolated each fit's).
    """
    from coin_warp.fit.captured import CapturedBatchStep

    strict = taking[0][1].run.config.compile == "graph"
    return CapturedBatchStep(
        dict(taking), stage, eager=lambda: _step_together(taking, stage, fail),
        record=lambda draws: _step_together(taking, stage, _raise, draws), strict=strict,
    )  # fmt: skip


def _raise(index: int, error: BaseException) -> None:
    """A ``fail`` for ``_step_together`` that isolates nothing: the error propagates."""
    raise error


def _step_together(
    taking: list[tuple[int, StageLoop]], stage: Stage, fail, draws: dict | None = None
) -> dict[int, dict[str, torch.Tensor]]:
    """One Adam step of every fit in ``taking``: their weighted terms (detached) by member index.

    ``fail(index, error)`` takes a fit's error (the batch goes on without it); ``draws``: each
    member's COIN-SDS draws by index, made beforehand (a captured step's), or None to draw now.
    """
    forward: dict[int, tuple[StageLoop, object]] = {}
    for i, loop in taking:
        try:
            if loop.optimizer is not None:
                loop.optimizer.zero_grad(set_to_none=True)
            with phase("variables"):
                forward[i] = (loop, loop.run.variables.motion())
        except Exception as error:
            fail(i, error)
    distilled: dict[int, object] = {}
    terms = {i: loop.run.objective.sds for i, (loop, _) in forward.items()}
    if "coin_sds" in stage.active_terms() and forward and all(t is not None for t in terms.values()):
        keys = list(forward)
        try:
            with phase("coin_sds"):
                together = distill_together([terms[i] for i in keys], [forward[i][1] for i in keys],
                                            None if draws is None else [draws[i] for i in keys])  # fmt: skip
            distilled = dict(zip(keys, together, strict=True))
        except Exception as error:  # the shared pass: every fit in it fails
            for i in keys:
                fail(i, error)
            return {}
    losses: dict[int, dict[str, torch.Tensor]] = {}
    for i, (loop, motion) in list(forward.items()):
        try:
            losses[i] = loop.run.objective(stage, motion=motion, distilled=distilled.get(i))
        except Exception as error:
            fail(i, error)
    totals = {i: sum(x.values()) for i, x in losses.items() if x and forward[i][0].optimizer is not None}
    graded = {i: t for i, t in totals.items() if t.requires_grad}
    if graded:
        try:
            with phase("backward"):
                torch.stack(list(graded.values())).sum().backward()
        except Exception as error:
            for i in graded:
                fail(i, error)
            return {}
        with phase("optimizer"):
            for i in graded:
                forward[i][0].optimizer.step()
    return {i: {k: t.detach() for k, t in x.items()} for i, x in losses.items()}


__all__ = ["BatchItem", "fit_batch", "sampled_stages"]
