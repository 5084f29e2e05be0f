"""coin_warp.run.dataset (``coin-warp fit-dataset``): every sequence fitted or its failure recorded.

Whatever the failure; reruns skip what is done or recorded; ``--retry-failed``; the exit status.
"""

import json

import numpy as np
import pytest
import torch

from coin_warp.cli import main
from coin_warp.run import dataset
from coin_warp.validate import InputError


@pytest.fixture
def no_models(monkeypatch):
    """The body and the prior are never used by a faked fit: don't spend seconds loading them."""
    import coin_warp.body
    import coin_warp.prior

    monkeypatch.setattr(coin_warp.body, "load_body_model", lambda **_: "body")
    monkeypatch.setattr(coin_warp.prior, "load_default_prior", lambda **_: "prior")


def _dataset(root, names):
    for name in names:
        (root / name).mkdir(parents=True)
        np.savez(root / name / "observations.npz", x=np.zeros(3))
    return root


def _fake_fit(failures: dict, calls: list):
    """A fit_sequence that raises ``failures[name]`` for those sequences and 'fits' the others.

    A 'fit' leaves a result.npz with a scale, as the real one does.
    """

    def fit_sequence(path, target, config, *, prior, body, progress=False, callback=None):
        name = path.parent.name
        calls.append(name)
        if name in failures:
            raise failures[name]
        np.savez(target / "result.npz", scale=np.float64(1.5))
        return {"frames": 40, "scale": 1.5, "seconds": 0.01}

    return fit_sequence


def _rows(out):
    return {r["sequence"]: r for r in json.loads((out / "summary.json").read_text())}


