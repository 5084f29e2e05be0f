"""The 3D detector's failed frames: found from the detections alone and dropped from L3D."""

import numpy as np
import pytest
import torch

from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.eval.align import apply, umeyama
from coin_warp.fit import init as fit_init
from coin_warp.fit.config import BodyTermsConfig, FitConfig
from coin_warp.fit.objective import Objective
from coin_warp.fit.outliers import joints3d_outliers, neighbour_difference
from coin_warp.fit.windows import plan_windows
from coin_warp.validate import InputError


def _smooth_detections(T=60, J=24, seed=0):
    """Root-relative joints swinging like a walk's (about 0.6 m/s), with 1.5 cm of detector noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None, None] / 30.0
    rest = rng.normal(size=(1, J, 3)) * 0.3
    swing = 0.05 * np.sin(2 * np.pi * 1.5 * t + rng.uniform(0, 6, size=(1, J, 1)))
    joints = rest + swing + rng.normal(size=(T, J, 3)) * 0.015
    return joints - joints[:, :1]


@pytest.mark.parametrize("failed", [0, 1, 30, 58, 59])
def test_a_single_failed_frame_is_found_anywhere_even_at_the_ends(failed):
    joints = _smooth_detections()
    R = np.array([[-1.0, 0, 0], [0, 1, 0], [0, 0, -1]])  # the body turned about: a mirrored detection
    joints[failed] = joints[failed] @ R.T
    found = joints3d_outliers(joints, np.ones(60, bool))
    assert np.flatnonzero(found).tolist() == [failed]


def test_ordinary_frames_of_fast_motion_are_kept():
    joints = _smooth_detections() * 2.0  # a sprint's limb speeds: large differences everywhere
    assert not joints3d_outliers(joints, np.ones(60, bool)).any()


def test_invalid_frames_are_neither_tested_nor_neighbours():
    joints = _smooth_detections()
    valid = np.ones(60, bool)
    valid[10:13] = False
    joints[10:13] = 50.0  # garbage where the frames are marked invalid
    difference = neighbour_difference(joints, valid)
    assert np.isnan(difference[10:13]).all()
    assert np.nanmax(difference) < 0.1  # the garbage reached no valid frame
    assert not joints3d_outliers(joints, valid).any()


def test_threshold_zero_finds_none_and_bad_input_is_named():
    joints = _smooth_detections()
    joints[5] += 1.0
    assert not joints3d_outliers(joints, np.ones(60, bool), threshold=0).any()
    with pytest.raises(InputError, match="joints_3d"):
        joints3d_outliers(joints[..., :2], np.ones(60, bool))
    with pytest.raises(InputError, match="valid"):
        joints3d_outliers(joints, np.ones(59, bool))
    with pytest.raises(InputError, match="threshold"):
        joints3d_outliers(joints, np.ones(60, bool), threshold=-1)
    with pytest.raises(InputError, match="joints3d_outlier"):
        FitConfig(body=BodyTermsConfig(joints3d_outlier=-0.1)).check()


def test_on_a_synthetic_sequence_the_failures_are_the_frames_l3d_drops(body):
    obs, gt = synthesize(
        SequenceSpec(seed=611, motion="walk", camera="handheld", num_frames=120, num_points=0), body=body
    )
    found = joints3d_outliers(obs.joints_3d, obs.valid)
    # the simulated detector's error per frame, after aligning each frame's joints rigidly
    err = np.array([
        np.linalg.norm(apply(*umeyama(a, b, with_scale=False), a) - b, axis=-1).mean()
        for a, b in zip(obs.joints_3d, gt.joints, strict=True)
    ])  # fmt: skip
    assert found[err > 0.15].all()  # every gross failure is found
    assert found.sum() <= max(2, 2 * (err > 0.15).sum())  # and few ordinary frames with them

    config = FitConfig()
    variables = fit_init.lift(obs, body)
    objective = Objective(obs, config, variables, body, None, plan_windows(120, 32, 8), torch.Generator())
    weights = objective.joints3d_conf.sum(1).numpy()
    assert (weights[found] == 0).all() and (weights[~found & obs.valid] > 0).all()
    off = Objective(obs, FitConfig(body=BodyTermsConfig(joints3d_outlier=0.0)), variables, body, None,
                    plan_windows(120, 32, 8), torch.Generator())  # fmt: skip
    assert (off.joints3d_conf.sum(1).numpy()[obs.valid] > 0).all()
