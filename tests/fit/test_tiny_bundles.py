"""Bundles of 1, 2 and 3 frames: the shortest fit there is, and the refusal of shorter ones.

A fit needs accelerations (second differences over frames): 1- and 2-frame bundles are
refused by name before any model is loaded; 3 frames fit, in one padded prior window, with
finite results and metrics.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coin_warp.cli import main
from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.fit.config import SDSConfig
from coin_warp.fit.fitter import MIN_FRAMES, FitConfig, fit
from coin_warp.validate import InputError

ONE_STEP = FitConfig.paper(steps=(1, 1, 1), sds=SDSConfig(ddim_steps=2), checkpoint_every=0)


@pytest.fixture(scope="module")
def prior(tiny_prior_dir):
    from coin_warp.prior import load_prior

    return load_prior(tiny_prior_dir, device="cpu")  # 32-frame windows


def _first_frames(obs, T: int):
    """The bundle ``obs`` cut to its first T frames (scene visibility included)."""
    from coin_warp.data.observations import SCHEMA, Observations

    values = {}
    for name in SCHEMA:
        value = getattr(obs, name)
        if value is None:
            continue
        shape = SCHEMA[name][0]
        values[name] = value[:T] if shape and shape[0] == "T" else value
    if obs.has_scene:
        indptr = obs.scene_visibility_indptr[: T + 1]
        values["scene_visibility_indptr"] = indptr
        values["scene_visibility_indices"] = obs.scene_visibility_indices[: indptr[-1]]
    return Observations.from_dict(values)


@pytest.fixture(scope="module")
def sequence(body):
    return synthesize(SequenceSpec(seed=4, num_frames=3, num_points=40), body=body)


@pytest.mark.parametrize("T", [1, 2])
def test_one_and_two_frame_bundles_are_refused_by_name(sequence, body, prior, T):
    # Before: 1 frame failed inside the body-loss kernel ("contact: expected shape (1, 4), got
    # (0, 4)"), 2 frames there too ("joints_world: ... at least 3 frames per window").
    assert T < MIN_FRAMES
    obs = _first_frames(sequence[0], T)
    with pytest.raises(InputError, match=rf"^observations: expected at least 3 frames to fit .*got {T}$"):
        fit(obs, ONE_STEP, prior=prior, body=body, progress=False)


def test_the_command_refuses_a_two_frame_bundle_in_one_line(sequence, tmp_path, capsys):
    path = tmp_path / "two.npz"
    _first_frames(sequence[0], 2).save(path)
    out = tmp_path / "run"
    assert main(["fit", str(path), "--out", str(out), "--steps", "1", "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "observations: expected at least 3 frames to fit" in err, err
    assert not (out / "result.npz").exists()


def test_three_frames_fit_finite_with_finite_metrics(sequence, body, prior):
    from coin_warp.eval import evaluate

    obs, truth = sequence
    result = fit(obs, ONE_STEP, prior=prior, body=body, progress=False)
    assert result.joints.shape == (3, 24, 3) and np.isfinite(result.joints).all()
    assert np.isfinite(result.cam_to_world).all() and np.isfinite(result.scale) and result.scale > 0
    assert all(math.isfinite(entry["total"]) for stage in result.history.values() for entry in stage)
    for values in (evaluate(result, truth), evaluate(result.init, truth)):
        # RTE of a root that never moves and foot skating without contact may be NaN (documented)
        undefined = {"rte_percent", "foot_skating_mm_per_frame"}
        assert all(math.isfinite(v) for k, v in values.items() if k not in undefined), values


def test_three_frames_with_one_valid_frame_fit(sequence, body, prior):
    from coin_warp.data.observations import Observations

    obs = sequence[0]
    values = {name: getattr(obs, name) for name in vars(obs) if getattr(obs, name) is not None}
    values["valid"] = np.array([False, True, False])
    result = fit(Observations.from_dict(values), ONE_STEP, prior=prior, body=body, progress=False)
    assert np.isfinite(result.joints).all() and np.isfinite(result.cam_to_world).all() and result.scale > 0


def test_a_synthetic_sequence_of_fewer_than_two_frames_is_refused_by_name(body):
    with pytest.raises(InputError, match="^num_frames: expected at least 2 frames, got 1$"):
        synthesize(SequenceSpec(seed=0, num_frames=1, num_points=0), body=body)
    with pytest.raises(InputError, match="^num_points: expected >= 0"):
        synthesize(SequenceSpec(seed=0, num_frames=4, num_points=-1), body=body)
