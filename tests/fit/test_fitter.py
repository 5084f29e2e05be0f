"""The fitter: variables and cameras, init, a short three-stage fit, resume, bad input (its metrics: tests/eval)."""

import numpy as np
import pytest
import torch

from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.fit import init as fit_init
from coin_warp.fit.config import InitConfig, SDSConfig
from coin_warp.fit.fitter import FitConfig, FitResult, fit
from coin_warp.fit.windows import plan_windows
from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.validate import InputError


@pytest.fixture(scope="module")
def sequence(body):
    return synthesize(SequenceSpec(seed=3, num_frames=48, num_points=300), body=body)


@pytest.fixture
def prior(tiny_prior_dir):
    from coin_warp.prior import load_prior

    return load_prior(tiny_prior_dir, device="cpu")  # 32-frame windows: a 48-frame video has 2


def small_config(*, steps=(4, 4, 4), lrs=(0.01, 0.01, 0.001), weights=None, init_denoise=False, cuda_graphs=True, **kw):
    values = dict(
        checkpoint_every=3,
        sds=SDSConfig(ddim_steps=2, cuda_graphs=cuda_graphs),
        init=InitConfig(denoise=init_denoise, steps=4),
    )
    values.update(kw)
    return FitConfig.paper(steps=steps, lrs=lrs, weights=weights, **values)


def test_world_cameras_round_trip_a_point(sequence, body):
    obs, truth = sequence
    v = fit_init.lift(obs, body)
    with torch.no_grad():
        v.r0.copy_(torch.tensor([0.1, -0.4, 0.2]))
        v.cam_rotation.normal_(0, 0.01)
        v.cam_translation.normal_(0, 0.01)
        R_c2w, centre = v.world_cameras()
        R_w2c, t_w2c = v.world_to_camera()
        X = torch.tensor([0.3, 1.2, 4.0])
        cam = R_w2c @ X + t_w2c  # (T, 3): the point in every camera
        torch.testing.assert_close(torch.einsum("tij,tj->ti", R_c2w, cam) + centre, X.expand(obs.num_frames, 3))
        # the world camera is the SLAM camera mapped by X_world = R0 s X_slam + h0 up
        R_slam, c_slam = v.slam_cameras()
        torch.testing.assert_close(centre, v.scale() * c_slam @ v.R0().T + torch.tensor([0.0, 1.0, 0.0]) * v.h0)
        torch.testing.assert_close(R_c2w, v.R0() @ R_slam)


def _lifted_camera_joints(v, body):
    T = v.num_frames
    with torch.no_grad():
        m = v.motion()
        joints = body.joints(v.betas[None].expand(T, -1), m.global_orient, m.body_pose.reshape(T, 69), m.transl)
        R_w2c, t_w2c = v.world_to_camera()
        return joints, torch.einsum("tij,tkj->tki", R_w2c, joints) + t_w2c[:, None]


def test_lift_reproduces_the_camera_space_init_and_a_plausible_gauge(sequence, body):
    obs, truth = sequence
    T = obs.num_frames
    v = fit_init.lift(obs, body, depth_from_keypoints=False)
    joints, cam = _lifted_camera_joints(v, body)
    with torch.no_grad():
        expected = body.joints(
            v.betas[None].expand(T, -1),
            torch.as_tensor(obs.smpl_global_orient),
            torch.as_tensor(obs.smpl_body_pose).reshape(T, 69),
            torch.as_tensor(obs.smpl_transl),
        )
    valid = torch.as_tensor(obs.valid)
    torch.testing.assert_close(cam[valid], expected[valid], atol=1e-4, rtol=1e-4)
    up = v.R0().detach().numpy() @ obs.slam_cam_to_world[0, :3, :3] @ [0, -1, 0]  # first camera's up in the world
    assert up[1] > 0.8  # a roughly level first camera (the synthetic cameras are)
    assert 0.3 < float(v.scale().detach()) / truth.slam_scale < 3.0
    foot = joints[:, [10, 11], 1].min(1).values.median()
    assert -0.05 < float(foot) < 0.15  # feet on the ground
    # with the depth from the keypoints (the default) the body only moves along its viewing ray
    _, moved = _lifted_camera_joints(fit_init.lift(obs, body), body)
    torch.testing.assert_close((moved - moved[:, :1])[valid], (expected - expected[:, :1])[valid], atol=1e-4, rtol=1e-4)
    ray, new_ray = expected[valid, 0], moved[valid, 0]
    torch.testing.assert_close(new_ray / new_ray.norm(dim=-1, keepdim=True), ray / ray.norm(dim=-1, keepdim=True),
                               atol=1e-4, rtol=1e-4)  # fmt: skip
    assert float((new_ray.norm(dim=-1) / ray.norm(dim=-1) - 1).abs().max()) > 1e-3  # and it did move


