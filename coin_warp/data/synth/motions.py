"""Procedural SMPL motions with planted feet and ground-truth foot contacts.

Each motion kind is a recipe of joint-angle curves (``_plan_*``): periodic gait curves for
the locomotion kinds (hips, knees, ankles, spine, arm swing, pelvis rotation), keyframes for
jumps and crouches, one fixed pose for gliding. Speed, stride, cadence, posture, arm carriage
and body shape vary per clip. The body's root translation is then *solved*, not drawn
(``_solve_root``): forward kinematics gives the joints for each frame, and the root moves so
that the foot joint on the ground does not move, with the lowest foot at y = 0 -- so feet
stay planted by construction, turning included. Flight phases (running, jumping) follow a
ballistic arc between take-off and landing. Contact labels are read off the result: a foot
joint is in contact where it is on the ground and not moving.

Frames: world Y-up, ground y = 0, the body faces +z at yaw 0 (SMPL's rest pose), 30 fps.
Angles below are in radians; "flex" angles are anatomical (positive = forward for hips,
bent for knees, toes down for feet) and converted to SMPL's axis signs in ``_Pose``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm.auto import tqdm

from coin_warp.body import skeleton
from coin_warp.data.synth import curves
from coin_warp.geometry.rotations import matrix_to_axis_angle
from coin_warp.validate import InputError

MOTION_KINDS = ("walk", "run", "turn", "stop_and_go", "side_step", "jump", "crouch", "glide")

GRAVITY = 9.81  # [m/s^2]
CONTACT_HEIGHT = 0.03  # [m] a foot joint above its resting height by more than this is off the ground
CONTACT_SPEED = 0.006  # [m/frame] a foot joint moving faster than this is not planted (0.18 m/s at 30 fps)
_ANCHOR_SWITCH = 0.003  # [m] a foot joint must be this much lower than the current anchor to take over
_PAD_SECONDS = 1.0  # recipes run this much past the clip, so flight arcs at its end have a landing

# joint indices (SMPL order)
_PELVIS, _SPINE, _NECK, _HEAD = 0, (3, 6, 9), 12, 15
_HIP, _KNEE, _ANKLE, _TOE = (1, 2), (4, 5), (7, 8), (10, 11)  # (left, right)
_COLLAR, _SHOULDER, _ELBOW = (13, 14), (16, 17), (18, 19)
_FOOT_OF_CONTACT = [0, 1, 0, 1]  # foot (0 left, 1 right) of each of skeleton.CONTACT_JOINTS
_SIDE = (1.0, -1.0)  # left limbs sit at +x, right at -x: mirrored signs for z and y rotations


@dataclass
class MotionClip:
    """One SMPL motion in the world frame (Y-up, ground y = 0), float32 arrays.

    global_orient: (T, 3) root axis-angle [rad]        body_pose: (T, 23, 3) axis-angle [rad]
    transl: (T, 3) SMPL translation [m] (added to the posed joints and vertices)
    betas: (10,) shape coefficients                    contacts: (T, 4) in {0, 1} for
        skeleton.CONTACT_JOINTS (left/right ankle, left/right toe): on the ground and still
    fps: frames per second                             kind: the recipe's name (MOTION_KINDS)
    joints: (T, 24, 3) world joint positions [m] from the body the clip was made with
    sole_heights: (4,) heights of the contact joints above the ground when standing [m]
    """

    global_orient: np.ndarray
    body_pose: np.ndarray
    transl: np.ndarray
    betas: np.ndarray
    contacts: np.ndarray
    fps: float = 30.0
    kind: str = ""
    joints: np.ndarray | None = field(default=None, repr=False)
    sole_heights: np.ndarray | None = field(default=None, repr=False)

    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return int(self.global_orient.shape[0])


# ---------------------------------------------------------------------------- poses
class _Pose:
    """Per-frame joint angles, (T, 24, 3) as (x, y, z) rotations of each joint [rad].

    Joint rotations compose as R_y(y) R_z(z) R_x(x) (flex, then abduct, then twist), except
    the root and the shoulders: R_y(y) R_x(x) R_z(z) (root: roll, lean, then heading; shoulder:
    lower the T-pose arm, then swing it).
    """

    _XZ_FIRST = (_PELVIS,) + _SHOULDER

    def __init__(self, num_frames: int) -> None:
        self.angles = np.zeros((num_frames, skeleton.NUM_JOINTS, 3))

    def add(self, joint: int, *, x=0.0, y=0.0, z=0.0) -> None:
        self.angles[:, joint, 0] += x
        self.angles[:, joint, 1] += y
        self.angles[:, joint, 2] += z

    def leg(self, side: int, hip_flex, knee_flex, foot_pitch, lean, *, abd=0.0, toe_out=0.0, foot_roll=0.0) -> None:
        """Set one leg from anatomical angles; the ankle keeps the foot at ``foot_pitch`` in the world.

        The sagittal angles add up along the chain (pelvis lean, hip, knee, ankle), so the
        ankle angle that gives a world foot pitch (toes down positive) is solved for here;
        likewise the ankle's roll cancels the hip's abduction and ``foot_roll``.
        """
        s = _SIDE[side]
        self.add(_HIP[side], x=-hip_flex, z=s * abd)
        self.add(_KNEE[side], x=knee_flex)
        # toe-out turns the foot, not the leg: the knee keeps bending in the sagittal plane, so a
        # squat does not slide the feet sideways
        self.add(_ANKLE[side], x=foot_pitch - lean + hip_flex - knee_flex, z=-s * abd - foot_roll, y=s * toe_out)

    def arm(self, side: int, lower, swing, elbow) -> None:
        """Lower the T-pose arm by ``lower``, swing it forward by ``swing``, bend the elbow forward."""
        s = _SIDE[side]
        self.add(_SHOULDER[side], z=-s * lower, x=-swing)
        self.add(_ELBOW[side], y=-s * elbow)

    def rotations(self) -> np.ndarray:
        """(T, 24, 3, 3) local rotation matrices."""
        a = self.angles
        rx, ry, rz = _rot(a[..., 0], 0), _rot(a[..., 1], 1), _rot(a[..., 2], 2)
        R = ry @ rz @ rx
        xz = list(self._XZ_FIRST)
        R[:, xz] = ry[:, xz] @ rx[:, xz] @ rz[:, xz]
        return R

    def axis_angles(self) -> np.ndarray:
        """(T, 24, 3) axis-angle [rad], float64."""
        return matrix_to_axis_angle(torch.from_numpy(self.rotations())).numpy()


def _rot(angle: np.ndarray, axis: int) -> np.ndarray:
    """(...,) angles -> (..., 3, 3) rotations about coordinate axis 0 (x), 1 (y) or 2 (z)."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., j, j] = c, c
    R[..., i, j], R[..., j, i] = -s, s
    return R


