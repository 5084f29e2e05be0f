"""Fitting a whole dataset: every observations bundle under a folder, one after another.

``coin-warp fit-dataset ROOT --out OUT`` finds each ``observations.npz`` below ROOT and fits
it into ``OUT/<its folder relative to ROOT>/`` (result.npz, losses.png, checkpoints, and
metrics.json where a ``ground_truth.npz`` lies beside it, as ``coin-warp synth`` and
``scripts/make_benchmark.py`` write them).  The body model and the prior are loaded once.

No one sequence ends the run: any exception while fitting it (a corrupt file, a loss that
turned non-finite, out of memory, an OS error) is recorded -- its type and message in the
sequence's summary row, and with the traceback in ``OUT/<sequence>/error.json`` -- and the
next sequence starts.  Only an interrupt (Ctrl-C) stops the run.

The run can be stopped and started again at will: a sequence with a result is skipped, one
with a checkpoint resumes from it, and one whose ``error.json`` records a failure is skipped
too (``retry_failed`` / ``--retry-failed`` fits it again).  ``OUT/summary.json`` and
``summary.csv`` list every sequence's status (``fitted``, ``done before``, ``failed``,
``failed before``), time, scale and metrics, rewritten after each sequence.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import time
import traceback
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
FAILURE = "error.json"  # in a sequence's folder: why it failed


def find_sequences(root: str | os.PathLike, name: str = OBSERVATIONS) -> list[Path]:
    """Every file called ``name`` below ``root`` (recursively), sorted."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise NotADirectoryError(f"dataset folder expected, {root} is a file")
    if not root.is_dir():
        raise FileNotFoundError(f"dataset folder not found: {root}")
    found = sorted(root.rglob(name))
    if not found:
        raise InputError(f"{root}: no {name} below it (expected one observations bundle per sequence folder)")
    return found


def fit_sequence(
    observations_path: Path, out_dir: Path, config, *, prior, body, progress: bool = False, callback=None
) -> dict:
    """Fit one bundle into ``out_dir`` (resuming a checkpoint there); returns its summary row.

    ``callback`` is the fitter's per-step callback (coin_warp.fit.fitter.fit), None for none.
    """
    from coin_warp.fit.cli import fit_and_write

    start = time.perf_counter()
    obs, truth = load_sequence(observations_path)
    result, metrics = fit_and_write(
        obs, out_dir, config, prior=prior, body=body, resume=interrupted(out_dir), truth=truth, progress=progress,
        callback=callback,
    )  # fmt: skip
    return fitted_row(obs, result, metrics, time.perf_counter() - start)


def load_sequence(observations_path: Path):
    """A sequence's observations and, where a ground_truth.npz lies beside them, its ground truth (else None)."""
    from coin_warp.data.observations import Observations
    from coin_warp.fit.cli import load_bundle

    obs = load_bundle(observations_path, "observations", Observations.load)
    truth_path = observations_path.parent / GROUND_TRUTH
    truth = None
    if truth_path.is_file():
        from coin_warp.data.synth.simulate import GroundTruth

        truth = load_bundle(truth_path, "ground truth", GroundTruth.load)
    return obs, truth


def interrupted(out_dir: Path) -> bool:
    """Whether ``out_dir`` holds an interrupted fit's checkpoint (the fit resumes from it)."""
    from coin_warp.fit.checkpoint import CHECKPOINT_FILE

    return (out_dir / CHECKPOINT_FILE).is_file()


def fitted_row(obs, result, metrics: dict | None, seconds: float) -> dict:
    """The summary fields of a fitted sequence: frames, scale, its metrics, seconds."""
    row = {"frames": obs.num_frames, "scale": float(result.scale)}
    if metrics is not None:
        row.update(metrics["result"])
    row["seconds"] = round(seconds, 2)
    return row


