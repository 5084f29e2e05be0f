"""Fitting a whole dataset: every observations bundle under a folder, one after another.

``coin-warp fit-dataset ROOT --out OUT`` finds each ``observations.npz`` below ROOT and fits
it into ``OUT/<its folder relative to ROOT>/`` (result.npz, losses.png, checkpoints, and
metrics.json where a ``ground_truth.npz`` lies beside it, as ``coin-warp synth`` and
``scripts/make_benchmark.py`` write them).  The body model and the prior are loaded once.
The run can be stopped and started again at will: a sequence with a result is skipped, one
with a checkpoint resumes from it.  A sequence that fails (bad input, a missing file) is
recorded with its error and the others go on.  ``OUT/summary.json`` and ``summary.csv``
list every sequence's status, time, scale and metrics, rewritten after each sequence.
"""
from __future__ import annotations

import csv
import json
import logging
import os
import time
from pathlib import Path

from tqdm.auto import tqdm

from coin_warp.atomic import atomic_path
from coin_warp.validate import InputError

log = logging.getLogger(__name__)

OBSERVATIONS = "observations.npz"
GROUND_TRUTH = "ground_truth.npz"
RESULT = "result.npz"
SUMMARY_JSON = "summary.json"
SUMMARY_CSV = "summary.csv"


def find_sequences(root: str | os.PathLike, name: str = OBSERVATIONS) -> list[Path]:
    """Every file called ``name`` below ``root`` (recursively), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset folder not found: {root}")
    found = sorted(root.rglob(name))
    if not found:
        raise InputError(f"{root}: no {name} below it (expected one observations bundle per sequence folder)")
    return found


def fit_sequence(observations_path: Path, out_dir: Path, config, *, prior, body, progress: bool = False) -> dict:
    """Fit one bundle into ``out_dir`` (resuming a checkpoint there); returns its summary row."""
    from coin_warp.data.observations import Observations
    from coin_warp.fit.checkpoint import CHECKPOINT_FILE
    from coin_warp.fit.cli import fit_and_write

    start = time.perf_counter()
    obs = Observations.load(observations_path)
    truth_path = observations_path.parent / GROUND_TRUTH
    truth = None
    if truth_path.is_file():
        from coin_warp.data.synth.simulate import GroundTruth

        truth = GroundTruth.load(truth_path)
    resume = (out_dir / CHECKPOINT_FILE).is_file()  # an interrupted run of this sequence
    result, metrics = fit_and_write(obs, out_dir, config, prior=prior, body=body, resume=resume, truth=truth, progress=progress)
    row = {"frames": obs.num_frames, "scale": float(result.scale)}
    if metrics is not None:
        row.update(metrics["result"])
    row["seconds"] = round(time.perf_counter() - start, 2)
    return row


def fit_dataset(root, out, config, *, prior=None, body=None, progress: bool = True) -> list[dict]:
    """Fit every sequence below ``root`` into ``out`` (see the module doc); returns the summary rows."""
    from coin_warp.body import load_body_model
    from coin_warp.prior import load_default_prior

    root, out = Path(root), Path(out)
    sequences = find_sequences(root)
    out.mkdir(parents=True, exist_ok=True)
    body = body if body is not None else load_body_model(device=config.device)
    prior = prior if prior is not None else load_default_prior(device=config.device)
    rows = []
    bar = tqdm(sequences, desc="fit dataset", unit="sequence", disable=not progress)
    for path in bar:
        name = path.parent.relative_to(root).as_posix() or "."
        bar.set_postfix_str(name)
        target = out / name
        row = {"sequence": name, "observations": str(path)}
        if (target / RESULT).is_file():
            row.update(status="done before", **_previous(target))
        else:
            target.mkdir(parents=True, exist_ok=True)
            try:
                row.update(status="fitted", **fit_sequence(path, target, config, prior=prior, body=body))
            except (InputError, FileNotFoundError, ValueError, KeyError) as error:  # bad input: record, go on
                log.error("%s: %s", name, error)
                row.update(status="failed", error=f"{type(error).__name__}: {error}")
        rows.append(row)
        write_summary(rows, out)
    return rows


def _previous(target: Path) -> dict:
    """What a finished sequence's folder says of it: its scale and, if any, its metrics."""
    import numpy as np

    row = {}
    with np.load(target / RESULT) as result:
        if "scale" in result:
            row["scale"] = float(result["scale"])
    metrics = target / "metrics.json"
    if metrics.is_file():
        row.update(json.loads(metrics.read_text())["result"])
    return row


def write_summary(rows: list[dict], out: Path) -> None:
    """summary.json (the rows) and summary.csv (one line a sequence), each written whole then renamed."""
    with atomic_path(out / SUMMARY_JSON) as tmp:
        tmp.write_text(json.dumps(rows, indent=1))
    columns = list(dict.fromkeys(k for row in rows for k in row))
    with atomic_path(out / SUMMARY_CSV) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def print_summary(rows: list[dict]) -> None:
    metrics = ("wa_mpjpe_mm", "w_mpjpe_mm", "camera_ate_mm", "scale_error_percent")  # coin_warp.eval's keys
    print(f"{'sequence':<28}{'status':<13}{'seconds':>9}" + "".join(f"{m:>21}" for m in metrics))
    for row in rows:
        values = "".join(f"{row[m]:>21.2f}" if m in row else f"{'-':>21}" for m in metrics)
        seconds = f"{row['seconds']:>9.1f}" if "seconds" in row else f"{'-':>9}"
        print(f"{row['sequence']:<28}{row['status']:<13}{seconds}{values}")
        if row["status"] == "failed":
            print(f"    {row['error']}")
    scored = [r for r in rows if all(m in r for m in metrics)]
    if len(scored) > 1:
        means = "".join(f"{sum(r[m] for r in scored) / len(scored):>21.2f}" for m in metrics)
        print(f"{f'mean of {len(scored)}':<28}{'':<13}{'':>9}{means}")