@dataclass
class _Style:
    """Per-clip posture and carriage, drawn once: what makes two walks look like two people."""

    lean: float  # forward pelvis tilt [rad]
    spine_lean: float  # extra forward bend along the spine [rad]
    step_abd: float  # hip abduction: step width [rad]
    toe_out: float  # outward foot rotation [rad]
    arm_lower: float  # arm lowered from the T-pose [rad] (pi/2 = hanging straight)
    arm_swing: float  # arm swing per unit of opposite hip swing
    elbow: float  # resting elbow bend [rad]
    pelvis_yaw: float  # pelvis rotation with the stride [rad]
    pelvis_roll: float  # pelvis drop on the swing side [rad]
    thigh: float = 0.385  # hip-to-knee length of the body being animated [m]
    shank: float = 0.41  # knee-to-ankle length [m]

    @staticmethod
    def draw(rng: np.random.Generator) -> _Style:
        d = np.deg2rad
        return _Style(
            lean=d(rng.uniform(1, 8)), spine_lean=d(rng.uniform(-2, 6)), step_abd=d(rng.uniform(1.5, 5)),
            toe_out=d(rng.uniform(0, 12)), arm_lower=d(rng.uniform(70, 84)), arm_swing=rng.uniform(0.4, 1.1),
            elbow=d(rng.uniform(8, 35)), pelvis_yaw=d(rng.uniform(2, 7)), pelvis_roll=d(rng.uniform(1, 4)),
        )  # fmt: skip


def _upper_body(pose: _Pose, style: _Style, heading, lean, *, roll=0.0, swing=(0.0, 0.0), elbow=None, twist=0.0):
    """Root orientation, spine, head and arms (shared by every recipe)."""
    pose.add(_PELVIS, y=heading + twist, x=lean, z=roll)
    for j in _SPINE:
        # the spine turns back against the pelvis' twist, so the shoulders stay square
        pose.add(j, x=style.spine_lean / 3, y=-twist / 3)
    pose.add(_NECK, x=-0.5 * (lean + style.spine_lean))
    pose.add(_HEAD, x=-0.3 * (lean + style.spine_lean))
    el = style.elbow if elbow is None else elbow
    for side in (0, 1):
        pose.arm(side, style.arm_lower, swing[side], el)


# ---------------------------------------------------------------------------- recipes
@dataclass
class _Plan:
    """What a recipe hands the root solver (frames: the padded length)."""

    pose: _Pose
    flight: np.ndarray  # (T,) bool: neither foot on the ground
    support: np.ndarray | None = None  # (T, 2) bool: which feet (left, right) may bear weight; None: both
    flight_velocity: np.ndarray | None = None  # (T, 3) pelvis velocity in flight [m/frame]; None: keep take-off's
    pelvis_path: np.ndarray | None = None  # (T, 2) prescribed pelvis (x, z) [m]; None: solve from the feet