def test_initial_scale_from_the_floor_beats_the_scene_which_beats_the_feet(body):
    # sequences outside the 25 that SCENE_SCALE_TOLERANCE was picked on
    errors = []
    for seed, camera in (
        (11, "tracking"),
        (12, "handheld"),
        (13, "orbiting"),
        (14, "tracking"),
        (15, "handheld"),
        (16, "orbiting"),
    ):
        obs, truth = synthesize(SequenceSpec(seed=seed, num_frames=96, num_points=3000, camera=camera), body=body)

        def error(v, truth=truth):
            return abs(float(v.scale().detach()) / truth.slam_scale - 1)

        errors.append((
            error(fit_init.lift(obs, body, use_ground=False)),
            error(fit_init.lift(obs, body, use_scene=False, use_ground=False)),
            error(fit_init.lift(obs, body)),
        ))  # fmt: skip
    scene, feet, floor = np.median(errors, axis=0)
    assert scene < 0.15 and np.max(errors, axis=0)[0] < 0.6 and scene < feet, errors
    # the floor's gauge (fit.ground) beats both, in the median and in the worst case
    assert floor < scene and np.max(errors, axis=0)[2] < np.max(errors, axis=0)[0], errors


def test_scene_scale_is_none_without_a_scene_that_hides_anything(sequence, body):
    from dataclasses import replace

    from coin_warp.fit.variables import SlamTrack, scene_scale

    obs, _ = sequence
    T = obs.num_frames
    valid = np.asarray(obs.valid, bool)
    slam = SlamTrack(
        R=torch.as_tensor(obs.slam_cam_to_world[:, :3, :3]), c=torch.as_tensor(obs.slam_cam_to_world[:, :3, 3])
    )
    joints = np.zeros((T, 24, 3)) + [0.0, 0.0, 2.0]
    bare = replace(obs, scene_points=None, scene_visibility_indptr=None, scene_visibility_indices=None)
    assert scene_scale(joints, slam, valid, bare) is None
    # every point seen in every frame: nothing is hidden behind the person
    P = len(obs.scene_points)
    all_seen = replace(
        obs,
        scene_visibility_indptr=np.arange(T + 1, dtype=np.int64) * P,
        scene_visibility_indices=np.tile(np.arange(P, dtype=np.int32), T),
    )
    assert scene_scale(joints, slam, valid, all_seen) is None


def test_denoised_init_is_finite(sequence, body, prior):
    obs, _ = sequence
    plan = plan_windows(obs.num_frames, prior.window, 16)
    v = fit_init.lift(obs, body)
    _, mask = fit_init.evidence(obs, plan)
    motion = fit_init.denoise(prior, plan, v.motion(), mask, steps=4, generator=torch.Generator().manual_seed(0))
    assert motion.transl.shape == (48, 3) and motion.body_pose.shape == (48, 23, 3)
    for x in (motion.global_orient, motion.body_pose, motion.transl, motion.contacts):
        assert torch.isfinite(x).all()
    assert not torch.allclose(motion.transl, v.motion().transl)  # the denoiser did something


