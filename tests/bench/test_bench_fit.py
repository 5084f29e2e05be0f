"""bench fit and profile fit: the records they write, the step's timer, the phases' ranges, bad input.

The fits here are tiny (24-30 frames, the tiny prior's 32-frame windows, 2 DDIM steps, 2 steps a
stage): what is checked is what is measured and written, not how fast it is.
"""

import json
import math

import pytest
import torch

from coin_warp import phases
from coin_warp.bench.fit import continued_record, eager_config, fast_config, ratios
from coin_warp.bench.fit_timing import StepTimer
from coin_warp.cli import main

TINY = ["--set", "sds.ddim_steps=2", "--points", "300"]  # the tiny prior has 100 diffusion steps: 2 DDIM steps fit


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


def _fake_step(timer: StepTimer, spans: dict[str, float]) -> None:
    import time

    with phases.phase("step"):
        for name, seconds in spans.items():
            with phases.phase(name):
                time.sleep(seconds)


def test_the_timer_splits_a_step_into_its_phases_and_the_host_rest():
    timer = StepTimer("cpu", [3], sample_steps=1)
    with phases.listening(timer):
        with phases.phase("stage"):
            for _ in range(3):
                _fake_step(timer, {"coin_sds": 0.02, "backward": 0.01})
    (stage,) = timer.stages
    summary = stage.summary()
    assert summary["steps"] == 3 and summary["sampled_steps"] == 1  # the middle step's phases only
    parts = summary["breakdown_ms"]
    assert parts["coin_sds"] >= 20 and parts["backward"] >= 10 and "body" not in parts
    assert parts["step"] == pytest.approx(parts["coin_sds"] + parts["backward"] + parts["host"])
    assert summary["median_step_ms"] >= 30 and summary["wall_s"] >= 0.09
    assert "host_breakdown_ms" not in summary  # the CPU's clock is the host's: one set of figures


class _ClockEvent:
    """A stand-in for torch.cuda.Event: stamps the host clock, as a device that keeps up with the host would."""

    def __init__(self, enable_timing=False):
        self.at = None

    def record(self):
        import time

        self.at = time.perf_counter()

    def elapsed_time(self, end):
        return 1e3 * (end.at - self.at)


def test_on_cuda_the_timer_reads_events_and_keeps_the_host_clock_beside_them(monkeypatch):
    # The CUDA path of the timer with its events played by the host clock: the logic, not a GPU.
    monkeypatch.setattr(torch.cuda, "Event", _ClockEvent)
    monkeypatch.setattr(torch.cuda, "synchronize", lambda *a: None)
    capturing = {"now": False}
    monkeypatch.setattr(torch.cuda, "is_current_stream_capturing", lambda: capturing["now"])
    timer = StepTimer("cuda", [3], sample_steps=1)
    with phases.listening(timer):
        with phases.phase("stage"):
            _fake_step(timer, {"body": 0.005})
            _fake_step(timer, {"body": 0.01, "optimizer": 0.005})
            capturing["now"] = True  # a step being captured as a CUDA graph: nothing is stamped
            _fake_step(timer, {"body": 0.01})
            capturing["now"] = False
    summary = timer.stages[0].summary()
    assert summary["steps"] == 2 and summary["sampled_steps"] == 1
    assert summary["breakdown_ms"]["body"] >= 10 and summary["host_breakdown_ms"]["optimizer"] >= 5
    assert summary["host_median_step_ms"] >= 15


def test_a_phase_is_a_profiler_range_and_nothing_without_a_listener():
    assert phases.phase("body") is phases.phase("losses")  # one shared no-op when nobody listens
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        with phases.phase("body"):
            torch.ones(4).sum()
    assert "body" in {e.key for e in prof.key_averages()}


def test_the_eager_config_copies_every_step_and_runs_coin_sds_eagerly():
    fast = fast_config(7, "cpu", 3, ["stages.2.terms.hsr=0", "compile=aot_eager"])
    eager = eager_config(fast)
    assert (fast.sync_every, fast.sds.cuda_graphs, fast.compile) == (25, True, "aot_eager")
    assert (eager.sync_every, eager.sds.cuda_graphs, eager.compile) == (1, False, "eager")
    assert fast.sds.bf16 == "auto" and eager.sds.bf16 is False  # the eager fitter before the fast paths: float32
    assert [s.steps for s in eager.stages] == [7, 7, 7] and eager.stages[2].terms["hsr"] == 0
    assert eager.fingerprint() == fast.fingerprint()  # the same fit, computed another way
    assert ratios({"a_s": 1.0, "steps": 5, "m": {"x": 2.0}}, {"a_s": 4.0, "steps": 5, "m": {"x": 2.0}}) == {
        "a_s": 0.25,
        "m.x": 1.0,
    }


