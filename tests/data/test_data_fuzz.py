"""Fuzzing the readers: generated bundles and adapter files, valid and invalid.

The property, for every reader: it returns finite values or raises InputError naming the
file or a field; never another exception. Examples are bounded (the suite stays fast).
"""

from __future__ import annotations

import io
import json
import pickle
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from data_fixtures import tiny_observation_fields
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from coin_warp.data import adapters
from coin_warp.data.observations import SCHEMA, Observations
from coin_warp.validate import InputError

FUZZ = settings(
    max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True, database=None
)
NAMES = sorted(SCHEMA) + ["fields", "keys"]


def _finite(value) -> bool:
    arrays = [getattr(value, name) for name in vars(value)] if hasattr(value, "__dict__") else [value]
    return all(np.isfinite(a).all() for a in arrays if isinstance(a, np.ndarray) and a.dtype.kind == "f")


def _check(read, *, names=()):
    """Run ``read``: finite output, or an InputError whose message names the file or a field."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            out = read()
        except InputError as err:
            assert any(n in str(err) for n in names), f"InputError names no field: {err}"
            return None
    assert _finite(out), "a reader returned non-finite values"
    return out


# ---------------------------------------------------------------- bundles
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.integers(-(2**40), 2**40),
    st.booleans(),
)
arrays = hnp.arrays(
    dtype=st.sampled_from([np.float32, np.float64, np.int64, np.int32, np.bool_, np.uint8]),
    shape=hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=7),
    elements=None,
)
values = st.one_of(arrays, numbers, st.text(max_size=5), st.none())


@st.composite
def bundles(draw):
    """A valid bundle's fields with 0-3 of them replaced, dropped, scaled or added."""
    T = draw(st.integers(1, 5))
    fields = tiny_observation_fields(T=T, P=draw(st.integers(1, 30)), seed=draw(st.integers(0, 3)))
    for _ in range(draw(st.integers(0, 3))):
        name = draw(st.sampled_from(sorted(fields) + ["extra_field"]))
        action = draw(st.sampled_from(["replace", "drop", "scale", "flip"]))
        if action == "drop":
            fields.pop(name, None)
        elif action == "scale" and isinstance(fields.get(name), np.ndarray) and fields[name].dtype.kind == "f":
            fields[name] = fields[name] * draw(st.sampled_from([0.0, -1.0, 1e6, 1e30, np.nan, np.inf]))
        elif action == "flip" and isinstance(fields.get(name), np.ndarray) and fields[name].size:
            a = fields[name].copy()
            value = draw(numbers) if a.dtype.kind != "b" else True
            if a.dtype.kind in "iu" and not np.iinfo(a.dtype).min <= value <= np.iinfo(a.dtype).max:
                a = a.astype(np.int64) if abs(value) < 2**62 else a.astype(np.float64)
            a.reshape(-1)[draw(st.integers(0, a.size - 1))] = value
            fields[name] = a
        else:
            fields[name] = draw(values)
    return fields


@FUZZ
@given(bundles())
def test_bundles_are_built_or_refused_by_name(fields):
    obs = _check(lambda: Observations.from_dict(fields), names=NAMES)
    if obs is not None:
        with tempfile.TemporaryDirectory() as tmp:
            obs.save(Path(tmp) / "b.npz")
            back = Observations.load(Path(tmp) / "b.npz")
        np.testing.assert_array_equal(back.valid, obs.valid)


@FUZZ
@given(st.binary(max_size=64), st.integers(0, 10**6), st.integers(0, 3))
def test_damaged_bundle_files_load_or_are_refused(patch, where, mode):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "obs.npz"
        Observations(**tiny_observation_fields(T=3, P=10)).save(path)
        raw = bytearray(path.read_bytes())
        at = where % max(1, len(raw))
        if mode == 0:
            raw[at : at + len(patch)] = patch  # overwrite
        elif mode == 1:
            raw = raw[:at]  # truncate
        elif mode == 2:
            raw[at:at] = patch  # insert
        else:
            raw = bytearray(patch)  # garbage
        path.write_bytes(bytes(raw))
        _check(lambda: Observations.load(path), names=[str(path)])


# ---------------------------------------------------------------- adapter files
tokens = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-5, 10**7).map(str),
    st.sampled_from(["#", "x", ",", ""]),
)
tum_lines = st.one_of(
    st.lists(st.floats(-10, 10), min_size=8, max_size=8).map(
        lambda v: " ".join(map(str, v[:4] + [0.0, 0.0, 0.0, 1.0]))
    ),
    st.lists(tokens, max_size=9).map(" ".join),
)