@dataclass
class _Gait:
    """Parameters of a periodic gait (one cycle = two steps)."""

    duty: float  # stance fraction of the cycle
    hip_strike: float  # hip flexion at foot strike [rad]
    hip_toe_off: float  # hip flexion at toe-off [rad] (negative: extended)
    hip_swing: float  # extra hip flexion late in swing [rad]
    hip_swing_at: float  # where in swing it peaks [fraction of the swing]
    knee_swing_at: float  # where in swing the knee bends most [fraction of the swing]
    knee_swing_width: float  # width of that bend [cycles]
    knee_base: float  # knee bend kept all cycle [rad]
    knee_load: float  # knee bend absorbing the landing [rad]
    knee_swing: float  # peak knee bend in swing [rad]
    foot_strike: float  # foot pitch at strike [rad] (negative: toes up, heel first)
    foot_push: float  # foot pitch at toe-off [rad] (toes down)
    heel_off: float  # phase at which the heel rises [cycles]
    lean: float  # extra forward lean [rad]
    elbow: float | None  # elbow bend [rad]; None: the style's
    arm_gain: float  # multiplies the style's arm swing


def _walk_gait(rng) -> _Gait:
    d = np.deg2rad
    stride = rng.uniform(0.8, 1.25)
    return _Gait(
        duty=rng.uniform(0.56, 0.62), hip_strike=d(25) * stride, hip_toe_off=-d(17) * stride, hip_swing=d(8),
        hip_swing_at=0.6, knee_swing_at=0.33, knee_swing_width=0.1,
        knee_base=d(rng.uniform(2, 6)), knee_load=d(rng.uniform(3, 7)), knee_swing=d(rng.uniform(45, 58)),
        foot_strike=-d(rng.uniform(4, 10)), foot_push=d(rng.uniform(10, 18)), heel_off=rng.uniform(0.38, 0.46),
        lean=0.0, elbow=None, arm_gain=1.0,
    )  # fmt: skip


def _run_gait(rng) -> _Gait:
    d = np.deg2rad
    stride = rng.uniform(0.85, 1.15)
    return _Gait(
        duty=rng.uniform(0.34, 0.42), hip_strike=d(24) * stride, hip_toe_off=-d(20) * stride, hip_swing=d(16),
        hip_swing_at=0.65, knee_swing_at=0.52, knee_swing_width=0.14,
        knee_base=d(rng.uniform(6, 12)), knee_load=d(rng.uniform(10, 18)), knee_swing=d(rng.uniform(80, 105)),
        foot_strike=-d(rng.uniform(0, 6)), foot_push=d(rng.uniform(25, 35)), heel_off=rng.uniform(0.15, 0.22),
        lean=d(rng.uniform(5, 12)), elbow=d(rng.uniform(75, 100)), arm_gain=rng.uniform(1.2, 1.8),
    )  # fmt: skip


