"""COIN-SDS (Alg. 1), against plain controlled DDIM and on the shipped prior.

Soft inpainting, the DDIM loop against plain controlled DDIM, the stop-gradient, the step
count, determinism, bad input, and the shipped prior smoothing a noisy motion.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from coin_warp.data.synth.motions import generate_motion
from coin_warp.motion import MotionParams, feature_mask
from coin_warp.motion.kinematics import joint_positions
from coin_warp.motion.layout import CONTACTS, TRANSL, joint_slice
from coin_warp.prior import MotionPrior, ddim_control_step
from coin_warp.prior.control import ControlledDenoiser
from coin_warp.prior.sds import CoinSDS, observation_weight, sds_weight, soft_inpaint, soft_mask
from coin_warp.prior.sds_evidence import evidence_from_confidences
from coin_warp.validate import InputError

F = 151
PARAMS = ("global_orient", "body_pose", "transl", "contacts")


def features(prior, B=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, prior.window, F, generator=g).to(prior.device)


def random_evidence(shape, device, seed=1):
    g = torch.Generator().manual_seed(seed)
    S = torch.rand(shape, generator=g)
    return S.to(device), (torch.rand(shape, generator=g) > 0.5).float().to(device)


class CountingDenoiser(nn.Module):
    """The denoiser, recording each call's step indices and output.

    Python calls: the tests that use it run the loop eagerly, ``cuda_graphs=False``.
    """

    def __init__(self, inner: ControlledDenoiser) -> None:
        super().__init__()
        self.inner = inner
        self.steps: list[list[int]] = []
        self.inputs: list[torch.Tensor] = []
        self.outputs: list[torch.Tensor] = []

    @property
    def control(self):
        return self.inner.control

    def forward(self, x_t, n, *args, **kwargs):
        self.steps.append(torch.as_tensor(n).expand(x_t.shape[0]).tolist())
        self.inputs.append(x_t.clone())
        self.outputs.append(self.inner(x_t, n, *args, **kwargs))
        return self.outputs[-1]


def counting(prior: MotionPrior) -> tuple[MotionPrior, CountingDenoiser]:
    wrapper = CountingDenoiser(prior.denoiser)
    return MotionPrior(wrapper, prior.normalizer, prior.schedule, window=prior.window), wrapper


# ---------------------------------------------------------------------------- (a) soft inpainting
def test_observation_weight_falls_linearly_to_zero_at_half_time():
    t = torch.tensor([0.0, 0.3, 0.5, 0.75, 1.0])
    assert torch.equal(observation_weight(t), torch.tensor([0.0, 0.0, 0.0, 0.5, 1.0]))


def test_soft_inpainting_keeps_fully_trusted_dims_exactly_and_blends_the_rest():
    g = torch.Generator().manual_seed(0)
    known, unknown = torch.randn(2, 8, F, generator=g), torch.randn(2, 8, F, generator=g)
    ones = torch.ones(2, 8, F)
    assert torch.equal(soft_inpaint(known, unknown, soft_mask(ones, ones, torch.ones(2))), known)
    assert torch.equal(soft_inpaint(known, unknown, soft_mask(ones, torch.zeros_like(ones), torch.ones(2))), unknown)
    assert torch.equal(soft_inpaint(known, unknown, soft_mask(ones, ones, torch.full((2,), 0.5))), unknown)
    # t = 0.75 (w = 0.5), S = 0.8: M~ = 0.4 on visible dims; each window reads its own t
    S, M = torch.full_like(ones, 0.8), (torch.rand(2, 8, F, generator=g) > 0.5).float()
    soft = soft_mask(S, M, torch.tensor([0.75, 1.0]))
    assert torch.allclose(soft[0], 0.4 * M[0]) and torch.allclose(soft[1], 0.8 * M[1])
    assert torch.allclose(soft_inpaint(known, unknown, soft), soft * known + (1 - soft) * unknown)


def test_at_t_1_with_full_trust_the_first_step_keeps_H_exactly(tiny_prior):
    prior, wrapper = counting(tiny_prior)
    sds = CoinSDS(prior, ddim_steps=4, t_min=1.0, t_max=1.0, cuda_graphs=False)
    H = features(prior, B=1)
    ones = torch.ones_like(H)
    result = sds(H, ones, ones, generator=torch.Generator().manual_seed(3))
    # x0 = H at the first step, so its eps is the drawn noise and the next latent is H noised
    # to the next step with that same noise.
    g = torch.Generator().manual_seed(3)
    _, steps = sds.sample_times(1, g)
    noise = torch.randn(H.shape, generator=g).to(H.device)
    n_next = wrapper.steps[1][0]
    expected = prior.schedule.q_sample(H, n_next, noise)
    assert wrapper.steps[0] == [prior.schedule.num_steps - 1] and result.step.tolist() == [prior.schedule.num_steps - 1]
    assert torch.allclose(wrapper.inputs[1], expected, atol=1e-5)


# ---------------------------------------------------------------------------- (b) M = 0: plain controlled DDIM
def test_with_nothing_visible_it_is_plain_controlled_ddim_from_the_same_latent(tiny_prior):
    prior = tiny_prior
    sds = CoinSDS(prior, ddim_steps=10, t_min=0.6, t_max=0.6)
    H = features(prior, B=2)
    S, _ = random_evidence(H.shape, H.device)  # S does not matter where M = 0
    zeros = torch.zeros_like(H)
    result = sds(H, S, zeros, generator=torch.Generator().manual_seed(5))

    g = torch.Generator().manual_seed(5)
    _, steps = sds.sample_times(2, g)
    noise = torch.randn(H.shape, generator=g).to(H.device)
    n0 = int(steps[0])
    x = prior.schedule.q_sample(H, n0, noise)
    with torch.no_grad():
        for n, n_prev in prior.schedule.ddim_timesteps(10, n0):
            x, _ = ddim_control_step(prior.denoiser, prior.schedule, x, n, n_prev, control=H, mask=zeros)
    assert torch.allclose(result.pseudo_gt, x, atol=1e-5)


def test_the_cuda_graph_replay_gives_the_eager_loop_s_pseudo_ground_truth(tiny_prior):
    if not tiny_prior.device.type == "cuda":
        pytest.skip("CUDA graphs replay only on CUDA (on the CPU the loop always runs eagerly)")
    graphed = CoinSDS(tiny_prior, ddim_steps=10, t_min=0.1)
    eager = CoinSDS(tiny_prior, ddim_steps=10, t_min=0.1, cuda_graphs=False)
    H = features(tiny_prior, B=3)
    S, M = random_evidence(H.shape, H.device)
    for seed in (1, 2, 3):  # new t, noise and H each call: the replay must read them all
        H = H + 0.1
        a = graphed(H, S, M, generator=torch.Generator().manual_seed(seed))
        b = eager(H, S, M, generator=torch.Generator().manual_seed(seed))
        assert torch.equal(a.step, b.step)
        torch.testing.assert_close(a.pseudo_gt, b.pseudo_gt, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(a.loss, b.loss, rtol=1e-4, atol=1e-7)
    assert graphed._graphed.captures == 1
    graphed(features(tiny_prior, B=2), S[:2], M[:2])  # another window count: its own graph
    assert graphed._graphed.captures == 2


def test_bf16_keeps_the_pseudo_ground_truth_float32_and_near_the_float32_one(shipped_prior):
    # the shipped prior on its own device (the CPU here; CUDA where present, graphed there)
    full = CoinSDS(shipped_prior, t_min=0.1)
    low = CoinSDS(shipped_prior, t_min=0.1, bf16=True)
    H = 0.5 * features(shipped_prior, B=2)
    S, M = random_evidence(H.shape, H.device)
    a = full(H, S, M, generator=torch.Generator().manual_seed(4))
    b = low(H, S, M, generator=torch.Generator().manual_seed(4))
    assert b.pseudo_gt.dtype == torch.float32 and b.loss.dtype == torch.float32
    gap = (a.pseudo_gt - b.pseudo_gt).abs()
    assert 0 < float(gap.max())  # bf16 did run: the result differs ...
    assert float(gap.mean()) < 0.05 * float(a.pseudo_gt.abs().mean())  # ... by a few per cent at most
    assert float(b.loss) == pytest.approx(float(a.loss), rel=0.1)


# ---------------------------------------------------------------------------- (c) stop-gradient
def test_gradient_is_twice_weight_times_the_residual_over_numel(tiny_prior):
    prior = tiny_prior
    sds = CoinSDS(prior, ddim_steps=3, t_min=0.1)
    H = features(prior, B=3).double().requires_grad_()
    S, M = random_evidence(H.shape, H.device)
    result = sds(H, S, M, generator=torch.Generator().manual_seed(2))
    (grad,) = torch.autograd.grad(result.loss, H)
    expected = 2 * result.weight.reshape(-1, 1, 1) * (H.detach() - result.pseudo_gt) / H.numel()
    assert not result.pseudo_gt.requires_grad and result.pseudo_gt.dtype == torch.float64
    assert torch.allclose(grad, expected, rtol=1e-12, atol=1e-15)
    loss = (result.weight.reshape(-1, 1, 1) * (H.detach() - result.pseudo_gt) ** 2).mean()
    assert torch.allclose(result.loss.detach(), loss)


def test_world_motion_gradient_reaches_every_smpl_parameter(tiny_prior):
    prior = tiny_prior
    rng = np.random.default_rng(0)
    clip = generate_motion("walk", prior.window, rng)
    motion = MotionParams(*(torch.tensor(getattr(clip, k))[None].to(prior.device).requires_grad_() for k in PARAMS))
    S, M = evidence_from_confidences(torch.ones(1, prior.window), torch.full((1, prior.window, 24), 0.9))
    result = CoinSDS(prior, ddim_steps=2).world_motion(motion, S.to(prior.device), M.to(prior.device))
    result.loss.backward()
    for name in PARAMS:
        grad = getattr(motion, name).grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name
    world = prior.decode_world(result.pseudo_gt, result.frame)  # H~0 back as world motion
    assert world.transl.shape == motion.transl.shape


def _walk(prior, seed=1):
    clip = generate_motion("walk", prior.window, np.random.default_rng(seed))
    return MotionParams(
        *(torch.tensor(getattr(clip, k))[None].to(prior.device).double().requires_grad_() for k in PARAMS)
    )


@pytest.mark.parametrize("heading_gradient", [0.0, 1.0])
def test_each_frame_is_pulled_by_its_own_residual_alone(tiny_prior, monkeypatch, heading_gradient):
    # A constant residual in the normalised features pulls every frame the same way; through a
    # differentiated canonical origin, frame 0 also took minus the sum of every other frame's pull.
    prior = tiny_prior
    motion = _walk(prior)
    sds = CoinSDS(prior, ddim_steps=2, heading_gradient=heading_gradient)
    monkeypatch.setattr(sds, "pseudo_ground_truth", lambda features, *a, **k: features.detach() - 0.1)
    ones = torch.ones(1, prior.window, F, device=prior.device)
    sds.world_motion(motion, ones, ones).loss.backward()
    transl = motion.transl.grad[0].norm(dim=-1)  # the translation features are linear in it: a flat profile
    assert float(transl.max() / transl.median()) < 1.01, transl
    if heading_gradient == 0:
        # the 6D features' Jacobian varies with the rotation, so the profile follows the motion; no spike at frame 0
        orient = motion.global_orient.grad[0].norm(dim=-1)
        assert float(orient[0] / orient[1:4].mean()) < 1.2, orient[:4]


@pytest.mark.parametrize("share", [0.0, 0.5, 1.0])
def test_the_canonical_heading_passes_its_share_of_the_gradient(tiny_prior, share):
    # The root orientation's gradient is the constant frame's plus `share` of what differentiating
    # the canonicalisation adds (only the heading depends on the orientation); the translation's
    # is always the constant frame's, since the origin stays a constant.
    prior = tiny_prior
    weights = torch.randn(1, prior.window, F, dtype=torch.float64, generator=torch.Generator().manual_seed(2))

    def gradients(encode):
        motion = _walk(prior)
        (encode(motion) * weights.to(prior.device)).sum().backward()
        return motion.global_orient.grad, motion.transl.grad

    sds = CoinSDS(prior, ddim_steps=2, heading_gradient=share)
    orient, transl = gradients(lambda m: sds.world_features(m, check_values=False)[0])
    orient_0, transl_0 = gradients(lambda m: prior.encode_world(m, detach_frame=True)[0])
    orient_1, _ = gradients(lambda m: prior.encode_world(m)[0])
    assert torch.allclose(transl, transl_0, atol=1e-10)
    assert torch.allclose(orient, orient_0 + share * (orient_1 - orient_0), atol=1e-9)
    assert share == 0 or (orient[0, 0] - orient_0[0, 0]).abs().max() > 1e-6  # frame 0's heading is turned
    assert torch.allclose(orient[0, 1:], orient_0[0, 1:], atol=1e-10)  # no other frame's


def test_a_heading_gradient_outside_a_share_is_refused(tiny_prior):
    with pytest.raises(InputError, match=r"heading_gradient: expected a share in \[0, 1\]"):
        CoinSDS(tiny_prior, ddim_steps=2, heading_gradient=2.0)


def test_slot_weights_leave_padded_slots_out_of_the_mean(tiny_prior):
    prior = tiny_prior
    H = features(prior, B=1).double().requires_grad_()
    S, M = random_evidence(H.shape, H.device)
    slot = torch.ones(1, prior.window, dtype=torch.float64, device=H.device)
    slot[0, 20:] = 0
    result = CoinSDS(prior, ddim_steps=2)(H, S, M, generator=torch.Generator().manual_seed(0), slot_weight=slot)
    (grad,) = torch.autograd.grad(result.loss, H)
    assert float(grad[0, 20:].abs().max()) == 0.0 and float(grad[0, :20].abs().max()) > 0
    expected = (result.weight * (H.detach() - result.pseudo_gt)[0, :20].square()).mean()
    torch.testing.assert_close(result.loss.detach(), expected)


# ---------------------------------------------------------------------------- (d) the DDIM loop
@pytest.mark.parametrize("ddim_steps", [1, 3, 10])
def test_the_loop_calls_the_denoiser_once_per_step_and_ends_on_clean_data(tiny_prior, ddim_steps):
    prior, wrapper = counting(tiny_prior)
    sds = CoinSDS(prior, ddim_steps=ddim_steps, t_min=0.1, t_max=0.9, cuda_graphs=False)
    H = features(prior, B=3)
    zeros = torch.zeros_like(H)
    result = sds(H, zeros, zeros, generator=torch.Generator().manual_seed(4))
    assert len(wrapper.steps) == ddim_steps
    for b, start in enumerate(result.step.tolist()):  # each window runs its own schedule from its own t
        pairs = prior.schedule.ddim_timesteps(ddim_steps, start)
        assert [call[b] for call in wrapper.steps] == [n for n, _ in pairs] and pairs[-1][1] == -1
    # the last step goes to clean data: with M = 0, H~0 is the last call's x0 prediction
    assert torch.equal(result.pseudo_gt, wrapper.outputs[-1])


def test_from_step_k_minus_1_the_steps_are_every_index_down_to_0(tiny_prior):
    prior, wrapper = counting(tiny_prior)
    sds = CoinSDS(prior, ddim_steps=10, t_min=0.1, t_max=0.1, cuda_graphs=False)  # t = 0.1 of 100 steps: index 9
    H = features(prior, B=1)
    sds(H, torch.ones_like(H), torch.ones_like(H))
    assert [call[0] for call in wrapper.steps] == list(range(9, -1, -1))


def test_loss_weight_is_bounded_over_the_whole_schedule(shipped_prior):
    alpha_bar = shipped_prior.schedule.alpha_bar.float()
    weight = sds_weight(alpha_bar)
    assert torch.isfinite(weight).all() and float(weight.max()) <= 0.5 + 1e-6
    assert torch.allclose(weight, (alpha_bar * (1 - alpha_bar)).sqrt())
    literal = sds_weight(alpha_bar, "constant", max_weight=10.0)
    assert float(literal[0]) == pytest.approx(10.0) and float(literal.max()) <= 10.0
    with pytest.raises(InputError, match="weighting"):
        sds_weight(alpha_bar, "snr")


# ---------------------------------------------------------------------------- (g) determinism
def test_same_seed_same_loss_other_seed_other_draw(tiny_prior):
    sds = CoinSDS(tiny_prior, ddim_steps=3, t_min=0.1)
    H = features(tiny_prior)
    S, M = random_evidence(H.shape, H.device)
    a, b, c = (sds(H, S, M, generator=torch.Generator().manual_seed(s)) for s in (7, 7, 8))
    assert torch.equal(a.loss, b.loss) and torch.equal(a.pseudo_gt, b.pseudo_gt) and torch.equal(a.t, b.t)
    assert not torch.equal(a.t, c.t) and not torch.equal(a.pseudo_gt, c.pseudo_gt)
    assert ((a.t >= sds.t_min) & (a.t <= sds.t_max)).all()


def test_a_generator_on_the_features_device_draws_there(tiny_prior):
    # the fitter's generator lives on the fit's device: t, the step indices and the noise are
    # drawn there (on a GPU: no host work and no copy in the step), reproducibly per seed
    device = tiny_prior.device
    sds = CoinSDS(tiny_prior, ddim_steps=3, t_min=0.1, cuda_graphs=False)
    H = features(tiny_prior)
    S, M = random_evidence(H.shape, H.device)
    t, steps = sds.sample_times(4, torch.Generator(device=device).manual_seed(3))
    assert t.device.type == steps.device.type == device.type
    a, b = (sds(H, S, M, generator=torch.Generator(device=device).manual_seed(5)) for _ in range(2))
    assert a.t.device.type == device.type
    assert torch.equal(a.loss, b.loss) and torch.equal(a.pseudo_gt, b.pseudo_gt)
    # a CPU generator still gives the same draws whatever device the features are on
    cpu = sds.sample_times(4, torch.Generator().manual_seed(3))
    assert cpu[0].device.type == "cpu"
    if device.type == "cpu":
        assert torch.equal(cpu[0], t) and torch.equal(cpu[1], steps)


# ---------------------------------------------------------------------------- evidence
def test_evidence_spreads_confidences_over_the_layout_and_thresholds_at_0_3():
    T = 4
    traj = torch.tensor([1.0, 0.0, 0.5, 0.29])
    joints = torch.full((T, 24), 0.9)
    joints[:, 0] = 0.3  # root orientation exactly at the threshold: visible
    joints[:, 7] = 0.1  # left ankle: hidden, and so is its contact label
    S, M = evidence_from_confidences(traj, joints)
    assert S.shape == M.shape == (T, F)
    assert torch.equal(S[:, TRANSL], traj[:, None].expand(T, 3))
    assert torch.equal(M[:, TRANSL][:, 0], torch.tensor([1.0, 0.0, 1.0, 0.0]))
    assert (M[:, joint_slice(0)] == 1).all() and (M[:, joint_slice(7)] == 0).all()
    assert (M[:, CONTACTS][:, 0] == 0).all() and (M[:, CONTACTS][:, 1:] == 1).all()  # contact 0 is joint 7's
    visible = torch.rand(T) > 0.5, torch.rand(T, 24) > 0.5  # bool visibility works as 0/1 confidence
    assert torch.equal(evidence_from_confidences(*visible)[1], feature_mask(*visible))
    with pytest.raises(InputError, match="joints_conf"):
        evidence_from_confidences(traj, joints + 1)


# ---------------------------------------------------------------------------- (f) bad input
def test_bad_input_is_named(tiny_prior):
    prior = tiny_prior
    sds = CoinSDS(prior, ddim_steps=2)
    H = features(prior)
    ones = torch.ones_like(H)
    with pytest.raises(InputError, match="features: expected shape"):
        sds(H[..., :150], ones[..., :150], ones[..., :150])
    with pytest.raises(InputError, match="features: expected shape"):
        sds(H[0], ones, ones)
    with pytest.raises(InputError, match="prior's 32 frames"):
        sds(H[:, :16], ones[:, :16], ones[:, :16])
    with pytest.raises(InputError, match="features: expected finite"):
        sds(torch.full_like(H, float("nan")), ones, ones)
    with pytest.raises(InputError, match="confidence: expected values in"):
        sds(H, 1.5 * ones, ones)
    with pytest.raises(InputError, match="mask: expected values 0 or 1"):
        sds(H, ones, 0.5 * ones)
    with pytest.raises(InputError, match="mask: expected a shape broadcastable"):
        sds(H, ones, ones[:, :5])
    with pytest.raises(InputError, match="features: expected a floating"):
        sds(H.long(), ones, ones)
    # broadcastable evidence is fine
    sds(H, torch.ones(1, 1, F, device=H.device), torch.ones(F, device=H.device))

    backbone = ControlledDenoiser(prior.denoiser.backbone)
    backbone_only = MotionPrior(backbone, prior.normalizer, prior.schedule, window=prior.window)
    with pytest.raises(InputError, match="control branch"):
        CoinSDS(backbone_only)
    CoinSDS(backbone_only, use_control=False, ddim_steps=2)(H, ones, ones)  # inpainting alone needs no branch
    for kwargs, match in [
        (dict(t_min=0.0), "t_min, t_max"), (dict(t_min=0.8, t_max=0.5), "t_min, t_max"),
        (dict(t_max=1.5), "t_min, t_max"),
        (dict(ddim_steps=0), "ddim_steps"), (dict(ddim_steps=10, t_min=0.05), "too few for 10 DDIM steps"),
        (dict(ddim_steps=2, weighting="snr"), "weighting"), (dict(ddim_steps=2, max_weight=0.0), "max_weight"),
    ]:  # fmt: skip
        with pytest.raises(InputError, match=match):
            CoinSDS(prior, **kwargs)

    with pytest.raises(InputError, match="mask: expected values 0 or 1"):
        sds(H, ones, 0.5 * ones)
    with pytest.raises(InputError, match="control"):
        sds(H, ones, ones, control=H[:, :3])


# ---------------------------------------------------------------------------- (e) it smooths a noisy motion
@torch.no_grad()
def mean_joint_acceleration(motion: MotionParams) -> float:
    joints = joint_positions(motion)  # (B, T, 24, 3)
    return float((joints[:, 2:] - 2 * joints[:, 1:-1] + joints[:, :-2]).norm(dim=-1).mean())


@pytest.mark.slow
def test_minimising_coin_sds_with_the_shipped_prior_removes_jitter(shipped_prior):
    prior = shipped_prior
    rng = np.random.default_rng(0)
    clips = [generate_motion(kind, prior.window, rng) for kind in ("walk", "run")]
    clean = {k: torch.tensor(np.stack([getattr(c, k) for c in clips])) for k in PARAMS}
    g = torch.Generator().manual_seed(0)
    noise_level = {"global_orient": 0.03, "body_pose": 0.05, "transl": 0.02, "contacts": 0.0}  # rad, rad, m
    variables = {k: (v + noise_level[k] * torch.randn(v.shape, generator=g)).requires_grad_() for k, v in clean.items()}
    before = mean_joint_acceleration(MotionParams(**variables))
    assert before > 3 * mean_joint_acceleration(MotionParams(**clean))

    # Everything observed with full confidence, the whole t range: the paper's setting for a
    # well-observed person. 5 DDIM steps instead of 10 keep the test short.
    S = M = torch.ones(1, 1, F)
    sds, generator = CoinSDS(prior, ddim_steps=5), torch.Generator().manual_seed(1)
    optimiser = torch.optim.Adam(variables.values(), lr=0.02)
    for _ in range(20):
        optimiser.zero_grad()
        motion = MotionParams(**variables)
        sds.world_motion(motion, S, M, generator=generator).loss.backward()
        optimiser.step()
    after = mean_joint_acceleration(MotionParams(**variables))
    assert after < 0.6 * before, (before, after)


def test_the_vectorised_draws_and_step_tables_match_the_schedule_s_own(tiny_prior):
    sds = CoinSDS(tiny_prior, ddim_steps=3, t_min=0.05)
    t, steps = sds.sample_times(200, torch.Generator().manual_seed(0))
    assert steps.tolist() == [tiny_prior.schedule.index_at(float(x)) for x in t]
    n, n_prev = sds._step_tables(steps, "cpu")
    for b in range(0, 200, 17):
        expected = tiny_prior.schedule.ddim_timesteps(3, int(steps[b]))
        assert list(zip(n[:, b].tolist(), n_prev[:, b].tolist(), strict=True)) == expected


def test_sampling_builds_no_autograd_graph(tiny_prior):
    from coin_warp.prior.sampling import sample

    control = features(tiny_prior).requires_grad_()
    mask = torch.ones_like(control)
    x = sample(tiny_prior.denoiser, tiny_prior.schedule, tuple(control.shape), steps=2, control=control, mask=mask,
               generator=torch.Generator().manual_seed(0), device=control.device)  # fmt: skip
    assert not x.requires_grad and x.grad_fn is None
