"""scripts/stage_study.py: the metrics at the init and after each stage, one JSON line per sequence."""

import json

import numpy as np
import pytest

from coin_warp.validate import InputError


def test_it_writes_the_metrics_after_every_stage(load_script, tmp_path, tiny_prior_dir, capsys):
    out = tmp_path / "rows.jsonl"
    args = ["--cases", "3:walk:static", "--frames", "40", "--points", "300", "--steps", "1", "--prior",
            str(tiny_prior_dir), "--set", "sds.ddim_steps=2", "--set", "init.steps=2", "--scale-error", "-0.25",
            "--out", str(out)]  # fmt: skip
    assert load_script("stage_study").main(args) == 0
    (row,) = [json.loads(line) for line in out.read_text().splitlines()]
    assert row["seed"] == 3 and row["set"] == ["sds.ddim_steps=2", "init.steps=2"] and row["scale_error"] == -0.25
    assert row["method"] == "coin"
    stages = [k for k in row if k.startswith("stage")]
    assert len(stages) == 3
    for key in ["init", *stages]:
        assert set(row[key]) == {
            "pa_mpjpe_mm", "w_mpjpe_mm", "wa_mpjpe_mm", "roe_deg", "accel_mm_per_frame2", "start_turn_deg",
            "start_tilt_deg",
            "heading_f01_deg", "heading_median_deg", "lean_f01_deg", "lean_median_deg", "spine_f01_deg",
            "spine_median_deg", "camera_ate_s_mm", "camera_ate_mm", "scale_error_percent",
        } and row[key]["pa_mpjpe_mm"] > 0  # fmt: skip
    assert set(row["detector"]) == {"spine_f01_deg", "spine_median_deg"} and row["detector"]["spine_median_deg"] > 0
    assert '"seed": 3' in capsys.readouterr().out
    with pytest.raises(InputError, match="SEED:MOTION:CAMERA"):
        load_script("stage_study").cases("3:walk")
    with pytest.raises(InputError, match="--scale-error: expected a fraction > -1"):  # before any model loads
        load_script("stage_study").main(["--scale-error", "-1", "--out", str(tmp_path / "none.jsonl")])
    with pytest.raises(InputError, match="vanilla"):  # an unknown method, named with the known ones
        load_script("stage_study").main(["--method", "vanila-sds", "--out", str(tmp_path / "none.jsonl")])


def _yaw(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    return np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])


def test_first_frames_sees_a_start_turned_against_the_rest(load_script):
    first_frames = load_script("stage_study").first_frames
    rng = np.random.default_rng(0)
    body = rng.normal(scale=0.3, size=(24, 3))
    body[0], body[1], body[2], body[3] = [0, 0.9, 0], [0.1, 0.85, 0], [-0.1, 0.85, 0], [0, 1.0, 0.02]
    path = np.stack([np.zeros(60), np.zeros(60), np.linspace(0.0, 3.0, 60)], -1)
    truth = body[None] + path[:, None]
    # the whole motion turned and shifted: a gauge, no error at the start
    gauge = first_frames(truth @ _yaw(30.0).T + [1.0, 0.0, 2.0], truth)
    assert gauge["start_turn_deg"] < 1e-3 and gauge["heading_f01_deg"] < 1e-3 and gauge["heading_median_deg"] < 1e-3
    # frames 0 and 1 turned by 10 degrees about their pelvis: W-MPJPE's alignment turns with them
    pred = truth.copy()
    pred[:2] = (truth[:2] - truth[:2, :1]) @ _yaw(10.0).T + truth[:2, :1]
    start = first_frames(pred, truth)
    assert start["start_turn_deg"] == pytest.approx(10.0, abs=0.5)
    assert start["heading_f01_deg"] == pytest.approx(10.0, abs=0.5) and start["heading_median_deg"] < 0.5
    assert start["start_tilt_deg"] < 0.5 and start["lean_f01_deg"] < 0.5  # a turn about the vertical tips nothing
    # frames 0 and 1 leaning 8 degrees forward: the alignment tips the whole trajectory
    pitch = np.radians(8.0)
    lean = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(pitch), -np.sin(pitch)], [0.0, np.sin(pitch), np.cos(pitch)]])
    pred = truth.copy()
    pred[:2] = (truth[:2] - truth[:2, :1]) @ lean.T + truth[:2, :1]
    tipped = first_frames(pred, truth)
    assert tipped["start_tilt_deg"] == pytest.approx(8.0, abs=0.8)
    assert tipped["lean_f01_deg"] == pytest.approx(8.0, abs=0.8)
    assert tipped["lean_median_deg"] < 0.5 and tipped["heading_f01_deg"] < 1.0
    assert tipped["spine_f01_deg"] == pytest.approx(8.0, abs=0.8) and tipped["spine_median_deg"] < 0.5


def test_a_tempo_plays_the_same_motion_faster(load_script, body):
    from coin_warp.data.synth.world import SequenceSpec, synthesize

    script = load_script("stage_study")
    spec = SequenceSpec(seed=5, motion="walk", camera="static", num_frames=60, num_points=0)
    _, truth = synthesize(spec, body=body)
    same = script.tempo_motion("walk", spec, 1.0, body)
    _, again = synthesize(spec, body=body, motion=same)
    np.testing.assert_array_equal(again.joints, truth.joints)  # tempo 1 is synthesize's own motion
    fast = script.tempo_motion("walk", spec, 1.5, body)
    speed = lambda joints: np.linalg.norm(np.diff(joints[:, 0, [0, 2]], axis=0), axis=1).mean()  # noqa: E731
    assert fast.fps == spec.fps and speed(fast.joints) == pytest.approx(1.5 * speed(truth.joints), rel=0.15)
    with pytest.raises(InputError, match="tempo"):
        script.tempo_motion("walk", spec, 0.0, body)
