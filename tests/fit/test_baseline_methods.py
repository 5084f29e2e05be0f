"""The diffusion baselines of Sec. 4.3 as fit methods: guided sampling and noise optimisation."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from coin_warp.config import apply_overrides, from_data, load_config, to_data, write_resolved
from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.fit import fitter
from coin_warp.fit import init as fit_init
from coin_warp.fit.baselines import NOISE_LATENT, NoiseOptimization
from coin_warp.fit.config import FitConfig, SamplerConfig, SDSConfig
from coin_warp.fit.methods import method_config
from coin_warp.fit.objective import Objective
from coin_warp.validate import InputError

BASELINES = ("guided-sampling", "noise-optimization")


@pytest.fixture(scope="module")
def sequence(body):
    return synthesize(SequenceSpec(seed=4, num_frames=32, num_points=200), body=body)


@pytest.fixture
def prior(tiny_prior_dir):
    from coin_warp.prior import load_prior

    return load_prior(tiny_prior_dir, device="cpu")  # 32-frame windows, 100 diffusion steps


def baseline_config(method: str, steps: int = 3, **sampler) -> FitConfig:
    base = FitConfig(sds=SDSConfig(ddim_steps=2), sampler=SamplerConfig(**{"ddim_steps": 3, **sampler}))
    return replace(method_config(method, base).with_steps(steps), checkpoint_every=2)


def run_stages(obs, config: FitConfig, body, prior) -> tuple[fitter.Run, fitter.Progress]:
    """A fit's steps by hand (as ``fitter.fit`` runs them), so the test can score its end state."""
    from tqdm.auto import tqdm

    config.check()
    run = fitter.prepare(obs, config, body, prior)
    state = fitter.initialise(run)
    run.objective = Objective(obs, config, run.variables, body, prior, run.plan, run.generator,
                              initial_motion=run.lifted)  # fmt: skip
    bar = tqdm(disable=True)
    for index in range(len(config.stages)):
        fitter.run_stage(run, index, state, bar, None)
    return run, state


def data_loss(run: fitter.Run) -> float:
    with torch.no_grad():
        return float(sum(run.objective(run.config.stages[-1]).values()))


@pytest.mark.parametrize("method", BASELINES)
def test_each_baseline_fits_end_to_end_and_writes_finite_results(method, sequence, body, prior, tmp_path):
    obs, truth = sequence
    config = baseline_config(method)
    result = fitter.fit(obs, config, out_dir=tmp_path, prior=prior, body=body, progress=False)
    kinds = {"guided-sampling": ["adam", "guided"], "noise-optimization": ["adam", "noise", "noise"]}[method]
    assert [s.kind for s in config.stages] == kinds
    assert [len(records) for records in result.history.values()] == [3] * len(kinds)
    for records in result.history.values():
        assert all(math.isfinite(r["total"]) for r in records) and "coin_sds" not in records[0]
    for array in (result.joints, result.transl, result.body_pose, result.cam_to_world):
        assert np.isfinite(array).all()
    assert not np.allclose(result.joints, result.init["joints"], atol=1e-4)  # the sampler made the motion
    result.save(tmp_path / "result.npz")
    assert np.array_equal(fitter.FitResult.load(tmp_path / "result.npz").joints, result.joints)
    saved = json.loads((tmp_path / "config.json").read_text())["config"]
    assert saved["method"] == method and [s["kind"] for s in saved["stages"]] == kinds
    from coin_warp.eval import evaluate

    assert all(math.isfinite(v) for v in evaluate(result, truth).values())


def test_guidance_lowers_the_data_loss_against_unguided_sampling_from_the_same_noise(sequence, body, prior):
    obs, _ = sequence
    guided, _ = run_stages(obs, baseline_config("guided-sampling", steps=4), body, prior)  # the default scale, 1
    unguided, _ = run_stages(obs, baseline_config("guided-sampling", steps=4, guidance_scale=0.0), body, prior)
    assert data_loss(guided) < 0.93 * data_loss(unguided)  # measured: 26.5 against 30.3
    # both ran from the same noise: with guidance off the sample is the plain controlled DDIM sample
    assert guided.latents.keys() == unguided.latents.keys() == {"guided_x"}