@pytest.mark.slow
def test_short_fit_runs_three_stages_and_lowers_the_2d_loss(sequence, body, prior, tmp_path):
    obs, _ = sequence
    config = small_config(steps=(8, 8, 4), init_denoise=True)
    result = fit(obs, config, out_dir=tmp_path, prior=prior, body=body, progress=False)
    assert [len(result.history[f"stage{i}"]) for i in (1, 2, 3)] == [8, 8, 4]
    for stage in result.history.values():
        assert all(np.isfinite(r["total"]) for r in stage)
    assert "coin_sds" not in result.history["stage1"][0] and "coin_sds" in result.history["stage2"][0]
    assert "camera_smooth" in result.history["stage3"][0] and "hsr" in result.history["stage1"][0]
    assert "camera_anchor" in result.history["stage3"][0] and "camera_anchor" not in result.history["stage2"][0]
    # the history holds weighted terms, and the stages weigh L2D differently
    first = result.history["stage1"][0]["2d"] / config.stages[0].terms["2d"]
    last = result.history["stage3"][-1]["2d"] / config.stages[2].terms["2d"]
    assert last < first
    T = obs.num_frames
    assert result.joints.shape == (T, 24, 3) and result.cam_to_world.shape == (T, 4, 4)
    assert result.global_orient.shape == (T, 3) and result.betas.shape == (10,) and result.scale > 0
    result.save(tmp_path / "result.npz")
    again = FitResult.load(tmp_path / "result.npz")
    np.testing.assert_array_equal(again.joints, result.joints)
    assert again.history == result.history


def _relative_rotation_gap(cam_to_world: np.ndarray, slam_cam_to_world: np.ndarray) -> float:
    """Mean angle [rad] between consecutive cameras' relative rotations and SLAM's (gauge-free)."""

    def relative(m):
        R = m[:, :3, :3]
        return np.einsum("tji,tjk->tik", R[:-1], R[1:])

    gap = np.einsum("tji,tjk->tik", relative(cam_to_world), relative(slam_cam_to_world))
    return float(np.arccos(np.clip((np.trace(gap, axis1=1, axis2=2) - 1) / 2, -1, 1)).mean())


@pytest.mark.slow
def test_camera_anchor_keeps_stage_3_near_slam(sequence, body, prior):
    obs, _ = sequence
    gaps = {}
    for anchor in (0.0, 1e4):
        config = small_config(steps=(2, 2, 10), lrs=(0.01, 0.01, 0.05), weights={"camera_anchor": anchor})
        result = fit(obs, config, prior=prior, body=body, progress=False)
        gaps[anchor] = _relative_rotation_gap(result.cam_to_world, obs.slam_cam_to_world)
    # Adam's normalised steps leave an lr-sized jitter in the corrections even when the anchor
    # dominates their gradient, so the gap roughly halves here (0.46-0.54 over step counts and
    # rates) rather than vanishing; the 160-frame fit in docs/fit.md shows the full effect. (With
    # the camera parametrisation it shrinks by only a fifth here: 0.74-0.79.)
    assert gaps[1e4] < 0.65 * gaps[0.0], gaps


@pytest.mark.slow
def test_resume_after_an_interruption_matches_an_uninterrupted_fit(sequence, body, prior, tmp_path):
    obs, _ = sequence
    config = small_config()
    full = fit(obs, config, prior=prior, body=body, progress=False)

    class Stop(Exception):
        pass

    def interrupt(progress):
        if progress.stage == 1 and progress.step == 3:  # after stage 2's checkpoint at step 3
            raise Stop

    with pytest.raises(Stop):
        fit(obs, config, out_dir=tmp_path, prior=prior, body=body, progress=False, callback=interrupt)
    seen = []
    resumed = fit(
        obs,
        config,
        out_dir=tmp_path,
        resume=True,
        prior=prior,
        body=body,
        progress=False,
        callback=lambda p: seen.append((p.stage, p.step)),
    )
    assert seen[0] == (1, 3) and seen[-1] == (2, 3)  # continued at stage 2, step 3, and finished
    assert [len(resumed.history[f"stage{i}"]) for i in (1, 2, 3)] == [4, 4, 4]
    np.testing.assert_allclose(resumed.joints, full.joints, atol=1e-5)
    np.testing.assert_allclose(resumed.cam_to_world, full.cam_to_world, atol=1e-5)


