"""The fitter's COIN-SDS term: windows gathered from the sequence, H~0 handed back as a value."""

import numpy as np
import pytest
import torch

from coin_warp.data.synth.motions import generate_motion
from coin_warp.fit import init as fit_init
from coin_warp.fit.sds_term import SDSTerm
from coin_warp.fit.windows import batch, plan_windows
from coin_warp.motion import MotionParams
from coin_warp.prior.sds import CoinSDS
from coin_warp.prior.sds_evidence import evidence_from_confidences

PARAMS = ("global_orient", "body_pose", "transl", "contacts")


def _motion(frames: int, seed: int = 0) -> MotionParams:
    clip = generate_motion("walk", frames, np.random.default_rng(seed))
    return MotionParams(*(torch.tensor(getattr(clip, k), dtype=torch.float64).requires_grad_() for k in PARAMS))


def _term(prior, plan, monkeypatch=None, residual=None):
    T = plan.num_frames
    slot = plan.slot_valid().to(torch.float32)
    S, M = evidence_from_confidences(batch(plan, torch.ones(T)) * slot,
                                     batch(plan, torch.full((T, 24), 0.9)) * slot[..., None])  # fmt: skip
    sds = CoinSDS(prior, ddim_steps=2)
    if residual is not None:
        monkeypatch.setattr(sds, "pseudo_ground_truth", lambda features, *a, **k: features.detach() - residual)
    return SDSTerm(sds, plan, S, M, generator=torch.Generator().manual_seed(0))


def test_a_short_sequence_s_padded_slots_do_not_pile_onto_its_last_frame(tiny_prior, monkeypatch):
    # 20 frames in one 32-frame window: slots 20-31 repeat frame 19
    plan = plan_windows(20, tiny_prior.window, 16)
    assert plan.padded
    motion = _motion(20)
    term = _term(tiny_prior, plan, monkeypatch, residual=0.1)
    term.distill(motion).loss.backward()
    per_frame = motion.transl.grad.norm(dim=-1)
    assert float(per_frame[-1] / per_frame[:-1].median()) < 1.5, per_frame


def test_padded_slots_observe_nothing(tiny_prior):
    from coin_warp.data.synth.world import SequenceSpec, synthesize

    obs, _ = synthesize(SequenceSpec(seed=0, num_frames=20, num_points=0))
    plan = plan_windows(20, tiny_prior.window, 16)
    S, M = fit_init.evidence(obs, plan)
    assert float(S[0, 20:].abs().max()) == 0 and float(M[0, 20:].abs().max()) == 0
    assert float(M[0, :20].max()) == 1


def test_distill_hands_back_the_loss_and_h0_as_world_motion(tiny_prior):
    plan = plan_windows(48, tiny_prior.window, 16)  # two windows
    motion = _motion(48)
    term = _term(tiny_prior, plan)
    out = term.distill(motion)
    assert out.loss.requires_grad and not out.pseudo.transl.requires_grad
    assert out.pseudo.transl.shape == (plan.num_windows, plan.length, 3)
    labels = term.contact_labels(out)
    assert labels.shape == (48, 4) and float(labels.min()) >= 0 and float(labels.max()) <= 1
    # a fixed control: the same pseudo ground truth whatever the current motion is, given the same draws
    fixed = SDSTerm(term.sds, plan, term.confidence, term.mask, generator=torch.Generator().manual_seed(0),
                    fixed_control=_motion(48, seed=1))  # fmt: skip
    dynamic = _term(tiny_prior, plan)
    a, b = fixed.distill(motion), dynamic.distill(motion)
    assert not torch.allclose(a.result.pseudo_gt, b.result.pseudo_gt)


def test_a_term_that_is_not_a_coin_sds_is_refused(tiny_prior):
    from coin_warp.validate import InputError

    plan = plan_windows(32, tiny_prior.window, 16)
    with pytest.raises(InputError, match="sds"):
        SDSTerm(object(), plan, torch.ones(1, 32, 151), torch.ones(1, 32, 151))


def test_a_step_scans_no_values_but_a_nan_in_the_motion_still_shows_in_the_loss(tiny_prior, monkeypatch):
    # each NaN/inf scan is a device sync on CUDA; the step's motion is the fit's own, and the
    # fitter checks the losses for finiteness instead
    import coin_warp.validate as validate

    scans = []
    real = validate.check_finite
    monkeypatch.setattr(validate, "check_finite", lambda name, x: scans.append(name) or real(name, x))
    plan = plan_windows(48, tiny_prior.window, 16)
    term = _term(tiny_prior, plan)
    motion = _motion(48)
    out = term.distill(motion)
    assert scans == [] and torch.isfinite(out.loss)
    with torch.no_grad():
        motion.transl[5, 1] = float("nan")
    assert not torch.isfinite(term.distill(motion).loss)
    # the library's own entry points still scan what they are handed
    from coin_warp.validate import InputError

    with pytest.raises(InputError, match="transl"):
        tiny_prior.encode(MotionParams(*(getattr(motion, k).detach()[:32] for k in PARAMS)))
    assert "transl" in scans
