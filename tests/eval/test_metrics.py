"""Each metric on a constructed case whose answer is known in closed form."""

import math

import numpy as np
import pytest
from eval_cases import camera_path, similarity, walking_body
from scipy.spatial.transform import Rotation

from coin_warp.body import skeleton
from coin_warp.eval import metrics as M
from coin_warp.validate import InputError

ALIGNED = (M.w_mpjpe, M.wa_mpjpe, M.pa_mpjpe, M.w_rje, M.acceleration_error, M.w_mpjpe_chunked, M.wa_mpjpe_chunked)


def test_a_similarity_copy_scores_zero_on_every_aligned_joint_metric():
    gt = walking_body()
    moved = similarity(gt, 0.6, [0.2, 1.4, -0.3], [5.0, -1.0, 2.0])
    for metric in ALIGNED:
        assert metric(moved, gt) < 1e-6, metric.__name__
    assert M.mpjpe(moved, gt) > 1000.0  # unaligned, the same copy is metres off


def test_w_mpjpe_keeps_the_drift_after_the_first_two_frames():
    gt = walking_body(T=50)
    drifted = gt.copy()
    drifted[2:] += [0.0, 0.1, 0.0]  # frames 0 and 1 align exactly; the other 48 are 100 mm off
    assert M.w_mpjpe(drifted, gt) == pytest.approx(100.0 * 48 / 50)
    assert M.w_rje(drifted, gt) == pytest.approx(100.0 * 48 / 50)
    assert M.wa_mpjpe(drifted, gt) < 0.5 * M.w_mpjpe(drifted, gt)  # the whole-sequence fit spreads it


def test_a_constant_offset_is_an_mpjpe_error_but_no_aligned_error():
    gt = walking_body(T=30)
    offset = gt + [0.03, 0.0, -0.04]
    assert M.mpjpe(offset, gt) == pytest.approx(50.0)
    assert (
        M.w_mpjpe(offset, gt) < 1e-6 and M.wa_mpjpe(offset, gt) < 1e-6 and M.root_translation_error(offset, gt) < 1e-6
    )


def test_pa_mpjpe_fits_each_frame_on_its_own():
    gt = walking_body(T=20)
    rng = np.random.default_rng(3)
    moved = np.stack([similarity(g, rng.uniform(0.5, 2), rng.normal(size=3), rng.normal(size=3)) for g in gt])
    assert M.pa_mpjpe(moved, gt) < 1e-6 and M.w_mpjpe(moved, gt) > 100.0
    bent = gt.copy()
    bent[:, 20] += [0.0, 0.0, 0.24]  # one wrist 240 mm off: the fit spreads it, never beyond its RMS
    assert 10.0 < M.pa_mpjpe(bent, gt) < 240.0 / np.sqrt(24)


def test_chunked_metrics_align_each_100_frame_piece_on_its_own():
    gt = walking_body(T=250)
    moved = gt.copy()
    moved[150:] += [0.2, 0.0, 0.0]  # mid-chunk 1 (frames 100-199) and all of chunk 2 (200-249)
    # chunk 0: exact; chunk 1: aligned on frames 100-101, 50 frames 200 mm off; chunk 2: aligned on its own start
    assert M.w_mpjpe_chunked(moved, gt) == pytest.approx(200.0 * 50 / 250)
    assert M.w_mpjpe(moved, gt) == pytest.approx(200.0 * 100 / 250)
    pieces = gt.copy()
    for start, (s, rv) in zip((0, 100, 200), [(1.2, [0, 1, 0]), (0.8, [1, 0, 0]), (1.0, [0, 0, 2])], strict=False):
        pieces[start : start + 100] = similarity(gt[start : start + 100], s, rv, [start / 50.0, 0, 0])
    assert M.wa_mpjpe_chunked(pieces, gt) < 1e-6 and M.w_mpjpe_chunked(pieces, gt) < 1e-6
    assert M.wa_mpjpe(pieces, gt) > 100.0
    with pytest.raises(InputError, match="chunk"):
        M.w_mpjpe_chunked(gt, gt, chunk=0)


