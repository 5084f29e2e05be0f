"""``coin-warp eval``: every method over every sequence, then the tables; resumable and failure-isolated."""

import json

import pytest

from coin_warp.cli import main


@pytest.mark.slow
def test_eval_fits_each_method_and_writes_the_tables(tmp_path, tiny_prior_dir, capsys):
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    body = load_body_model()
    for seed in (1, 2):
        write_sequence(
            tmp_path / "data" / f"seq{seed}",
            SequenceSpec(seed=seed, num_frames=36, num_points=300),
            body=body,
            picture=False,
        )
    (tmp_path / "data" / "broken").mkdir()
    (tmp_path / "data" / "broken" / "observations.npz").write_bytes(b"not an npz")
    out = tmp_path / "eval"
    args = ["eval", str(tmp_path / "data"), "--out", str(out), "--methods", "init,no-prior", "--steps", "1",
            "--device", "cpu", "--prior", str(tiny_prior_dir), "--set", "sds.ddim_steps=2", "--no-charts"]  # fmt: skip
    assert main(args) == 1  # the broken bundle failed; the rest were fitted
    runs = json.loads((out / "runs.json").read_text())
    assert {(r["method"], r["sequence"], r["status"]) for r in runs} >= {
        ("init", "seq1", "fitted"),
        ("no-prior", "seq2", "fitted"),
        ("init", "broken", "failed"),
    }
    for method in ("init", "no-prior"):
        config = json.loads((out / method / "seq1" / "config.json").read_text())["config"]
        assert config["method"] == method
    tables = (out / "tables.md").read_text()
    assert "init" in tables and "no-prior" in tables and "W-MPJPE" in tables
    capsys.readouterr()
    # a second run keeps the finished fits
    assert main(args) == 1
    again = json.loads((out / "runs.json").read_text())
    assert all(r["status"] in ("done before", "failed before") for r in again)  # recorded failures are not refitted
    assert main(args[:6] + ["--methods", "coin,nope"]) == 2
    assert "'nope' is not a method" in capsys.readouterr().err
