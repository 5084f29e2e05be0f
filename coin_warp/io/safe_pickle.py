"""The one restricted unpickler: SMPL's pickles, WHAM's joblib files and HybrIK's pickles, without running their code.

A pickle can call any importable function while it loads, so ``pickle.load`` on a file from
the internet can run code.  This unpickler resolves globals from a fixed table only:
numpy's own array-rebuilding helpers; chumpy's array classes and scipy's compressed sparse
matrices (the official SMPL ``.pkl`` files are Python-2 pickles holding chumpy ``Ch`` objects
and a ``scipy.sparse`` ``J_regressor``), mapped to stand-ins that keep the pickled state and
turn it into numpy arrays; and joblib's ``NumpyArrayWrapper`` (WHAM's writer stores each array
as that wrapper followed by the raw bytes in the stream), read here without joblib.  Every
other global is refused, before anything runs.

A small pickle can still describe a huge value: memo references let one list hold another
a thousand times, a thousand levels deep ("billion laughs"), and ``np.asarray`` on it would
expand every reference.  ``load_restricted`` therefore measures what the loaded value would
expand to (each reference counted, each shared object measured once) and its nesting depth,
and refuses values beyond ``max_bytes`` or ``max_depth`` before anyone converts them.
"""

from __future__ import annotations

import collections
import copyreg
import pickle
from collections.abc import Callable
from typing import IO, Any

import numpy as np

from coin_warp.validate import InputError

# Python-2 module names as Python-2 pickles write them, and their Python-3 homes.
_PY2_MODULES = {"__builtin__": "builtins", "copy_reg": "copyreg"}

# What one loaded value may expand to, and how deeply it may nest: a WHAM file of a
# 10,000-frame video with its vertices is ~0.8 GB, an SMPL model ~0.1 GB; real files nest
# a handful of levels (subject -> key -> array, chumpy term -> operand).
MAX_BYTES = 4 * 2**30
MAX_DEPTH = 64


def to_array(value: Any, what: str) -> np.ndarray:
    """A value from ``load_restricted`` as a numpy array, stand-ins resolved (``what`` names it in errors)."""
    if isinstance(value, (_ChumpyStandIn, _SparseStandIn)):
        return value.to_array()
    try:
        return np.asarray(value)
    except (TypeError, ValueError) as err:
        raise InputError(f"{what}: expected an array, got {type(value).__name__} ({err})") from err


# ---------------------------------------------------------------- chumpy stand-ins
def _term(state: dict, key: str, cls: str) -> Any:
    if key not in state:
        raise InputError(f"chumpy.{cls} object: its pickled state lacks '{key}' (keys: {sorted(state)})")
    return state[key]


def _operand(state: dict, cls: str) -> np.ndarray:
    return to_array(_term(state, "a", cls), f"chumpy.{cls}.a")


def _select(state: dict) -> np.ndarray:
    picked = _operand(state, "Select").ravel()[np.asarray(_term(state, "idxs", "Select"), dtype=np.int64)]
    return picked.reshape(state["preferred_shape"]) if "preferred_shape" in state else picked


def _concatenate(state: dict) -> np.ndarray:
    names = _term(state, "dterms", "Concatenate")
    parts = [to_array(_term(state, name, "Concatenate"), f"chumpy.Concatenate.{name}") for name in names]
    return np.concatenate(parts, axis=_term(state, "axis", "Concatenate"))


# chumpy classes that only hold an array or reorder one, by (module, class), and how each
# computes its value from its pickled terms (chumpy's own compute_r, in numpy).
_CHUMPY_VALUES: dict[tuple[str, str], Callable[[dict], np.ndarray]] = {
    ("chumpy.ch", "Ch"): lambda s: to_array(_term(s, "x", "Ch"), "chumpy.Ch.x"),
    ("chumpy.reordering", "Reshape"): lambda s: _operand(s, "Reshape").reshape(_term(s, "newshape", "Reshape")),
    ("chumpy.reordering", "transpose"): lambda s: np.transpose(_operand(s, "transpose"), s.get("axes")),
    ("chumpy.reordering", "swapaxes"): lambda s: np.swapaxes(
        _operand(s, "swapaxes"), _term(s, "axis1", "swapaxes"), _term(s, "axis2", "swapaxes")
    ),
    ("chumpy.reordering", "rollaxis"): lambda s: np.rollaxis(
        _operand(s, "rollaxis"), _term(s, "axis", "rollaxis"), s.get("start", 0)
    ),
    ("chumpy.reordering", "Select"): _select,
    ("chumpy.reordering", "Concatenate"): _concatenate,
}


