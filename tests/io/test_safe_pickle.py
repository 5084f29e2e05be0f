"""The one restricted unpickler (coin_warp.io.safe_pickle).

Chumpy stand-ins, code refused, and the size and depth limits that stop a small pickle from
describing a huge value.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import pickle
import sys
import time
import types

import numpy as np
import pytest

from coin_warp.io import safe_pickle
from coin_warp.io.safe_pickle import load_numpy_pickle, load_pickle_file
from coin_warp.validate import InputError


@contextlib.contextmanager
def fake_modules(monkeypatch: pytest.MonkeyPatch, classes: dict[str, list[type]]):
    """Register throwaway modules (e.g. 'chumpy.ch' holding a class Ch) for the block's duration.

    Pickle then writes their classes under those names; they are gone again when the block ends.
    """
    with monkeypatch.context() as patch:
        for module_name, module_classes in classes.items():
            parts = module_name.split(".")
            for depth in range(1, len(parts)):
                parent = ".".join(parts[:depth])
                if parent not in sys.modules and importlib.util.find_spec(parent) is None:
                    patch.setitem(sys.modules, parent, types.ModuleType(parent))
            module = types.ModuleType(module_name)
            for cls in module_classes:
                cls.__module__, cls.__qualname__ = module_name, cls.__name__
                setattr(module, cls.__name__, cls)
            patch.setitem(sys.modules, module_name, module)
        yield


def _chumpy_reorderings():
    a = np.arange(24.0).reshape(2, 3, 4)
    return {
        "Reshape": ({"newshape": (4, 6)}, a.reshape(4, 6)),
        "transpose": ({"axes": (2, 0, 1)}, a.transpose(2, 0, 1)),
        "swapaxes": ({"axis1": 0, "axis2": 2}, a.swapaxes(0, 2)),
        "rollaxis": ({"axis": 2}, np.rollaxis(a, 2)),
        "Select": ({"idxs": np.array([5, 1, 7, 0]), "preferred_shape": (2, 2)}, a.ravel()[[5, 1, 7, 0]].reshape(2, 2)),
        "Concatenate": ({"dterms": ["m0", "m1"], "m1": a[:1] * 2, "axis": 0}, np.concatenate([a, a[:1] * 2])),
    }


@pytest.mark.parametrize("kind", list(_chumpy_reorderings()))
def test_chumpy_reorderings_compute_their_array(tmp_path, monkeypatch, kind):
    terms, expected = _chumpy_reorderings()[kind]

    class Ch:
        pass

    reordering = type(kind, (), {})
    with fake_modules(monkeypatch, {"chumpy.ch": [Ch], "chumpy.reordering": [reordering]}):
        inner = Ch.__new__(Ch)
        inner.__dict__.update(x=np.arange(24.0).reshape(2, 3, 4))
        outer = reordering.__new__(reordering)
        operand = {"m0": inner} if kind == "Concatenate" else {"a": inner}
        outer.__dict__.update(operand, **terms)
        raw = pickle.dumps({"value": outer}, protocol=2)
    value = safe_pickle.load_restricted(io.BytesIO(raw))["value"]
    np.testing.assert_array_equal(safe_pickle.to_array(value, "value"), expected)


def test_chumpy_object_without_its_array(monkeypatch):
    class Ch:
        pass

    with fake_modules(monkeypatch, {"chumpy.ch": [Ch]}):
        empty = Ch.__new__(Ch)
        empty.__dict__.update(_itr=None)
        raw = pickle.dumps(empty, protocol=2)
    with pytest.raises(InputError, match="chumpy.Ch object: its pickled state lacks 'x'"):
        safe_pickle.to_array(safe_pickle.load_restricted(io.BytesIO(raw)), "value")


def test_pickles_that_run_code_are_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            import os

            return (os.system, ("echo unsafe",))

    with open(tmp_path / "evil.pkl", "wb") as f:
        pickle.dump({0: Evil()}, f)
    with pytest.raises(InputError, match="refused to load the global"):
        load_numpy_pickle(tmp_path / "evil.pkl")


def _laughs(levels: int, width: int = 10) -> bytes:
    """A pickle of ``levels`` nested lists, each holding ``width`` references to the one below.

    A few hundred bytes that expand to width ** levels numbers.
    """
    value: list = [0.0] * width
    for _ in range(levels - 1):
        value = [value] * width
    return pickle.dumps({"pred_thetas": value}, protocol=4)


def test_billion_laughs_is_refused_quickly_naming_the_limit(tmp_path):
    raw = _laughs(9)  # 10 ** 9 numbers: 8 GB as float64
    assert len(raw) < 1000
    (tmp_path / "laughs.pk").write_bytes(raw)
    start = time.perf_counter()
    with pytest.raises(InputError, match=r"laughs\.pk: pickled value expands to more than max_bytes = \d+ bytes"):
        load_pickle_file(tmp_path / "laughs.pk")
    assert time.perf_counter() - start < 1.0


def test_the_same_nesting_within_the_limit_loads():
    value = safe_pickle.load_restricted(io.BytesIO(_laughs(3)))
    assert np.asarray(value["pred_thetas"]).shape == (10, 10, 10)
    assert safe_pickle.check_size(value) == 8 + 8 + len("pred_thetas") + 8 * (10 + 100 + 1000) + 8 * 1000


def test_deep_nesting_is_refused_naming_the_limit():
    value: list = [1]
    for _ in range(200):
        value = [value]
    with pytest.raises(InputError, match="deeper than max_depth = 64"):
        safe_pickle.load_restricted(io.BytesIO(pickle.dumps(value)))


def test_repeated_array_counts_every_reference():
    array = np.zeros(1000)  # 8000 bytes, referenced 100 times: np.asarray would copy it 100 times
    raw = pickle.dumps([array] * 100)
    with pytest.raises(InputError, match="max_bytes = 100000"):
        safe_pickle.load_restricted(io.BytesIO(raw), max_bytes=100_000)
    assert len(safe_pickle.load_restricted(io.BytesIO(raw), max_bytes=10**6)) == 100


def test_cycles_do_not_hang_the_measure():
    loop: list = []
    loop.append(loop)
    assert safe_pickle.check_size(loop) == 8


class _Wrapper:
    """Writes itself as joblib's NumpyArrayWrapper header with no bytes behind it."""

    def __init__(self, shape):
        self.__dict__.update(dtype=np.dtype("float64"), shape=shape, order="C", subclass=np.ndarray, allow_mmap=False)


