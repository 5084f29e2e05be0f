import argparse

import numpy as np
import pytest
import torch

from coin_warp.motion import MotionParams
from coin_warp.motion.kinematics import joint_positions
from coin_warp.prior import cli, model
from coin_warp.prior import train as train_module
from coin_warp.prior.quality import QualityConfig, evaluate_prior, foot_floor, motion_statistics, wasserstein_1d
from coin_warp.prior.train_config import preset
from coin_warp.validate import InputError


def run_cli(argv):
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.run(args)


def test_train_prior_and_prior_sample_commands(clips, tmp_path, monkeypatch):
    # The default corpus is the synthetic world's; here the fixture's clips stand in for it.
    monkeypatch.setattr(train_module, "procedural_corpus", lambda config, cache_dir=None: clips)
    weights = tmp_path / "weights"
    assert run_cli(["train-prior", "--preset", "tiny", "--out", str(weights), "--set", "control_steps=5"]) == 0
    assert (weights / "prior.safetensors").is_file() and (weights / "loss_curves.png").is_file()
    out = tmp_path / "samples"
    assert run_cli(["prior", "sample", "--weights", str(weights), "--out", str(out), "--num", "2", "--steps", "3"]) == 0
    data = np.load(out / "samples.npz")
    assert data["body_pose"].shape == (2, 32, 23, 3) and data["joints"].shape == (2, 32, 24, 3)
    assert (out / "samples.png").stat().st_size > 0 and (out / "samples.mp4").stat().st_size > 0
    with pytest.raises(Exception, match="unknown keys"):
        run_cli(["train-prior", "--preset", "tiny", "--out", str(weights), "--set", "no_such_key=1"])


def test_missing_shipped_weights_give_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(model, "DEFAULT_WEIGHTS_DIR", tmp_path)
    with pytest.raises(FileNotFoundError, match="train-prior --preset gpu"):
        model.load_default_prior()


def test_shipped_prior_loads_when_present():
    if not (model.DEFAULT_WEIGHTS_DIR / model.WEIGHTS_FILE).is_file():
        pytest.skip("no shipped weights in this checkout")
    prior = model.load_default_prior()
    assert prior.has_control and prior.window == 128
    # the shipped weights: trained on a GPU from the gpu preset (then continued on the GPU),
    # stored at half size (package <= 50 MB)
    lineage = [*prior.info.get("continued_from", []), prior.info]
    assert lineage[0]["preset"] == "gpu" and all(run["device"] == "cuda" for run in lineage)
    assert all(run["preset"] in ("gpu", "gpu-continue", "gpu-control") for run in lineage)
    assert (model.DEFAULT_WEIGHTS_DIR / model.WEIGHTS_FILE).stat().st_size < 50e6


def test_motion_statistics_see_planted_and_skating_feet():
    T = 30
    still = MotionParams(torch.zeros(1, T, 3), torch.zeros(1, T, 23, 3), torch.zeros(1, T, 3), torch.ones(1, T, 4))
    joints = joint_positions(still)
    floor = foot_floor(joints)
    stats = motion_statistics(joints, still.contacts, floor)
    assert np.allclose(stats["joint_speed"], 0) and np.allclose(stats["contact_foot_speed"], 0)
    assert stats["contact_foot_speed"].size == (T - 1) * 4
    sliding = MotionParams(still.global_orient, still.body_pose, torch.zeros(1, T, 3), still.contacts)
    sliding.transl[..., 2] = torch.arange(T) / 30.0  # 1 m/s forward with feet "in contact"
    stats = motion_statistics(joint_positions(sliding), sliding.contacts, floor)
    assert np.allclose(stats["contact_foot_speed"], 1.0, atol=1e-5)