def test_bad_inputs_name_the_field(sequence, body, prior):
    obs, _ = sequence
    with pytest.raises(InputError, match="observations"):
        fit({"valid": 1}, small_config(), prior=prior, body=body)
    with pytest.raises(InputError, match="steps"):
        fit(obs, small_config(steps=(1, 2)), prior=prior, body=body)
    with pytest.raises(InputError, match=r"stages.1.lr"):
        fit(obs, small_config(lrs=(0.01, -1.0, 0.1)), prior=prior, body=body)
    with pytest.raises(InputError, match="weights"):
        fit(obs, small_config(weights={"2D": 1.0}), prior=prior, body=body)
    config = small_config()
    config.stages[2].terms["2D"] = 1.0
    with pytest.raises(InputError, match=r"stages.2.terms: unknown terms \['2D'\]"):
        fit(obs, config, prior=prior, body=body)
    with pytest.raises(InputError, match="overlap"):
        fit(obs, small_config(overlap=32), prior=prior, body=body)
    with pytest.raises(InputError, match="resume"):
        fit(obs, small_config(), resume=True, prior=prior, body=body)
    from dataclasses import replace

    with pytest.raises(InputError, match="valid"):
        fit(replace(obs, valid=np.zeros(obs.num_frames, bool)), small_config(), prior=prior, body=body)


def test_a_prior_on_another_device_is_refused(sequence, body, prior):
    obs, _ = sequence

    class PriorElsewhere:  # what the check reads of a prior whose weights live on a GPU
        has_control = True
        window = prior.window
        device = torch.device("cuda", 0)

    with pytest.raises(InputError, match="prior: expected it on the fit's device 'cpu', got one on cuda:0"):
        fit(obs, small_config(), prior=PriorElsewhere(), body=body, progress=False)


@pytest.mark.slow
def test_short_fit_on_cuda(sequence, tiny_prior_dir):
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    from coin_warp.body import load_body_model
    from coin_warp.prior import load_prior

    obs, _ = sequence
    config = small_config(device="cuda", steps=(8, 8, 4))
    result = fit(
        obs,
        config,
        prior=load_prior(tiny_prior_dir, device="cuda"),
        body=load_body_model(device="cuda"),
        progress=False,
    )
    for stage in result.history.values():
        assert all(np.isfinite(r["total"]) for r in stage)
    assert np.isfinite(result.joints).all() and result.scale > 0
    weights = [s.terms["2d"] for s in config.stages]
    assert result.history["stage3"][-1]["2d"] / weights[2] < result.history["stage1"][0]["2d"] / weights[0]
    # COIN-SDS replayed as a CUDA graph (the default) and run eagerly: the same fit
    eager = fit(
        obs,
        small_config(device="cuda", steps=(8, 8, 4), cuda_graphs=False),
        prior=load_prior(tiny_prior_dir, device="cuda"),
        body=load_body_model(device="cuda"),
        progress=False,
    )
    np.testing.assert_allclose(result.joints, eager.joints, atol=1e-2)
    np.testing.assert_allclose(result.history["stage3"][-1]["total"], eager.history["stage3"][-1]["total"], rtol=1e-2)