def test_joblib_header_claiming_a_huge_array_is_refused_before_reading(tmp_path, monkeypatch):
    with fake_modules(monkeypatch, {"joblib.numpy_pickle": []}):
        _Wrapper.__module__, _Wrapper.__qualname__ = "joblib.numpy_pickle", "NumpyArrayWrapper"
        sys.modules["joblib.numpy_pickle"].NumpyArrayWrapper = _Wrapper
        raw = pickle.dumps({"pose": _Wrapper((10**7, 72))}, protocol=4)
    (tmp_path / "wham_output.pkl").write_bytes(raw)
    with pytest.raises(InputError, match=r"joblib array of shape \(10000000, 72\).*exceeds the limit"):
        load_pickle_file(tmp_path / "wham_output.pkl", max_bytes=2**30)


@pytest.mark.parametrize(
    "content", [b"", b"\x80\x04\x95", b"\x80\x02}q\x00(X\x04\x00\x00"], ids=["empty", "header", "cut"]
)
def test_truncated_and_empty_pickles_are_input_errors(tmp_path, content):
    (tmp_path / "res.pk").write_bytes(content)
    with pytest.raises(InputError, match=r"res\.pk: (empty file|not a readable pickle)"):
        load_pickle_file(tmp_path / "res.pk")


def test_directory_is_reported_as_a_directory(tmp_path):
    with pytest.raises(IsADirectoryError, match="is a directory, expected a file"):
        load_pickle_file(tmp_path)
    with pytest.raises(FileNotFoundError):
        load_pickle_file(tmp_path / "missing.pk")
