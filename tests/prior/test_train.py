import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.motion import MotionParams
from coin_warp.prior import load_prior, sample, save_prior
from coin_warp.prior import train as train_module
from coin_warp.prior.train import LOG_JSON, LOSS_PNG, split_clips, train_prior
from coin_warp.prior.train_config import preset
from coin_warp.validate import InputError


@pytest.fixture(scope="module")
def trained(clips, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    return out, train_prior(preset("tiny"), out, clips=clips, device="cpu", progress=False)


def test_training_loss_falls_and_artefacts_are_written(trained):
    out, prior = trained
    for name in ("prior.safetensors", "prior.json", "train_config.json", LOG_JSON, LOSS_PNG):
        assert (out / name).is_file(), name
    log = json.loads((out / LOG_JSON).read_text())["log"]
    losses = [e["loss"] for e in log if e["phase"] == "backbone" and "loss" in e]
    assert len(losses) == 9  # step 1 and every 5 of 40
    assert sum(losses[-3:]) / 3 < 0.75 * sum(losses[:2]) / 2
    assert prior.info["phase_steps"] == {"backbone": 40, "control": 20}


def test_backbone_is_frozen_while_the_control_branch_trains(clips, tmp_path):
    cfg = preset("tiny", control_steps=0)
    before = train_prior(cfg, tmp_path, clips=clips, device="cpu", progress=False)
    backbone = {k: v.clone() for k, v in before.denoiser.backbone.state_dict().items()}
    control = {k: v.clone() for k, v in before.denoiser.control.state_dict().items()}
    after = train_prior(
        preset("tiny", control_steps=15), tmp_path, clips=clips, device="cpu", progress=False, resume=True
    )
    for k, v in after.denoiser.backbone.state_dict().items():
        assert torch.equal(v, backbone[k]), k
    moved = [k for k, v in after.denoiser.control.state_dict().items() if not torch.equal(v, control[k])]
    assert any("zero_outputs" in k for k in moved) and any("blocks" in k for k in moved)


def test_save_load_round_trip(trained):
    out, prior = trained
    loaded = load_prior(out)
    assert loaded.has_control and loaded.window == 32 and loaded.schedule.num_steps == 100
    assert torch.equal(loaded.normalizer.mean, prior.normalizer.mean)
    x = torch.randn(2, 32, 151)
    c, m = torch.randn_like(x), (torch.rand_like(x) > 0.5).float()
    with torch.no_grad():
        assert torch.equal(loaded.denoiser(x, 10, c, m), prior.denoiser(x, 10, c, m))
    tensors = load_file(str(out / "prior.safetensors"))
    assert all(v.dtype == torch.float32 for v in tensors.values())


def test_half_size_weights_load_as_float32_and_predict_alike(trained, tmp_path):
    out, prior = trained
    save_prior(load_prior(out), tmp_path, weights_dtype="float16")
    tensors = load_file(str(tmp_path / "prior.safetensors"))
    assert all(
        v.dtype == torch.float16 for k, v in tensors.items() if k.startswith("denoiser.") and v.is_floating_point()
    )
    assert tensors["normalizer.mean"].dtype == torch.float32
    assert json.loads((tmp_path / "prior.json").read_text())["weights_dtype"] == "float16"
    half = load_prior(tmp_path)
    assert all(p.dtype == torch.float32 for p in half.denoiser.parameters())
    x = torch.randn(2, 32, 151)
    c, m = torch.randn_like(x), (torch.rand_like(x) > 0.5).float()
    with torch.no_grad():
        a, b = prior.denoiser(x, 10, c, m), half.denoiser(x, 10, c, m)
    assert not torch.equal(a, b) and ((a - b).norm() / a.norm()) < 1e-2
    with pytest.raises(InputError, match="weights_dtype"):
        save_prior(prior, tmp_path, weights_dtype="int8")


def test_resume_continues_the_step_count_and_matches_an_uninterrupted_run(clips, tmp_path, monkeypatch):
    straight = train_prior(preset("tiny", control_steps=0), tmp_path / "a", clips=clips, device="cpu", progress=False)
    # a run that dies at step 26, after its checkpoint at step 20
    calls, real_next = [], train_module._Batches.next

    def dying_next(self):
        calls.append(1)
        if len(calls) > 25:
            raise KeyboardInterrupt
        return real_next(self)

    monkeypatch.setattr(train_module._Batches, "next", dying_next)
    with pytest.raises(KeyboardInterrupt):
        train_prior(preset("tiny", control_steps=0), tmp_path / "b", clips=clips, device="cpu", progress=False)
    monkeypatch.setattr(train_module._Batches, "next", real_next)
    assert json.loads((tmp_path / "b" / "train_state.json").read_text())["step"] == 20
    resumed = train_prior(
        preset("tiny", control_steps=0), tmp_path / "b", clips=clips, device="cpu", progress=False, resume=True
    )
    log = json.loads((tmp_path / "b" / LOG_JSON).read_text())["log"]
    steps = [e["step"] for e in log if "loss" in e]
    assert steps == sorted(steps) and steps[-1] == 40 and 30 in steps and steps.count(25) == 1
    for (k, v), w in zip(
        straight.denoiser.backbone.state_dict().items(), resumed.denoiser.backbone.state_dict().values(), strict=False
    ):
        assert torch.allclose(v, w, atol=1e-6), k


def test_resume_refuses_a_different_model(trained, clips):
    out, _ = trained
    with pytest.raises(InputError, match="denoiser"):
        train_prior(preset("tiny", denoiser=preset("cpu").denoiser), out, clips=clips, device="cpu", resume=True)


def test_samples_have_the_right_shape_and_are_reproducible(trained):
    _, prior = trained

    def draw():
        return sample(prior.denoiser, prior.schedule, (2, 32, 151), steps=5, generator=torch.Generator().manual_seed(3))

    a, b = draw(), draw()
    assert a.shape == (2, 32, 151) and torch.equal(a, b) and torch.isfinite(a).all()
    ddpm = sample(
        prior.denoiser, prior.schedule, (1, 32, 151), method="ddpm", generator=torch.Generator().manual_seed(3)
    )
    assert torch.isfinite(ddpm).all()
    motion = prior.decode(a)
    assert motion.body_pose.shape == (2, 32, 23, 3)


def test_split_clips_holds_out_every_kth():
    train, val = split_clips(list(range(20)), 0.25)
    assert val == [0, 4, 8, 12, 16] and len(train) == 15


def test_world_motion_round_trips_through_the_prior_features(trained):
    _, prior = trained
    g = torch.Generator().manual_seed(5)
    motion = MotionParams(
        torch.randn(2, 32, 3, generator=g),
        torch.randn(2, 32, 23, 3, generator=g) * 0.3,
        torch.randn(2, 32, 3, generator=g),
        (torch.rand(2, 32, 4, generator=g) > 0.5).float(),
    )
    features, frame = prior.encode_world(motion)
    assert features.shape == (2, 32, 151)
    back = prior.decode_world(features, frame)
    assert torch.allclose(back.transl, motion.transl, atol=1e-5)
    R = lambda aa: axis_angle_to_matrix(aa)  # noqa: E731
    assert torch.allclose(R(back.global_orient), R(motion.global_orient), atol=1e-5)
    assert torch.allclose(R(back.body_pose), R(motion.body_pose), atol=1e-5)


def test_the_gpu_preset_fits_the_shipping_limit():
    from coin_warp.prior.control import ControlBranch
    from coin_warp.prior.denoiser import MotionDenoiser

    cfg = preset("gpu")
    backbone = MotionDenoiser(cfg.denoiser)
    branch = ControlBranch(backbone, cfg.copied_blocks)
    size = 4 * sum(p.numel() for m in (backbone, branch) for p in m.parameters())
    assert size <= 50e6  # float32 safetensors of the shipped prior
    assert cfg.window == 128 and cfg.denoiser.layers >= cfg.copied_blocks + 1 == 5


def test_procedural_corpus_is_generated_once_then_read_from_the_cache(clips, tmp_path, monkeypatch):
    from coin_warp.data.synth import motions

    calls = []
    monkeypatch.setattr(motions, "motion_corpus", lambda n, frames, seed: calls.append((n, frames, seed)) or clips)
    cfg = preset("tiny")
    first = train_module.procedural_corpus(cfg, tmp_path)
    again = train_module.procedural_corpus(cfg, tmp_path)
    assert calls == [(8, 64, 0)]
    for a, b in zip(first, again, strict=False):
        for name in ("global_orient", "body_pose", "transl", "contacts"):
            assert np.array_equal(np.asarray(getattr(a, name), np.float32), getattr(b, name)), name
        assert a.fps == b.fps
    train_module.procedural_corpus(preset("tiny", corpus_seed=1), tmp_path)  # another corpus: regenerated
    assert len(calls) == 2


def test_translation_std_cap_and_trajectory_weight(clips):
    from coin_warp.motion import layout
    from coin_warp.motion.windows import FrameBank

    bank = FrameBank(clips, 32)
    fitted = train_module.fit_normalizer(bank, preset("tiny", max_transl_std=None))
    capped = train_module.fit_normalizer(bank, preset("tiny", max_transl_std=0.05))
    # the clips travel metres horizontally: x and z are capped, the height (std ~0.01) is not
    assert bool((fitted.std[layout.TRANSL][[0, 2]] > 0.05).all())
    assert torch.allclose(capped.std[layout.TRANSL], fitted.std[layout.TRANSL].clamp_max(0.05))
    assert torch.equal(capped.std[layout.TRANSL.stop :], fitted.std[layout.TRANSL.stop :])
    assert torch.equal(capped.mean, fitted.mean)
    with pytest.raises(InputError, match="max_transl_std"):
        preset("tiny", max_transl_std=0.0)

    base, heavy = (
        train_module.loss_weights(preset("tiny")),
        train_module.loss_weights(preset("tiny", trajectory_weight=4.0)),
    )
    assert base.mean().item() == pytest.approx(1.0) and heavy.mean().item() == pytest.approx(1.0)
    ratio = lambda w: (w[layout.TRANSL] / w[layout.ROOT_ORIENT][0]).tolist()  # noqa: E731
    assert ratio(base) == pytest.approx([1.0] * 3) and ratio(heavy) == pytest.approx([4.0] * 3)
    # a capped run resumed with another cap is another model
    with pytest.raises(InputError, match="max_transl_std"):
        train_module._check_same_model(preset("tiny", max_transl_std=0.5), preset("tiny"))


def test_foot_contact_loss_is_zero_for_planted_feet_and_grows_with_sliding(clips):
    from coin_warp.motion import layout
    from coin_warp.motion.normalize import FeatureNormalizer
    from coin_warp.motion.representation import pack_motion

    clip = clips[0]
    motion = MotionParams(
        *(torch.as_tensor(getattr(clip, k))[None] for k in ("global_orient", "body_pose", "transl", "contacts"))
    )
    still = MotionParams(
        motion.global_orient[:, :1].expand(1, 16, 3),
        motion.body_pose[:, :1].expand(1, 16, 23, 3),
        motion.transl[:, :1].expand(1, 16, 3),
        torch.ones(1, 16, 4),
    )
    normalizer = FeatureNormalizer(torch.zeros(layout.FEATURE_DIM), torch.ones(layout.FEATURE_DIM))
    x = pack_motion(still)
    assert train_module.foot_contact_loss(x, x, normalizer).item() == pytest.approx(0.0, abs=1e-8)
    # the whole body slides 1 cm a frame (one FOOT_STEP) while the labels say planted
    sliding = x.clone()
    sliding[..., 0] += 0.01 * torch.arange(16.0)
    slid = sliding.clone().requires_grad_()
    loss = train_module.foot_contact_loss(slid, x, normalizer)
    assert loss.item() == pytest.approx(1.0, rel=1e-4)
    half = train_module.foot_contact_loss(sliding, x, normalizer, torch.tensor([0.5]))
    assert half.item() == pytest.approx(0.5, rel=1e-4)  # a window's weight scales its pairs
    loss.backward()
    assert slid.grad[..., layout.TRANSL].abs().sum() > 0
    # feet labelled in the air: no penalty
    airborne = x.clone()
    airborne[..., layout.CONTACTS] = 0.0
    assert train_module.foot_contact_loss(sliding, airborne, normalizer).item() == 0.0


def test_init_from_continues_a_trained_prior(trained, clips, tmp_path):
    out, prior = trained
    same = train_prior(
        preset("tiny", init_from=str(out), backbone_steps=0, control_steps=0),
        tmp_path / "a",
        clips=clips,
        device="cpu",
        progress=False,
    )
    for k, v in prior.denoiser.state_dict().items():
        assert torch.equal(same.denoiser.state_dict()[k], v), k
    assert torch.equal(same.normalizer.std, prior.normalizer.std)
    assert same.info["continued_from"][0]["phase_steps"] == {"backbone": 40, "control": 20}
    # trained further (with the foot-contact loss on): it starts where the first run ended
    more = preset("tiny", init_from=str(out), backbone_steps=5, control_steps=5, foot_contact_weight=0.01, log_every=1)
    train_prior(more, tmp_path / "b", clips=clips, device="cpu", progress=False)
    log = json.loads((tmp_path / "b" / LOG_JSON).read_text())["log"]
    first = json.loads((out / LOG_JSON).read_text())["log"]
    start = next(e["loss"] for e in first if e["phase"] == "backbone" and "loss" in e)
    continued = next(e for e in log if e["phase"] == "backbone" and "loss" in e)
    assert continued["loss"] < 0.8 * start and "foot_loss" in continued
    with pytest.raises(InputError, match="init_from: the prior .* different denoiser"):
        train_prior(
            preset("tiny", init_from=str(out), denoiser=preset("cpu").denoiser),
            tmp_path / "c",
            clips=clips,
            device="cpu",
            progress=False,
        )
    with pytest.raises(InputError, match="init_from"):
        train_prior(
            preset("tiny", init_from=str(tmp_path / "nothing")),
            tmp_path / "d",
            clips=clips,
            device="cpu",
            progress=False,
        )


def test_control_only_continuation_keeps_the_backbone_and_trains_the_branch(trained, clips, tmp_path):
    out, prior = trained  # what the gpu-control preset does: backbone_steps=0 from a trained prior
    cont = train_prior(
        preset("tiny", init_from=str(out), backbone_steps=0, control_steps=5),
        tmp_path / "a",
        clips=clips,
        device="cpu",
        progress=False,
    )
    for k, v in prior.denoiser.backbone.state_dict().items():
        assert torch.equal(cont.denoiser.backbone.state_dict()[k], v), k
    changed = [
        k
        for k, v in prior.denoiser.control.state_dict().items()
        if not torch.equal(cont.denoiser.control.state_dict()[k], v)
    ]
    assert changed and cont.info["phase_steps"] == {"backbone": 0, "control": 5}


def test_the_continuation_presets_describe_the_shipped_model():
    base = preset("gpu")
    for name in ("gpu-continue", "gpu-control"):
        cfg = preset(name)
        assert (cfg.denoiser, cfg.window, cfg.diffusion_steps, cfg.copied_blocks) == (
            base.denoiser,
            base.window,
            base.diffusion_steps,
            base.copied_blocks,
        )
        assert cfg.init_from == "shipped" and cfg.augmentation == base.augmentation
    assert preset("gpu-control").backbone_steps == 0


@pytest.mark.parametrize("field, value", [
    ("lr", 0.0), ("lr", "fast"), ("batch_size", 0), ("window", 2), ("backbone_steps", -1), ("backbone_budget_s", 0),
    ("ema_decay", 1.0), ("val_fraction", 1.0), ("foot_contact_weight", -0.1), ("init_from", ""), ("copied_blocks", 0),
])  # fmt: skip
def test_bad_training_settings_are_refused_naming_the_field(field, value):
    with pytest.raises(InputError, match=f"train config: {field} expected"):
        preset("tiny", **{field: value})


def test_continuing_into_the_mean_heading_frame(trained, clips, tmp_path):
    out, prior = trained
    assert prior.canonical_heading == "first" and load_prior(out).canonical_heading == "first"
    moved = train_prior(
        preset("tiny", init_from=str(out), canonical_heading="mean", backbone_steps=2, control_steps=2),
        tmp_path,
        clips=clips,
        device="cpu",
        progress=False,
    )
    loaded = load_prior(tmp_path)
    assert moved.canonical_heading == "mean" and loaded.canonical_heading == "mean"
    assert json.loads((tmp_path / "prior.json").read_text())["canonical_heading"] == "mean"
    # its windows are cut in the mean heading's frame: a window's first frame need not face +z
    frames = 32
    yaw = torch.full((1, frames), 0.5, dtype=torch.float32)
    yaw[0, 0] = 0.9
    go = torch.zeros(1, frames, 3)
    go[..., 1] = yaw
    motion = MotionParams(go, torch.zeros(1, frames, 23, 3), torch.zeros(1, frames, 3), torch.zeros(1, frames, 4))
    _, frame = loaded.encode_world(motion)
    assert frame.yaw.item() == pytest.approx(0.5125, abs=1e-3)  # the circular mean, not 0.9
    with pytest.raises(InputError, match="resume: .*canonical_heading"):
        train_prior(
            preset("tiny", init_from=str(out), canonical_heading="first"), tmp_path, clips=clips, device="cpu",
            progress=False, resume=True,
        )  # fmt: skip
    with pytest.raises(InputError, match="canonical_heading"):
        preset("tiny", canonical_heading="last")