def test_every_kind_of_failure_is_recorded_in_its_row_and_the_run_goes_on(tmp_path, monkeypatch, no_models, capsys):
    # Before: only InputError, FileNotFoundError, ValueError and KeyError were recorded; any
    # other exception ended the whole run with a traceback (and, first, no summary at all).
    kinds = {
        "a_memory": MemoryError(),
        "b_non_finite": FloatingPointError("stage2 step 3: the loss became nan"),
        "c_disk": OSError(28, "No space left on device"),
        "d_gpu": torch.cuda.OutOfMemoryError("CUDA out of memory. Tried to allocate 20.00 GiB"),
        "e_bug": RuntimeError("something\nover two lines"),
    }
    root, out = _dataset(tmp_path / "data", [*kinds, "f_fine", "g_truncated"]), tmp_path / "runs"
    real = dataset.fit_sequence
    whole = (root / "g_truncated" / "observations.npz").read_bytes()
    (root / "g_truncated" / "observations.npz").write_bytes(whole[: len(whole) // 2])  # a real truncated npz
    fake = _fake_fit(kinds, [])

    def some_real_fit(path, *args, **kwargs):
        return (real if path.parent.name == "g_truncated" else fake)(path, *args, **kwargs)

    monkeypatch.setattr(dataset, "fit_sequence", some_real_fit)
    assert main(["fit-dataset", str(root), "--out", str(out), "--device", "cpu"]) == 1
    rows = _rows(out)
    assert list(rows) == [*kinds, "f_fine", "g_truncated"]
    assert rows["f_fine"]["status"] == "fitted" and rows["f_fine"]["scale"] == 1.5
    expected = {"a_memory": ("MemoryError", "out of memory"), "b_non_finite": ("FloatingPointError", "loss became nan"),
                "c_disk": ("OSError", "No space left"), "d_gpu": ("OutOfMemoryError", "Tried to allocate"),
                "e_bug": ("RuntimeError", "something over two lines")}  # fmt: skip
    for name, (kind, words) in expected.items():
        assert rows[name]["status"] == "failed" and rows[name]["error_type"] == kind and words in rows[name]["error"], (
            rows[name]
        )
        record = json.loads((out / name / "error.json").read_text())
        assert record["type"] == kind and "Traceback" in record["traceback"]
    assert rows["g_truncated"]["status"] == "failed" and rows["g_truncated"]["error_type"] == "InputError"
    assert "truncated or corrupt" in rows["g_truncated"]["error"]
    header = (out / "summary.csv").read_text().splitlines()[0].split(",")
    assert {"error_type", "error", "status"} <= set(header)
    printed = capsys.readouterr().out
    assert "6 of 7 sequences failed" in printed and "--retry-failed" in printed


def test_a_failing_first_sequence_still_gets_a_summary(tmp_path, monkeypatch, no_models):
    root, out = _dataset(tmp_path / "data", ["a", "b"]), tmp_path / "runs"
    monkeypatch.setattr(dataset, "fit_sequence", _fake_fit({"a": IndexError("index 9 is out of bounds")}, []))
    rows = dataset.fit_dataset(root, out, _config(), progress=False)
    assert [r["status"] for r in rows] == ["failed", "fitted"]
    assert _rows(out)["a"]["error_type"] == "IndexError" and _rows(out)["b"]["status"] == "fitted"


def test_a_failed_fits_tensors_are_freed_before_the_next_sequence(tmp_path, monkeypatch, no_models):
    import weakref

    root, out = _dataset(tmp_path / "data", ["a", "b"]), tmp_path / "runs"
    held = []

    def fit_sequence(path, target, config, **_):
        if path.parent.name == "a":
            variables = torch.zeros(1000)  # what a fit that ran out of memory leaves in its frames
            held.append(weakref.ref(variables))
            raise MemoryError()
        assert held[0]() is None, "the failed fit's tensors are still alive"
        return {"frames": 1}

    monkeypatch.setattr(dataset, "fit_sequence", fit_sequence)
    rows = dataset.fit_dataset(root, out, _config(), progress=False)
    assert [r["status"] for r in rows] == ["failed", "fitted"]


def test_recorded_failures_are_skipped_on_a_rerun_and_retried_on_request(tmp_path, monkeypatch, no_models, capsys):
    root, out = _dataset(tmp_path / "data", ["a", "b"]), tmp_path / "runs"
    args = ["fit-dataset", str(root), "--out", str(out), "--device", "cpu"]
    calls: list = []
    monkeypatch.setattr(
        dataset, "fit_sequence", _fake_fit({"a": InputError("keypoints_2d: expected finite values")}, calls)
    )
    assert main(args) == 1 and calls == ["a", "b"]
    assert main(args) == 1 and calls == ["a", "b"]  # a rerun fits neither: one is done, one failed before
    rows = _rows(out)
    assert (
        rows["a"]["status"] == "failed before"
        and "finite" in rows["a"]["error"]
        and rows["b"]["status"] == "done before"
    )
    assert "1 of 2 sequences failed" in capsys.readouterr().out
    monkeypatch.setattr(dataset, "fit_sequence", _fake_fit({}, calls))  # the cause is fixed
    assert main(args + ["--retry-failed"]) == 0 and calls == ["a", "b", "a"]
    assert _rows(out)["a"]["status"] == "fitted" and not (out / "a" / "error.json").exists()


def test_ctrl_c_stops_the_run_and_says_how_to_continue(tmp_path, monkeypatch, no_models, capsys):
    root, out = _dataset(tmp_path / "data", ["a", "b"]), tmp_path / "runs"
    calls: list = []
    monkeypatch.setattr(dataset, "fit_sequence", _fake_fit({"b": KeyboardInterrupt()}, calls))
    assert main(["fit-dataset", str(root), "--out", str(out), "--device", "cpu"]) == 130
    assert calls == ["a", "b"] and not (out / "b" / "error.json").exists()  # an interrupt is not a failure
    assert "same --out" in capsys.readouterr().err and list(_rows(out)) == ["a"]


def test_a_dataset_root_that_is_a_file_is_not_reported_missing(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["fit-dataset", str(tmp_path / "file"), "--out", str(tmp_path / "o"), "--device", "cpu"]) == 3
    assert "is a file" in capsys.readouterr().err


def _config():
    from coin_warp.fit.fitter import FitConfig

    return FitConfig(device="cpu")


@pytest.mark.slow
def test_fit_dataset_fits_every_sequence_records_failures_and_resumes(tmp_path, capsys):
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    root, out = tmp_path / "data", tmp_path / "runs"
    body = load_body_model()
    write_sequence(root / "walk", SequenceSpec(seed=1, num_frames=40, num_points=300), body=body, picture=False)
    write_sequence(
        root / "set2" / "turn", SequenceSpec(seed=2, num_frames=40, num_points=300), body=body, picture=False
    )
    (root / "broken").mkdir()
    (root / "broken" / "observations.npz").write_text("not an archive")
    args = ["fit-dataset", str(root), "--out", str(out), "--steps", "1", "--device", "cpu"]
    assert main(args) == 1  # one sequence failed: the exit status says so, the others are fitted
    rows = {r["sequence"]: r for r in json.loads((out / "summary.json").read_text())}
    assert set(rows) == {"walk", "set2/turn", "broken"}
    assert rows["broken"]["status"] == "failed" and "not a readable .npz" in rows["broken"]["error"]
    for name in ("walk", "set2/turn"):
        assert rows[name]["status"] == "fitted" and rows[name]["frames"] == 40
        assert (out / name / "result.npz").is_file() and (out / name / "metrics.json").is_file()
        assert rows[name]["wa_mpjpe_mm"] > 0  # the ground truth beside the bundle was used
    assert (out / "summary.csv").read_text().splitlines()[0].startswith("sequence,")
    assert "set2/turn" in capsys.readouterr().out
    # run again: finished sequences are not fitted twice
    assert main(args) == 1
    rows = {r["sequence"]: r for r in json.loads((out / "summary.json").read_text())}
    assert rows["walk"]["status"] == "done before" and rows["walk"]["wa_mpjpe_mm"] > 0
    assert rows["broken"]["status"] == "failed before"
    assert main(["fit-dataset", str(tmp_path / "empty"), "--out", str(out)]) != 0
    assert "dataset folder not found" in capsys.readouterr().err


def test_the_printed_summary_shows_an_undefined_metric_as_a_dash(capsys):
    rows = [{"sequence": "a", "status": "done before", "wa_mpjpe_mm": 10.0, "w_mpjpe_mm": None, "camera_ate_mm": 1.0,
             "scale_error_percent": 2.0}]  # fmt: skip
    dataset.print_summary(rows)  # before: TypeError on None (metrics.json writes an undefined metric as null)
    assert "10.00" in capsys.readouterr().out


def test_fit_dataset_in_batches_writes_what_one_at_a_time_writes(tmp_path, capsys):
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    root = tmp_path / "data"
    body = load_body_model()
    for k, (name, frames) in enumerate((("a", 40), ("b", 70), ("c", 40))):
        write_sequence(root / name, SequenceSpec(seed=10 + k, num_frames=frames, num_points=300), body=body,
                       picture=False)  # fmt: skip
    (root / "broken").mkdir()
    (root / "broken" / "observations.npz").write_text("not an archive")
    common = ["--steps", "2", "--device", "cpu", "--set", "init.steps=3", "--set", "sds.ddim_steps=2"]
    assert main(["fit-dataset", str(root), "--out", str(tmp_path / "one"), *common]) == 1
    assert main(["fit-dataset", str(root), "--out", str(tmp_path / "two"), "--batch", "2", *common]) == 1
    one, two = _rows(tmp_path / "one"), _rows(tmp_path / "two")
    assert list(one) == list(two) == ["a", "b", "broken", "c"]  # the sequences' order, whatever the grouping
    assert two["broken"]["status"] == "failed" and "not a readable .npz" in two["broken"]["error"]
    for name in ("a", "b", "c"):
        assert two[name]["status"] == "fitted" and two[name]["batch"] == 2
        for metric in ("wa_mpjpe_mm", "w_mpjpe_mm", "scale_error_percent"):
            assert two[name][metric] == pytest.approx(one[name][metric], rel=1e-4, abs=1e-3)
        with np.load(tmp_path / "one" / name / "result.npz") as x, np.load(tmp_path / "two" / name / "result.npz") as y:
            for key, tol in (("transl", 1e-4), ("cam_to_world", 1e-4), ("joints", 1e-3)):
                np.testing.assert_allclose(x[key], y[key], atol=tol, err_msg=f"{name} {key}")
            # Adam's normalised step turns float rounding of the batched denoiser on a near-zero
            # gradient component (a foot's twist) into up to 2 lr a step: a few such angles may
            # differ by that much (stages 2 and 3 move the pose 2 steps each at 0.01 and 0.001)
            angles = np.abs(x["body_pose"] - y["body_pose"])
            assert (angles > 2e-3).mean() < 0.005 and angles.max() < 2 * (2 * 0.01 + 2 * 0.001), name
        assert (tmp_path / "two" / name / "losses.png").is_file()
    # a rerun finds them done
    assert main(["fit-dataset", str(root), "--out", str(tmp_path / "two"), "--batch", "2", *common]) == 1
    assert _rows(tmp_path / "two")["a"]["status"] == "done before"
    assert main(["fit-dataset", str(root), "--out", str(tmp_path / "bad"), "--batch", "0", *common]) != 0
    assert "--batch: expected a number of sequences >= 1" in capsys.readouterr().err