class _ChumpyStandIn:
    """A pickled chumpy object: its state dict, and the array that state computes."""

    chumpy_class: tuple[str, str]  # set on each per-class subclass

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, dict):
            raise InputError(
                f"{'.'.join(self.chumpy_class)}: expected a dict as pickled state, got {type(state).__name__}"
            )
        self.state = state

    def to_array(self) -> np.ndarray:
        if not hasattr(self, "state"):
            raise InputError(f"{'.'.join(self.chumpy_class)}: object was pickled without its state")
        return _CHUMPY_VALUES[self.chumpy_class](self.state)


_CHUMPY_STANDINS = {key: type(f"Chumpy_{key[1]}", (_ChumpyStandIn,), {"chumpy_class": key}) for key in _CHUMPY_VALUES}


# ---------------------------------------------------------------- scipy.sparse stand-ins
class _SparseStandIn:
    """A pickled scipy compressed sparse matrix (csc or csr), densified from its state."""

    layout: str  # "csc" or "csr", set on the subclasses

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, dict):
            raise InputError(
                f"scipy.sparse {self.layout} matrix: expected a dict as pickled state, got {type(state).__name__}"
            )
        self.state = state

    def to_array(self) -> np.ndarray:
        what = f"scipy.sparse {self.layout} matrix"
        state = getattr(self, "state", {})
        shape = state.get("_shape", state.get("shape"))  # scipy >= 0.14 stores '_shape'
        missing = [k for k in ("data", "indices", "indptr") if k not in state] + (
            [] if shape is not None else ["_shape"]
        )
        if missing:
            raise InputError(f"{what}: its pickled state lacks {missing} (keys: {sorted(state)})")
        rows, cols = (int(n) for n in shape)
        if rows < 0 or cols < 0:
            raise InputError(f"{what}: negative shape {(rows, cols)}")
        data = to_array(state["data"], f"{what} data").astype(np.float64).ravel()
        indices = to_array(state["indices"], f"{what} indices").astype(np.int64).ravel()
        indptr = to_array(state["indptr"], f"{what} indptr").astype(np.int64).ravel()
        # csc: indptr runs over columns and indices are rows; csr the other way round
        outer, inner = (cols, rows) if self.layout == "csc" else (rows, cols)
        if (
            indptr.size != outer + 1
            or indptr[0] != 0
            or np.any(np.diff(indptr) < 0)
            or indptr[-1] != indices.size
            or data.size != indices.size
            or (indices.size and (indices.min() < 0 or indices.max() >= inner))
        ):
            raise InputError(
                f"{what}: inconsistent storage for shape {(rows, cols)} "
                f"(indptr {indptr.size}, indices {indices.size}, data {data.size})"
            )
        outer_ids = np.repeat(np.arange(outer), np.diff(indptr))
        dense = np.zeros((rows, cols), dtype=np.float64)
        at = (indices, outer_ids) if self.layout == "csc" else (outer_ids, indices)
        np.add.at(dense, at, data)  # duplicate entries add up, as in scipy
        return dense


class _CscStandIn(_SparseStandIn):
    layout = "csc"


class _CsrStandIn(_SparseStandIn):
    layout = "csr"


# The modules old and new scipy pickle these classes under.
_SPARSE_MODULES = (
    "scipy.sparse",
    "scipy.sparse.csc",
    "scipy.sparse.csr",
    "scipy.sparse._csc",
    "scipy.sparse._csr",
    "scipy.sparse._arrays",
)
_SPARSE_CLASSES = {
    "csc_matrix": _CscStandIn,
    "csc_array": _CscStandIn,
    "csr_matrix": _CsrStandIn,
    "csr_array": _CsrStandIn,
}


# ---------------------------------------------------------------- the other allowed globals
def _reconstructor(cls: type, base: type, state: Any) -> object:
    """``copyreg._reconstructor`` (protocol 0/1 pickles of plain classes), for stand-ins only."""
    if (
        not (isinstance(cls, type) and issubclass(cls, (_ChumpyStandIn, _SparseStandIn)))
        or base is not object
        or state is not None
    ):
        raise InputError(
            f"refused copyreg._reconstructor({cls!r:.60}, {base!r:.60}, ...): only chumpy and sparse stand-ins"
        )
    return copyreg._reconstructor(cls, base, state)


