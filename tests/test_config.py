"""One config system: dataclass trees to plain data and back, files, overrides, clear errors."""

import json

import pytest

from coin_warp.config import apply_overrides, from_data, load_config, read_file, to_data, write_resolved
from coin_warp.fit.config import FitConfig, Stage
from coin_warp.fit.methods import METHODS, method_config, parse_methods
from coin_warp.validate import InputError


def test_a_fit_config_survives_a_round_trip_through_json(tmp_path):
    config = FitConfig.paper(steps=(3, 4, 5), weights={"hsr": 2.0}, seed=7)
    path = tmp_path / "config.json"
    write_resolved(config, path, provenance={"observations": {"sha256": "abc"}})
    again = load_config(FitConfig, path)
    assert again == config and isinstance(again.stages[0], Stage) and again.stages[0].groups == ("gauge", "shape")
    assert json.loads(path.read_text())["provenance"]["observations"]["sha256"] == "abc"


def test_overrides_reach_any_setting_and_parse_their_values(tmp_path):
    config = load_config(FitConfig, None, ["stages.0.steps=10", "stages.2.terms.hsr=0", "sds.ddim_steps=4", "seed=3",
                                           "hsr.init_scale=false", "stages.1.lr=5e-3"])  # fmt: skip
    assert config.stages[0].steps == 10 and config.stages[2].terms["hsr"] == 0.0 and config.sds.ddim_steps == 4
    assert config.seed == 3 and config.hsr.init_scale is False and config.stages[1].lr == 0.005
    assert "hsr" not in config.stages[2].active_terms()  # a weight of 0 drops the term
    yaml_file = tmp_path / "fit.yaml"
    yaml_file.write_text("seed: 11\nparametrization: world\n")
    assert load_config(FitConfig, yaml_file).parametrization == "world"


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["stages.5.steps=1"], "stages.5 expected an index below 3"),
        (["nothing.here=1"], "no setting nothing"),
        (["nothing=1"], r"config: unknown keys \['nothing'\]"),
        (["sds.ddim_steps=ten"], "config.sds.ddim_steps: expected an integer, got 'ten'"),
        (["seed"], "expected KEY=VALUE"),
        (["seed.x=1"], "seed is a value"),
    ],
)
def test_bad_overrides_name_the_setting(overrides, match):
    with pytest.raises(InputError, match=match):
        from_data(FitConfig, apply_overrides(to_data(FitConfig()), overrides), "config")


def test_a_negative_floor_window_is_refused():
    config = from_data(FitConfig, apply_overrides(to_data(FitConfig()), ["init.ground_seconds=-1"]), "config")
    with pytest.raises(InputError, match=r"init.ground_seconds: expected >= 0 \(0: every frame\), got -1"):
        config.check()


def test_an_unknown_anchor_mode_is_refused():
    config = from_data(FitConfig, apply_overrides(to_data(FitConfig()), ["init.anchor_root=sometimes"]), "config")
    with pytest.raises(InputError, match=r"init.anchor_root: expected one of \('held', 'always', 'never'\)"):
        config.check()


@pytest.mark.parametrize("bad", ["-0.5", "1.5", "nan"])
def test_a_heading_gradient_outside_a_share_is_refused(bad):
    config = from_data(FitConfig, apply_overrides(to_data(FitConfig()), [f"sds.heading_gradient={bad}"]), "config")
    with pytest.raises(InputError, match=r"sds.heading_gradient: expected a share in \[0, 1\]"):
        config.check()


@pytest.mark.parametrize("name", ["anchor_lateral_seconds", "anchor_depth_seconds"])
@pytest.mark.parametrize("bad", ["-0.1", "nan"])
def test_a_bad_anchor_window_is_refused(name, bad):
    config = from_data(FitConfig, apply_overrides(to_data(FitConfig()), [f"init.{name}={bad}"]), "config")
    with pytest.raises(InputError, match=rf"init.{name}: expected a finite number >= 0"):
        config.check()


