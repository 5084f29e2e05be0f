"""coin_warp.cli.main: each kind of failure is one clear line on stderr and its own exit status.

See docs/errors.md; also the checks that refuse bad arguments before any work.
"""

import pytest
import torch

import coin_warp.fit.cli
from coin_warp.cli import main
from coin_warp.validate import InputError

FIT = ["fit", "obs.npz", "--out", "run", "--device", "cpu"]


@pytest.mark.parametrize(
    "error, status, words",
    [
        (
            InputError("keypoints_2d: expected finite values, found nan at index (3, 1)"),
            2,
            "keypoints_2d: expected finite",
        ),
        (
            FileNotFoundError(2, "No such file or directory", "/data/obs.npz"),
            3,
            "/data/obs.npz: no such file or folder",
        ),
        (IsADirectoryError(21, "Is a directory", "/data"), 3, "/data: is a folder, expected a file"),
        (PermissionError(13, "Permission denied", "/data/run"), 3, "/data/run: permission denied"),
        (OSError(28, "No space left on device", "/data/run/result.npz"), 3, "No space left on device"),
        (FloatingPointError("stage2 step 3: the loss became nan"), 4, "non-finite loss: stage2 step 3"),
        (MemoryError(), 5, "out of host memory"),
        (
            torch.cuda.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB.\nGPU 0 has 80 GiB"),
            5,
            "out of GPU memory",
        ),
        (
            KeyboardInterrupt(),
            130,
            "interrupted; to continue, run the same command with --resume and the same --out (run)",
        ),
    ],
)
def test_each_error_class_is_one_line_and_its_own_exit_status(monkeypatch, capsys, error, status, words):
    # Before: only InputError and FileNotFoundError were caught (both exit 2); the rest were tracebacks.
    def run(args):
        raise error

    monkeypatch.setattr(coin_warp.fit.cli, "run", run)
    assert main(FIT) == status
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1, err
    assert "Traceback" not in err and "{" not in err


def test_a_bug_is_still_a_traceback(monkeypatch):
    def run(args):
        raise RuntimeError("an internal error")

    monkeypatch.setattr(coin_warp.fit.cli, "run", run)
    with pytest.raises(RuntimeError):
        main(FIT)


def test_cuda_asked_for_where_there_is_none(monkeypatch, capsys):
    import coin_warp.warp_runtime

    monkeypatch.setattr(coin_warp.warp_runtime, "cuda_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert main(["fit", "obs.npz", "--out", "run", "--device", "cuda"]) == 2
    assert "CUDA was asked for, but torch sees no GPU" in capsys.readouterr().err
    from coin_warp.warp_runtime import resolve_device

    assert resolve_device(None) == "cpu" and resolve_device("cpu") == "cpu"
    with pytest.raises(InputError, match="expected cpu, cuda"):
        resolve_device("tpu")


def test_synth_frames_must_be_a_sequence(capsys, tmp_path):
    assert main(["synth", "--out", str(tmp_path / "s"), "--frames", "-5"]) == 2
    assert "--frames: expected at least 2 frames, got -5" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


IMPORT = ["import", "--smpl", "wham_output.pkl", "--keypoints", "kp.json", "--trajectory", "traj.txt"]


@pytest.mark.parametrize(
    "out, status, words",
    [
        ("bundle.txt", 2, "expected a file name ending in .npz"),
        ("bundle", 2, "expected a file name ending in .npz"),
        ("folder.npz", 2, "is a folder"),
        ("missing/bundle.npz", 3, "no folder"),
    ],
)
def test_import_checks_its_out_path_before_reading_anything(tmp_path, monkeypatch, capsys, out, status, words):
    # Before: the inputs were read first (here they do not exist, so that was the error);
    # "bundle" was written as bundle.npz, leaving a hidden temporary file.
    monkeypatch.chdir(tmp_path)
    (tmp_path / "folder.npz").mkdir()
    assert main(IMPORT + ["--out", out]) == status
    assert words in capsys.readouterr().err


def test_import_refuses_an_out_folder_it_cannot_write(tmp_path, monkeypatch, capsys):
    import os

    real = os.access
    monkeypatch.setattr(
        os, "access", lambda path, mode: False if os.fspath(path) == str(tmp_path) else real(path, mode)
    )
    assert main(IMPORT + ["--out", str(tmp_path / "bundle.npz")]) == 3
    assert f"cannot write into {tmp_path}" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["train-prior", "--out", "p", "--device", "cuda"],
                                  ["prior", "sample", "--out", "s", "--device", "cuda"],
                                  ["bench", "body", "--device", "cuda"]])  # fmt: skip
def test_every_command_with_a_device_names_an_absent_gpu(monkeypatch, capsys, argv):
    import coin_warp.warp_runtime

    monkeypatch.setattr(coin_warp.warp_runtime, "cuda_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert main(argv) == 2
    assert "CUDA was asked for, but torch sees no GPU" in capsys.readouterr().err
