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