@pytest.mark.slow
def test_the_scale_stays_put_when_the_camera_only_rotates(body, prior):
    # a panning camera (rotation about a fixed centre) says nothing of the SLAM scale; the
    # tracking camera of the other tests does, and there the scale moves
    obs, _ = synthesize(SequenceSpec(seed=5, num_frames=48, num_points=300, camera="panning"), body=body)
    result = fit(obs, small_config(), prior=prior, body=body, progress=False)
    assert result.scale == pytest.approx(float(result.init["scale"]), rel=1e-6)
    with pytest.raises(InputError, match="min_camera_parallax"):
        FitConfig(min_camera_parallax=-1.0).check()
    # the decision is taken once, at the initial scale, and saved for a resumed fit
    assert result.init["scale"] > 0


@pytest.mark.slow
def test_the_scale_is_fitted_when_the_camera_travels_unless_the_floor_gave_it(sequence, body, prior):
    obs, _ = sequence
    held = fit(obs, small_config(), prior=prior, body=body, progress=False)
    assert held.scale == pytest.approx(float(held.init["scale"]), rel=1e-6)  # the floor's s, held
    free = small_config(init=InitConfig(denoise=False, steps=4, hold_floor_scale=False))
    result = fit(obs, free, prior=prior, body=body, progress=False)
    assert result.scale != pytest.approx(float(result.init["scale"]), rel=1e-6)
    # a scale given is the lift's and is held, even where the floor's would be free
    given = small_config(init=InitConfig(denoise=False, steps=4, hold_floor_scale=False, scale=0.5))
    result = fit(obs, given, prior=prior, body=body, progress=False)
    assert result.scale == pytest.approx(0.5, rel=1e-6) and result.init["scale"] == pytest.approx(0.5, rel=1e-6)
    v = fit_init.lift(obs, body, scale=0.5)
    assert v.scale_source == "given" and float(v.scale()) == pytest.approx(0.5, rel=1e-6)
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(InputError, match="init.scale: expected a finite SLAM scale > 0"):
            FitConfig(init=InitConfig(scale=bad)).check()


def test_resume_refuses_another_run_s_checkpoint_naming_what_differs(sequence, body, prior, tmp_path):
    obs, _ = sequence
    other, _ = synthesize(SequenceSpec(seed=4, num_frames=48, num_points=300), body=body)  # same length
    config = small_config(steps=(2, 0, 0), checkpoint_every=1)
    fit(obs, config, out_dir=tmp_path, prior=prior, body=body, progress=False)
    with pytest.raises(InputError, match="other observations"):
        fit(other, config, out_dir=tmp_path, resume=True, prior=prior, body=body, progress=False)
    with pytest.raises(InputError, match=r"another config \(seed: 0 -> 5"):
        fit(
            obs,
            small_config(steps=(2, 0, 0), checkpoint_every=1, seed=5),
            out_dir=tmp_path,
            resume=True,
            prior=prior,
            body=body,
            progress=False,
        )
    # the same run resumes (here: nothing left to do), and its config.json reproduces it
    again = fit(obs, config, out_dir=tmp_path, resume=True, prior=prior, body=body, progress=False)
    from coin_warp.config import load_config

    saved = load_config(FitConfig, tmp_path / "config.json")
    assert saved == config and len(again.history["stage1"]) == 2


