r"""Where one fitting step stops being one graph: torch.compile's graph breaks in a stage's objective.

A whole-step CUDA graph or ``torch.compile(fullgraph=True)`` needs the step's forward to trace
as one program. This runs ``torch._dynamo.explain`` (with dynamo's ``graph_breaks`` log recorded,
which names each break's place and reason) on one evaluation of a stage's weighted loss
(COIN-SDS, the body model and every loss term, as ``coin_warp.fit.objective.Objective`` computes
them) of a synthetic sequence, twice: the first call would also trace any one-time set-up left
(caches filled on first use; the objective builds its tables before it); the second is the
steady step. It prints, for the second, the number of graphs and breaks and each break's place
and reason, most frequent first.

    python scripts/graph_breaks.py --frames 40 --stage 3 --out study/graph_breaks_cpu.json
    python scripts/graph_breaks.py --device cuda --frames 160

Some breaks are device-specific: checks that run on the CPU only (a sync on a GPU) break there.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import sys
from collections import Counter
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

ROOT = str(Path(__file__).resolve().parent.parent) + os.sep


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=40, help="frames of the synthetic walk")
    parser.add_argument("--points", type=int, default=300, help="scene points")
    parser.add_argument("--stage", type=int, default=3, help="the stage whose objective is traced (1-3)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--prior", help="a trained prior's folder (default: the shipped prior)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a fit setting")
    parser.add_argument("--out", help="JSON file to write")
    return parser.parse_args(argv)


BREAK_LOGGER = "torch._dynamo.symbolic_convert.__graph_breaks"
_AT = re.compile(r"in user code at (\S+):(\d+)")


class BreakRecorder(logging.Handler):
    """Collects the graph breaks dynamo logs (its ``graph_breaks`` artifact): place and reason of each."""

    def __init__(self) -> None:
        super().__init__()
        self.breaks: list[tuple[str, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        """Keep the place and reason of a graph-break record (other records are ignored)."""
        text = record.getMessage()
        where = _AT.search(text)
        if where is None:
            return
        path = os.path.normpath(where.group(1)).replace(ROOT, "")
        lines = [line.strip() for line in text.split("Graph Break Reason:", 1)[-1].splitlines() if line.strip()]
        # the first line names the kind ("... a function call ..."); the next says what broke
        reason = " ".join(lines[1:2] or lines[:1])[:200]
        self.breaks.append((f"{path}:{where.group(2)}", reason))


def explain_recording(fn, *args):
    """``torch._dynamo.explain(fn)(*args)`` with every graph break's place and reason recorded from dynamo's log."""
    import torch._dynamo as dynamo
    import torch._logging

    recorder = BreakRecorder()
    torch._logging.set_logs(graph_breaks=True)
    logger = logging.getLogger(BREAK_LOGGER)
    kept, logger.handlers = logger.handlers, [recorder]
    try:
        explained = dynamo.explain(fn)(*args)
    finally:
        logger.handlers = kept
        torch._logging.set_logs()
    return explained, recorder.breaks


def places(recorded: list[tuple[str, str]]) -> list[dict]:
    """The recorded breaks as [{place, reason, count}], most frequent first."""
    counts = Counter(recorded)
    return [{"place": p, "reason": r, "count": n} for (p, r), n in counts.most_common()]


def print_places(rows: list[dict]) -> None:
    """One line per ``places`` row: count, place, reason."""
    for item in rows:
        print(f"{item['count']:4d}  {item['place']}  {item['reason']}")


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch
    import torch._dynamo as dynamo

    from coin_warp.atomic import write_json
    from coin_warp.body import load_body_model
    from coin_warp.config import apply_overrides, from_data, to_data
    from coin_warp.data.synth.world import SequenceSpec, synthesize
    from coin_warp.fit import fitter
    from coin_warp.fit.config import FitConfig
    from coin_warp.prior import load_default_prior, load_prior
    from coin_warp.validate import InputError

    base = FitConfig(device=args.device, seed=0).with_steps(1)
    config = from_data(FitConfig, apply_overrides(to_data(base), args.set), "config")
    if not 1 <= args.stage <= len(config.stages):
        raise InputError(f"--stage: expected 1..{len(config.stages)}, got {args.stage}")
    body = load_body_model(device=args.device)
    prior = load_prior(args.prior, device=args.device) if args.prior else load_default_prior(device=args.device)
    spec = SequenceSpec(seed=3, motion="walk", camera="tracking", num_frames=args.frames, num_points=args.points)
    obs, _ = synthesize(spec, body=body if args.device == "cpu" else load_body_model())  # made on the CPU
    run = fitter.prepare(obs, config, body, prior)
    fitter.initialise(run)
    run.objective = fitter.build_objective(run)
    stage = config.stages[args.stage - 1]

    def step(draws) -> torch.Tensor:
        return sum(run.objective(stage, draws=draws).values())

    dynamo.reset()
    # the step's draws are made before the traced part (a generator breaks it) and passed in
    first, first_recorded = explain_recording(step, run.objective.draws(stage))
    steady, recorded = explain_recording(step, run.objective.draws(stage))
    report = {
        "device": args.device, "frames": args.frames, "stage": stage.name, "terms": sorted(stage.active_terms()),
        "first_call": {
            "graphs": first.graph_count, "breaks": first.graph_break_count, "places": places(first_recorded)
        },
        "steady": {"graphs": steady.graph_count, "breaks": steady.graph_break_count, "places": places(recorded)},
    }  # fmt: skip
    print(f"{stage.name} on {args.device}, {args.frames} frames, terms {', '.join(report['terms'])}")
    print(f"first call: {first.graph_count} graphs, {first.graph_break_count} breaks (one-time set-up); where:")
    print_places(report["first_call"]["places"])
    print(f"steady step: {steady.graph_count} graphs, {steady.graph_break_count} breaks; where (count, place, reason):")
    print_places(report["steady"]["places"])
    if args.out:
        print("wrote", write_json(args.out, report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