def _gait_plan(T, fps, rng, style, gait, cadence, heading, envelope) -> _Plan:
    """Periodic locomotion: ``cadence`` (T,) [cycles/s], ``heading`` (T,) yaw [rad], ``envelope`` (T,) stride scale."""
    pose = _Pose(T)
    phase0 = rng.uniform(0.0, min(gait.duty, 0.5))  # start with the left foot in stance, never in flight
    phase = phase0 + np.concatenate([[0.0], np.cumsum(cadence[1:] / fps)])
    e = envelope
    lean = style.lean + gait.lean * e
    d = gait.duty
    leg = style.thigh + style.shank
    # the stance ankle sweeps from reach_strike to reach_toe_off [m] ahead of the hip at a constant
    # rate, so the body rolls over the planted foot at a steady speed whatever the knee does
    reach_strike, reach_toe_off = leg * np.sin(gait.hip_strike) * e, leg * np.sin(gait.hip_toe_off) * e

    def knee_at(ph):
        return gait.knee_base + e * (
            gait.knee_load * curves.bump(ph, 0.4 * d, 0.12 * d)
            + gait.knee_swing * curves.bump(ph, d + gait.knee_swing_at * (1 - d), gait.knee_swing_width)
        )

    def stance_hip(p):  # p: (T,) phase within stance, [0, d]
        reach = reach_strike + (reach_toe_off - reach_strike) * p / d
        return _hip_for_reach(knee_at(p), reach, lean, style.thigh, style.shank)

    eps = 1e-3
    leave, arrive = stance_hip(np.full_like(phase, d)), stance_hip(np.zeros_like(phase))
    leave_slope = (leave - stance_hip(np.full_like(phase, d - eps))) / eps
    arrive_slope = (stance_hip(np.full_like(phase, eps)) - arrive) / eps
    hips = []
    for side in (0, 1):
        ph = phase + 0.5 * side
        p = np.mod(ph, 1.0)
        hip = np.where(
            p < d, stance_hip(np.minimum(p, d)), curves.swing_return(ph, d, leave, leave_slope, arrive, arrive_slope)
        )
        # a hip flexion overshoot late in swing lifts the foot past the standing leg (clearance)
        hip = hip + e * gait.hip_swing * curves.bump(ph, d + gait.hip_swing_at * (1 - d), 0.07)
        knee = knee_at(ph)
        foot = e * curves.periodic_keys(
            ph,
            [0.0, 0.07, gait.heel_off, d, d + 0.3 * (1 - d), 1.0],
            [gait.foot_strike, 0.0, 0.0, gait.foot_push, 0.0, gait.foot_strike],
        )
        pose.leg(side, hip, knee, foot, lean, abd=style.step_abd, toe_out=style.toe_out)
        hips.append(hip)
    mid = 0.5 * (gait.hip_strike + gait.hip_toe_off) * e
    span = max(gait.hip_strike - gait.hip_toe_off, 1e-6)
    twist = -style.pelvis_yaw * (hips[0] - hips[1]) / span
    roll = style.pelvis_roll * e * np.sin(2 * np.pi * phase)
    swing = tuple(style.arm_swing * gait.arm_gain * (hips[1 - side] - mid) for side in (0, 1))  # opposite leg
    _upper_body(pose, style, heading, lean, roll=roll, swing=swing, elbow=gait.elbow, twist=twist)
    return _Plan(pose=pose, flight=_in_swing(phase, d, 0.0).all(1), support=~_in_swing(phase, d, 0.03))


def _hip_for_reach(knee, reach, lean, thigh, shank):
    """Hip flexion [rad] that puts the ankle ``reach`` [m] ahead of the hip for this knee bend and pelvis lean.

    The ankle's forward offset is thigh sin(a) + shank sin(a - knee) with a the thigh's world
    angle (hip flexion minus lean) = R sin(a - delta), solved for a.
    """
    c = thigh + shank * np.cos(knee)
    s = shank * np.sin(knee)
    radius = np.hypot(c, s)
    return lean + np.arctan2(s, c) + np.arcsin(np.clip(reach / radius, -0.99, 0.99))


def _in_swing(phase: np.ndarray, duty: float, margin: float) -> np.ndarray:
    """(T, 2) bool: each foot (left, then right half a cycle later) in swing, ``margin`` cycles short at each end."""
    p = np.mod(np.stack([phase, phase + 0.5], 1), 1.0)
    return (p >= duty + margin) & (p < 1.0 - margin)


def _plan_walk(T, fps, rng, style, *, kind="walk") -> _Plan:
    run = kind == "run"
    gait = _run_gait(rng) if run else _walk_gait(rng)
    c0 = rng.uniform(1.3, 1.6) if run else rng.uniform(0.8, 1.05)
    cadence = c0 * (1 + 0.06 * curves.slow_noise(rng, T, fps, 4.0))
    envelope = 1 + 0.08 * curves.slow_noise(rng, T, fps, 5.0)
    t = np.arange(T) / fps
    yaw_rate = rng.uniform(0.05, 0.2) * curves.slow_noise(rng, T, fps, 6.0)  # [rad/s] a gently curving path
    if kind == "turn":
        yaw_rate = yaw_rate + _turn_rates(t, rng)
    if kind == "stop_and_go":
        envelope = envelope * _stop_envelope(t, rng)
        cadence = cadence * (0.75 + 0.25 * envelope)
    heading = rng.uniform(-np.pi, np.pi) + np.concatenate([[0.0], np.cumsum(yaw_rate[1:] / fps)])
    return _gait_plan(T, fps, rng, style, gait, cadence, heading, envelope)


def _turn_rates(t: np.ndarray, rng) -> np.ndarray:
    """(T,) yaw rate [rad/s] of turns of 45-180 degrees over 0.8-2 s, with straight walking between."""
    rate = np.zeros_like(t)
    start = rng.uniform(0.3, 1.2)
    while start < t[-1]:
        duration = rng.uniform(0.8, 2.0)
        angle = rng.choice([-1, 1]) * np.deg2rad(rng.uniform(45, 180))
        rate += angle / duration * curves.raised_cosine_pulse(t, start, duration)
        start += duration + rng.uniform(0.8, 2.5)
    return rate


