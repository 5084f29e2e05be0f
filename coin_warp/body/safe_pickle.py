"""Reading SMPL's pickles without chumpy, without scipy, and without running their code.

The official SMPL ``.pkl`` files are Python-2 pickles that hold chumpy ``Ch`` objects (an
autodiff array library that no longer installs on current Python) and a ``scipy.sparse``
``J_regressor``.  A pickle can call any importable function while it loads, so
``pickle.load`` on a file from the internet can run code.  This unpickler resolves globals
from a fixed table only: chumpy's array classes and scipy's compressed sparse matrices map to
stand-ins that keep the pickled state and turn it into numpy arrays; numpy's own
reconstruction helpers are allowed; every other global is refused, before anything runs.
"""

from __future__ import annotations

import copyreg
import pickle
from collections.abc import Callable
from typing import IO, Any

import numpy as np

from coin_warp.validate import InputError

# Python-2 module names as Python-2 pickles write them, and their Python-3 homes.
_PY2_MODULES = {"__builtin__": "builtins", "copy_reg": "copyreg"}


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
    return allowed


_ALLOWED_GLOBALS = _allowed_globals()


class _RestrictedUnpickler(pickle.Unpickler):
    """An Unpickler whose globals come from ``_ALLOWED_GLOBALS`` only."""

    def find_class(self, module: str, name: str) -> Any:
        key = (_PY2_MODULES.get(module, module), name)
        if key in _ALLOWED_GLOBALS:
            return _ALLOWED_GLOBALS[key]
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


def load_restricted(file: IO[bytes]) -> Any:
    """Unpickle ``file`` (Python 2 or 3) with the restricted globals; stand-ins stay unresolved.

    Raises:
        InputError: the pickle names a global outside the table (nothing it names has run).
    """
    return _RestrictedUnpickler(file, encoding="latin1").load()
