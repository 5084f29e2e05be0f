"""scripts/batch_throughput.py: fit-dataset --batch N against one sequence at a time, in one process.

Runs the script's main on three short sequences with one step a stage and the tests' tiny
prior, and reads its JSON.
"""

import json

import pytest


@pytest.mark.slow
def test_the_benchmark_times_both_runs_and_finds_the_same_fits(load_script, tmp_path, tiny_prior_dir, capsys):
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    body = load_body_model()
    for seed in (1, 2, 3):
        write_sequence(tmp_path / "data" / f"s{seed}", SequenceSpec(seed=seed, num_frames=36, num_points=300),
                       body=body, picture=False)  # fmt: skip
    out = tmp_path / "bench.json"
    args = ["--data", str(tmp_path / "data"), "--steps", "1", "--batch", "2", "--device", "cpu",
            "--prior", str(tiny_prior_dir), "--set", "sds.ddim_steps=2", "--set", "init.steps=2",
            "--work", str(tmp_path / "work"), "--out", str(out)]  # fmt: skip
    assert load_script("batch_throughput").main(args) == 0
    report = json.loads(out.read_text())
    assert report["setup"]["sequences"] == 3 and report["setup"]["batch"] == 2
    assert report["all_fitted"]
    for run in ("one_at_a_time", "batched"):
        assert report[run]["wall_s"] > 0 and report[run]["sequences_per_hour"] > 0
    assert [r["sequence"] for r in report["rows"]["batched"]] == ["s1", "s2", "s3"]
    assert all(r["batch"] == (2 if r["sequence"] != "s3" else 1) for r in report["rows"]["batched"])
    assert report["max_abs_metric_difference"]["w_mpjpe_mm"] < 0.5  # float rounding of the batched denoiser only
    assert "throughput ratio" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        load_script("batch_throughput").parse_args(["--out", str(out), "--batch"])
