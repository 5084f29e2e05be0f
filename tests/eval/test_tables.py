"""write_tables: the paper's tables as markdown, CSV and JSON, with means, spreads and bar charts."""

import csv
import json
import re

import numpy as np
import pytest

from coin_warp.eval import METRIC_LABELS, write_tables
from coin_warp.eval.tables import TABLES, summarise
from coin_warp.validate import InputError


def make_rows():
    rng = np.random.default_rng(0)
    rows = []
    for s in range(3):
        for method, level in (("init", 900.0), ("coin", 300.0)):
            row = {"sequence": f"seq{s}", "method": method, "status": "fitted"}
            row.update({k: float(level * (1 + 0.1 * rng.normal())) for k in METRIC_LABELS})
            rows.append(row)
    del rows[1]["roe_deg"]  # coin on seq0: no ROE
    for row in rows:
        if row["method"] == "init":
            row.pop("foot_skating_mm_per_frame")  # no method row has it: the whole column is missing
    rows[0]["scale_error_percent"] = float("nan")  # undefined counts as missing too
    return rows


def means_row(markdown: str, title: str, method: str) -> list[str]:
    """The cells of ``method``'s row in the means table under ``## title``."""
    section = markdown.split(f"## {title}\n", 1)[1]
    line = next(row for row in section.splitlines() if row.startswith(f"| {method} |"))
    return [c.strip() for c in line.strip("|").split("|")][1:]


def test_tables_are_written_and_the_markdown_shows_the_means(tmp_path):
    rows = make_rows()
    written = write_tables(rows, tmp_path / "out")
    names = {p.name for p in written}
    assert {"tables.md", "tables.json", "human_means.csv", "camera_per_sequence.csv", "chunked_means.csv"} <= names
    assert all(p.is_file() and p.stat().st_size > 0 for p in written)
    assert {f"bar_{k}.png" for k in METRIC_LABELS} <= names
    assert (tmp_path / "out" / "bar_w_mpjpe_mm.png").read_bytes()[:4] == b"\x89PNG"

    markdown = (tmp_path / "out" / "tables.md").read_text()
    title, keys = TABLES["human"]
    cells = means_row(markdown, title, "coin")
    for key, cell in zip(keys, cells, strict=False):
        values = [r[key] for r in rows if r["method"] == "coin"]
        mean, std = re.match(r"\**([\d.]+) ± ([\d.]+)", cell).groups()
        assert float(mean) == pytest.approx(np.mean(values), abs=0.05) and float(std) == pytest.approx(
            np.std(values, ddof=1), abs=0.05
        )
        assert cell.startswith("**")  # coin's errors are the lowest: bold
    assert not means_row(markdown, title, "init")[0].startswith("**")

    title, keys = TABLES["chunked"]
    roe = means_row(markdown, title, "coin")[keys.index("roe_deg")]
    assert roe.endswith("(n=2)")  # seq0 lacks it: the mean is over two sequences
    values = [r["roe_deg"] for r in rows if r["method"] == "coin" and "roe_deg" in r]
    assert float(re.match(r"\**([\d.]+)", roe).group(1)) == pytest.approx(np.mean(values), abs=0.05)
    assert means_row(markdown, TABLES["feet"][0], "init") == ["-"]
    assert "| seq0 | coin | " in markdown and "| seq0 | init |" in markdown
    per_sequence = next(
        row for row in markdown.split("### " + TABLES["camera"][0])[1].splitlines() if row.startswith("| seq0 | init |")
    )
    assert per_sequence.strip().endswith("| - |")  # its NaN scale error


def test_csv_and_json_hold_the_same_numbers(tmp_path):
    rows = make_rows()
    assert not any(p.suffix == ".png" for p in write_tables(rows, tmp_path, charts=False))
    summary = json.loads((tmp_path / "tables.json").read_text())
    assert summary["methods"] == ["init", "coin"] and summary["sequences"] == ["seq0", "seq1", "seq2"]
    coin = [r["w_mpjpe_mm"] for r in rows if r["method"] == "coin"]
    expected = {"mean": pytest.approx(np.mean(coin)), "std": pytest.approx(np.std(coin, ddof=1)), "n": 3}
    assert summary["summary"]["coin"]["w_mpjpe_mm"] == expected
    assert summary["summary"]["init"]["foot_skating_mm_per_frame"] == {"mean": None, "std": None, "n": 0}
    with open(tmp_path / "human_means.csv") as f:
        means = {r["method"]: r for r in csv.DictReader(f)}
    assert float(means["coin"]["w_mpjpe_mm_mean"]) == pytest.approx(np.mean(coin))
    with open(tmp_path / "camera_per_sequence.csv") as f:
        per_sequence = list(csv.DictReader(f))
    assert len(per_sequence) == len(rows) and per_sequence[0]["scale_error_percent"] == ""


def test_one_sequence_has_no_spread_and_bad_rows_are_refused(tmp_path):
    summary = summarise([{"sequence": "a", "method": "coin", "w_mpjpe_mm": 10.0}])
    assert summary["coin"]["w_mpjpe_mm"] == {"mean": 10.0, "std": None, "n": 1}
    with pytest.raises(InputError, match="at least one"):
        write_tables([], tmp_path)
    with pytest.raises(InputError, match=r"rows\[0\]"):
        write_tables([{"method": "coin"}], tmp_path)
    with pytest.raises(InputError, match="appears twice"):
        write_tables([{"sequence": "a", "method": "coin"}] * 2, tmp_path)
    with pytest.raises(InputError, match="w_mpjpe_mm of \\(a, coin\\): expected a number"):
        write_tables([{"sequence": "a", "method": "coin", "w_mpjpe_mm": "12"}], tmp_path)
    assert not (tmp_path / "tables.md").exists()