def _latin1_bytes(text: str, encoding: str) -> bytes:
    """``_codecs.encode``, which Python-3 pickles of protocol < 3 use for bytes; latin-1 only."""
    if encoding not in ("latin1", "latin-1") or not isinstance(text, str):
        raise InputError(f"refused _codecs.encode(..., {encoding!r:.30}): only latin-1 text")
    return text.encode("latin1")


def numpy_globals() -> dict[tuple[str, str], Any]:
    """The globals numpy's own array pickles name, under numpy 1's and numpy 2's module names.

    Taken from what numpy's pickles call, so their home (numpy.core in numpy 1, numpy._core
    in numpy 2) never has to be imported by name.  Shared by every restricted unpickler here.
    """
    sample = np.zeros(1)
    helpers = {
        "multiarray": {"_reconstruct": sample.__reduce__()[0], "scalar": np.float64(0).__reduce__()[0]},
        "numeric": {"_frombuffer": sample.__reduce_ex__(5)[0]},
    }
    table: dict[tuple[str, str], Any] = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype}
    for core in ("numpy.core", "numpy._core"):
        for submodule, names in helpers.items():
            table.update({(f"{core}.{submodule}", name): value for name, value in names.items()})
    return table


def _allowed_globals() -> dict[tuple[str, str], Any]:
    allowed: dict[tuple[str, str], Any] = {key: cls for key, cls in _CHUMPY_STANDINS.items()}
    for module in _SPARSE_MODULES:
        allowed.update({(module, name): cls for name, cls in _SPARSE_CLASSES.items()})
    allowed.update(numpy_globals())
    allowed[("builtins", "set")] = set  # chumpy keeps its dirty-variable names in a set
    allowed[("builtins", "frozenset")] = frozenset
    allowed[("builtins", "object")] = object  # the base argument of copyreg._reconstructor
    allowed[("copyreg", "_reconstructor")] = _reconstructor
    allowed[("_codecs", "encode")] = _latin1_bytes
    allowed[("collections", "OrderedDict")] = collections.OrderedDict
    allowed[_JOBLIB_WRAPPER] = _ArrayWrapper
    return allowed


# ---------------------------------------------------------------- joblib's arrays
_JOBLIB_WRAPPER = ("joblib.numpy_pickle", "NumpyArrayWrapper")


