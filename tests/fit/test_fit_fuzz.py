"""Fuzzing the fitter: generated bundles, valid or slightly broken, fitted for one step a stage.

The property: ``Observations`` refuses a bundle, or ``fit`` returns finite joints and cameras
and a positive scale, or one of them raises InputError whose message starts with the field
it is about. Never another exception, never a non-finite result. The bundles are small
(2..40 frames, up to 12 scene points) and the examples bounded, so this stays fast.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st

from coin_warp.body import keypoints as kp
from coin_warp.data.observations import SCHEMA, Observations, visibility_to_csr
from coin_warp.data.synth.cameras import axis_angle_matrices
from coin_warp.fit.config import FitConfig, SDSConfig
from coin_warp.fit.fitter import fit
from coin_warp.geometry.rigid import rigid
from coin_warp.validate import InputError

FUZZ = settings(
    max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True, database=None
)
# What a refusal may be about: a field of the bundle, or the bundle as a whole.
FIELDS = set(SCHEMA) | {"observations"}
ONE_STEP = FitConfig.paper(steps=(1, 1, 1), sds=SDSConfig(ddim_steps=2), checkpoint_every=0)


@pytest.fixture(scope="module")
def prior(tiny_prior_dir):
    from coin_warp.prior import load_prior

    return load_prior(tiny_prior_dir, device="cpu")  # 32-frame windows


def plausible_bundle(T: int, P: int, K: int, seed: int) -> dict:
    """Fields of a bundle a real pipeline could give: a person 3-6 m ahead of a walking camera.

    Args:
        T: frames; P: scene points (0: no scene); K: 17 (coco17) or 24 (smpl24) keypoints.
    """
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(scale=0.02, size=T))
    R = axis_angle_matrices(np.stack([np.zeros(T), yaw, np.zeros(T)], -1))
    centres = np.cumsum(rng.normal(scale=0.03, size=(T, 3)), axis=0)
    transl = np.array([0.0, 0.2, rng.uniform(3, 6)]) + np.cumsum(rng.normal(scale=0.01, size=(T, 3)), axis=0)
    keypoints = np.array([320.0, 240.0]) + rng.normal(scale=60, size=(T, K, 2))
    fields = dict(
        fps=30.0,
        image_size=np.array([640, 480]),
        intrinsics=np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
        valid=np.ones(T, dtype=bool),
        smpl_global_orient=np.array([np.pi, 0, 0]) + rng.normal(scale=0.05, size=(T, 3)),
        smpl_body_pose=rng.normal(scale=0.1, size=(T, 23, 3)),
        smpl_betas=np.tile(rng.normal(scale=0.5, size=10), (T, 1)),
        smpl_transl=transl,
        keypoints_2d=keypoints,
        keypoints_2d_conf=rng.uniform(0.2, 1.0, size=(T, K)),
        keypoints_2d_format="coco17" if K == 17 else "smpl24",
        joints_3d=rng.normal(scale=0.3, size=(T, 24, 3)),
        joints_3d_conf=rng.uniform(0.2, 1.0, size=(T, 24)),
        slam_cam_to_world=rigid(R, centres),
        boxes=np.tile([200.0, 100.0, 440.0, 460.0], (T, 1)),
    )
    if P:
        fields["scene_points"] = rng.normal(size=(P, 3)) * [3, 1, 3] + [0, 0, 6]
        fields["scene_visibility_indptr"], fields["scene_visibility_indices"] = visibility_to_csr(
            rng.random((T, P)) < 0.5
        )
    return fields


def _valid_mask(T: int, pattern: str, rng) -> np.ndarray:
    return {
        "none": np.zeros(T, dtype=bool),
        "first": np.arange(T) == 0,
        "last": np.arange(T) == T - 1,
        "alternate": np.arange(T) % 2 == 0,
        "random": rng.random(T) < 0.4,
    }[pattern]


# How a bundle is spoiled: each takes (fields, rng) and changes them in place, mostly into
# something odd but legal, sometimes into something a check must refuse.
def _invalidate(pattern):
    def change(f, rng):
        f["valid"] = _valid_mask(len(f["valid"]), pattern, rng)

    return change


def _scale(name, factor):
    def change(f, rng):
        f[name] = np.asarray(f[name]) * factor

    return change


def _set(name, value):
    def change(f, rng):
        f[name] = np.broadcast_to(value, np.shape(f[name])).copy()

    return change


def _poke(name, value):
    def change(f, rng):
        a = np.array(f[name], dtype=np.float64)
        a.reshape(-1)[rng.integers(a.size)] = value
        f[name] = a

    return change


def _no_scene(f, rng):
    for name in ("scene_points", "scene_visibility_indptr", "scene_visibility_indices"):
        f.pop(name, None)


def _scene_unseen(f, rng):
    if "scene_points" in f:
        f["scene_visibility_indptr"] = np.zeros(len(f["valid"]) + 1, dtype=np.int64)
        f["scene_visibility_indices"] = np.zeros(0, dtype=np.int32)


def _scene_at_the_camera(f, rng):
    if "scene_points" in f:
        f["scene_points"] = np.zeros_like(f["scene_points"]) + f["slam_cam_to_world"][0, :3, 3]


def _still_camera(f, rng):
    f["slam_cam_to_world"] = np.broadcast_to(f["slam_cam_to_world"][:1], f["slam_cam_to_world"].shape).copy()


def _camera_far_away(f, rng):
    f["slam_cam_to_world"] = f["slam_cam_to_world"].copy()
    f["slam_cam_to_world"][:, :3, 3] *= 1e4


def _person_inside_the_camera(f, rng):
    f["smpl_transl"] = np.zeros_like(f["smpl_transl"])


def _person_behind_on_invalid_frames(f, rng):
    f["valid"] = np.arange(len(f["valid"])) % 2 == 0
    f["smpl_transl"] = np.where(f["valid"][:, None], f["smpl_transl"], -np.abs(f["smpl_transl"]))


def _other_format(f, rng):
    other = "smpl24" if f["keypoints_2d_format"] == "coco17" else "coco17"
    T, K = len(f["valid"]), kp.num_keypoints(other)
    f["keypoints_2d_format"] = other
    f["keypoints_2d"] = rng.uniform(0, 480, size=(T, K, 2))
    f["keypoints_2d_conf"] = rng.uniform(0, 1, size=(T, K))


def _tiny_box(f, rng):
    f["boxes"] = np.tile([320.0, 240.0, 320.0, 240.0], (len(f["valid"]), 1))


CHANGES = {
    "frames invalid: none": _invalidate("none"),
    "frames invalid: all but the first": _invalidate("first"),
    "frames invalid: all but the last": _invalidate("last"),
    "frames invalid: every other": _invalidate("alternate"),
    "frames invalid: random": _invalidate("random"),
    "2D confidences 0": _set("keypoints_2d_conf", 0.0),
    "2D confidences below the threshold": _set("keypoints_2d_conf", 0.1),
    "3D confidences 0": _set("joints_3d_conf", 0.0),
    "betas x 5": _scale("smpl_betas", 5.0),
    "betas x 1e6": _scale("smpl_betas", 1e6),
    "betas 0": _set("smpl_betas", 0.0),
    "person at the camera centre": _person_inside_the_camera,
    "person behind the camera on invalid frames": _person_behind_on_invalid_frames,
    "person 1 km away": _scale("smpl_transl", 300.0),
    "keypoints far outside the image": _scale("keypoints_2d", 1e4),
    "keypoints all at one pixel": _set("keypoints_2d", 0.0),
    "3D joints 1 km out": _scale("joints_3d", 1e3),
    "pose x 20": _scale("smpl_body_pose", 20.0),
    "a NaN in the pose": _poke("smpl_body_pose", np.nan),
    "an inf in the keypoints": _poke("keypoints_2d", np.inf),
    "a confidence of 2": _poke("keypoints_2d_conf", 2.0),
    "fps 25": _set("fps", 25.0),
    "fps 0": _set("fps", 0.0),
    "focal length 1 px": _poke("intrinsics", 1.0),
    "focal length 1e7 px": _scale("intrinsics", np.array([[2e4, 1, 1], [1, 2e4, 1], [1, 1, 1]])),
    "a 1x1 image": _set("image_size", 1),
    "no scene": _no_scene,
    "scene never seen": _scene_unseen,
    "scene points at the camera": _scene_at_the_camera,
    "camera still": _still_camera,
    "camera 10 km from its start": _camera_far_away,
    "keypoints in the other format": _other_format,
    "boxes of zero size": _tiny_box,
}


@st.composite
def bundles(draw):
    """(description, fields): a plausible bundle with 0-3 of CHANGES applied."""
    T = draw(st.integers(2, 40))
    P = draw(st.sampled_from([0, 1, 5, 12]))
    K = draw(st.sampled_from([17, 24]))
    seed = draw(st.integers(0, 2**16))
    fields = plausible_bundle(T, P, K, seed)
    names = draw(st.lists(st.sampled_from(sorted(CHANGES)), max_size=3, unique=True))
    rng = np.random.default_rng(seed)
    for name in names:
        CHANGES[name](fields, rng)
    return f"T={T} P={P} K={K} seed={seed} changes={names}", fields


def _named_field(err: InputError) -> bool:
    """Whether the message starts with the fields it is about: ``name[, name...]: ...``."""
    head = re.match(r"([a-z_0-9]+(?:, [a-z_0-9]+)*): ", str(err))
    return head is not None and set(head.group(1).split(", ")) <= FIELDS


def fit_or_refuse(fields: dict, prior, body):
    """The FitResult of ``fields``, or None where a check refused them (by field name)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the odd-but-legal bundles may warn; that is allowed
        try:
            obs = Observations.from_dict(fields)
            return fit(obs, ONE_STEP, prior=prior, body=body, progress=False)
        except InputError as err:
            assert _named_field(err), f"the refusal names no field: {err}"
            return None


