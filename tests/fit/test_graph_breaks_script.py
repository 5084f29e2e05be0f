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
    steady, first = report["steady"], report["first_call"]
    # the step's draws are made ahead of it and nothing else breaks it: one graph
    assert steady == {"graphs": 1, "breaks": 0, "places": []}
    # the first call builds tables (kinematic tree, skinning layout, step tables) eagerly: placed breaks
    assert first["breaks"] > 0 and first["places"]
    assert all(":" in p["place"] and not p["place"].startswith("/") for p in first["places"] if p["place"] != "?")
    assert any(p["place"].startswith(("coin_warp/", "kernels/")) for p in first["places"])
    assert "steady step:" in capsys.readouterr().out


def test_a_stage_out_of_range_is_named(load_script, tiny_prior_dir):
    with pytest.raises(InputError, match="--stage"):
        load_script("graph_breaks").main(["--stage", "4", "--prior", str(tiny_prior_dir)])
