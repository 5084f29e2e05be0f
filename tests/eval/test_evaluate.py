"""evaluate(): every metric from a result and a ground truth, as objects, dicts or npz files."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from eval_cases import camera_path, similarity, walking_body

from coin_warp.eval import METRIC_LABELS, evaluate
from coin_warp.validate import InputError


def truth_arrays(T=120):
    joints = walking_body(T=T)
    contacts = np.zeros((T, 4))
    contacts[::3, :2] = 1.0
    contacts[1::3, :2] = 1.0  # the left foot labelled planted in pairs of frames
    return {"joints": joints, "cam_to_world": camera_path(T=T), "slam_scale": np.asarray(1.7), "contacts": contacts}


def test_the_truth_itself_scores_zero_and_every_key_is_there():
    truth = truth_arrays()
    result = SimpleNamespace(joints=truth["joints"], cam_to_world=truth["cam_to_world"], scale=1.7)  # FitResult-like
    metrics = evaluate(result, truth)
    assert list(metrics) == list(METRIC_LABELS)
    for key, value in metrics.items():
        if key != "foot_skating_mm_per_frame":
            assert abs(value) < 1e-6, key
    assert metrics["foot_skating_mm_per_frame"] > 0  # the constructed walk slides its labelled feet


def test_a_gauge_changed_estimate_with_a_wrong_scale(tmp_path):
    truth = truth_arrays()
    np.savez(tmp_path / "ground_truth.npz", **truth)
    joints = similarity(truth["joints"], 1.0, [0.0, 1.1, 0.0], [3.0, 0.0, -2.0])  # another heading and origin
    cams = truth["cam_to_world"].copy()
    cams[:, :3, 3] = similarity(cams[:, :3, 3], 0.8, [0.0, 1.1, 0.0], [3.0, 0.0, -2.0])  # and 20 % too small
    cams[:, :3, :3] = similarity(np.swapaxes(cams[:, :3, :3], -1, -2), 1.0, [0.0, 1.1, 0.0], [0.0] * 3).swapaxes(-1, -2)
    with np.load(tmp_path / "ground_truth.npz") as npz:
        metrics = evaluate({"joints": joints, "cam_to_world": cams, "scale": 1.36}, npz)
    assert metrics["scale_error_percent"] == pytest.approx(20.0)
    assert metrics["w_mpjpe_mm"] < 1e-6 and metrics["roe_deg"] < 1e-6 and metrics["camera_ate_mm"] < 1e-6
    assert metrics["camera_ate_s_mm"] > 10.0  # the size error stays in ATE-S
    assert all(isinstance(v, float) and not math.isnan(v) for v in metrics.values())


def test_evaluate_names_a_missing_or_mismatched_array():
    truth = truth_arrays()
    with pytest.raises(InputError, match="cam_to_world: expected it among the arrays"):
        evaluate({"joints": truth["joints"], "scale": 1.0}, truth)
    with pytest.raises(InputError, match="joints"):
        evaluate({"joints": truth["joints"][:50], "cam_to_world": truth["cam_to_world"], "scale": 1.0}, truth)