@FUZZ
@given(st.lists(tum_lines, max_size=8), st.binary(max_size=16))
def test_tum_files(lines, tail):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "traj.txt"
        path.write_bytes("\n".join(lines).encode() + tail)
        poses = _check(lambda: adapters.read_tum(path), names=[str(path)])
        if poses is not None:
            _check(
                lambda: adapters.trajectory.poses_for_frames(poses, 5, fps=30.0, time_unit="seconds"),
                names=["trajectory"],
            )


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-3, 3 * 10**6), st.floats(allow_nan=True), st.text(max_size=4)),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(
            st.sampled_from(
                [
                    "image_id",
                    "keypoints",
                    "score",
                    "bbox",
                    "track_id",
                    "category_id",
                    "annotations",
                    "images",
                    "id",
                    "frame_id",
                    "instance_info",
                    "instances",
                    "keypoint_scores",
                    "bbox_score",
                ]
            ),
            inner,
            max_size=5,
        ),
    ),
    max_leaves=20,
)
detection = st.fixed_dictionaries(
    {"image_id": st.integers(0, 40), "keypoints": st.lists(st.floats(0, 500), min_size=51, max_size=51)},
    optional={
        "score": st.floats(0, 1),
        "bbox": st.lists(st.floats(0, 100), min_size=4, max_size=4),
        "track_id": st.integers(0, 2),
    },
)


@FUZZ
@given(st.one_of(json_values, st.lists(detection, min_size=1, max_size=5)))
def test_coco_files(content):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "kp.json"
        path.write_text(json.dumps(content))
        _check(lambda: adapters.read_coco_keypoints(path, max_frames=10**5), names=[str(path)])


wham_entries = st.dictionaries(
    st.sampled_from(["pose", "trans", "betas", "frame_ids", "verts"]),
    st.one_of(
        arrays,
        st.integers(0, 3).map(lambda n: np.zeros((n, 72))),
        st.text(max_size=3),
        st.lists(st.floats(), max_size=3),
    ),
    max_size=5,
)


@FUZZ
@given(st.one_of(st.dictionaries(st.integers(0, 2), wham_entries, max_size=2), values))
def test_wham_files(content):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "wham_output.pkl"
        path.write_bytes(pickle.dumps(content))
        _check(lambda: adapters.read_wham(path), names=[str(path)])


@FUZZ
@given(st.dictionaries(st.sampled_from(["w2c", "height", "width", "focal", "intrins"]), arrays, max_size=5))
def test_slahmr_files(content):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cameras.npz"
        np.savez(path, **content)
        _check(lambda: adapters.read_slahmr_cameras(path), names=[str(path)])


@FUZZ
@given(st.integers(-2, 8), st.binary(max_size=80), st.sampled_from(["ascii", "binary_little_endian"]))
def test_ply_files(count, body, encoding):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "map.ply"
        header = (
            f"ply\nformat {encoding} 1.0\nelement vertex {count}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n"
        )
        path.write_bytes(header.encode() + body)
        _check(lambda: adapters.read_ply_points(path), names=[str(path)])


@FUZZ
@given(
    st.dictionaries(
        st.sampled_from(["indptr", "indices", "frame_ids", "point_ids", "visibility", "frames"]), arrays, max_size=3
    )
)
def test_observed_points_files(content):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "observed.npz"
        np.savez(path, **content)
        _check(lambda: adapters.read_observed_points(path, num_frames=4, num_points=6), names=[str(path)])


# ---------------------------------------------------------------- the corpus of known bad files
FIXTURES = Path(__file__).parent / "fixtures"


def _corpus():
    from make_fixtures import CASES

    return CASES


@pytest.mark.parametrize("name", sorted(_corpus()))
def test_fixture_corpus(name):
    reader, message = _corpus()[name]
    path = FIXTURES / name
    assert path.exists(), f"run tests/data/make_fixtures.py to write {path.name}"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InputError, match=message) as err:
            reader(path)
    assert path.name in str(err.value)


def test_io_helpers_accept_a_buffer_of_nothing():
    with pytest.raises(InputError):
        from coin_warp.io.safe_pickle import load_restricted

        load_restricted(io.BytesIO(b""))