def _stop_envelope(t: np.ndarray, rng) -> np.ndarray:
    """(T,) stride scale: walking (1) and standing still (0), alternating, with smooth ramps."""
    switches, values = [0.0], [1.0 if rng.random() < 0.7 else 0.0]
    now = 0.0
    while now < t[-1]:
        now += rng.uniform(1.5, 3.5) if values[-1] else rng.uniform(0.8, 2.0)
        switches.append(now)
        values.append(1.0 - values[-1])
    return curves.smooth_envelope(t, switches, values, ramp=rng.uniform(0.7, 1.1))


def _plan_side_step(T, fps, rng, style) -> _Plan:
    """Sideways stepping: the leading leg steps out, the trailing leg closes in (legs never cross)."""
    d = np.deg2rad
    pose = _Pose(T)
    duty = rng.uniform(0.55, 0.62)
    cadence = rng.uniform(0.7, 1.0) * (1 + 0.06 * curves.slow_noise(rng, T, fps, 4.0))
    phase = rng.uniform(0, 0.5) + np.concatenate([[0.0], np.cumsum(cadence[1:] / fps)])
    reach = d(rng.uniform(10, 18))  # hip abduction swept in one stance
    lead = int(rng.integers(2))  # 0: moving toward the left (+x of the body), 1: toward the right
    s_lead = _SIDE[lead]
    heading = rng.uniform(-np.pi, np.pi) + np.cumsum(0.05 * curves.slow_noise(rng, T, fps, 6.0)) / fps
    lean = style.lean
    for side in (0, 1):
        ph = phase + (0.0 if side == lead else 0.5)
        # in the lead leg's own outward sign: the lead leg sweeps out->under, the trail leg under->in
        start, end = (reach, 0.0) if side == lead else (0.0, -reach)
        z_rot = s_lead * curves.stance_swing(ph, duty, start, end)  # SMPL z rotation of this hip
        knee = d(4) + d(rng.uniform(25, 35)) * curves.bump(ph, duty + 0.5 * (1 - duty), 0.1)
        hip_flex = 0.5 * knee  # keeps the swinging foot under the hip while the knee lifts it
        abd = _SIDE[side] * z_rot  # back to "outward" for Pose.leg's mirrored sign
        pose.leg(side, hip_flex, knee, 0.0, lean, abd=abd + style.step_abd, toe_out=style.toe_out)
    _upper_body(pose, style, heading, lean)
    support = ~_in_swing(phase, duty, 0.03)  # (lead, trail)
    return _Plan(pose=pose, flight=np.zeros(T, dtype=bool), support=support if lead == 0 else support[:, ::-1])


def _squat_leg(pose: _Pose, knee, lean, foot_pitch, style: _Style) -> None:
    """Both legs bent by ``knee`` with the feet flat: the shank tilts forward, the thigh takes the rest."""
    shank = np.minimum(0.4 * knee, np.deg2rad(35))  # ankle dorsiflexion is limited
    thigh = knee - shank
    for side in (0, 1):
        pose.leg(side, thigh + lean, knee, foot_pitch, lean, abd=style.step_abd, toe_out=style.toe_out)


def _plan_crouch(T, fps, rng, style) -> _Plan:
    """Stand, squat down, hold, rise, repeatedly; feet stay flat and planted."""
    keys_t, keys = [0.0], [(0.0, 0.0, 0.0)]  # (knee, lean, arm forward)
    now = rng.uniform(0.3, 1.0)
    while now < T / fps:
        depth = np.deg2rad(rng.uniform(55, 120))
        down, hold, up, rest = (
            rng.uniform(0.6, 1.2),
            rng.uniform(0.3, 1.5),
            rng.uniform(0.6, 1.2),
            rng.uniform(0.3, 1.2),
        )
        bottom = (depth, 0.35 * depth, rng.uniform(0.3, 1.2) * depth / np.deg2rad(120))
        for dt, key in ((down, bottom), (hold, bottom), (up, keys[0]), (rest, keys[0])):
            now += dt
            keys_t.append(now)
            keys.append(key)
    values = curves.cosine_keys(np.arange(T) / fps, keys_t, keys)
    knee, lean, arm = np.deg2rad(3) + values[:, 0], style.lean + values[:, 1], values[:, 2]
    pose = _Pose(T)
    _squat_leg(pose, knee, lean, 0.0, style)
    _upper_body(pose, style, rng.uniform(-np.pi, np.pi), lean, swing=(arm, arm))
    return _Plan(pose=pose, flight=np.zeros(T, dtype=bool))


