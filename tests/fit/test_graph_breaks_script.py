"""scripts/graph_breaks.py: torch.compile's graph breaks in one stage's objective, counted and placed."""

import json

import pytest

from coin_warp.validate import InputError


def test_it_reports_the_steady_steps_breaks_with_their_places(load_script, tmp_path, tiny_prior_dir, capsys):
    out = tmp_path / "breaks.json"
    args = ["--frames", "36", "--points", "200", "--stage", "3", "--prior", str(tiny_prior_dir),
            "--set", "sds.ddim_steps=2", "--set", "init.steps=2", "--out", str(out)]  # fmt: skip
    assert load_script("graph_breaks").main(args) == 0
    report = json.loads(out.read_text())
    assert report["stage"] == "stage3" and "coin_sds" in report["terms"]
    steady = report["steady"]
    # today's step is not one graph: the breaks split it, and each reason is placed in the code
    assert steady["breaks"] > 0 and steady["graphs"] == steady["breaks"] + 1 and steady["places"]
    assert all(":" in p["place"] and not p["place"].startswith("/") for p in steady["places"] if p["place"] != "?")
    assert any(p["place"].startswith(("coin_warp/", "kernels/")) for p in steady["places"])
    assert "steady step:" in capsys.readouterr().out


def test_a_stage_out_of_range_is_named(load_script, tiny_prior_dir):
    with pytest.raises(InputError, match="--stage"):
        load_script("graph_breaks").main(["--stage", "4", "--prior", str(tiny_prior_dir)])