def fit_dataset(
    root, out, config, *, prior=None, body=None, progress: bool = True, retry_failed: bool = False, batch: int = 1
) -> list[dict]:
    """Fit every sequence below ``root`` into ``out`` (see the module doc); returns the summary rows.

    Args:
        root: folder searched (recursively) for observations.npz files.
        out: folder for one result folder per sequence and summary.json / summary.csv.
        config: the FitConfig of every sequence.
        prior, body: loaded once here when None (the shipped prior, the built-in body).
        progress: show a progress bar over the sequences.
        retry_failed: fit again the sequences whose earlier failure is recorded (error.json);
            without it they are skipped like finished ones.
        batch: fit this many sequences at once in one optimisation (coin_warp.fit.batch), in
            the order found; 1 fits them one after another. Methods whose stages sample
            (guided-sampling, noise-optimization) always fit one at a time.
    """
    if not isinstance(batch, int) or batch < 1:
        raise InputError(f"batch: expected a whole number of sequences >= 1, got {batch!r}")
    from coin_warp.body import load_body_model
    from coin_warp.prior import load_default_prior

    root, out = Path(root), Path(out)
    sequences = find_sequences(root)
    out.mkdir(parents=True, exist_ok=True)
    body = body if body is not None else load_body_model(device=config.device)
    prior = prior if prior is not None else load_default_prior(device=config.device)
    if batch > 1:
        from coin_warp.fit.batch import sampled_stages

        sampled = sampled_stages(config)
        if sampled:
            log.warning("batch: stages %s sample with the prior; fitting one sequence at a time", sampled)
            batch = 1
    if batch > 1:
        return _fit_batched(root, out, sequences, config, prior, body, progress, retry_failed, batch)
    rows = []
    bar = tqdm(sequences, desc="fit dataset", unit="sequence", disable=not progress)
    for path in bar:
        name = sequence_name(root, path)
        bar.set_postfix_str(name)
        target = out / name
        row = earlier_row(path, name, target, retry_failed=retry_failed)
        if row is None:
            row = fit_recorded(path, name, target, config, prior=prior, body=body)
        rows.append(row)
        write_summary(rows, out)
    return rows


def _fit_batched(root, out, sequences, config, prior, body, progress, retry_failed, batch) -> list[dict]:
    """``fit_dataset`` with ``batch`` sequences at a time: the rows in the sequences' order, as one at a time."""
    rows: dict[int, dict] = {}
    todo = []
    for k, path in enumerate(sequences):
        name = sequence_name(root, path)
        row = earlier_row(path, name, out / name, retry_failed=retry_failed)
        if row is None:
            todo.append(k)
        else:
            rows[k] = row
    write_summary([rows[k] for k in sorted(rows)], out)
    bar = tqdm(total=len(sequences), initial=len(rows), desc="fit dataset", unit="sequence", disable=not progress)
    for first in range(0, len(todo), batch):
        group = todo[first : first + batch]
        bar.set_postfix_str(f"{len(group)} at once")
        fitted = fit_group(root, out, [sequences[k] for k in group], config, prior, body, progress=progress)
        for k, row in zip(group, fitted, strict=True):
            rows[k] = row
        bar.update(len(group))
        write_summary([rows[k] for k in sorted(rows)], out)
    bar.close()
    return [rows[k] for k in sorted(rows)]


def fit_group(root: Path, out: Path, paths: list[Path], config, prior, body, *, progress: bool = False) -> list[dict]:
    """Fit ``paths`` together (coin_warp.fit.batch) into their folders; their rows, ``fitted`` or ``failed``.

    Each sequence's folder ends as its own fit's would: result.npz, losses.png, metrics.json
    and checkpoints, or error.json. ``seconds`` is the group's time, shared by its sequences.
    ``progress``: a bar over the group's steps.
    """
    from coin_warp.fit.batch import BatchItem
    from coin_warp.fit.cli import check_truth

    rows: list[dict | None] = [None] * len(paths)
    loaded = []
    for k, path in enumerate(paths):
        name = sequence_name(root, path)
        target = out / name
        try:
            obs, truth = load_sequence(path)
            check_truth(truth, obs)
            target.mkdir(parents=True, exist_ok=True)
            item = BatchItem(obs, str(target), resume=interrupted(target), observations_path=str(path))
            loaded.append((k, path, name, target, truth, item))
        except Exception as error:  # this sequence cannot be read: the others still fit
            rows[k] = failure_row(path, name, target, error)
    for k, row in _fit_loaded(loaded, len(paths), config, prior, body, progress):
        rows[k] = row
    if any(r["status"] == "failed" for r in rows):
        _release_memory()
    return rows


