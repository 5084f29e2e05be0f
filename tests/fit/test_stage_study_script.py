"""scripts/stage_study.py: the metrics at the init and after each stage, one JSON line per sequence."""

import json

import pytest

from coin_warp.validate import InputError


def test_it_writes_the_metrics_after_every_stage(load_script, tmp_path, tiny_prior_dir, capsys):
    out = tmp_path / "rows.jsonl"
    args = ["--cases", "3:walk:static", "--frames", "40", "--points", "300", "--steps", "1", "--prior",
            str(tiny_prior_dir), "--set", "sds.ddim_steps=2", "--set", "init.steps=2", "--out", str(out)]  # fmt: skip
    assert load_script("stage_study").main(args) == 0
    (row,) = [json.loads(line) for line in out.read_text().splitlines()]
    assert row["seed"] == 3 and row["set"] == ["sds.ddim_steps=2", "init.steps=2"]
    stages = [k for k in row if k.startswith("stage")]
    assert len(stages) == 3
    for key in ["init", *stages]:
        assert set(row[key]) == {"pa_mpjpe_mm", "w_mpjpe_mm", "wa_mpjpe_mm"} and row[key]["pa_mpjpe_mm"] > 0
    assert '"seed": 3' in capsys.readouterr().out
    with pytest.raises(InputError, match="SEED:MOTION:CAMERA"):
        load_script("stage_study").cases("3:walk")
