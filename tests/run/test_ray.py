"""coin_warp.run.ray_backend (``fit-dataset --ray``, ``eval --ray``): the local run's results, on Ray.

The same folders, files and summary rows as the local runner; a broken bundle recorded while
the rest are fitted; a worker that dies mid-fit restarted and its fit resumed from the
checkpoint; Ray's absence named with the install command. The Ray cases skip without Ray.
"""

import importlib.util
import json
import os
import sys

import numpy as np
import pytest

from coin_warp.cli import main
from coin_warp.run.ray_backend import CRASH_TEST_ENV, fit_resources
from coin_warp.validate import InputError

needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed (coin-warp[ray])")


@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    """One local Ray instance for the Ray cases, started and stopped as ``--ray`` does without an address.

    A run finds it connected and uses it (starting one takes seconds). Its workers inherit the
    environment of its start, so the crash test's variable is set here: the worker fitting a
    sequence named seq2 dies once, logging to the returned file.
    """
    import ray

    from coin_warp.run.ray_backend import _connected

    crashes = tmp_path_factory.mktemp("ray") / "crash.log"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(CRASH_TEST_ENV, f"seq2={crashes}")
        patch.delenv("RAY_ADDRESS", raising=False)
        with _connected(ray, None):
            patch.delenv(CRASH_TEST_ENV)  # the local runs of the tests must not crash
            assert ray.cluster_resources()["CPU"] == os.cpu_count()
            yield crashes
    assert not ray.is_initialized()


def _dataset(root, seeds=(1, 2)):
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    body = load_body_model()
    for seed in seeds:
        spec = SequenceSpec(seed=seed, num_frames=36, num_points=300)
        write_sequence(root / f"seq{seed}", spec, body=body, picture=False)
    (root / "broken").mkdir()
    (root / "broken" / "observations.npz").write_bytes(b"not an npz")
    return root


def _options(prior_dir):
    return ["--steps", "1", "--device", "cpu", "--prior", str(prior_dir), "--set", "sds.ddim_steps=2"]


def _rows(out):
    return {r["sequence"]: r for r in json.loads((out / "summary.json").read_text())}


def _same_row(a: dict, b: dict) -> None:
    assert set(a) == set(b), (a, b)
    for key in a:
        if key == "seconds":
            continue
        if isinstance(a[key], float):
            assert a[key] == pytest.approx(b[key], rel=1e-4, abs=1e-4), key
        else:
            assert a[key] == b[key], key


def _same_fit(a, b) -> None:
    with np.load(a / "result.npz") as x, np.load(b / "result.npz") as y:
        assert sorted(x.files) == sorted(y.files)
        for key in x.files:
            if x[key].dtype.kind in "fc":
                np.testing.assert_allclose(x[key], y[key], rtol=1e-4, atol=1e-5, err_msg=key)
            else:
                np.testing.assert_array_equal(x[key], y[key], err_msg=key)
    ma, mb = (json.loads((f / "metrics.json").read_text()) for f in (a, b))
    for part in ("init", "result"):
        for key, value in ma[part].items():
            assert value == pytest.approx(mb[part][key], rel=1e-4, abs=1e-3), (part, key)


def test_without_ray_the_flag_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if it were not installed
    (tmp_path / "data").mkdir()
    assert main(["fit-dataset", str(tmp_path / "data"), "--out", str(tmp_path / "o"), "--device", "cpu", "--ray"]) == 2
    assert 'pip install "coin-warp[ray]"' in capsys.readouterr().err
    assert main(["eval", str(tmp_path / "data"), "--out", str(tmp_path / "o"), "--device", "cpu", "--ray"]) == 2
    assert 'pip install "coin-warp[ray]"' in capsys.readouterr().err


def test_each_fit_asks_ray_for_a_cpu_and_on_cuda_for_its_share_of_a_gpu():
    assert fit_resources("cpu", None) == {"num_cpus": 1, "num_gpus": 0}
    assert fit_resources("cuda", None) == {"num_cpus": 1, "num_gpus": 1.0}
    assert fit_resources("cuda", 0.25) == {"num_cpus": 1, "num_gpus": 0.25}
    for bad in (0, -1, 1.5):
        with pytest.raises(InputError, match="--gpus-per-fit"):
            fit_resources("cuda", bad)
    with pytest.raises(InputError, match="CUDA fits, the device is cpu"):
        fit_resources("cpu", 0.5)