def test_noise_optimisation_lowers_its_loss_and_its_gradient_reaches_the_latent(sequence, body, prior):
    obs, _ = sequence
    config = baseline_config("noise-optimization", steps=4, noise_lr=0.01)
    run, state = run_stages(obs, config, body, prior)
    totals = [r["total"] for r in state.history["stage2"]]
    assert totals[-1] < totals[0]
    # the control (the lifted motion) stayed the lifted motion while the stages moved the variables
    lifted = fit_init.lift(obs, body).motion()
    assert torch.equal(run.lifted.transl, lifted.transl) and not torch.allclose(
        run.variables.motion().transl, lifted.transl
    )
    stage = config.stages[1]
    driver = NoiseOptimization(run, stage, 1, resume=False)
    assert driver.z is run.latents[NOISE_LATENT]  # carried over from the stages, not drawn anew
    motion = driver.windows.motion(driver.sample(driver.z))
    sum(run.objective(stage, motion=motion).values()).backward()
    grad = driver.z.grad
    assert grad is not None and torch.isfinite(grad).all() and float(grad.abs().max()) > 0


def test_the_methods_configs_round_trip_through_config_json(tmp_path):
    for method in BASELINES:
        config = method_config(method)
        assert config.method == method
        write_resolved(config, tmp_path / "config.json", provenance={"x": 1})
        again = load_config(FitConfig, tmp_path / "config.json")
        assert again == config
    assert method_config("guided-sampling").stages[-1].groups == ("gauge", "shape", "motion", "cameras")
    assert not method_config("noise-optimization").uses("coin_sds") and method_config("coin").stages[1].kind == "adam"


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_bad_guidance_scales_name_the_field(bad):
    config = method_config("guided-sampling")
    with pytest.raises(InputError, match=r"sampler\.guidance_scale: expected a finite number >= 0"):
        replace(config, sampler=replace(config.sampler, guidance_scale=bad)).check()


def test_bad_sampler_settings_from_the_command_line_name_the_field():
    data = to_data(method_config("guided-sampling"))
    with pytest.raises(InputError, match=r"sampler\.guidance_scale: expected a number"):
        from_data(FitConfig, apply_overrides(data, ["sampler.guidance_scale=strong"]), "config")
    for override, match in [
        ("stages.1.kind=sgd", r"stages\.1\.kind: expected one of"),
        ("stages.1.terms.coin_sds=1", r"stages\.1\.terms: coin_sds is not a term of a 'guided' stage"),
        ("stages.1.groups=[gauge]", r"stages\.1\.groups: a 'guided' stage makes the motion"),
        ("sampler.noise_init=zeros", r"sampler\.noise_init: expected one of"),
        ("sampler.noise_lr=0", r"sampler\.noise_lr: expected a finite learning rate > 0"),
    ]:
        config = from_data(FitConfig, apply_overrides(to_data(method_config("guided-sampling")), [override]), "config")
        with pytest.raises(InputError, match=match):
            config.check()


def test_a_guided_fit_resumed_after_an_interruption_matches_an_uninterrupted_one(sequence, body, prior, tmp_path):
    obs, _ = sequence
    config = baseline_config("guided-sampling", steps=4)
    full = fitter.fit(obs, config, prior=prior, body=body, progress=False)

    class Stop(Exception):
        pass

    def interrupt(progress):
        if progress.stage == 1 and progress.step == 2:  # after the guided stage's checkpoint at step 2
            raise Stop

    with pytest.raises(Stop):
        fitter.fit(obs, config, out_dir=tmp_path, prior=prior, body=body, progress=False, callback=interrupt)
    resumed = fitter.fit(obs, config, out_dir=tmp_path, resume=True, prior=prior, body=body, progress=False)
    np.testing.assert_allclose(resumed.joints, full.joints, atol=1e-5)
    np.testing.assert_allclose(resumed.cam_to_world, full.cam_to_world, atol=1e-5)


def test_the_fit_command_runs_a_baseline_method_and_refuses_a_bad_scale(tmp_path, tiny_prior_dir, body, capsys):
    from coin_warp.cli import main
    from coin_warp.data.synth.world import write_sequence

    paths = write_sequence(tmp_path / "seq", SequenceSpec(seed=5, num_frames=24, num_points=100), body=body,
                           picture=False)  # fmt: skip
    out = tmp_path / "run"
    args = ["fit", str(paths["observations"]), "--out", str(out), "--steps", "1", "--device", "cpu", "--prior",
            str(tiny_prior_dir), "--method", "noise-optimization", "--set", "sampler.ddim_steps=2"]  # fmt: skip
    assert main(args + ["--truth", str(paths["ground_truth"])]) == 0
    assert (out / "result.npz").is_file() and (out / "metrics.json").is_file()
    assert json.loads((out / "config.json").read_text())["config"]["method"] == "noise-optimization"
    bad = args[:-4] + ["--method", "guided-sampling", "--set", "sampler.guidance_scale=-2", "--force"]
    assert main(bad) == 2
    assert "sampler.guidance_scale: expected a finite number >= 0, got -2" in capsys.readouterr().err