def test_training_and_quality_report_on_each_device(clips, tmp_path, device):
    # The whole pipeline on the device (on CUDA: bf16 autocast, device-side batch generator).
    prior = train_module.train_prior(
        preset("tiny", control_steps=5), tmp_path / "w", clips=clips, device=device, progress=False
    )
    assert prior.device.type == device
    config = QualityConfig(num_samples=2, sample_steps=3, control_steps=2, control_windows=4, data_windows=8)
    report = evaluate_prior(prior, clips, clips[:3], tmp_path / "q", config)
    for name in ("quality.json", "quality_distributions.png", "quality_control.png", "quality_samples.png"):
        assert (tmp_path / "q" / name).is_file(), name
    assert set(report["control"]) >= {"all visible", "trajectory hidden", "random (appendix)"}
    assert report["config"]["sample_method"] == "ddpm" and report["evaluated_on"].startswith("cpu") == (device == "cpu")
    assert {"w1_joint_speed", "w1_root_height", "w1_contact_foot_speed"} <= set(report["samples_vs_data"])
    visible = report["control"]["all visible"]["controlled"]
    assert np.isfinite(visible["visible_rmse_normalised"]) and np.isnan(visible["hidden_rmse_normalised"])
    noise = report["control_noise"]
    assert set(noise) == {"clean_control", "noisy_control", "the_noisy_control_itself"}
    # the appendix's condition noise: 0.1 m a coordinate, so ~0.16 m on the root's position
    assert 0.1 < noise["the_noisy_control_itself"]["visible_root_position_m"] < 0.25
    assert np.isfinite(visible["visible_trajectory_rmse_normalised"]) and np.isnan(
        visible["hidden_trajectory_rmse_normalised"]
    )


def test_wasserstein_distance_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=300), rng.normal(0.5, 2.0, size=170)
    assert wasserstein_1d(a, b) == pytest.approx(stats.wasserstein_distance(a, b), rel=1e-12)
    assert wasserstein_1d(a, a + 1.0) == pytest.approx(1.0)


def test_amass_folder_becomes_clips(tmp_path, monkeypatch):
    from coin_warp import body as body_package
    from coin_warp.body import BodyModel, BodyModelData, skeleton

    rest = skeleton.REST_JOINTS.copy()
    joints_only = BodyModelData(
        v_template=rest,
        faces=np.array([[0, 1, 2]]),
        shapedirs=np.zeros((24, 3, 10)),
        posedirs=np.zeros((24, 3, skeleton.NUM_POSE_FEATURES)),
        J_regressor=np.eye(24),
        weights=np.eye(24),
        parents=skeleton.PARENTS.copy(),
    )
    monkeypatch.setattr(body_package, "load_body_model", lambda: BodyModel(joints_only))
    rng = np.random.default_rng(0)
    (tmp_path / "subject").mkdir()
    for name, frames in (("walk.npz", 90), ("jog.npz", 60)):
        np.savez(
            tmp_path / "subject" / name,
            poses=rng.normal(size=(frames, 156)) * 0.1,
            trans=rng.normal(size=(frames, 3)),
            betas=np.zeros(16),
            mocap_framerate=60.0,
        )
    np.savez(tmp_path / "subject" / "shape.npz", betas=np.zeros(16))
    clips = train_module.amass_corpus(tmp_path, progress=False)
    assert [len(c.transl) for c in clips] == [30, 45]  # jog, walk: sorted, resampled to 30 fps
    assert all(c.fps == 30.0 and c.body_pose.shape[1:] == (23, 3) for c in clips)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no AMASS"):
        train_module.amass_corpus(tmp_path / "empty")


def test_set_overrides_read_numbers_as_their_fields_types(tmp_path):
    from coin_warp.prior.cli import train_config

    sets = ["lr=5e-4", "backbone_steps=12", "init_from=shipped", "max_transl_std=null", "foot_contact_weight=1"]
    config = train_config("tiny", None, sets)
    assert (config.lr, config.backbone_steps, config.init_from, config.max_transl_std) == (5e-4, 12, "shipped", None)
    assert isinstance(config.lr, float) and config.foot_contact_weight == 1.0 and config.preset == "tiny"
    changed = train_config("tiny", None, ["augmentation.noise_transl=0.02"])
    assert changed.augmentation.noise_transl == 0.02
    assert changed.augmentation.p_mask_trajectory == 0.5  # the rest as before
    with pytest.raises(InputError, match="train config.lr: expected a number, got 'fast'"):
        train_config("tiny", None, ["lr=fast"])
    with pytest.raises(InputError, match="unknown keys \\['no_such_key'\\]"):
        train_config("tiny", None, ["no_such_key=1"])
    with pytest.raises(InputError, match="--set: expected KEY=VALUE"):
        train_config("tiny", None, ["lr"])
    # a run's train_config.json reproduces it
    (tmp_path / "train_config.json").write_text(__import__("json").dumps(config.to_dict()))
    assert train_config("tiny", tmp_path / "train_config.json") == config
