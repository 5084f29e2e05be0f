"""``coin-warp fit`` end to end on a short synthetic sequence with the shipped prior."""

import json

import pytest

from coin_warp.cli import main


@pytest.mark.slow
def test_fit_command_writes_result_and_metrics(tmp_path, capsys):
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    paths = write_sequence(
        tmp_path / "seq", SequenceSpec(seed=1, num_frames=40, num_points=500), body=load_body_model()
    )
    out = tmp_path / "run"
    args = ["fit", str(paths["observations"]), "--out", str(out), "--steps", "2", "--device", "cpu"]
    assert main(args + ["--truth", str(paths["ground_truth"])]) == 0
    for name in ("result.npz", "losses.png", "metrics.json", "checkpoint.json"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"init", "result"} and metrics["init"].keys() == metrics["result"].keys()
    from coin_warp.eval import METRIC_LABELS

    assert list(metrics["result"]) == list(METRIC_LABELS)  # every metric of coin_warp.eval, in its units
    assert "scale" in capsys.readouterr().out
    assert main(args[:-4] + ["--steps", "-1"]) != 0  # the CLI reports the InputError and fails
    assert "--steps: expected >= 0" in capsys.readouterr().err


def test_fit_command_takes_a_trained_prior_folder(tmp_path, tiny_prior_dir, capsys):
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    paths = write_sequence(
        tmp_path / "seq", SequenceSpec(seed=2, num_frames=40, num_points=300), body=load_body_model(), picture=False
    )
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
    assert cli._config_and_prior(parser.parse_args(base))[0].sds.cuda_graphs is True
    assert cli._config_and_prior(parser.parse_args(base + ["--eager-sds"]))[0].sds.cuda_graphs is False


class _FakeResult:
    """What fit_and_write needs of a FitResult: save() and a loss history."""

    history = {"stage1": [{"total": 1.0}, {"total": 0.5}]}
    scale = 1.0

    def save(self, path):
        with open(path, "w") as f:
            f.write("result")


@pytest.fixture
def no_fit(monkeypatch):
    """``fit`` with the observations loading and the fitter faked: the CLI's own checks only.

    Returns the list of the --out folders' contents seen when the fit started.
    """
    import coin_warp.fit.fitter
    from coin_warp.data.observations import Observations

    seen = []

    def fake_fit(obs, config, *, out_dir, **_):
        seen.append(sorted(p for p in __import__("os").listdir(out_dir)))
        return _FakeResult()

    monkeypatch.setattr(Observations, "load", staticmethod(lambda path: "observations"))
    monkeypatch.setattr(coin_warp.fit.fitter, "fit", fake_fit)
    return seen


def test_fit_onto_an_earlier_result_needs_force_or_resume(tmp_path, no_fit, capsys):
    obs, out = tmp_path / "obs.npz", tmp_path / "run"
    obs.write_bytes(b"faked")
    out.mkdir()
    for name in ("result.npz", "metrics.json", "checkpoint.safetensors", "checkpoint.json"):
        (out / name).write_text("old")
    args = ["fit", str(obs), "--out", str(out), "--device", "cpu"]
    assert main(args) == 2 and no_fit == []
    err = capsys.readouterr().err
    assert "already holds a result" in err and "--force" in err and "--resume" in err
    assert main(args + ["--force", "--resume"]) == 2
    assert main(args + ["--force"]) == 0
    assert no_fit == [[]]  # the old result, metrics and checkpoint were gone before the new fit began
    assert (out / "result.npz").read_text() == "result" and not (out / "metrics.json").exists()
    (out / "result.npz").unlink()
    (out / "checkpoint.safetensors").write_text("an interrupted fit")
    assert main(args) == 2 and "interrupted fit's checkpoint" in capsys.readouterr().err


def test_a_refit_without_truth_removes_a_stale_metrics_file(tmp_path, no_fit):
    from coin_warp.fit.cli import fit_and_write
    from coin_warp.fit.fitter import FitConfig

    (tmp_path / "metrics.json").write_text('{"result": {"wa_mpjpe_m": 0.1}}')  # of an earlier fit
    _, metrics = fit_and_write("observations", tmp_path, FitConfig(device="cpu"), resume=True)
    assert metrics is None and not (tmp_path / "metrics.json").exists() and (tmp_path / "result.npz").is_file()


def test_fit_out_and_inputs_of_the_wrong_kind_are_refused_before_the_work(tmp_path, no_fit, capsys):
    obs = tmp_path / "obs.npz"
    obs.write_bytes(b"faked")
    (tmp_path / "file").write_text("x")
    assert main(["fit", str(obs), "--out", str(tmp_path / "file"), "--device", "cpu"]) == 2
    assert "--out: expected a folder" in capsys.readouterr().err
    assert main(["fit", str(tmp_path), "--out", str(tmp_path / "run"), "--device", "cpu"]) == 3
    err = capsys.readouterr().err
    assert "is a folder" in err and "not found" not in err
    assert main(["fit", str(tmp_path / "none.npz"), "--out", str(tmp_path / "run"), "--device", "cpu"]) == 3
    assert "file not found" in capsys.readouterr().err
    assert main(["fit", str(obs), "--out", str(tmp_path / "run"), "--device", "cpu", "--truth", str(tmp_path)]) == 3
    assert no_fit == []


def test_fit_steps_must_not_be_negative(capsys):
    assert main(["fit", "obs.npz", "--out", "run", "--steps", "-1", "--device", "cpu"]) == 2
    assert "--steps: expected >= 0, got -1" in capsys.readouterr().err


def test_a_truncated_or_bit_flipped_bundle_is_named_not_a_traceback(tmp_path, capsys):
    # Before: zipfile.BadZipFile ("File is not a zip file", "Bad CRC-32 ...") as a traceback.
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    spec = SequenceSpec(seed=3, num_frames=10, num_points=0)
    paths = write_sequence(tmp_path / "seq", spec, body=load_body_model(), picture=False)
    with open(paths["observations"], "rb") as f:
        data = f.read()
    (tmp_path / "truncated.npz").write_bytes(data[: len(data) // 2])
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF  # inside an array: its CRC no longer matches
    (tmp_path / "flipped.npz").write_bytes(bytes(flipped))
    for name in ("truncated.npz", "flipped.npz"):
        assert main(["fit", str(tmp_path / name), "--out", str(tmp_path / "run"), "--device", "cpu"]) == 2
        err = capsys.readouterr().err
        assert str(tmp_path / name) in err and "corrupt" in err and len(err.strip().splitlines()) == 1, err