def test_acceleration_error_of_an_alternating_jitter_on_a_still_body():
    # a still body, every joint shaken by +-e on alternate frames: after the whole-sequence
    # similarity (R = I, scale c = s2 / (s2 + J |e|^2), the jitter uncorrelated with the body)
    # the second difference is 4 c e on every inner frame
    T, e = 40, np.array([0.0, 0.003, 0.004])  # |e| = 5 mm
    gt = np.repeat(skeleton.REST_JOINTS[None].astype(np.float64), T, axis=0)
    shaken = gt + np.where(np.arange(T) % 2 == 0, 1.0, -1.0)[:, None, None] * e
    centred = skeleton.REST_JOINTS - skeleton.REST_JOINTS.mean(0)
    s2 = (centred.astype(np.float64) ** 2).sum()
    c = s2 / (s2 + skeleton.NUM_JOINTS * (e**2).sum())
    assert M.acceleration_error(shaken, gt) == pytest.approx(4 * c * 5.0, rel=1e-6)
    assert M.acceleration_error(gt + [1.0, 2.0, 3.0], gt) < 1e-6
    with pytest.raises(InputError, match="at least 3 frames"):
        M.acceleration_error(gt[:2], gt[:2])


def test_rte_divides_the_aligned_root_error_by_the_path_length():
    T = 31
    gt = np.repeat(skeleton.REST_JOINTS[None].astype(np.float64), T, axis=0)
    x = np.linspace(0.0, 3.0, T)  # the root walks 3 m straight along x
    gt[..., 0] += x[:, None]
    stretched = gt.copy()
    stretched[..., 0] += x[:, None]  # the estimate walks 6 m: the rigid fit centres it on the truth
    expected = 100.0 * np.abs(x - x.mean()).mean() / 3.0
    assert M.path_length(gt[:, 0]) == pytest.approx(3.0)
    assert M.root_translation_error(stretched, gt) == pytest.approx(expected)
    moved = similarity(gt, 1.0, [0.0, 0.7, 0.0], [4.0, 0.0, -1.0])
    assert M.root_translation_error(moved, gt) < 1e-6
    assert math.isnan(M.root_translation_error(gt[:, :] * 0 + gt[:1], gt[:, :] * 0 + gt[:1]))  # a root that stays put


def test_roe_aligns_by_the_first_cameras_where_the_root_path_cannot():
    # a root running along a straight line: the RTE fit may turn the estimate about that line
    T = 40
    rest = skeleton.REST_JOINTS - skeleton.REST_JOINTS[0]
    gt = rest[None] + np.stack([np.zeros(T), np.full(T, 0.95), 0.1 * np.arange(T)], -1)[:, None]
    gauge = Rotation.from_rotvec([0.0, 1.1, 0.0]).as_matrix()  # the estimate's world turned about the vertical
    cams = camera_path(T)
    moved_cams = cams.copy()
    moved_cams[:, :3, :3] = gauge @ cams[:, :3, :3]
    moved_cams[:, :3, 3] = cams[:, :3, 3] @ gauge.T
    turn = Rotation.from_rotvec([0.0, np.radians(10.0), 0.0]).as_matrix()
    root = gt[:, :1]
    estimate = ((gt - root) @ turn.T + root) @ gauge.T  # each body turned 10 degrees, then the world
    assert M.root_orientation_error(estimate, gt, moved_cams, cams) == pytest.approx(10.0, abs=1e-6)
    assert M.root_orientation_error(gt @ gauge.T, gt, moved_cams, cams) < 1e-6
    rolled = Rotation.from_rotvec([0.0, 0.0, np.pi]).as_matrix()  # about the root's line: RTE cannot tell
    upside_down = gt @ rolled.T
    assert M.root_translation_error(upside_down, gt) < 1e-6
    assert M.root_orientation_error(upside_down, gt, cams, cams) == pytest.approx(180.0, abs=1e-4)
    with pytest.raises(InputError, match="cam_to_world"):
        M.root_orientation_error(gt, gt, cams, None)


def test_roe_is_the_angle_each_frame_is_turned_about_its_own_root():
    gt = walking_body(T=45)
    turn = Rotation.from_rotvec([0.0, np.radians(25.0), 0.0]).as_matrix()
    root = gt[:, :1]
    turned = (gt - root) @ turn.T + root  # the root path is unchanged, so the RTE fit is the identity
    assert M.root_orientation_error(turned, gt) == pytest.approx(25.0, abs=1e-6)
    assert M.root_translation_error(turned, gt) < 1e-6
    assert M.root_orientation_error(similarity(gt, 1.0, [0.1, 2.0, 0.3], [1.0, 2.0, 3.0]), gt) < 1e-6
    frames = M.root_frames(gt)
    assert np.allclose(frames @ np.swapaxes(frames, -1, -2), np.eye(3)) and np.allclose(np.linalg.det(frames), 1.0)


