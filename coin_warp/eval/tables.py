"""The paper's tables from per-(sequence, method) metrics: markdown, CSV, JSON and bar charts.

``write_tables(rows, out_dir)`` takes one dict per (sequence, method) with the keys
``sequence``, ``method`` and any of ``coin_warp.eval.METRIC_LABELS`` (what ``evaluate``
returns; other keys are ignored) and writes into ``out_dir``:

* ``tables.md``: for each table of TABLES, the mean over sequences of every method with its
  spread (sample standard deviation over sequences), the lowest mean of a column in bold, then
  the per-sequence rows;
* ``<table>_means.csv`` (method, then mean and std of each metric, and its sequence count) and
  ``<table>_per_sequence.csv`` (sequence, method, metrics); empty cells where a value is missing;
* ``tables.json``: the methods, sequences, every mean / std / count, and the rows themselves;
* ``bar_<metric>.png``: the methods' means as bars (std as error bars), one chart a metric.

A missing value (a metric a method did not produce, a failed sequence, NaN) shows as '-' in
the markdown and is left out of the means, whose sequence count then says how many remain.
All metrics are errors: lower is better.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from coin_warp.atomic import atomic_path
from coin_warp.eval.metrics import METRIC_LABELS
from coin_warp.validate import InputError

# table name -> (title, its metric keys), as the paper's Tabs. 1-4 group them
TABLES = {
    "human": (
        "Human motion (world frame)",
        ("pa_mpjpe_mm", "w_mpjpe_mm", "wa_mpjpe_mm", "w_rje_mm", "accel_mm_per_frame2"),
    ),
    "chunked": (
        "Human motion in 100-frame chunks (EMDB protocol)",
        ("w_mpjpe_100_mm", "wa_mpjpe_100_mm", "rte_percent", "roe_deg"),
    ),
    "camera": (
        "Camera motion",
        ("camera_ate_mm", "camera_ate_s_mm", "camera_accel_mm_per_frame2", "scale_error_percent"),
    ),
    "feet": ("Foot skating", ("foot_skating_mm_per_frame",)),
}
DECIMALS = {"rte_percent": 2, "scale_error_percent": 2}  # the rest: 1 decimal (mm, deg)
MISSING = "-"


def _value(row: dict, key: str) -> float | None:
    """The row's finite value of ``key``, or None."""
    value = row.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InputError(f"rows: {key} of ({row['sequence']}, {row['method']}): expected a number, got {value!r}")
    return float(value) if math.isfinite(value) else None


def _check_rows(rows) -> list[dict]:
    rows = list(rows)
    if not rows:
        raise InputError("rows: expected at least one (sequence, method) row, got none")
    seen = set()
    for i, row in enumerate(rows):
        if (
            not isinstance(row, dict)
            or not isinstance(row.get("sequence"), str)
            or not isinstance(row.get("method"), str)
        ):
            raise InputError(f"rows[{i}]: expected a dict with string 'sequence' and 'method', got {row!r:.200}")
        pair = (row["sequence"], row["method"])
        if pair in seen:
            raise InputError(
                f"rows[{i}]: ({pair[0]}, {pair[1]}) appears twice; expected one row per (sequence, method)"
            )
        seen.add(pair)
        for key in METRIC_LABELS:
            _value(row, key)  # a bad value fails here, before any file is written
    return rows


def summarise(rows) -> dict:
    """{method: {metric: {"mean", "std", "n"}}} over the sequences that have the metric.

    std is the sample standard deviation (ddof 1); None where fewer than two sequences have
    the metric (and mean None where none has it).
    """
    rows = _check_rows(rows)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    summary = {}
    for method in methods:
        mine = [r for r in rows if r["method"] == method]
        summary[method] = {}
        for key in METRIC_LABELS:
            values = [v for v in (_value(r, key) for r in mine) if v is not None]
            summary[method][key] = {
                "mean": float(np.mean(values)) if values else None,
                "std": float(np.std(values, ddof=1)) if len(values) > 1 else None,
                "n": len(values),
            }
    return summary


def _number(value: float | None, key: str) -> str:
    return MISSING if value is None else f"{value:.{DECIMALS.get(key, 1)}f}"


def _mean_cell(stats: dict, key: str, sequences: int, best: bool) -> str:
    if stats["mean"] is None:
        return MISSING
    text = _number(stats["mean"], key)
    if stats["std"] is not None:
        text += f" ± {_number(stats['std'], key)}"
    if best:
        text = f"**{text}**"
    if stats["n"] < sequences:
        text += f" (n={stats['n']})"  # some sequences lack it: say over how many the mean is
    return text