def test_gpus_per_fit_without_ray_is_refused(tmp_path, capsys):
    (tmp_path / "data").mkdir()
    args = ["fit-dataset", str(tmp_path / "data"), "--out", str(tmp_path / "o"), "--gpus-per-fit", "0.5"]
    assert main(args) == 2 and "without it" in capsys.readouterr().err


@needs_ray
@pytest.mark.slow
def test_a_ray_run_is_the_local_run_and_survives_a_broken_bundle_and_a_killed_worker(
    tmp_path, tiny_prior_dir, ray_cluster, capsys
):
    data = _dataset(tmp_path / "data")
    options = _options(tiny_prior_dir)
    crashes = ray_cluster  # the worker fitting seq2 dies (os._exit) at stage 2's first step, after stage 1's checkpoint
    on_ray = ["fit-dataset", str(data), "--out", str(tmp_path / "ray"), *options, "--ray"]
    assert main(on_ray) == 1  # the broken bundle failed; both sequences were fitted
    assert main(["fit-dataset", str(data), "--out", str(tmp_path / "local"), *options]) == 1
    ray_rows, local_rows = _rows(tmp_path / "ray"), _rows(tmp_path / "local")
    assert list(ray_rows) == list(local_rows) == ["broken", "seq1", "seq2"]  # the local run's order
    assert ray_rows["broken"]["status"] == "failed" and "not a readable .npz" in ray_rows["broken"]["error"]
    assert (tmp_path / "ray" / "broken" / "error.json").is_file()
    for name in ("seq1", "seq2"):
        assert ray_rows[name]["status"] == "fitted"
        _same_row(ray_rows[name], local_rows[name])
        _same_fit(tmp_path / "ray" / name, tmp_path / "local" / name)
        files = {p.name for p in (tmp_path / "ray" / name).iterdir()}
        assert files == {p.name for p in (tmp_path / "local" / name).iterdir()}
    # the killed worker's fit was retried in a new process, which went on from stage 2: resumed, not restarted
    lines = crashes.read_text().split("\n")
    assert "exit" in lines
    first, retried = lines[: lines.index("exit")], [x for x in lines[lines.index("exit") + 1 :] if x]
    assert {x.split()[1] for x in first} == {"0", "1"} and retried
    assert {x.split()[0] for x in retried}.isdisjoint(x.split()[0] for x in first)
    assert "0" not in {x.split()[1] for x in retried}
    capsys.readouterr()
    # a rerun on Ray keeps what is settled, as the local one does (and needs no cluster)
    assert main(on_ray) == 1
    again = _rows(tmp_path / "ray")
    assert [again[n]["status"] for n in again] == ["failed before", "done before", "done before"]
    _same_row({**again["seq1"], "status": "fitted", "frames": 36, "seconds": 0}, ray_rows["seq1"])


@needs_ray
@pytest.mark.slow
def test_eval_on_ray_writes_the_local_runs_and_tables(tmp_path, tiny_prior_dir, ray_cluster):
    data = _dataset(tmp_path / "data", seeds=(1,))
    args = ["eval", str(data), "--methods", "init,no-prior", *_options(tiny_prior_dir), "--no-charts"]
    assert main([*args, "--out", str(tmp_path / "ray"), "--ray"]) == 1
    assert main([*args, "--out", str(tmp_path / "local")]) == 1
    ray_runs, local_runs = (json.loads((tmp_path / f / "runs.json").read_text()) for f in ("ray", "local"))
    assert [(r["method"], r["sequence"], r["status"]) for r in ray_runs] == [
        (r["method"], r["sequence"], r["status"]) for r in local_runs
    ]
    for a, b in zip(ray_runs, local_runs, strict=True):
        _same_row(a, b)
    tables = (tmp_path / "ray" / "tables.md").read_text()
    assert "no-prior" in tables and "W-MPJPE" in tables
