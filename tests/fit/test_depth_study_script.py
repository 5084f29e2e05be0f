"""scripts/depth_study.py: the lifted depth's error against the truth, per sequence."""

import json

import pytest

from coin_warp.validate import InputError


def test_it_writes_the_depth_errors_and_the_lift_beats_the_detector(load_script, tmp_path, capsys):
    out = tmp_path / "depth.json"
    assert load_script("depth_study").main(["--cases", "3024:walk:static", "--frames", "60", "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["seed"] == 3024 and row["frames_valid"] == 60 and 0 < row["frames_solved"] <= 60
    assert set(row["lift"]) == {"median", "mean", "p90"}
    assert row["lift"]["median"] < 0.5 * row["detector"]["median"]  # the detector errs ~2 % per metre
    assert "3024 walk" in capsys.readouterr().out
    with pytest.raises(InputError, match="--cases: expected SEED:MOTION:CAMERA"):
        load_script("depth_study").main(["--cases", "3024:walk", "--out", str(tmp_path / "none.json")])
