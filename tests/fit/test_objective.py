"""The one-way objective: a stage's terms and nothing else, one camera view, Lsmooth's scale switch."""

from dataclasses import replace

import pytest
import torch

from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.fit import init as fit_init
from coin_warp.fit.config import BodyTermsConfig, FitConfig, Stage
from coin_warp.fit.objective import Objective, camera_view
from coin_warp.fit.windows import plan_windows


@pytest.fixture(scope="module")
def sequence(body):
    return synthesize(SequenceSpec(seed=8, num_frames=40, num_points=400), body=body)


def _objective(obs, body, config, prior=None):
    variables = fit_init.lift(obs, body, parametrization=config.parametrization)
    plan = plan_windows(obs.num_frames, 32, 8)
    return Objective(obs, config, variables, body, prior, plan, torch.Generator().manual_seed(0)), variables


def test_a_stage_evaluates_exactly_its_weighted_terms(sequence, body):
    obs, _ = sequence
    config = FitConfig.paper(weights={"beta": 0.0})
    objective, _ = _objective(obs, body, config)
    stage = Stage("s", ("gauge",), 0.01, 1, {"2d": 1e-3, "hsr": 1.0, "beta": 0.0, "camera_anchor": 3.0})
    losses = objective(stage)
    assert set(losses) == {"2d", "hsr", "camera_anchor"}  # beta weighs 0: not evaluated
    assert float(losses["camera_anchor"]) == 0.0  # no corrections yet


def test_the_camera_view_maps_the_world_into_every_camera_and_back(sequence, body):
    obs, _ = sequence
    _, v = _objective(obs, body, FitConfig())
    view = camera_view(v)
    X = torch.randn(obs.num_frames, 5, 3)
    cam = view.to_camera(X)
    back = torch.einsum("tij,tkj->tki", view.R_c2w, cam) + view.centre[:, None]
    torch.testing.assert_close(back, X, atol=1e-5, rtol=1e-5)


def test_lsmooth_can_take_the_scale_as_a_constant(sequence, body):
    obs, _ = sequence
    stage = Stage("s", ("gauge",), 0.01, 1, {"smooth": 10.0})
    grads, values = {}, {}
    for flag in (True, False):
        config = replace(FitConfig(parametrization="camera"), body=BodyTermsConfig(smooth_scale=flag))
        objective, v = _objective(obs, body, config)
        loss = objective(stage)["smooth"]
        (grads[flag],) = torch.autograd.grad(loss, v.log_scale)
        values[flag] = float(loss.detach())
    assert values[True] == pytest.approx(values[False], rel=1e-5)
    assert float(grads[False]) == 0.0 and float(grads[True]) != 0.0


def test_the_front_term_runs_when_a_stage_weighs_it(sequence, body):
    obs, _ = sequence
    config = FitConfig.paper(weights={"hsr_front": 2.0})
    objective, v = _objective(obs, body, config)
    losses = objective(config.stages[0])
    assert "hsr_front" in losses and float(losses["hsr_front"]) >= 0
    (grad,) = torch.autograd.grad(losses["hsr_front"] + losses["hsr"], v.log_scale)
    assert torch.isfinite(grad)


def test_the_local_smoothness_term_weighs_in_the_motion_stages_and_moves_only_the_pose(sequence, body):
    obs, _ = sequence
    assert [("smooth_local" in s.active_terms()) for s in FitConfig().stages] == [False, True, True]
    assert all("smooth_local" not in s.active_terms() for s in FitConfig.paper(weights={"smooth_local": 0}).stages)
    objective, v = _objective(obs, body, FitConfig())
    stage = Stage("s", ("motion",), 0.01, 1, {"smooth_local": 5.0})
    losses = objective(stage)
    assert set(losses) == {"smooth_local"} and float(losses["smooth_local"]) > 0
    transl, pose = v.params["root_transl"], v.params["body_pose"]
    grad_transl, grad_pose = torch.autograd.grad(losses["smooth_local"], [transl, pose])
    assert float(grad_pose.abs().max()) > 0
    # the root's path is not its business (zero but for float rounding)
    assert float(grad_transl.abs().max()) < 1e-4 * float(grad_pose.abs().max())


def test_draws_made_before_the_call_are_the_ones_it_would_draw(sequence, body, tiny_prior_dir):
    from coin_warp.fit.config import SDSConfig
    from coin_warp.fit.fitter import _sds
    from coin_warp.prior import load_prior

    obs, _ = sequence
    prior = load_prior(tiny_prior_dir, device="cpu")
    config = FitConfig.paper(sds=SDSConfig(ddim_steps=2))
    stage = config.stages[1]
    losses = {}
    for ahead in (False, True):
        variables = fit_init.lift(obs, body, parametrization=config.parametrization)
        plan = plan_windows(obs.num_frames, prior.window, 8)
        generator = torch.Generator().manual_seed(0)
        objective = Objective(obs, config, variables, body, prior, plan, generator, sds=_sds(config, prior))
        draws = objective.draws(stage) if ahead else None
        losses[ahead] = objective(stage, draws=draws)
        if ahead:  # the draws are arguments, not state the call uses up: the same draws, the same loss
            again = objective(stage, draws=draws)
            assert float(again["coin_sds"]) == float(losses[ahead]["coin_sds"])
    assert float(losses[True]["coin_sds"]) == float(losses[False]["coin_sds"])
    assert objective.draws(Stage("s", ("gauge",), 0.01, 1, {"2d": 1e-3})) is None  # no COIN-SDS, no draws


@pytest.mark.parametrize("parametrization", ["world", "camera"])
def test_l_hsr_without_the_joints_gradient_moves_the_gauge_but_not_the_body(sequence, body, parametrization):
    from coin_warp.fit.config import HSRConfig

    obs, _ = sequence
    stage = Stage("s", ("gauge",), 0.01, 1, {"hsr": 1.0})
    grads, values = {}, {}
    for flag in (True, False):
        config = replace(FitConfig(parametrization=parametrization), hsr=HSRConfig(joints_gradient=flag))
        objective, v = _objective(obs, body, config)
        with torch.no_grad():
            v.params["log_scale"] -= 0.5  # the scene too near: hidden points in front of the person
        loss = objective(stage)["hsr"]
        wrt = [v.params["log_scale"], v.params["root_transl"], v.params["body_pose"]]
        grads[flag] = torch.autograd.grad(loss, wrt, allow_unused=True)
        values[flag] = float(loss.detach())
    assert values[True] > 0 and values[True] == pytest.approx(values[False], rel=1e-6)
    assert all(g is not None and float(g.abs().max()) > 0 for g in grads[True])
    scale, transl, pose = grads[False]
    assert float(scale.abs()) > 0  # the scale still feels it
    assert all(g is None or float(g.abs().max()) == 0.0 for g in (transl, pose))