def _fit_loaded(loaded: list, size: int, config, prior, body, progress: bool) -> list[tuple[int, dict]]:
    """``fit_group``'s read sequences fitted as one batch (in halves where the device cannot hold it).

    ``loaded``: (position, path, name, target, truth, BatchItem) each; ``size``: the group's size,
    the rows' ``batch``. Returns (position, row) pairs.
    """
    from coin_warp.fit.batch import fit_batch
    from coin_warp.fit.cli import write_fit_outputs
    from coin_warp.fit.memory import BatchTooLarge

    if not loaded:
        return []
    start = time.perf_counter()
    try:
        outcomes = fit_batch([x[-1] for x in loaded], config, prior=prior, body=body, progress=progress)
    except BatchTooLarge as error:  # before any work: the halves may fit (one alone is checked as usual)
        half = (len(loaded) + 1) // 2
        log.warning("%s; fitting %d and %d at a time instead", error, half, len(loaded) - half)
        return [pair for part in (loaded[:half], loaded[half:])
                for pair in _fit_loaded(part, len(part), config, prior, body, progress)]  # fmt: skip
    seconds = time.perf_counter() - start
    rows = []
    for (k, path, name, target, truth, item), outcome in zip(loaded, outcomes, strict=True):
        try:
            if isinstance(outcome, BaseException):
                raise outcome
            metrics = write_fit_outputs(outcome, target, truth)
            (target / FAILURE).unlink(missing_ok=True)  # an earlier failure is now fixed
            row = {"sequence": name, "observations": str(path), "status": "fitted",
                   **fitted_row(item.observations, outcome, metrics, seconds), "batch": size}  # fmt: skip
        except Exception as error:
            row = failure_row(path, name, target, error)
        rows.append((k, row))
    return rows


def sequence_name(root: Path, observations_path: Path) -> str:
    """A sequence's name: its folder relative to the dataset's root (``.`` for the root itself)."""
    return observations_path.parent.relative_to(root).as_posix() or "."


def earlier_row(observations_path: Path, name: str, target: Path, *, retry_failed: bool = False) -> dict | None:
    """The row of a sequence an earlier run settled, or None when it is to be fitted now.

    A result in ``target`` makes it ``done before``; a recorded failure ``failed before``
    (unless ``retry_failed``); a checkpoint without a result is an interrupted fit, to be
    fitted (it resumes). A result that cannot be read is this run's failure, recorded.
    Every runner (this module's loop, coin_warp.run.ray_backend) decides by this function.
    """
    row = {"sequence": name, "observations": str(observations_path)}
    try:
        if (target / RESULT).is_file():
            return {**row, "status": "done before", **_previous(target)}
        earlier = read_failure(target)
        if earlier is not None and not retry_failed:
            return {**row, "status": "failed before", "error_type": earlier["type"], "error": earlier["message"]}
        return None
    except Exception as error:  # a corrupt earlier result: this sequence fails, the run goes on
        return failure_row(observations_path, name, target, error)


def fit_recorded(observations_path: Path, name: str, target: Path, config, *, prior, body, callback=None) -> dict:
    """Fit one sequence into ``target``; returns its row, ``fitted`` or ``failed`` (recorded in error.json).

    Any exception is caught and recorded: no one sequence ends a run. Both runners fit a
    sequence through this function, so their folders and rows are alike.
    """
    try:
        target.mkdir(parents=True, exist_ok=True)
        fitted = fit_sequence(observations_path, target, config, prior=prior, body=body, callback=callback)
        (target / FAILURE).unlink(missing_ok=True)  # an earlier failure is now fixed
        row = {"sequence": name, "observations": str(observations_path), "status": "fitted", **fitted}
    except Exception as error:  # any one sequence's failure must not end the run
        row = failure_row(observations_path, name, target, error)
    if row["status"] == "failed":
        # Only now, out of the except block, are the failed fit's tensors (held by the
        # exception's traceback) unreferenced: free them before the next sequence.
        _release_memory()
    return row


