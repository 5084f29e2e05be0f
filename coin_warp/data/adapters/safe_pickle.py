"""Load pickles of numpy data (plain ``pickle`` or ``joblib.dump`` files) without running their code.

A pickle can name any Python callable; these files should only hold dicts, lists, numbers,
strings and numpy arrays, so only numpy's array-rebuilding globals are allowed and anything
else is refused with an InputError. ``joblib.dump`` (WHAM's writer) stores each array as a
``NumpyArrayWrapper`` followed by the raw bytes in the stream; that is read here too, so
joblib itself is not needed.
"""
from __future__ import annotations

import collections
import pickle

import numpy as np

from coin_warp.body.safe_pickle import numpy_globals
from coin_warp.validate import InputError

_ALLOWED = {**numpy_globals(), ("collections", "OrderedDict"): collections.OrderedDict}
_JOBLIB_WRAPPER = ("joblib.numpy_pickle", "NumpyArrayWrapper")


class _ArrayWrapper:
    """Stand-in for joblib's NumpyArrayWrapper: its pickled state says how to read the raw bytes after it."""

    def read(self, file) -> np.ndarray:
        state = self.__dict__
        dtype, shape, order = np.dtype(state["dtype"]), tuple(state["shape"]), state.get("order", "C")
        if dtype.hasobject:
            raise InputError("joblib file holds an array of Python objects; refusing to unpickle it")
        if state.get("numpy_array_alignment_bytes") is not None:
            padding = int.from_bytes(file.read(1), "little")
            file.read(padding)
        count = int(np.prod(shape)) if shape else 1
        raw = file.read(count * dtype.itemsize)
        if len(raw) != count * dtype.itemsize:
            raise InputError("joblib file ends inside an array")
        array = np.frombuffer(raw, dtype=dtype).copy()
        if order == "F":
            return array.reshape(shape[::-1]).transpose()
        return array.reshape(shape)


class _RestrictedUnpickler(pickle._Unpickler):  # the pure-Python unpickler: its opcodes can be extended
    dispatch = dict(pickle._Unpickler.dispatch)

    def find_class(self, module, name):
        if (module, name) == _JOBLIB_WRAPPER:
            return _ArrayWrapper
        if (module, name) in _ALLOWED:
            return _ALLOWED[(module, name)]
        if module == "numpy.dtypes" and name.endswith("DType"):
            return super().find_class(module, name)
        raise InputError(f"refusing to unpickle {module}.{name}: only numpy data is read from pickles")

    def load_build(self):
        pickle._Unpickler.load_build(self)
        if isinstance(self.stack[-1], _ArrayWrapper):
            self.stack[-1] = self.stack[-1].read(self._file_handle)

    dispatch[pickle.BUILD[0]] = load_build

    def __init__(self, file):
        super().__init__(file, encoding="latin1")
        self._file_handle = file


def load_numpy_pickle(path):
    """The object in a pickle or joblib file of numpy data (dicts, lists, arrays, numbers, strings)."""
    with open(path, "rb") as f:
        head = f.read(2)
        f.seek(0)
        if head[:1] in (b"\x1f", b"x") or head == b"BZ":
            raise InputError(f"{path}: compressed joblib files are not supported; re-save with joblib.dump(..., compress=0)")
        try:
            return _RestrictedUnpickler(f).load()
        except InputError as err:
            raise InputError(f"{path}: {err}") from None
        except (pickle.UnpicklingError, EOFError, AttributeError, ValueError) as err:
            raise InputError(f"{path}: not a readable pickle of numpy data ({err})") from None