def test_bench_fit_writes_both_runs_with_ratios_and_metrics(tmp_path, tiny_prior_dir, capsys):
    out = tmp_path / "fit.json"
    args = ["bench", "fit", "--quick", "--device", "cpu", "--frames", "24", "--frames", "30", "--steps", "2"]
    args += ["--eager-max-frames", "24", "--prior", str(tiny_prior_dir), "--out", str(out), *TINY]
    assert main(args) == 0
    record = json.loads(out.read_text())
    assert record["benchmark"] == "fit" and record["devices"]["cpu"].endswith("torch threads 1)")
    assert record["torch"] == torch.__version__ and record["warp"]
    assert record["schedule"]["paper_steps_per_stage"] == 500 and record["schedule"]["steps_per_stage"] == 2
    first, second = record["runs"]
    assert (first["frames"], first["windows"], second["frames"]) == (24, 1, 30)
    fast, eager = first["fast"], first["eager"]
    for run in (fast, eager):
        assert run["fit_s"] > 0 and run["setup_s"] > 0 and run["steps_s"] > 0 and run["median_step_ms"] > 0
        # the stages, timed from inside the fit, lie within its end-to-end time after its set-up
        assert 0 < sum(s["wall_s"] for s in run["stages"]) <= run["fit_s"] - run["setup_s"] + 1e-3
        assert [s["name"] for s in run["stages"]] == ["stage1", "stage2", "stage3"]
        assert all(s["steps"] == 2 and s["wall_s"] > 0 and s["median_step_ms"] > 0 for s in run["stages"])
        breakdown = run["stages"][2]["breakdown_ms"]
        assert set(breakdown) == {*phases.STEP_PHASES, "host", "step"} - {"replay"}  # eager steps: no graph replayed
        assert breakdown["coin_sds"] > 0 and breakdown["backward"] > 0
        assert "coin_sds" not in run["stages"][0]["breakdown_ms"]  # stage 1 does not weigh COIN-SDS
        assert run["peak_memory_mb"]["rss"] > 0
        for part in ("init", "result"):
            for key in ("wa_mpjpe_mm", "w_mpjpe_mm", "pa_mpjpe_mm", "scale_error_percent"):
                assert math.isfinite(run["metrics"][part][key])
    assert (fast["config"], eager["config"]) == (
        {"sync_every": 25, "sds.cuda_graphs": True, "step": "eager", "sds.bf16": False},
        {"sync_every": 1, "sds.cuda_graphs": False, "step": "eager", "sds.bf16": False},
    )
    ratio = first["fast_over_eager"]
    assert ratio["fit_s"] == pytest.approx(fast["fit_s"] / eager["fit_s"])
    assert ratio["stages.stage3.breakdown_ms.coin_sds"] > 0 and "metrics.result.wa_mpjpe_mm" in ratio
    # the same sequence and seed: on the CPU the two ways compute the same fit
    assert eager["metrics"]["result"]["wa_mpjpe_mm"] == pytest.approx(fast["metrics"]["result"]["wa_mpjpe_mm"])
    assert second["eager"] is None and "--eager-max-frames 24" in second["eager_skipped"]
    assert second["fast_over_eager"] is None
    # COIN-SDS's arithmetic: 10 controlled passes over the one window, counted from the tiny prior's shape
    from coin_warp.prior import load_prior
    from coin_warp.prior.flops import prior_pass_flops

    prior = load_prior(tiny_prior_dir)
    passes = record["schedule"]["ddim_steps"]
    for kind in ("fast", "eager"):
        figures = first["arithmetic"][kind]
        assert figures["coin_sds_gflop_per_step"] == pytest.approx(passes * prior_pass_flops(prior, 1) / 1e9)
        sds_s = first[kind]["stages"][2]["breakdown_ms"]["coin_sds"] / 1e3
        assert figures["coin_sds_gflops"] == pytest.approx(figures["coin_sds_gflop_per_step"] / sds_s)
        assert figures["matmul_gflops"] > 0
    assert second["arithmetic"]["eager"] is None
    screen = capsys.readouterr().out
    assert "fast/eager" in screen and "stage3 step: coin_sds [ms]" in screen and "eager skipped" in screen
    assert "COIN-SDS's denoiser, fast:" in screen and "float32 matrix product (2048^2) on cpu" in screen


def test_the_counted_arithmetic_follows_the_sds_variant_and_the_terms(tiny_prior_dir):
    from coin_warp.bench.fit import sds_gflop_per_step
    from coin_warp.prior import load_prior
    from coin_warp.prior.flops import prior_pass_flops

    prior = load_prior(tiny_prior_dir)
    coin = fast_config(2, "cpu")
    assert sds_gflop_per_step(coin, prior, 3) == pytest.approx(coin.sds.ddim_steps * prior_pass_flops(prior, 3) / 1e9)
    vanilla = fast_config(2, "cpu", overrides=["sds.variant=vanilla"])
    assert sds_gflop_per_step(vanilla, prior, 3) == pytest.approx(prior_pass_flops(prior, 3, controlled=False) / 1e9)
    backbone_only = fast_config(2, "cpu", overrides=["sds.use_control=false"])
    assert sds_gflop_per_step(backbone_only, prior, 3) < sds_gflop_per_step(coin, prior, 3)
    no_prior = fast_config(2, "cpu", overrides=["stages.1.terms.coin_sds=0", "stages.2.terms.coin_sds=0"])
    assert sds_gflop_per_step(no_prior, prior, 3) == 0.0


