"""FitConfig.compile: the step's objective traced whole by torch.compile, the same fit as eager."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.fit.compiled import CompiledObjective
from coin_warp.fit.config import FitConfig, InitConfig, SDSConfig
from coin_warp.fit.fitter import fit
from coin_warp.validate import InputError


@pytest.fixture(scope="module")
def sequence(body):
    return synthesize(SequenceSpec(seed=3, num_frames=40, num_points=300), body=body)


def config(compile: str = "eager", device: str = "cpu", steps=(2, 2, 3)) -> FitConfig:
    return FitConfig.paper(
        steps=steps, compile=compile, device=device, checkpoint_every=0,
        sds=SDSConfig(ddim_steps=2), init=InitConfig(denoise=True, steps=2),
    )  # fmt: skip


def test_a_traced_fit_takes_the_eager_fits_steps(sequence, body, tiny_prior_dir):
    from coin_warp.prior import load_prior

    obs, _ = sequence
    prior = load_prior(tiny_prior_dir, device="cpu")
    eager = fit(obs, config(), prior=prior, body=body, progress=False)
    torch._dynamo.reset()
    counters = torch._dynamo.utils.counters
    counters.clear()
    traced = fit(obs, config("aot_eager"), prior=prior, body=body, progress=False)
    assert counters["stats"]["unique_graphs"] >= 1  # dynamo did trace the steps (else both fits are eager)
    # the same draws (made ahead of the traced call) and the same kernels: the same numbers
    for name in ("stage1", "stage2", "stage3"):
        np.testing.assert_allclose(
            [r["total"] for r in traced.history[name]], [r["total"] for r in eager.history[name]], rtol=1e-5
        )
    np.testing.assert_allclose(traced.joints, eager.joints, atol=1e-5)
    np.testing.assert_allclose(traced.cam_to_world, eager.cam_to_world, atol=1e-5)
    assert traced.scale == pytest.approx(eager.scale, rel=1e-6)


def test_compile_settings_are_checked_and_left_out_of_the_fingerprint():
    with pytest.raises(InputError, match="compile: expected one of"):
        FitConfig(compile="fast").check()
    for mode in ("reduce-overhead", "cudagraphs", "graph"):
        with pytest.raises(InputError, match=f"compile: '{mode}' replays CUDA graphs"):
            FitConfig(compile=mode, device="cpu").check()
    with pytest.raises(InputError, match="compile"):
        CompiledObjective(object(), "eager")
    assert FitConfig(compile="default").fingerprint() == FitConfig().fingerprint()  # how, not what


@pytest.mark.parametrize("mode", ["graph", "cudagraphs", "reduce-overhead"])
def test_a_captured_fit_on_cuda_follows_the_eager_one(sequence, tiny_prior_dir, mode, monkeypatch):
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    from coin_warp.body import load_body_model
    from coin_warp.prior import load_prior

    obs, _ = sequence
    body = load_body_model(device="cuda")
    prior = load_prior(tiny_prior_dir, device="cuda")
    steps = (4, 8, 8)  # 20 steps
    eager = fit(obs, config(device="cuda", steps=steps), prior=prior, body=body, progress=False)
    torch._dynamo.reset()
    from coin_warp.fit.captured import CapturedStep

    captures = []
    real = CapturedStep._capture
    def counted(self, draws):
        captures.append(self.stage.name)
        return real(self, draws)

    monkeypatch.setattr(CapturedStep, "_capture", counted)
    captured = fit(obs, config(mode, "cuda", steps), prior=prior, body=body, progress=False)
    if mode == "graph":  # each stage replayed its graph after 3 eager steps
        assert captures == ["stage1", "stage2", "stage3"]
    for name in ("stage1", "stage2", "stage3"):
        np.testing.assert_allclose(
            [r["total"] for r in captured.history[name]], [r["total"] for r in eager.history[name]], rtol=1e-3
        )
    np.testing.assert_allclose(captured.joints, eager.joints, atol=1e-3)
    np.testing.assert_allclose(captured.cam_to_world, eager.cam_to_world, atol=1e-3)


def test_the_objective_builds_every_cached_table_before_a_traced_step(sequence, body, tiny_prior_dir):
    """Tables built lazily inside a traced step would be CUDA-graph outputs that the next replay overwrites."""
    from coin_warp.fit import fitter
    from coin_warp.kernels import body as warp_body
    from coin_warp.prior import load_prior

    obs, _ = sequence
    prior = load_prior(tiny_prior_dir, device="cpu")
    warp_body._TREES.clear()
    run = fitter.prepare(obs, config(), body, prior)
    fitter.initialise(run)
    objective = fitter.build_objective(run)
    assert any(ref() is body.parents for ref, _ in warp_body._TREES.values())  # the kinematic tree's
    # ... which the model keeps and hands to the kernel: a traced step never reads the cache,
    # whose weak references dynamo would guard on (some dead by then: "reduce-overhead" on an H100)
    kept = body._prepared_tree(torch.device("cpu"))
    assert kept is not None and kept is warp_body.kinematic_tree(body.parents, torch.device("cpu"))
    calls = []
    real = warp_body.kinematic_tree
    try:
        warp_body.kinematic_tree = lambda *a: calls.append(a) or real(*a)
        body.joints(torch.zeros(2, 10), torch.zeros(2, 3), torch.zeros(2, 69))
    finally:
        warp_body.kinematic_tree = real
    assert calls == []
    assert torch.device("cpu") in objective.sds.sds._tables  # COIN-SDS's DDIM step tables
    # built by functions torch.compile never traces (they stay eager inside a compiled step)
    builders = (warp_body._build_kinematic_tree, warp_body._build_skinning_layout, objective.sds.sds._all_step_tables)
    for builder in builders:
        assert getattr(builder, "_torchdynamo_disable", False), builder