def _plan_jump(T, fps, rng, style) -> _Plan:
    """Countermovement jumps in place or forward: crouch, push off the toes, fly, land, absorb, stand."""
    d = np.deg2rad
    stand = (0.0, 0.0, 0.0, 0.0)  # (knee, lean, foot pitch, arm swing forward)
    keys_t, keys = [0.0], [stand]
    flights = []  # (take-off time, landing time, forward speed [m/s])
    now = rng.uniform(0.3, 0.9)
    while now < T / fps:
        crouch = (d(rng.uniform(70, 100)), d(rng.uniform(20, 35)), 0.0, -0.9)
        push = (d(2), d(5), d(rng.uniform(30, 40)), 1.6)
        tuck = (d(rng.uniform(25, 45)), d(10), d(15), 1.0)
        land = (d(12), d(8), d(12), 0.6)
        absorb = (d(rng.uniform(45, 70)), d(20), 0.0, 0.2)
        height = rng.uniform(0.12, 0.4)  # [m] rise of the body in flight
        airtime = 2 * np.sqrt(2 * height / GRAVITY)
        speed = rng.uniform(0.0, 1.2) / airtime if rng.random() < 0.6 else 0.0
        steps = [(rng.uniform(0.35, 0.5), crouch), (rng.uniform(0.12, 0.2), push)]
        steps += [(airtime / 2, tuck), (airtime / 2, land), (rng.uniform(0.25, 0.4), absorb)]
        steps += [(rng.uniform(0.35, 0.5), stand), (rng.uniform(0.3, 1.0), stand)]
        for k, (dt, key) in enumerate(steps):
            now += dt
            keys_t.append(now)
            keys.append(key)
            if k == 1:
                flights.append((now, now + airtime, speed))
    t = np.arange(T) / fps
    values = curves.cosine_keys(t, keys_t, keys)
    knee, lean = d(3) + values[:, 0], style.lean + values[:, 1]
    heading = rng.uniform(-np.pi, np.pi)
    pose = _Pose(T)
    _squat_leg(pose, knee, lean, values[:, 2], style)
    # arms swing back in the crouch and up through the push (raised towards the front)
    _upper_body(pose, style, heading, lean, swing=(values[:, 3], values[:, 3]))
    flight = np.zeros(T, dtype=bool)
    velocity = np.zeros((T, 3))
    forward = np.array([np.sin(heading), 0.0, np.cos(heading)])
    for takeoff, landing, speed in flights:
        inside = (t > takeoff) & (t < landing)
        flight |= inside
        velocity[inside] = forward * speed / fps
    return _Plan(pose=pose, flight=flight, flight_velocity=velocity)


def _plan_glide(T, fps, rng, style) -> _Plan:
    """Skateboard-like: one fixed stance pose carried along a smooth path at a varying speed."""
    d = np.deg2rad
    pose = _Pose(T)
    knee = d(rng.uniform(12, 35))
    lean = style.lean + d(rng.uniform(0, 8))
    shank = 0.45 * knee
    for side in (0, 1):
        pose.leg(side, knee - shank + lean, knee, 0.0, lean, abd=d(rng.uniform(8, 14)), toe_out=style.toe_out)
    t = np.arange(T) / fps
    cruise = rng.uniform(1.2, 4.0)
    ramp = rng.uniform(0.8, 2.0)
    speed = cruise * np.minimum(1.0, t / ramp if rng.random() < 0.6 else 1.0)
    speed = np.maximum(speed * (1 + 0.15 * curves.slow_noise(rng, T, fps, 4.0)), 0.0)  # [m/s]
    path_yaw = rng.uniform(-np.pi, np.pi) + np.cumsum(rng.uniform(0.1, 0.5) * curves.slow_noise(rng, T, fps, 5.0)) / fps
    step = np.stack([np.sin(path_yaw), np.cos(path_yaw)], 1) * (speed / fps)[:, None]
    path = np.concatenate([np.zeros((1, 2)), np.cumsum(step[1:], 0)])
    facing = rng.choice([0.0, np.pi / 2, -np.pi / 2], p=[0.2, 0.4, 0.4])  # forward or side-on
    arm_out = d(rng.uniform(0, 25))
    style_arms = _Style(**{**style.__dict__, "arm_lower": style.arm_lower - arm_out})
    _upper_body(pose, style_arms, path_yaw + facing, lean)
    return _Plan(pose=pose, flight=np.zeros(T, dtype=bool), pelvis_path=path)


_RECIPES = {
    "walk": _plan_walk,
    "run": lambda T, fps, rng, style: _plan_walk(T, fps, rng, style, kind="run"),
    "turn": lambda T, fps, rng, style: _plan_walk(T, fps, rng, style, kind="turn"),
    "stop_and_go": lambda T, fps, rng, style: _plan_walk(T, fps, rng, style, kind="stop_and_go"),
    "side_step": _plan_side_step,
    "jump": _plan_jump,
    "crouch": _plan_crouch,
    "glide": _plan_glide,
}


