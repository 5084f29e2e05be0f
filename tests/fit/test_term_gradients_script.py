"""scripts/term_gradients.py: each weighted term of a stage with its gradients, and the weights it is told."""

import math

import pytest


def _rows(text):
    rows = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 5 and line.startswith("  "):
            rows[parts[0]] = [float(x) for x in parts[1:]]
    return rows


@pytest.mark.slow
def test_it_prints_every_term_of_the_stage_and_a_weight_scales_its_gradient(load_script, capsys):
    args = ["--frames", "40", "--draws", "1", "--motion", "walk", "--seed", "901", "--set", "init.steps=5"]
    assert load_script("term_gradients").main(args) == 0
    base = _rows(capsys.readouterr().out)
    assert {"2d", "3d", "smooth", "coin_sds"} <= set(base)
    assert all(math.isfinite(v) for row in base.values() for v in row)
    assert load_script("term_gradients").main([*args, "--set", "stages.1.terms.smooth=20"]) == 0
    doubled = _rows(capsys.readouterr().out)
    # printed to four significant digits: each figure within 5e-4 of its value relatively, so the
    # doubled figure and twice the base one within about 1e-3 of each other
    printed = 1.5e-3
    assert doubled["smooth"][0] == pytest.approx(2 * base["smooth"][0], rel=printed)  # the loss
    assert doubled["smooth"][2] == pytest.approx(2 * base["smooth"][2], rel=printed)  # its pull on the root