def assert_finite_result(result, T: int) -> None:
    assert result.joints.shape == (T, 24, 3) and np.isfinite(result.joints).all(), "non-finite joints"
    assert result.cam_to_world.shape == (T, 4, 4) and np.isfinite(result.cam_to_world).all(), "non-finite cameras"
    assert np.isfinite(result.scale) and result.scale > 0, f"scale {result.scale}"
    for name in ("global_orient", "body_pose", "transl", "contacts", "betas", "R0"):
        assert np.isfinite(getattr(result, name)).all(), f"non-finite {name}"
    assert np.isfinite(result.h0)
    for stage in result.history.values():
        assert all(np.isfinite(entry["total"]) for entry in stage)


@FUZZ
@given(bundles())
def test_fit_of_a_generated_bundle_is_finite_or_refused_by_name(prior, body, case):
    description, fields = case
    note(description)
    result = fit_or_refuse(fields, prior, body)
    if result is not None:
        assert_finite_result(result, len(fields["valid"]))


def test_the_generator_makes_bundles_that_fit(prior, body):
    # the unchanged bundles are valid and fit: the property above is not met by refusing everything
    for T, P, K, seed in [(5, 0, 17, 0), (33, 12, 24, 1)]:
        result = fit(Observations.from_dict(plausible_bundle(T, P, K, seed)), ONE_STEP, prior=prior, body=body,
                     progress=False)  # fmt: skip
        assert_finite_result(result, T)
