"""Smoke run of ``coin-warp bench losses --quick``: every case is measured and recorded."""

from __future__ import annotations

import argparse
import json

import pytest

from coin_warp.bench.losses import run
from coin_warp.validate import InputError

CASES = {
    "l2d",
    "l3d",
    "contact",
    "smooth_joints",
    "smooth_camera",
    "body_all_separate",
    "body_all",
    "body_all_per_frame",
    "body_all_tiled",
    "hsr",
}


def test_quick_benchmark_writes_every_case(device, tmp_path, capsys):
    out = tmp_path / "losses.json"
    assert run(argparse.Namespace(device=[device], frames=[16], out=str(out), quick=True)) == 0
    record = json.loads(out.read_text())
    assert record["benchmark"] == "losses" and device in record["devices"]
    assert {row["case"] for row in record["rows"]} == CASES
    for row in record["rows"]:
        assert row["device"] == device and row["ours_s"] > 0 and row["reference_s"] > 0
    assert "speedup" in capsys.readouterr().out


def test_unknown_device_is_refused(tmp_path):
    with pytest.raises(InputError, match="--device"):
        run(argparse.Namespace(device=["tpu"], frames=None, out=str(tmp_path / "x.json"), quick=True))
