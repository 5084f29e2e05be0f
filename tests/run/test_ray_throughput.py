"""scripts/ray_throughput.py: fit-dataset's throughput, one local process vs Ray on the same cores.

Runs the script's main on two tiny sequences with one step a stage and the tests' tiny prior,
and reads its JSON. Skips without Ray.
"""

import importlib.util
import json
import os

import pytest

needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed (coin-warp[ray])")


@needs_ray
@pytest.mark.slow
def test_the_benchmark_times_both_runs_and_finds_the_same_fits(
    load_script, tmp_path, tiny_prior_dir, monkeypatch, capsys
):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    out = tmp_path / "bench.json"
    args = ["--only", "tiny0", "tiny1", "--steps", "1", "--prior", str(tiny_prior_dir), "--set", "sds.ddim_steps=2"]
    assert load_script("ray_throughput").main([*args, "--work", str(tmp_path / "work"), "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert {"machine", "setup", "local", "ray", "ray_over_local_throughput", "agreement"} <= set(report)
    assert {"cpu", "cores", "ray", "torch_threads_default"} <= set(report["machine"])
    assert report["setup"]["sequences"] == 2 and report["setup"]["steps_per_stage"] == 1
    for run in ("local", "ray"):
        figures = report[run]
        assert figures["sequences_per_hour"] > 0 and figures["wall_s"] > 0 and figures["fit_seconds_sum"] > 0
        assert 0 < figures["first_result_s"] <= figures["wall_s"]
        summary = json.loads((tmp_path / "work" / run / "summary.json").read_text())
        assert [r["sequence"] for r in summary] == ["tiny0_walk_static", "tiny1_run_panning"]
    agreement = report["agreement"]
    assert agreement["same_sequences"] and agreement["all_fitted"]
    assert agreement["max_abs_diff_w_mpjpe_mm"] < 1e-2 and agreement["max_abs_diff_wa_mpjpe_mm"] < 1e-2
    assert "sequences_per_hour" in capsys.readouterr().out


def test_more_cpus_than_the_machine_has_are_refused(load_script):
    from coin_warp.validate import InputError

    with pytest.raises(InputError, match="--cpus"):
        load_script("ray_throughput").parse_args(["--cpus", str(os.cpu_count() + 1), "--out", "x.json"])


def test_gpu_options_are_checked(load_script):
    from coin_warp.validate import InputError

    parse = load_script("ray_throughput").parse_args
    with pytest.raises(InputError, match="--gpus-per-fit"):
        parse(["--gpus-per-fit", "0.25", "--out", "x.json"])
    with pytest.raises(InputError, match="--device"):
        parse(["--device", "tpu", "--out", "x.json"])
    if os.cpu_count() > 1:  # a CUDA comparison takes the whole machine
        with pytest.raises(InputError, match="--cpus"):
            parse(["--device", "cuda", "--cpus", "1", "--out", "x.json"])
    args = parse(["--device", "cuda", "--gpus-per-fit", "0.25", "--out", "x.json"])
    assert args.device == "cuda" and args.gpus_per_fit == 0.25
