"""The depth from the 2D keypoints (coin_warp.fit.depth) and its use in the lift."""

import numpy as np
import pytest

from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.fit import init as fit_init
from coin_warp.fit.depth import MIN_KEYPOINTS, depth_factors, smoothed_factors

K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]])


def _project(points):
    return points[..., :2] * K[0, 0] / points[..., 2:] + K[:2, 2]


def _bodies(rng, T, J=17):
    pelvis = np.stack([rng.uniform(-2, 2, T), rng.uniform(-0.5, 0.5, T), rng.uniform(4, 25, T)], 1)
    offsets = rng.normal(size=(T, J, 3)) * [0.25, 0.5, 0.15]
    return pelvis, offsets


def test_factors_undo_a_depth_error_along_the_ray():
    rng = np.random.default_rng(0)
    T = 50
    pelvis, offsets = _bodies(rng, T)
    uv = _project(pelvis[:, None] + offsets)  # the detected keypoints: the true body
    wrong = rng.uniform(0.5, 1.8, T)  # the estimate: the same body at a wrong depth along its ray
    est = wrong[:, None] * pelvis
    got = depth_factors(est[:, None] + offsets, est, uv, np.ones(uv.shape[:2]), K, np.ones(T, bool))
    np.testing.assert_allclose(got, 1.0 / wrong, rtol=1e-5)


def test_factors_reach_ten_times_the_estimate():
    # far away the detector's depth errs by more than 3x in whole runs of frames (a bound once)
    rng = np.random.default_rng(2)
    T = 8
    pelvis, offsets = _bodies(rng, T)
    uv = _project(pelvis[:, None] + offsets)
    wrong = np.array([0.12, 0.2, 0.3, 4.0, 6.0, 8.0, 1.0, 0.5])
    est = wrong[:, None] * pelvis
    got = depth_factors(est[:, None] + offsets, est, uv, np.ones(uv.shape[:2]), K, np.ones(T, bool))
    np.testing.assert_allclose(got, 1.0 / wrong, rtol=1e-5)
    beyond = 12.0 * pelvis  # needs k = 1/12: outside the search, so left unsolved
    got = depth_factors(beyond[:, None] + offsets, beyond, uv, np.ones(uv.shape[:2]), K, np.ones(T, bool))
    assert np.isnan(got).all()


def test_frames_without_evidence_are_left_unsolved():
    rng = np.random.default_rng(1)
    T = 6
    pelvis, offsets = _bodies(rng, T)
    uv = _project(pelvis[:, None] + offsets)
    est = 1.3 * pelvis
    conf = np.ones(uv.shape[:2])
    conf[1, MIN_KEYPOINTS - 1:] = 0.0  # too few confident keypoints
    conf[2] = 0.2  # all below the mask threshold
    valid = np.ones(T, bool)
    valid[3] = False
    got = depth_factors(est[:, None] + offsets, est, uv, conf, K, valid)
    assert np.isnan(got[[1, 2, 3]]).all()
    np.testing.assert_allclose(got[[0, 4, 5]], 1 / 1.3, rtol=1e-5)


def test_unsolved_frames_take_the_depth_interpolated_between_solved_ones():
    T = 30
    true_depth = np.linspace(20.0, 26.0, T)  # walking away
    depth = true_depth * np.where(np.arange(T) % 10 < 3, 1.0, 0.2)  # the estimate 5x too near in most frames
    depth[12:20] = 150.0  # and 6x too far for 8 frames in a row
    pelvis = np.stack([np.zeros(T), np.zeros(T), depth], 1)
    factors = true_depth / depth
    factors[12:20] = np.nan  # say the keypoints could not settle those frames
    factors[25] = np.nan
    valid = np.ones(T, bool)
    valid[27] = False
    got = smoothed_factors(pelvis, factors, valid)
    # a line passes a median whole windows away from the ends; across the gap the interpolation
    # is geometric, within 0.1 % of the line
    inner = slice(7, 21)
    np.testing.assert_allclose((got * depth)[inner], true_depth[inner], rtol=1e-3)
    np.testing.assert_allclose((got * depth)[valid], true_depth[valid], rtol=0.05)
    assert got[27] == 1.0  # an invalid frame is left as it is
    np.testing.assert_allclose(smoothed_factors(pelvis, np.full(T, np.nan), valid), 1.0)  # nothing solved


def test_the_running_median_keeps_a_jump_and_drops_a_bad_frame():
    T = 11
    depth = np.full(T, 10.0)
    depth[5] = 14.0  # the estimate jumped here; its factor (10/14) brings it back
    pelvis = np.stack([np.zeros(T), np.zeros(T), depth], 1)
    factors = 10.0 / depth
    factors[8] = 1.5  # bad keypoints in one frame
    got = smoothed_factors(pelvis, factors, np.ones(T, bool))
    np.testing.assert_allclose(got * depth, 10.0)


@pytest.mark.parametrize("camera", ["static", "tracking"])
def test_lift_depth_from_the_keypoints_is_closer_to_the_truth(body, camera):
    # the simulated detector misplaces the body along the ray by ~2 % per metre of distance
    obs, truth = synthesize(SequenceSpec(seed=3024, motion="walk", camera=camera, num_frames=90, num_points=1500),
                            body=body)  # fmt: skip

    def depth_error(v):  # the lifted root's depth in its own cameras against the truth's
        w2c = np.linalg.inv(v.cam_to_world_matrices().detach().double().numpy())
        root = v.motion().transl.detach().double().numpy()
        cam = np.einsum("tij,tj->ti", w2c[:, :3, :3], root) + w2c[:, :3, 3]
        return float(np.median(np.abs(cam[:, 2] / truth.cam_transl[:, 2] - 1)))

    plain = fit_init.lift(obs, body, depth_from_keypoints=False, check_scene=False)
    moved = fit_init.lift(obs, body, check_scene=False)
    assert depth_error(moved) < 0.5 * depth_error(plain)