# ---------------------------------------------------------------------------- root
def _solve_root(joints_local: np.ndarray, sole_height: np.ndarray, plan: _Plan, fps: float) -> np.ndarray:
    """SMPL translation (T, 3) [m] that keeps the planted foot joint still and the lowest foot on the ground.

    Args:
        joints_local: (T, 24, 3) joints posed with zero translation [m].
        sole_height: (4,) height of each contact joint above the ground when standing [m].
        plan: the recipe's flight frames, flight velocity and optional pelvis path.
    """
    T = joints_local.shape[0]
    feet = joints_local[:, list(skeleton.CONTACT_JOINTS)]  # (T, 4, 3)
    ground_height = feet[..., 1] - sole_height  # (T, 4) height above the ground with zero translation
    transl = np.zeros((T, 3))
    transl[:, 1] = -ground_height.min(1)
    # flight: the pelvis follows a ballistic arc from the last frame on the ground to the first one back
    pelvis_y = joints_local[:, 0, 1]
    t = 1
    while t < T:
        if not plan.flight[t]:
            t += 1
            continue
        start, end = t - 1, t
        while end < T and plan.flight[end]:
            end += 1
        if end < T:
            tt = np.arange(start + 1, end)
            w = (tt - start) / (end - start)
            lifted = (1 - w) * (pelvis_y[start] + transl[start, 1]) + w * (pelvis_y[end] + transl[end, 1])
            lifted += 0.5 * GRAVITY * (tt - start) * (end - tt) / fps**2
            # ... unless a swinging foot would dip below the ground
            transl[tt, 1] = np.maximum(lifted - pelvis_y[tt], transl[tt, 1])
        t = end

    pelvis = joints_local[:, 0, [0, 2]]
    if plan.pelvis_path is not None:
        transl[:, [0, 2]] = plan.pelvis_path - pelvis
        return transl
    transl[0, [0, 2]] = -pelvis[0]  # pelvis starts above the origin
    anchor = -1
    velocity = np.zeros(2)  # pelvis (x, z) velocity [m/frame] carried into flight
    for t in range(1, T):
        if plan.flight[t]:
            anchor = -1
            if plan.flight_velocity is not None:
                velocity = plan.flight_velocity[t, [0, 2]]
            transl[t, [0, 2]] = transl[t - 1, [0, 2]] + velocity - (pelvis[t] - pelvis[t - 1])
            continue
        # the planted joint is the lowest one of a foot that may bear weight now
        candidates = np.where(
            np.ones(4, bool) if plan.support is None else plan.support[t, _FOOT_OF_CONTACT], ground_height[t], np.inf
        )
        if not np.isfinite(candidates).any():
            candidates = ground_height[t]
        lowest = int(np.argmin(candidates))
        if anchor < 0 or ground_height[t, lowest] < ground_height[t, anchor] - _ANCHOR_SWITCH:
            anchor = lowest
        # the anchor joint does not move between t - 1 and t
        transl[t, [0, 2]] = transl[t - 1, [0, 2]] + feet[t - 1, anchor, [0, 2]] - feet[t, anchor, [0, 2]]
        velocity = (pelvis[t] + transl[t, [0, 2]]) - (pelvis[t - 1] + transl[t - 1, [0, 2]])
    return transl


def contact_labels(foot_joints: np.ndarray, sole_height: np.ndarray) -> np.ndarray:
    """(T, 4) {0, 1}: foot joints on the ground (within CONTACT_HEIGHT) and still (neighbour steps < CONTACT_SPEED).

    Args:
        foot_joints: (T, 4) world positions of skeleton.CONTACT_JOINTS [m], (T, 4, 3).
        sole_height: (4,) their heights above the ground when standing [m].
    """
    low = foot_joints[..., 1] - sole_height < CONTACT_HEIGHT
    step = np.linalg.norm(np.diff(foot_joints, axis=0), axis=-1)  # (T-1, 4)
    still_back = np.concatenate([step[:1], step], 0) < CONTACT_SPEED
    still_fwd = np.concatenate([step, step[-1:]], 0) < CONTACT_SPEED
    return (low & still_back & still_fwd).astype(np.float32)


def sole_heights(body, betas: torch.Tensor) -> np.ndarray:
    """(4,) heights [m] of the contact joints above the body's lowest vertex, standing in the rest pose."""
    zeros = torch.zeros(1, 3, dtype=betas.dtype, device=betas.device)
    out = body.forward(
        betas, zeros, torch.zeros(1, 69, dtype=betas.dtype, device=betas.device), backend="torch", vertices=True
    )
    floor = out.vertices[0, :, 1].min()
    return (out.joints[0, list(skeleton.CONTACT_JOINTS), 1] - floor).double().cpu().numpy()


