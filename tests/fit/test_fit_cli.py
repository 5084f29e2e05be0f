"""``coin-warp fit`` end to end on a short synthetic sequence with the shipped prior."""
import json

import pytest

from coin_warp.cli import main


@pytest.mark.slow
def test_fit_command_writes_result_and_metrics(tmp_path, capsys):
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    paths = write_sequence(tmp_path / "seq", SequenceSpec(seed=1, num_frames=40, num_points=500), body=load_body_model())
    out = tmp_path / "run"
    args = ["fit", str(paths["observations"]), "--out", str(out), "--steps", "2", "--device", "cpu"]
    assert main(args + ["--truth", str(paths["ground_truth"])]) == 0
    for name in ("result.npz", "losses.png", "metrics.json", "checkpoint.json"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"init", "result"} and metrics["init"].keys() == metrics["result"].keys()
    assert "scale" in capsys.readouterr().out
    assert main(args[:-4] + ["--steps", "-1"]) != 0  # the CLI reports the InputError and fails
    assert "--steps: expected >= 0" in capsys.readouterr().err


def test_fit_command_takes_a_trained_prior_folder(tmp_path, tiny_prior_dir, capsys):
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    paths = write_sequence(tmp_path / "seq", SequenceSpec(seed=2, num_frames=40, num_points=300), body=load_body_model(), picture=False)
    args = ["fit", str(paths["observations"]), "--out", str(tmp_path / "run"), "--steps", "1", "--device", "cpu"]
    # the tiny prior's 100-step schedule is too short for the default 10 DDIM steps from
    # t_min = 0.02: the clear error shows the given prior (not the shipped one) was loaded
    assert main(args + ["--prior", str(tiny_prior_dir)]) != 0
    assert "step 1 of 100" in capsys.readouterr().err
    assert main(args + ["--prior", str(tmp_path / "nowhere")]) != 0
    assert "--prior: no folder" in capsys.readouterr().err


def test_eager_sds_flag_reaches_the_fit_config():
    import argparse

    from coin_warp.fit import cli

    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(dest="command"))
    base = ["fit", "obs.npz", "--out", "run", "--device", "cpu"]
    assert cli._config_and_prior(parser.parse_args(base))[0].cuda_graphs is True
    assert cli._config_and_prior(parser.parse_args(base + ["--eager-sds"]))[0].cuda_graphs is False

