"""The floor in the SLAM scene: the plane, the scale from the feet on it, and the lifted gauge."""

from __future__ import annotations

import numpy as np
import pytest

from coin_warp.body.skeleton import CONTACT_JOINTS
from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.fit import init as fit_init
from coin_warp.fit.ground import GroundPlane, fit_ground_plane, ground_scale
from coin_warp.fit.variables import rotation_between


def _degrees(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _room(rng, normal, offset, *, floor=3000, walls=1500, boxes=600, noise=0.003):
    """A floor n . x = offset (SLAM units), two walls perpendicular to it, box tops above it, cameras."""
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    u = np.cross(normal, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    on_floor = lambda n: rng.uniform(-4, 4, (n, 1)) * u + rng.uniform(-4, 4, (n, 1)) * v  # noqa: E731
    pts = [offset * normal + on_floor(floor)]
    for side in (-4.0, 4.0):  # walls: the plane through side * u, spanned by v and the normal
        n = walls // 2
        pts.append(offset * normal + side * u + rng.uniform(-4, 4, (n, 1)) * v + rng.uniform(0, 2, (n, 1)) * normal)
    pts.append((offset + 0.4) * normal + 0.3 * on_floor(boxes))  # box tops 0.4 above the floor
    points = np.concatenate(pts) + rng.normal(0, noise, (floor + walls // 2 * 2 + boxes, 3))
    cameras = offset * normal + 0.7 * normal + 0.5 * on_floor(50)  # 0.7 units above the floor
    return points, cameras, normal


def test_the_floor_is_found_under_a_tilted_hint():
    rng = np.random.default_rng(0)
    points, cameras, normal = _room(rng, [0.1, 0.95, -0.2], offset=-0.6)
    tilt = rotation_between(normal, normal + 0.35 * np.cross(normal, [1.0, 0.0, 0.0]))  # ~19 degrees off
    hint = tilt @ normal
    assert 15 < _degrees(hint, normal) < 25
    plane = fit_ground_plane(points, cameras, hint)
    assert plane is not None
    assert _degrees(plane.normal, normal) < 0.5
    assert plane.offset == pytest.approx(-0.6, abs=0.01)
    assert 3000 * 0.95 <= plane.inliers <= 3000 * 1.05  # the floor's points, not the box tops or walls
    # the same result for the same seed (the hypotheses are drawn from it)
    again = fit_ground_plane(points, cameras, hint)
    np.testing.assert_array_equal(plane.normal, again.normal)


def test_no_floor_without_one_under_the_cameras():
    rng = np.random.default_rng(1)
    points, cameras, normal = _room(rng, [0.0, 1.0, 0.0], offset=0.0, floor=0, walls=3000, boxes=0)
    assert fit_ground_plane(points, cameras, normal) is None  # walls only: every plane is too tilted
    points, cameras, normal = _room(rng, [0.0, 1.0, 0.0], offset=0.0)
    assert fit_ground_plane(points, cameras - 2.0 * normal, normal) is None  # cameras under the floor
    assert fit_ground_plane(points[:10], cameras, normal) is None  # too few points


def test_ground_scale_recovers_s_and_outvotes_flight_frames():
    rng = np.random.default_rng(2)
    T, s = 40, 2.5  # metres per SLAM unit
    plane = GroundPlane(normal=np.array([0.0, 1.0, 0.0]), offset=0.0, inliers=100, fraction=0.5)
    c_world = np.stack([rng.uniform(-2, 2, T), rng.uniform(1.2, 1.6, T), rng.uniform(-2, 2, T)], 1)  # [m]
    yaw = rng.uniform(-np.pi, np.pi, T)
    R = np.stack([[[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]] for a in yaw])  # cam-to-world
    clearance = np.array([0.08, 0.08, 0.03, 0.03])
    feet_world = np.stack([rng.uniform(-1, 1, T), np.zeros(T), rng.uniform(3, 5, T)], 1)
    joints_world = np.zeros((T, 24, 3)) + feet_world[:, None] + [0.0, 1.0, 0.0]
    for k, j in enumerate(CONTACT_JOINTS):
        joints_world[:, j] = feet_world + [0.1 * k, clearance[k], 0.0]
    flight = np.arange(T) % 4 == 0  # a quarter of the frames in the air, 0.3 m up
    joints_world[flight] += [0.0, 0.3, 0.0]
    joints_cam = np.einsum("tji,tkj->tki", R, joints_world - c_world[:, None])
    valid = np.ones(T, bool)
    got = ground_scale(plane, joints_cam, R, c_world / s, valid, CONTACT_JOINTS, clearance)
    assert got == pytest.approx(s, rel=1e-6)  # the median lands on a grounded frame
    assert ground_scale(plane, joints_cam, R, c_world / s, np.arange(T) < 2, CONTACT_JOINTS, clearance) is None


def test_ground_scale_from_the_first_frames_only():
    # the SLAM heights of the later frames are off by a third (a drifted camera); ``frames``
    # keeps them out, and falls back to every frame where the first ones give no ratio
    T, s = 60, 2.0
    plane = GroundPlane(normal=np.array([0.0, 1.0, 0.0]), offset=0.0, inliers=100, fraction=0.5)
    R = np.tile(np.eye(3), (T, 1, 1))
    c_world = np.tile([0.0, 1.5, 0.0], (T, 1))
    clearance = np.zeros(4)
    joints_cam = np.zeros((T, 24, 3))
    joints_cam[:, list(CONTACT_JOINTS), 1] = -1.5  # the soles 1.5 m below the camera
    c_slam = c_world / s
    c_slam[20:, 1] *= 1.5
    valid = np.ones(T, bool)
    assert ground_scale(plane, joints_cam, R, c_slam, valid, CONTACT_JOINTS, clearance) == pytest.approx(s / 1.5)
    assert ground_scale(plane, joints_cam, R, c_slam, valid, CONTACT_JOINTS, clearance, 20) == pytest.approx(s)
    late = np.arange(T) >= 20
    got = ground_scale(plane, joints_cam, R, c_slam, late, CONTACT_JOINTS, clearance, 20)
    assert got == pytest.approx(s / 1.5)  # no valid frame among the first 20: all frames


def test_lift_floor_scale_on_a_long_video_uses_its_start(body):
    # 60 s under a handheld camera: SLAM's tilt drift biased the all-frames floor scale by
    # 15 % (measured); its first 10 s give it within 2 %
    obs, truth = synthesize(SequenceSpec(seed=2114, motion="turn", camera="handheld", num_frames=1800,
                                         num_points=5000), body=body)  # fmt: skip
    every = fit_init.lift(obs, body, ground_seconds=0, check_scene=False)
    start = fit_init.lift(obs, body, check_scene=False)
    assert every.scale_source == start.scale_source == "ground"
    error = lambda v: abs(float(v.scale().detach()) / truth.slam_scale - 1)  # noqa: E731
    assert error(every) > 0.1
    assert error(start) < 0.02


@pytest.fixture(scope="module")
def leaning(body):
    # A crouching person leans: the body's mean up axis is ~18 degrees off gravity here
    # (measured), and L_HSR's bound errs 7 % low.
    spec = SequenceSpec(seed=502, motion="crouch", camera="fast", num_frames=120, num_points=6000)
    return synthesize(spec, body=body)


def test_lift_takes_gravity_and_scale_from_the_floor(leaning, body):
    obs, truth = leaning
    true_up = truth.slam_rotation.T @ [0.0, 1.0, 0.0]  # world up in SLAM axes
    floor = fit_init.lift(obs, body)
    assert floor.scale_source == "ground"
    up = floor.R0().detach().double().numpy().T @ [0.0, 1.0, 0.0]
    assert _degrees(up, true_up) < 0.5
    assert abs(float(floor.scale().detach()) / truth.slam_scale - 1) < 0.1
    body_up = fit_init.lift(obs, body, use_ground=False)
    assert body_up.scale_source == "scene"
    assert _degrees(body_up.R0().detach().double().numpy().T @ [0.0, 1.0, 0.0], true_up) > 5  # what the floor fixes


def test_init_ground_is_a_config_switch():
    from coin_warp.config import apply_overrides, from_data, to_data
    from coin_warp.fit.config import FitConfig

    config = FitConfig()
    assert config.init.ground is True
    off = from_data(FitConfig, apply_overrides(to_data(config), ["init.ground=false"]))
    assert off.init.ground is False and off.fingerprint() != config.fingerprint()