def test_camera_ate_removes_a_similarity_and_ate_s_keeps_the_scale():
    gt = camera_path()
    est = gt.copy()
    est[:, :3, 3] = 0.5 * gt[:, :3, 3]  # the right path at half its size
    centred = gt[:, :3, 3] - gt[:, :3, 3].mean(0)
    assert M.camera_ate(est, gt) < 1e-6
    # rigidly fitted, the half-size copy is off by half of each centre's distance from the mean
    assert M.camera_ate_s(est, gt) == pytest.approx(1000.0 * 0.5 * np.sqrt((centred**2).sum(-1).mean()))
    moved = gt.copy()
    moved[:, :3, 3] = similarity(gt[:, :3, 3], 3.0, [0.5, 0.2, 0.1], [1.0, 1.0, 1.0])
    assert M.camera_ate(moved, gt) < 1e-6 and M.camera_acceleration_error(moved, gt) < 1e-6
    with pytest.raises(InputError, match="cam_to_world"):
        M.camera_ate(gt[:, :3], gt[:, :3])


def test_camera_acceleration_error_of_a_jitter_on_a_straight_path():
    # centres on a line at constant speed plus e w_t, w = (1, -1, -1, 1, ...) (orthogonal to 1
    # and t, so the Sim(3) fit has R e's norm and scale c = V / (V + T |e|^2)): the error is 2 c |e|
    T, e = 40, np.array([0.0, 0.0, 0.002])
    t = np.arange(T, dtype=np.float64)
    v = np.array([0.05, 0.0, 0.01])
    gt = np.tile(np.eye(4), (T, 1, 1))
    gt[:, :3, 3] = t[:, None] * v
    w = np.tile([1.0, -1.0, -1.0, 1.0], T // 4)
    est = gt.copy()
    est[:, :3, 3] += w[:, None] * e
    V = (v**2).sum() * ((t - t.mean()) ** 2).sum()
    c = V / (V + T * (e**2).sum())
    assert M.camera_acceleration_error(est, gt) == pytest.approx(1000.0 * 2 * c * 0.002, rel=1e-6)


def test_scale_error_is_relative_and_in_percent():
    assert M.scale_error(1.3, 1.7) == pytest.approx(100 * 0.4 / 1.7)
    assert M.scale_error(2.0, 2.0) == 0.0
    with pytest.raises(InputError, match="true_scale"):
        M.scale_error(1.0, 0.0)


def test_foot_skating_is_the_feet_speed_while_in_contact():
    T = 20
    gt = np.repeat(skeleton.REST_JOINTS[None].astype(np.float64), T, axis=0)  # planted throughout
    sliding = gt.copy()
    sliding[:, :, 0] += 0.004 * np.arange(T)[:, None]  # 4 mm a frame
    assert M.foot_skating(sliding, gt) == pytest.approx(4.0)  # contacts detected from the still truth
    contacts = np.zeros((T, 4))
    contacts[5:10, 0] = 1.0  # one foot, 4 steps between labelled frames
    moving = sliding.copy()
    moving[:, 7, 0] += 0.01 * np.arange(T)  # the left ankle (contact joint 0) slides 14 mm a frame
    assert M.foot_skating(moving, contacts=contacts) == pytest.approx(14.0)
    assert math.isnan(M.foot_skating(sliding, contacts=np.zeros((T, 4))))
    with pytest.raises(InputError, match="contacts"):
        M.foot_skating(sliding, contacts=np.zeros((T, 3)))
    with pytest.raises(InputError, match="neither"):
        M.foot_skating(sliding)


def test_joint_metrics_refuse_mismatched_or_broken_input():
    gt = walking_body(T=10)
    with pytest.raises(InputError, match="joints: expected"):
        M.w_mpjpe(gt[:5], gt)
    broken = gt.copy()
    broken[3, 4, 1] = np.nan
    with pytest.raises(InputError, match="finite"):
        M.wa_mpjpe(broken, gt)
