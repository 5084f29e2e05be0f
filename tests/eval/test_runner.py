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


def test_eval_in_batches_gives_the_tables_of_one_at_a_time(tmp_path, tiny_prior_dir, capsys):
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    body = load_body_model()
    for seed, frames in ((1, 36), (2, 50), (3, 36)):
        write_sequence(tmp_path / "data" / f"seq{seed}", SequenceSpec(seed=seed, num_frames=frames, num_points=300),
                       body=body, picture=False)  # fmt: skip
    common = ["--methods", "no-prior,coin", "--steps", "2", "--device", "cpu", "--prior", str(tiny_prior_dir),
              "--set", "sds.ddim_steps=2", "--set", "init.steps=2", "--no-charts"]  # fmt: skip
    assert main(["eval", str(tmp_path / "data"), "--out", str(tmp_path / "one"), *common]) == 0
    assert main(["eval", str(tmp_path / "data"), "--out", str(tmp_path / "two"), "--batch", "2", *common]) == 0
    one = json.loads((tmp_path / "one" / "tables.json").read_text())
    two = json.loads((tmp_path / "two" / "tables.json").read_text())
    assert one.keys() == two.keys()
    runs = json.loads((tmp_path / "two" / "runs.json").read_text())
    assert sorted(r["batch"] for r in runs if r["method"] == "coin") == [1, 2, 2]  # a batch of 2, then one of 1
    first = {(r["method"], r["sequence"]): r for r in json.loads((tmp_path / "one" / "runs.json").read_text())}
    for r in runs:
        assert r["w_mpjpe_mm"] == pytest.approx(first[(r["method"], r["sequence"])]["w_mpjpe_mm"], rel=1e-3, abs=0.05)
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "data"), "--out", str(tmp_path / "r"), "--batch", "2", "--ray", *common]) == 2
    assert "--batch: applies to a run on this machine" in capsys.readouterr().err
