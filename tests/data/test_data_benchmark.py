"""The benchmark sets: coverage of the full set, the tiny set written with its manifest."""

from __future__ import annotations

import collections
import os

from coin_warp.data.observations import Observations
from coin_warp.data.synth.benchmark import benchmark_specs, read_manifest, write_benchmark
from coin_warp.data.synth.cameras import CAMERA_KINDS
from coin_warp.data.synth.motions import MOTION_KINDS


def test_full_set_covers_motions_and_cameras():
    specs = benchmark_specs("full")
    assert len(specs) == 24 and len({n for n, _ in specs}) == 24
    assert all(300 <= s.num_frames <= 900 for _, s in specs)
    motions = collections.Counter(s.motion for _, s in specs)
    cameras = collections.Counter(s.camera for _, s in specs)
    assert set(motions) == set(MOTION_KINDS) and set(motions.values()) == {3}
    assert set(cameras) == set(CAMERA_KINDS) and min(cameras.values()) >= 3
    assert len({(s.motion, s.camera) for _, s in specs}) == 24  # no pair twice
    assert len({s.seed for _, s in specs}) == 24


def test_tiny_set_with_manifest(tmp_path, joint_body):
    path = write_benchmark(tmp_path, "tiny", body=joint_body, pictures=False)
    manifest = read_manifest(path)
    assert manifest["benchmark"] == "tiny" and len(manifest["sequences"]) == len(MOTION_KINDS)
    for entry in manifest["sequences"]:
        obs = Observations.load(os.path.join(tmp_path, entry["files"]["observations"]))
        assert obs.num_frames == 60 and obs.scene_points.shape == (2000, 3)


def test_dev_set_is_disjoint_from_the_reported_sets():
    dev = benchmark_specs("dev")
    assert len(dev) == 12 and all(n.startswith("dev") for n, _ in dev)
    reported = {s.seed for which in ("full", "tiny") for _, s in benchmark_specs(which)}
    assert not reported & {s.seed for _, s in dev}
    assert set(s.motion for _, s in dev) == set(MOTION_KINDS)
    assert set(s.camera for _, s in dev) == set(CAMERA_KINDS)
    assert len({(s.motion, s.camera) for _, s in dev}) == 12
