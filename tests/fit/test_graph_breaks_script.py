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
    # the objective builds every table (kinematic tree, skinning layout, DDIM steps) before the
    # first traced step, so that one traces whole as well
    assert first == {"graphs": 1, "breaks": 0, "places": []}
    assert "steady step:" in capsys.readouterr().out


def test_a_break_is_placed_in_its_file_with_its_reason(load_script):
    import torch

    graph_breaks = load_script("graph_breaks")

    def broken() -> torch.Tensor:
        x = torch.ones(3) * 2
        torch._dynamo.graph_break()
        return x + 1

    torch._dynamo.reset()
    explained, recorded = graph_breaks.explain_recording(broken)
    assert explained.graph_break_count == 1
    (row,) = graph_breaks.places(recorded)
    assert row["place"].startswith("tests/fit/test_graph_breaks_script.py:") and row["count"] == 1
    assert row["reason"]


def test_a_stage_out_of_range_is_named(load_script, tiny_prior_dir):
    with pytest.raises(InputError, match="--stage"):
        load_script("graph_breaks").main(["--stage", "4", "--prior", str(tiny_prior_dir)])