# ---------------------------------------------------------------------------- public
def _with_legs(style: _Style, body, betas: np.ndarray) -> _Style:
    """The style with this body's thigh and shank lengths (rest skeleton at ``betas``)."""
    t = lambda a: torch.as_tensor(a, dtype=body.v_template.dtype, device=body.v_template.device)  # noqa: E731
    rest = (
        body.joints(t(betas[None]), t(np.zeros((1, 3))), t(np.zeros((1, 69))), backend="torch")[0]
        .double()
        .cpu()
        .numpy()
    )
    hip, knee, ankle = rest[_HIP[0]], rest[_KNEE[0]], rest[_ANKLE[0]]
    return _Style(
        **{**style.__dict__, "thigh": float(np.linalg.norm(knee - hip)), "shank": float(np.linalg.norm(ankle - knee))}
    )


def draw_betas(rng: np.random.Generator, num_betas: int = skeleton.NUM_BETAS) -> np.ndarray:
    """(num_betas,) body shape: standard normal, the leading (height, girth) components widest, clipped to +-2.5."""
    scale = np.linspace(1.0, 0.4, num_betas)
    return np.clip(rng.normal(size=num_betas) * scale, -2.5, 2.5)


def generate_motion(
    kind: str, num_frames: int, rng: np.random.Generator, *, body=None, fps: float = 30.0, betas=None
) -> MotionClip:
    """One procedural motion clip of ``kind`` (see MOTION_KINDS).

    Args:
        kind: one of MOTION_KINDS.
        num_frames: T >= 2.
        rng: the only source of randomness (same state, same clip).
        body: a coin_warp BodyModel; None loads the built-in body.
        fps: frame rate of the clip [1/s].
        betas: (10,) shape coefficients; None draws them from ``rng``.

    Returns:
        A MotionClip in the world frame (Y-up, lowest foot at y = 0 when on the ground).
    """
    if kind not in MOTION_KINDS:
        raise InputError(f"kind: expected one of {MOTION_KINDS}, got {kind!r}")
    if int(num_frames) < 2:
        raise InputError(f"num_frames: expected at least 2, got {num_frames}")
    if not fps > 0:
        raise InputError(f"fps: expected a positive frame rate, got {fps}")
    if body is None:
        from coin_warp.body import load_body_model

        body = load_body_model()
    T = int(num_frames)
    padded = T + int(round(_PAD_SECONDS * fps))
    style = _Style.draw(rng)
    if betas is None:
        betas = draw_betas(rng, body.num_betas)
    betas = np.asarray(betas, dtype=np.float64)
    if betas.shape != (body.num_betas,):
        raise InputError(f"betas: expected shape ({body.num_betas},), got {betas.shape}")
    style = _with_legs(style, body, betas)
    plan = _RECIPES[kind](padded, fps, rng, style)

    axis_angles = plan.pose.axis_angles()  # (T', 24, 3)
    as_t = lambda a: torch.as_tensor(a, dtype=body.v_template.dtype, device=body.v_template.device)  # noqa: E731
    betas_t = as_t(betas[None])
    joints_local = body.joints(
        betas_t, as_t(axis_angles[:, 0]), as_t(axis_angles[:, 1:].reshape(padded, -1)), backend="torch"
    )
    joints_local = joints_local.double().cpu().numpy()
    soles = sole_heights(body, betas_t)
    transl = _solve_root(joints_local, soles, plan, fps)[:T]
    joints = joints_local[:T] + transl[:, None]
    contacts = contact_labels(joints[:, list(skeleton.CONTACT_JOINTS)], soles)
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
    return MotionClip(
        global_orient=f32(axis_angles[:T, 0]),
        body_pose=f32(axis_angles[:T, 1:]),
        transl=f32(transl),
        betas=f32(betas),
        contacts=contacts,
        fps=float(fps),
        kind=kind,
        joints=f32(joints),
        sole_heights=f32(soles),
    )


def motion_corpus(num_clips: int, num_frames: int, seed: int, kinds=MOTION_KINDS, *, body=None, fps: float = 30.0):
    """``num_clips`` clips cycling through ``kinds``; clip i depends only on (seed, i).

    Returns:
        list[MotionClip], the same for the same arguments.
    """
    kinds = tuple(kinds)
    if not kinds or any(k not in MOTION_KINDS for k in kinds):
        raise InputError(f"kinds: expected a non-empty subset of {MOTION_KINDS}, got {kinds}")
    if body is None:
        from coin_warp.body import load_body_model

        body = load_body_model()
    clips = []
    for i in tqdm(range(int(num_clips)), desc="synthetic motions", unit="clip"):
        rng = np.random.default_rng([int(seed), i])
        clips.append(generate_motion(kinds[i % len(kinds)], num_frames, rng, body=body, fps=fps))
    return clips