def test_profile_fit_writes_a_table_a_trace_and_a_timeline(tmp_path, tiny_prior_dir, capsys):
    seq = tmp_path / "seq"
    assert main(["synth", "--out", str(seq), "--frames", "24", "--points", "300", "--no-picture"]) == 0
    capsys.readouterr()
    out = tmp_path / "profile"
    args = ["profile", "fit", str(seq / "observations.npz"), "--out", str(out), "--steps", "1", "--warmup", "1"]
    assert main([*args, "--device", "cpu", "--prior", str(tiny_prior_dir), "--set", "sds.ddim_steps=2"]) == 0
    table = (out / "kernels.md").read_text()
    for name in set(phases.STEP_PHASES) - {"replay"}:  # profiled steps run eagerly, each phase in its name
        assert f"| `{name}` | 1 |" in table  # one recorded step, each phase once
    assert "## Warp kernels" in table and "| `body_losses_forward` |" in table  # Warp's kernels by their names
    row = next(line for line in table.splitlines() if line.startswith("| `coin_sds` |")).split("|")
    total_ms, share = float(row[3]), float(row[5].strip(" %"))
    assert total_ms > 0 and 0 < share < 100  # a share of the recorded step's time
    trace = json.loads((out / "trace.json").read_text())
    names = {e.get("name") for e in trace["traceEvents"]}
    assert {"coin_sds", "backward"} <= names and any(str(n).startswith("warp:") for n in names)
    assert (out / "timeline.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_profile_fit_names_a_missing_or_corrupt_bundle(tmp_path, capsys):
    missing = tmp_path / "nope.npz"
    assert main(["profile", "fit", str(missing), "--out", str(tmp_path / "p")]) == 3
    assert f"observations: file not found: {missing}" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip archive")
    assert main(["profile", "fit", str(bad), "--out", str(tmp_path / "p")]) == 2
    assert "truncated or corrupt" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


def test_append_continues_a_record_of_the_same_comparison_only(tmp_path):
    from coin_warp.validate import InputError

    base = {"benchmark": "fit", "date": "d1", "torch": "t", "warp": "w", "schedule": {"steps_per_stage": 500},
            "sequence": {"seed": 0}, "eager": {"max_frames": 1000}, "devices": {},
            "runs": [{"frames": 160}]}  # fmt: skip
    path = tmp_path / "fit.json"
    this = {**base, "date": "d2", "runs": []}
    assert continued_record(str(path), this) is this  # no record yet: this run starts one
    path.write_text(json.dumps(base))
    merged = continued_record(str(path), this)
    assert merged["runs"] == [{"frames": 160}] and merged["date"] == "d1 .. d2"
    with pytest.raises(InputError, match="has another schedule"):
        continued_record(str(path), {**this, "schedule": {"steps_per_stage": 20}})
    path.write_text("{not json")
    with pytest.raises(InputError, match="is not a JSON record"):
        continued_record(str(path), this)


def test_bench_fit_refuses_impossible_sizes(tmp_path, capsys):
    assert main(["bench", "fit", "--device", "cpu", "--frames", "2", "--out", str(tmp_path / "f.json")]) == 2
    assert "--frames: expected at least 3 frames, got 2" in capsys.readouterr().err
    assert main(["bench", "fit", "--device", "cpu", "--steps", "0", "--out", str(tmp_path / "f.json")]) == 2
    assert "--steps: expected at least 1 step a stage, got 0" in capsys.readouterr().err


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_bench_fit_on_cuda_reports_gpu_memory_and_both_clocks(tmp_path, tiny_prior_dir):
    out = tmp_path / "fit.json"
    args = ["bench", "fit", "--quick", "--device", "cuda", "--frames", "40", "--steps", "3"]
    assert main([*args, "--prior", str(tiny_prior_dir), "--out", str(out), *TINY]) == 0
    (run,) = json.loads(out.read_text())["runs"]
    for fit in (run["fast"], run["eager"]):
        assert fit["peak_memory_mb"]["gpu_allocated"] > 0
        stage = fit["stages"][2]
        assert stage["breakdown_ms"]["coin_sds"] > 0 and stage["host_breakdown_ms"]["coin_sds"] > 0
    assert run["fast_over_eager"]["steps_s"] > 0


@pytest.mark.parametrize("argv", [["bench", "fit", "--device", "cuda"], ["profile", "fit", "o.npz", "--out", "p",
                                                                        "--device", "cuda"]])  # fmt: skip
def test_both_commands_name_an_absent_gpu(monkeypatch, tmp_path, capsys, argv):
    import coin_warp.warp_runtime

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(coin_warp.warp_runtime, "cuda_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert main(argv) == 2
    assert "CUDA was asked for, but torch sees no GPU" in capsys.readouterr().err