def failure_row(observations_path: Path, name: str, target: Path, error: BaseException) -> dict:
    """The ``failed`` row of a sequence, its failure logged and recorded in ``target/error.json``."""
    row = {"sequence": name, "observations": str(observations_path), "status": "failed", **_describe(error)}
    log.error("%s: %s: %s", name, row["error_type"], row["error"])
    record_failure(target, error)
    return row


def failed_rows(rows: list[dict]) -> list[dict]:
    """The rows of sequences that failed, in this run or (skipped now) in an earlier one."""
    return [r for r in rows if r["status"] in ("failed", "failed before")]


def _describe(error: BaseException) -> dict:
    """An exception as one summary line: its type and its message (never empty)."""
    message = " ".join(str(error).split()) or "(no message)"
    if isinstance(error, MemoryError) or type(error).__name__ == "OutOfMemoryError":
        message = f"out of memory: {message}"
    return {"error_type": type(error).__name__, "error": message}


def record_failure(target: Path, error: BaseException) -> None:
    """Write ``target/error.json``: the failure's type, message and traceback.

    Best effort: a folder that cannot be written (perhaps the cause of the failure) only loses this record.
    """
    described = _describe(error)
    record = {
        "type": described["error_type"], "message": described["error"],
        "traceback": "".join(traceback.format_exception(type(error), error, error.__traceback__)),
    }  # fmt: skip
    try:
        target.mkdir(parents=True, exist_ok=True)
        with atomic_path(target / FAILURE) as tmp:
            tmp.write_text(json.dumps(record, indent=1))
    except OSError as write_error:
        log.warning("%s: could not record the failure (%s)", target, write_error)


def read_failure(target: Path) -> dict | None:
    """The failure ``record_failure`` wrote into ``target`` ({type, message, traceback}), or None."""
    path = target / FAILURE
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        return {"type": str(record["type"]), "message": str(record["message"])}
    except (OSError, ValueError, KeyError, TypeError):
        return {"type": "unknown", "message": f"{path} records a failure but cannot be read"}


def _release_memory() -> None:
    """Free what a failed fit left behind, so that an out-of-memory sequence does not starve the next."""
    import gc

    import torch

    gc.collect()
    if torch.cuda.is_available():
        torch.cuda.empty_cache()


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
    """One line per sequence (status, seconds, the main metrics; errors below), then the means."""
    metrics = ("wa_mpjpe_mm", "w_mpjpe_mm", "camera_ate_mm", "scale_error_percent")  # coin_warp.eval's keys
    print(f"{'sequence':<28}{'status':<13}{'seconds':>9}" + "".join(f"{m:>21}" for m in metrics))
    for row in rows:
        # a metric may be missing (no ground truth) or null (undefined: metrics.json writes NaN so)
        values = "".join(f"{row[m]:>21.2f}" if row.get(m) is not None else f"{'-':>21}" for m in metrics)
        seconds = f"{row['seconds']:>9.1f}" if "seconds" in row else f"{'-':>9}"
        print(f"{row['sequence']:<28}{row['status']:<13}{seconds}{values}")
        if row["status"] in ("failed", "failed before"):
            print(f"    {row['error_type']}: {row['error']}")
    scored = [r for r in rows if all(r.get(m) is not None for m in metrics)]
    if len(scored) > 1:
        means = "".join(f"{sum(r[m] for r in scored) / len(scored):>21.2f}" for m in metrics)
        print(f"{f'mean of {len(scored)}':<28}{'':<13}{'':>9}{means}")