def test_bad_config_files_are_named(tmp_path):
    with pytest.raises(InputError, match="no file"):
        read_file(tmp_path / "missing.yaml")
    with pytest.raises(InputError, match="is a folder"):
        read_file(tmp_path)
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(InputError, match="holds list"):
        read_file(tmp_path / "list.yaml")


def test_every_method_is_a_valid_config_and_says_its_name():
    for name in METHODS:
        config = method_config(name)
        config.check()
        assert config.method == name
    assert method_config("init").total_steps == 0
    # HybrIK + SLAM as they come: the fit's init additions are off in that row only
    assert not method_config("init").init.denoise and not method_config("init").init.depth_from_keypoints
    assert method_config("no-prior").init.depth_from_keypoints and method_config("coin").init.depth_from_keypoints
    assert not method_config("no-prior").uses("coin_sds") and method_config("coin").uses("coin_sds")
    no_hsr = method_config("coin-no-hsr")
    assert not no_hsr.uses("hsr") and not no_hsr.uses("hsr_front") and no_hsr.hsr.init_scale is False
    assert method_config("vanilla-sds").sds.variant == "vanilla"
    assert method_config("coin-no-dynamic-control").sds.dynamic_control is False
    assert parse_methods("coin, init") == ["coin", "init"]
    with pytest.raises(InputError, match="'coinn' is not a method"):
        parse_methods("coin,coinn")


def test_the_fingerprint_ignores_how_but_not_what():
    a, b = FitConfig(), FitConfig(device="cuda", checkpoint_every=5)
    assert a.fingerprint() == b.fingerprint()
    assert a.fingerprint() != FitConfig(seed=1).fingerprint()


def test_the_motion_stages_weigh_l2d_more_unless_a_weight_is_given():
    from coin_warp.fit.config import DEFAULT_WEIGHTS, MOTION_STAGE_WEIGHTS

    stages = FitConfig().stages
    assert stages[0].terms["2d"] == DEFAULT_WEIGHTS["2d"]
    assert [s.terms["2d"] for s in stages[1:]] == [MOTION_STAGE_WEIGHTS["2d"]] * 2
    assert MOTION_STAGE_WEIGHTS["2d"] > DEFAULT_WEIGHTS["2d"]
    assert "smooth_local" not in stages[0].terms  # it moves only the motion, which stage 1 does not
    assert [s.terms["smooth_local"] for s in stages[1:]] == [MOTION_STAGE_WEIGHTS["smooth_local"]] * 2
    assert stages[0].terms["3d"] == DEFAULT_WEIGHTS["3d"]  # stage 1 keeps the paper's weights
    assert [s.terms["3d"] for s in stages[1:]] == [MOTION_STAGE_WEIGHTS["3d"]] * 2
    assert MOTION_STAGE_WEIGHTS["3d"] < DEFAULT_WEIGHTS["3d"]
    assert all(s.terms["beta"] == DEFAULT_WEIGHTS["beta"] for s in stages)  # only the named terms differ
    given = FitConfig.paper(weights={"2d": 5e-3}).stages
    assert [s.terms["2d"] for s in given] == [5e-3] * 3
    # an override reaches the one stage it names
    config = from_data(FitConfig, apply_overrides(to_data(FitConfig()), ["stages.2.terms.2d=0.001"]), "config")
    assert [s.terms["2d"] for s in config.stages] == [1e-3, 1e-2, 1e-3]
    # guided sampling's guidance scale goes with the first stage's weights
    assert method_config("guided-sampling").stages[-1].terms["2d"] == DEFAULT_WEIGHTS["2d"]
    assert "smooth_local" not in method_config("guided-sampling").stages[-1].terms
    assert method_config("noise-optimization").stages[1].terms["2d"] == MOTION_STAGE_WEIGHTS["2d"]