def test_the_two_parametrisations_start_from_the_same_world_motion(sequence, body):
    obs, _ = sequence
    world, camera = (
        fit_init.lift(obs, body, parametrization="world"),
        fit_init.lift(obs, body, parametrization="camera"),
    )
    a, b = world.motion(), camera.motion()
    torch.testing.assert_close(a.transl, b.transl, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(
        axis_angle_to_matrix(a.global_orient), axis_angle_to_matrix(b.global_orient), atol=1e-4, rtol=1e-4
    )
    # in "camera" the gauge carries the person with the cameras: a larger s moves the person
    # by exactly the camera centres' displacement, so every camera still sees the same image
    with torch.no_grad():
        camera.log_scale += 0.2
        moved = camera.motion()
        R_c2w, centre = camera.world_cameras()
        R0 = camera.R0()
        shift = (camera.scale() - world.scale()) * camera.slam.c @ R0.T
    torch.testing.assert_close(moved.transl - b.transl, shift, atol=1e-4, rtol=1e-4)


def test_observations_at_another_frame_rate_than_the_prior_s_are_warned_about(sequence, body, prior):
    from dataclasses import replace

    obs, _ = sequence
    with pytest.warns(UserWarning, match="fps: the observations are at 60 fps, the prior was trained at 30 fps"):
        fit(replace(obs, fps=60.0), small_config(steps=(1, 0, 0)), prior=prior, body=body, progress=False)


def test_a_scale_started_without_a_floor_is_warned_about(sequence, body, prior):
    import warnings

    obs, _ = sequence  # a tracking camera: the scale matters, and here only L_HSR's bound gives it
    with pytest.warns(UserWarning, match="init.scale: no floor was found in the scene points.*L_HSR's bound"):
        fit(obs, small_config(steps=(1, 0, 0), init=InitConfig(denoise=False, ground=False)), prior=prior,
            body=body, progress=False)  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the floor's scale: no warning
        fit(obs, small_config(steps=(1, 0, 0)), prior=prior, body=body, progress=False)


def test_losses_copied_in_batches_give_the_same_history_and_a_non_finite_one_names_its_step(sequence, body, prior):
    obs, _ = sequence
    one = fit(obs, small_config(steps=(3, 3, 0), sync_every=1), prior=prior, body=body, progress=False)
    batched = fit(obs, small_config(steps=(3, 3, 0), sync_every=25), prior=prior, body=body, progress=False)
    assert one.history == batched.history and [len(batched.history[s]) for s in ("stage1", "stage2")] == [3, 3]
    from coin_warp.fit import objective as objective_module

    original = objective_module.Objective.__call__

    def poisoned(self, stage):
        losses = original(self, stage)
        losses["beta"] = losses["beta"] * float("nan")
        return losses

    objective_module.Objective.__call__ = poisoned
    try:
        with pytest.raises(FloatingPointError, match=r"stage1 step 0: the loss became non-finite \(beta = nan\)"):
            fit(obs, small_config(steps=(3, 0, 0)), prior=prior, body=body, progress=False)
    finally:
        objective_module.Objective.__call__ = original


def test_the_anchored_init_keeps_the_lifted_root_in_view(sequence, body, prior):
    """init.anchor_root: the denoised root moved back toward the lifted one across each camera's image."""
    from coin_warp.fit import fitter

    obs, truth = sequence

    def offsets(**init):
        init = dict(denoise=True, steps=4, anchor_lateral_seconds=0.0, **init)
        run = fitter.prepare(obs, small_config(init=InitConfig(**init)), body, prior)
        lifted = run.variables.motion().transl.clone()
        fitter.initialise(run)
        R_w2c, _ = run.variables.world_to_camera()
        return torch.einsum("tij,tj->ti", R_w2c, run.variables.motion().transl - lifted)

    never, always = offsets(anchor_root="never"), offsets(anchor_root="always")
    # the tiny prior's sample wanders; the anchor with no lateral smoothing takes each frame's
    # lateral position from the lifted root exactly, and leaves a smoothed depth offset
    assert never[:, :2].abs().max() > 1e-3
    torch.testing.assert_close(always[:, :2], torch.zeros_like(always[:, :2]), atol=1e-5, rtol=0)
    assert always[:, 2].abs().mean() < never[:, 2].abs().mean() + 1e-6
    # "held" (the default) anchors only where the scale is held: a given one is, a free one is not
    given = offsets(anchor_root="held", scale=float(truth.slam_scale))
    free = offsets(anchor_root="held", hold_floor_scale=False)
    torch.testing.assert_close(given[:, :2], torch.zeros_like(given[:, :2]), atol=1e-5, rtol=0)
    assert free[:, :2].abs().max() > 1e-3
    assert InitConfig().anchor_root == "held"
