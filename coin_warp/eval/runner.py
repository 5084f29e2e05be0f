"""The paper's tables on a dataset: every sequence fitted with every method, then tabulated.

``coin-warp eval ROOT --methods coin,init,... --out OUT`` fits each method's config
(``coin_warp.fit.methods``) over every sequence below ROOT with the dataset runner, into
``OUT/<method>/<sequence>/``: resumable (finished fits are kept, interrupted ones resume) and
failure-isolated (a failing sequence is recorded and the others go on), as ``fit-dataset``
is. The body and the prior are loaded once for all (with ``--ray``, the fits run on a Ray
cluster: coin_warp.run.ray_backend, once per worker). Then ``OUT/tables.md``, the CSV and JSON
tables and one bar chart per metric (``coin_warp.eval.tables``) compare the methods on the
sequences that have a ground truth.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

from coin_warp.atomic import atomic_path
from coin_warp.fit.config import FitConfig
from coin_warp.fit.methods import method_config

log = logging.getLogger(__name__)

RUNS_FILE = "runs.json"


def evaluate_methods(root, out, methods: list[str], base: FitConfig, *, prior=None, body=None, progress: bool = True,
                     charts: bool = True, ray: str | None = None, prior_path=None,
                     gpus_per_fit: float | None = None, batch: int = 1) -> tuple[list[dict], list[Path]]:  # fmt: skip
    """Fit ``methods`` over the sequences below ``root`` into ``out``; returns (rows, table files).

    Each row is one (sequence, method) with its status and, where a ground truth was given,
    its metrics (``coin_warp.eval.evaluate``'s keys).

    With ``ray`` (a cluster's address, or "" for ``RAY_ADDRESS`` or a local instance), the
    (sequence, method) fits run on Ray workers (coin_warp.run.ray_backend), each loading the
    prior of ``prior_path`` (None: the shipped one) and asking for ``gpus_per_fit`` GPUs on
    CUDA; ``prior`` and ``body`` are then unused. ``batch``: without Ray, each method fits that
    many sequences at once (``coin_warp.run.dataset.fit_dataset``).
    """
    from coin_warp.eval.tables import write_tables

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if ray is None:
        rows = _fit_locally(root, out, methods, base, prior=prior, body=body, progress=progress, batch=batch)
    else:
        from coin_warp.run.ray_backend import Run, fit_runs

        runs = [Run(out / method, method_config(method, base), method) for method in methods]
        per_method = fit_runs(root, runs, address=ray, prior_path=prior_path, gpus_per_fit=gpus_per_fit,
                              progress=progress)  # fmt: skip
        rows = [{"method": method, **row} for method, method_rows in zip(methods, per_method, strict=True)
                for row in method_rows]  # fmt: skip
        _write_runs(rows, out)
    scored = [r for r in rows if r.get("status") not in ("failed", "failed before") and "w_mpjpe_mm" in r]
    files = write_tables(scored, out, charts=charts) if scored else []
    return rows, files


def _fit_locally(
    root, out: Path, methods, base: FitConfig, *, prior, body, progress: bool, batch: int = 1
) -> list[dict]:
    """Each method over the dataset in turn, in this process; runs.json rewritten after each method."""
    from coin_warp.body import load_body_model
    from coin_warp.prior import load_default_prior
    from coin_warp.run.dataset import fit_dataset

    body = body if body is not None else load_body_model(device=base.device)
    prior = prior if prior is not None else load_default_prior(device=base.device)
    rows: list[dict] = []
    for method in methods:
        if progress:
            log.info("method %s", method)
        config = method_config(method, base)
        rows_of_method = fit_dataset(root, out / method, config, prior=prior, body=body, progress=progress, batch=batch)
        for row in rows_of_method:
            rows.append({"method": method, **row})
        _write_runs(rows, out)
    return rows


def _write_runs(rows: list[dict], out: Path) -> None:
    with atomic_path(out / RUNS_FILE) as tmp:
        tmp.write_text(json.dumps(rows, indent=1))


__all__ = ["evaluate_methods"]