class _ArrayWrapper:
    """Stand-in for joblib's NumpyArrayWrapper: its pickled state says how to read the raw bytes after it."""

    def read(self, file, budget: int) -> np.ndarray:
        state = self.__dict__
        try:
            dtype, shape, order = (
                np.dtype(state["dtype"]),
                tuple(int(n) for n in state["shape"]),
                state.get("order", "C"),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise InputError(f"joblib array: unreadable header ({type(err).__name__}: {err})") from None
        if dtype.hasobject:
            raise InputError("joblib file holds an array of Python objects; refusing to unpickle it")
        if any(n < 0 for n in shape):
            raise InputError(f"joblib array: negative shape {shape}")
        count = int(np.prod(shape, dtype=object)) if shape else 1
        if count * dtype.itemsize > budget:  # before reading: the header may claim any size
            raise InputError(
                f"joblib array of shape {shape} ({count * dtype.itemsize} bytes) exceeds the limit of {budget} bytes "
                "left "
                f"of max_bytes"
            )
        if state.get("numpy_array_alignment_bytes") is not None:
            padding = int.from_bytes(file.read(1), "little")
            file.read(padding)
        raw = file.read(count * dtype.itemsize)
        if len(raw) != count * dtype.itemsize:
            raise InputError("joblib file ends inside an array")
        array = np.frombuffer(raw, dtype=dtype).copy()
        if order == "F":
            return array.reshape(shape[::-1]).transpose()
        return array.reshape(shape)


_ALLOWED_GLOBALS = _allowed_globals()


class _RestrictedUnpickler(pickle._Unpickler):  # the pure-Python unpickler: its opcodes can be extended
    """An Unpickler whose globals come from ``_ALLOWED_GLOBALS`` only, reading joblib's raw arrays."""

    dispatch = dict(pickle._Unpickler.dispatch)

    def __init__(self, file: IO[bytes], max_bytes: int):
        super().__init__(file, encoding="latin1")
        self._file_handle = file
        self._budget = int(max_bytes)

    def find_class(self, module: str, name: str) -> Any:
        key = (_PY2_MODULES.get(module, module), name)
        if key in _ALLOWED_GLOBALS:
            return _ALLOWED_GLOBALS[key]
        if module == "numpy.dtypes" and name.endswith("DType"):  # numpy 2's dtype classes: plain types
            return super().find_class(module, name)
        hint = ""
        if module.startswith("chumpy"):
            hint = (
                " (a chumpy expression, not a stored array: convert the file once with chumpy "
                "installed, e.g. np.array() on each value, and save the arrays)"
            )
        raise InputError(
            f"refused to load the global {module}.{name}: this file may only hold numpy arrays, "
            f"chumpy arrays and scipy csc/csr matrices{hint}"
        )

    def load_build(self) -> None:
        pickle._Unpickler.load_build(self)
        if isinstance(self.stack[-1], _ArrayWrapper):
            array = self.stack[-1].read(self._file_handle, self._budget)
            self._budget -= array.nbytes
            self.stack[-1] = array

    dispatch[pickle.BUILD[0]] = load_build


def load_restricted(file: IO[bytes], *, max_bytes: int = MAX_BYTES, max_depth: int = MAX_DEPTH) -> Any:
    """Unpickle ``file`` (Python 2 or 3, plain or joblib) with the restricted globals; stand-ins stay unresolved.

    Args:
        max_bytes: the most the value may expand to (arrays' bytes, 8 bytes per list item
            or number, every reference counted as ``np.asarray`` would copy it).
        max_depth: the deepest nesting of containers allowed.

    Raises:
        InputError: the pickle names a global outside the table (nothing it names has run),
            or its value is larger or deeper than the limits (the message names the limit).
    """
    try:
        value = _RestrictedUnpickler(file, max_bytes).load()
    except (InputError, MemoryError):
        raise
    except Exception as err:  # a truncated or garbled stream breaks the unpickler in many ways (struct, EOF, ...)
        raise InputError(f"not a readable pickle, truncated or corrupt ({type(err).__name__}: {err})") from None
    check_size(value, max_bytes=max_bytes, max_depth=max_depth)
    return value


def check_size(value: Any, *, max_bytes: int = MAX_BYTES, max_depth: int = MAX_DEPTH) -> int:
    """The bytes ``value`` expands to, each reference counted; InputError past ``max_bytes`` or ``max_depth``.

    Shared objects are measured once (memoised by identity), so a value of a billion
    references to the same few lists costs as many steps as it has distinct lists. A
    reference back to an object being measured (a cycle) adds nothing: numpy refuses those.
    """
    sizes: dict[int, int] = {}
    busy: set[int] = set()
    keep: list = []  # holds what was measured, so that ids are not reused meanwhile

    def measure(obj: Any, depth: int) -> int:
        if depth > max_depth:
            raise InputError(f"pickled value nests deeper than max_depth = {max_depth} levels")
        if isinstance(obj, np.ndarray):
            return int(obj.nbytes)
        if isinstance(obj, (str, bytes, bytearray)):
            return len(obj)
        if isinstance(obj, (list, tuple, dict, set, frozenset, _ChumpyStandIn, _SparseStandIn)):
            key = id(obj)
            if key in sizes:
                return sizes[key]
            if key in busy:
                return 0
            busy.add(key)
            keep.append(obj)
            if isinstance(obj, dict):
                items = [*obj.keys(), *obj.values()]
            elif isinstance(obj, (_ChumpyStandIn, _SparseStandIn)):
                items = [getattr(obj, "state", None)]
            else:
                items = obj
            total = 8 * len(items)
            for item in items:
                total += measure(item, depth + 1)
                if total > max_bytes:
                    raise InputError(f"pickled value expands to more than max_bytes = {max_bytes} bytes")
            busy.discard(key)
            sizes[key] = total
            return total
        return 8

    total = measure(value, 0)
    if total > max_bytes:
        raise InputError(f"pickled value expands to more than max_bytes = {max_bytes} bytes")
    return total


def load_pickle_file(path, *, max_bytes: int = MAX_BYTES, max_depth: int = MAX_DEPTH) -> Any:
    """The value in a pickle or (uncompressed) joblib file, every failure an InputError naming the file."""
    from coin_warp.io.files import check_file

    check_file(path, "pickle")
    with open(path, "rb") as f:
        head = f.read(2)
        f.seek(0)
        if head[:1] in (b"\x1f", b"x") or head == b"BZ":
            raise InputError(
                f"{path}: compressed joblib files are not supported; re-save with joblib.dump(..., compress=0)"
            )
        if not head:
            raise InputError(f"{path}: empty file, expected a pickle")
        try:
            return load_restricted(f, max_bytes=max_bytes, max_depth=max_depth)
        except InputError as err:
            raise InputError(f"{path}: {err}") from None


load_numpy_pickle = load_pickle_file  # the adapters' older name
