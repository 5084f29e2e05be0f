"""Camera ATE and ATE-S against an independent implementation: evo's APE after its Umeyama alignment."""

import copy

import numpy as np
import pytest
from eval_cases import camera_path, similarity

from coin_warp.eval.metrics import camera_ate, camera_ate_s

evo_trajectory = pytest.importorskip("evo.core.trajectory", reason="evo (the test extra) is not installed")
evo_metrics = pytest.importorskip("evo.core.metrics")


def evo_ate_mm(est: np.ndarray, ref: np.ndarray, *, correct_scale: bool) -> float:
    """Evo's translation APE RMSE [mm] of (T, 4, 4) poses after its SE(3)/Sim(3) alignment."""
    stamps = np.arange(len(ref), dtype=np.float64)
    ref_traj = evo_trajectory.PoseTrajectory3D(poses_se3=list(ref), timestamps=stamps)
    est_traj = evo_trajectory.PoseTrajectory3D(poses_se3=list(est), timestamps=stamps)
    est_traj = copy.deepcopy(est_traj)
    est_traj.align(ref_traj, correct_scale=correct_scale)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref_traj, est_traj))
    return 1000.0 * ape.get_statistic(evo_metrics.StatisticsType.rmse)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_camera_ate_and_ate_s_match_evo(seed):
    rng = np.random.default_rng(seed)
    gt = camera_path(T=60, seed=seed)
    est = gt.copy()
    # a SLAM-like estimate: another frame and scale, plus drift and noise in the centres
    drift = np.cumsum(rng.normal(scale=0.01, size=(60, 3)), axis=0)
    est[:, :3, 3] = similarity(gt[:, :3, 3] + drift, rng.uniform(0.3, 3.0), rng.normal(size=3), rng.normal(size=3))
    ours, theirs = camera_ate(est, gt), evo_ate_mm(est, gt, correct_scale=True)
    assert ours > 1.0 and ours == pytest.approx(theirs, rel=1e-6)
    ours, theirs = camera_ate_s(est, gt), evo_ate_mm(est, gt, correct_scale=False)
    assert ours > camera_ate(est, gt) and ours == pytest.approx(theirs, rel=1e-6)