def _markdown(rows: list[dict], summary: dict) -> str:
    methods, sequences = list(summary), list(dict.fromkeys(r["sequence"] for r in rows))
    legend = (
        "Means over sequences ± sample standard deviation; lowest mean in bold; '-': missing. "
        "Definitions: docs/eval.md."
    )
    lines = [f"# Evaluation: {len(methods)} methods on {len(sequences)} sequences", "", legend, ""]
    for title, keys in TABLES.values():
        lines += [
            f"## {title}",
            "",
            "| method | " + " | ".join(METRIC_LABELS[k] for k in keys) + " |",
            "|---|" + "---:|" * len(keys),
        ]
        best = {
            k: min((s[k]["mean"] for s in summary.values() if s[k]["mean"] is not None), default=None) for k in keys
        }
        for method in methods:
            count = sum(1 for r in rows if r["method"] == method)
            cells = [
                _mean_cell(summary[method][k], k, count, best[k] is not None and summary[method][k]["mean"] == best[k])
                for k in keys
            ]
            lines.append(f"| {method} | " + " | ".join(cells) + " |")
        lines += [
            "",
            f"### {title}: per sequence",
            "",
            "| sequence | method | " + " | ".join(METRIC_LABELS[k] for k in keys) + " |",
            "|---|---|" + "---:|" * len(keys),
        ]
        for row in rows:
            lines.append(
                f"| {row['sequence']} | {row['method']} | "
                + " | ".join(_number(_value(row, k), k) for k in keys)
                + " |"
            )
        lines.append("")
    return "\n".join(lines)


def _write_csv(path: Path, header: list[str], records: list[list]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows([["" if v is None else v for v in record] for record in records])


def _bar_charts(summary: dict, out: Path) -> list[Path]:
    """bar_<metric>.png for every metric some method has.

    One figure, redrawn per metric (the figure's layout is fixed rather than fitted, which keeps a
    chart to a fraction of a second).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(summary) + 1.5), 3.8), dpi=110)
    fig.subplots_adjust(left=0.17, right=0.97, bottom=0.3, top=0.9)
    written = []
    for key in METRIC_LABELS:
        methods = [m for m in summary if summary[m][key]["mean"] is not None]
        if not methods:
            continue
        ax.clear()
        ax.bar(
            range(len(methods)),
            [summary[m][key]["mean"] for m in methods],
            yerr=[summary[m][key]["std"] or 0.0 for m in methods],
            capsize=3,
            color="tab:blue",
            alpha=0.85,
        )
        ax.set_xticks(range(len(methods)), methods, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(METRIC_LABELS[key])
        ax.set_title(f"{METRIC_LABELS[key]}: mean over sequences (error bars: std)", fontsize=9)
        path = out / f"bar_{key}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
        written.append(path)
    plt.close(fig)
    return written


def write_tables(rows, out_dir, *, charts: bool = True) -> list[Path]:
    """Write the tables of ``rows`` (see the module doc) into ``out_dir``; returns the paths written.

    Args:
        rows: dicts with ``sequence``, ``method`` and metric keys (values: numbers, None or NaN).
        out_dir: the folder (made if absent).
        charts: also draw ``bar_<metric>.png`` (matplotlib; a few seconds for all of them).
    """
    rows = _check_rows(rows)
    summary = summarise(rows)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []

    path = out / "tables.md"
    with atomic_path(path) as tmp:
        Path(tmp).write_text(_markdown(rows, summary))
    written.append(path)

    for name, (_, keys) in TABLES.items():
        header = ["method"] + [f"{k}_{part}" for k in keys for part in ("mean", "std", "n")]
        records = [[m] + [summary[m][k][part] for k in keys for part in ("mean", "std", "n")] for m in summary]
        _write_csv(out / f"{name}_means.csv", header, records)
        records = [[r["sequence"], r["method"]] + [_value(r, k) for k in keys] for r in rows]
        _write_csv(out / f"{name}_per_sequence.csv", ["sequence", "method", *keys], records)
        written += [out / f"{name}_means.csv", out / f"{name}_per_sequence.csv"]

    path = out / "tables.json"
    document = {
        "methods": list(summary), "sequences": list(dict.fromkeys(r["sequence"] for r in rows)),
        "labels": METRIC_LABELS, "tables": {name: list(keys) for name, (_, keys) in TABLES.items()},
        "summary": summary,
        "rows": [{"sequence": r["sequence"], "method": r["method"],
                  **{k: _value(r, k) for k in METRIC_LABELS if k in r}} for r in rows],
    }  # fmt: skip
    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(document, indent=1))
    written.append(path)

    if charts:
        written += _bar_charts(summary, out)
    return written
