"""SMPL-format model files: reading the official ``.pkl`` / ``.npz`` files, writing our own.

Read: an SMPL ``.pkl`` as distributed (chumpy arrays and a sparse ``J_regressor`` included,
through the restricted unpickler of coin_warp.io.safe_pickle: neither chumpy nor scipy is
imported and no code in the file runs), an ``.npz`` with the same keys, or a smplx-style folder
(``DIR/SMPL_NEUTRAL.pkl`` or ``DIR/smpl/SMPL_NEUTRAL.pkl``, ``.npz`` too) where the gender picks
the file.  Write: an SMPL-format ``.pkl`` of plain numpy arrays that ``smplx.SMPL`` loads, or an
``.npz``; both atomically.
"""

from __future__ import annotations

import os
import pickle
import tempfile
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import numpy as np

from coin_warp.body import skeleton
from coin_warp.body.data import BodyModelData
from coin_warp.body.loader import GENDERS
from coin_warp.io import safe_pickle
from coin_warp.validate import InputError, check_shape

# The keys an SMPL file must hold (others, e.g. J_regressor_prior or bs_style, are ignored).
SMPL_KEYS = ("v_template", "f", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table")
# SMPL stores the root's parent as -1 cast to uint32.
ROOT_PARENT_UINT32 = 2**32 - 1
SUFFIXES = (".pkl", ".npz")
PICKLE_PROTOCOL = 4  # Python 3 only (as smplx is); stores bytes raw, unlike protocol 2


# ---------------------------------------------------------------- where the file is
def _official_name(gender: str) -> str:
    # SMPL's own download names them basicModel_neutral_lbs_10_207_0_v1.0.0.pkl, basicmodel_m_...
    return {"neutral": "neutral", "male": "m", "female": "f"}[gender]


def resolve_body_path(path: str | os.PathLike, *, gender: str = "neutral") -> Path:
    """The model file ``path`` names: the file itself, or the gender's file inside a folder.

    In a folder DIR this looks for ``SMPL_<GENDER>.pkl`` then ``.npz`` in DIR and DIR/smpl
    (smplx's ``model_path`` layouts), then for SMPL's own download names
    (``basicmodel_<neutral|m|f>_lbs_*.pkl``, any case).

    Raises:
        FileNotFoundError: ``path`` does not exist, or the folder has no file for ``gender``
            (the message lists the model files it has).
        InputError: an unknown gender, or several official-name files for one gender.
    """
    if gender not in GENDERS:
        raise InputError(f"gender: expected one of {GENDERS}, got {gender!r}")
    path = Path(path).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such SMPL model file or folder")
    if not path.is_dir():
        return path
    folders = [path, path / "smpl"]
    for folder in folders:
        for suffix in SUFFIXES:
            candidate = folder / f"SMPL_{gender.upper()}{suffix}"
            if candidate.is_file():
                return candidate
    prefix = f"basicmodel_{_official_name(gender)}_lbs_"
    official = sorted(
        f
        for folder in folders
        if folder.is_dir()
        for f in folder.iterdir()
        if f.is_file() and f.name.lower().startswith(prefix) and f.suffix == ".pkl"
    )
    if len(official) > 1:
        raise InputError(f"{path}: several {gender} SMPL files, name one of them: {[str(f) for f in official]}")
    if official:
        return official[0]
    present = sorted(
        str(f.relative_to(path))
        for folder in folders
        if folder.is_dir()
        for f in folder.iterdir()
        if f.is_file() and f.suffix in SUFFIXES
    )
    raise FileNotFoundError(
        f"{path}: no {gender} SMPL model (looked for SMPL_{gender.upper()}.pkl/.npz in it and in its smpl/ "
        f"folder, and for {prefix}*.pkl); model files there: {', '.join(present) or 'none'}"
    )


# ---------------------------------------------------------------- reading
def _read_pkl(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as file:
            content = safe_pickle.load_restricted(file)
    except InputError as err:
        raise InputError(f"{path}: {err}") from err
    except (
        pickle.UnpicklingError,
        EOFError,
        ValueError,
        TypeError,
        AttributeError,
        IndexError,
        KeyError,
        UnicodeDecodeError,
        MemoryError,
        RuntimeError,
    ) as err:
        raise InputError(
            f"{path}: not a readable SMPL pickle, truncated or corrupt ({type(err).__name__}: {err})"
        ) from err
    if not isinstance(content, dict):
        raise InputError(f"{path}: expected a pickled dict of SMPL arrays, got {type(content).__name__}")
    return content


def _read_npz(path: Path) -> dict[str, Any]:
    if not zipfile.is_zipfile(path):  # else np.load would take it for a pickle or .npy
        raise InputError(f"{path}: not a zip archive as an .npz is, truncated or corrupt")
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {key: npz[key] for key in npz.files}
    except ValueError as err:
        if "allow_pickle" in str(err):
            raise InputError(f"{path}: holds pickled objects, which an .npz SMPL file must not") from err
        raise InputError(f"{path}: not a readable .npz, truncated or corrupt ({err})") from err
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, KeyError) as err:
        raise InputError(f"{path}: not a readable .npz, truncated or corrupt ({type(err).__name__}: {err})") from err


def _numeric(arrays: dict[str, Any], key: str, path: Path, dtype) -> np.ndarray:
    try:
        return np.asarray(safe_pickle.to_array(arrays[key], key), dtype=dtype)
    except InputError as err:
        raise InputError(f"{path}: key '{key}': {err}") from err
    except (TypeError, ValueError, IndexError, RecursionError, MemoryError) as err:
        # a value that numpy cannot take, or a chumpy/sparse state that does not add up
        raise InputError(f"{path}: key '{key}' is not a numeric array ({type(err).__name__}: {err})") from err


def _integers(arrays: dict[str, Any], key: str, path: Path) -> np.ndarray:
    values = _numeric(arrays, key, path, None)
    if values.dtype.kind not in "iu" and not (values.dtype.kind == "f" and np.all(np.mod(values, 1) == 0)):
        raise InputError(f"{path}: key '{key}' expected integers, got dtype {values.dtype}")
    return values.astype(np.int64)


def _parents(kintree_table: np.ndarray, path: Path) -> np.ndarray:
    """(24,) parents, -1 at the root, from SMPL's (2, 24) [parent; joint] table."""
    check_shape(f"{path}: key 'kintree_table'", kintree_table, (2, skeleton.NUM_JOINTS))
    if not np.array_equal(kintree_table[1], np.arange(skeleton.NUM_JOINTS)):
        raise InputError(
            f"{path}: key 'kintree_table' row 1 must list the joints 0..23 in order, got {kintree_table[1].tolist()}"
        )
    parents = kintree_table[0].copy()
    if parents[0] in (-1, ROOT_PARENT_UINT32):
        parents[0] = -1
    return parents


def body_data_from_arrays(arrays: dict[str, Any], path: str | os.PathLike) -> BodyModelData:
    """BodyModelData from a dict of SMPL keys (as read from ``path``, named by its file name).

    Raises:
        InputError: a key is missing, not numeric, or (BodyModelData's check) wrongly shaped or
            not finite.
    """
    path = Path(path)
    missing = [key for key in SMPL_KEYS if key not in arrays]
    if missing:
        raise InputError(f"{path}: missing SMPL keys {missing} (it has {sorted(arrays)})")
    shapedirs = _numeric(arrays, "shapedirs", path, np.float64)
    if shapedirs.ndim == 3 and shapedirs.shape[2] < skeleton.NUM_BETAS:
        raise InputError(
            f"{path}: key 'shapedirs' expected at least {skeleton.NUM_BETAS} shape directions, got {shapedirs.shape}"
        )
    return BodyModelData(
        v_template=_numeric(arrays, "v_template", path, np.float64),
        faces=_integers(arrays, "f", path),
        shapedirs=shapedirs,
        posedirs=_numeric(arrays, "posedirs", path, np.float64),
        J_regressor=_numeric(arrays, "J_regressor", path, np.float64),
        weights=_numeric(arrays, "weights", path, np.float64),
        parents=_parents(_integers(arrays, "kintree_table", path), path),
        name=path.name,
    )


def read_body_arrays(path: str | os.PathLike) -> dict[str, Any]:
    """Every key of one ``.pkl`` or ``.npz`` model file (chumpy/sparse values as stand-ins)."""
    path = Path(path)
    if path.suffix not in SUFFIXES:
        raise InputError(f"{path}: expected an SMPL .pkl or .npz file or a folder of them, got a '{path.suffix}' file")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such SMPL model file")
    return _read_pkl(path) if path.suffix == ".pkl" else _read_npz(path)


def read_body_file(path: str | os.PathLike, *, gender: str = "neutral") -> BodyModelData:
    """Read an SMPL-format model: an official ``.pkl``, an ``.npz``, or a smplx-style folder.

    Args:
        path: a ``.pkl`` / ``.npz`` file, or a folder holding ``SMPL_<GENDER>.pkl`` (or
            ``smpl/SMPL_<GENDER>.pkl``, see ``resolve_body_path``).
        gender: "neutral", "male" or "female"; picks the file in a folder (a file is read as is).

    Returns:
        BodyModelData in float64 (int64 faces and parents), named by the file's name.

    Raises:
        FileNotFoundError: no such file, or no file for ``gender`` in the folder.
        InputError: a refused pickle, a corrupt or truncated file, a missing key, wrong shapes
            or non-finite values (each message names the file).
    """
    file = resolve_body_path(path, gender=gender)
    return body_data_from_arrays(read_body_arrays(file), file)


# ---------------------------------------------------------------- writing
def body_arrays(data: BodyModelData) -> dict[str, np.ndarray | str]:
    """The SMPL-format dict of ``data``: SMPL's keys and dtypes, as plain numpy arrays."""
    kintree_table = np.stack([data.parents, np.arange(skeleton.NUM_JOINTS)]).astype(np.int64)
    kintree_table[0, 0] = ROOT_PARENT_UINT32
    return {
        "v_template": np.ascontiguousarray(data.v_template, dtype=np.float64),
        "f": np.ascontiguousarray(data.faces, dtype=np.uint32),
        "shapedirs": np.ascontiguousarray(data.shapedirs, dtype=np.float64),
        "posedirs": np.ascontiguousarray(data.posedirs, dtype=np.float64),
        "J_regressor": np.ascontiguousarray(data.J_regressor, dtype=np.float64),
        "weights": np.ascontiguousarray(data.weights, dtype=np.float64),
        "kintree_table": kintree_table,
        # Not read by smplx or by us, but SMPL's own loader expects them.
        "J": data.J_regressor @ data.v_template,
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


def _write_atomically(path: str | os.PathLike, suffix: str, write: Callable[[IO[bytes]], None]) -> Path:
    """Write through ``write`` into a temporary file beside ``path``, then rename it over ``path``.

    A reader never sees a half-written model, and a failed write leaves ``path`` as it was.
    """
    path = Path(path).expanduser()
    if path.suffix != suffix:
        raise InputError(f"path: expected a '{suffix}' file name, got {str(path)!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temp_name, path)
    except BaseException:
        os.unlink(temp_name)
        raise
    return path


class _PortablePickler(pickle._Pickler):  # the pure-Python Pickler: its save_global can be overridden
    """Names numpy's pickle helpers by their NumPy-1 home, ``numpy.core``.

    NumPy 2 pickles arrays through ``numpy._core.multiarray._reconstruct``, a module NumPy 1
    lacks; NumPy 2 still resolves the old ``numpy.core.multiarray`` name for pickles (without a
    deprecation warning), so a file written this way loads under either.
    """

    def save_global(self, obj: Any, name: str | None = None) -> None:
        module = getattr(obj, "__module__", None) or ""
        if not module.startswith("numpy._core."):
            super().save_global(obj, name)
            return
        name = name or obj.__qualname__
        self.write(pickle.GLOBAL + f"numpy.core.{module[len('numpy._core.') :]}\n{name}\n".encode("ascii"))
        self.memoize(obj)


def write_body_pkl(data: BodyModelData, path: str | os.PathLike) -> Path:
    """Write ``data`` as an SMPL-format ``.pkl`` (plain numpy arrays: no chumpy, no scipy).

    ``smplx.SMPL(model_path=path)`` loads it (given a file, smplx opens it directly), under
    NumPy 1 or 2; the root's parent is stored as 4294967295 like SMPL's.  Returns the path written.
    """
    arrays = body_arrays(data)
    return _write_atomically(path, ".pkl", lambda file: _PortablePickler(file, protocol=PICKLE_PROTOCOL).dump(arrays))


def write_body_npz(data: BodyModelData, path: str | os.PathLike) -> Path:
    """Write ``data`` as an ``.npz`` with the SMPL keys (read back with ``allow_pickle=False``)."""
    arrays = body_arrays(data)
    return _write_atomically(path, ".npz", lambda file: np.savez(file, **arrays))


def write_body_file(data: BodyModelData, path: str | os.PathLike) -> Path:
    """Write ``data`` as ``.pkl`` or ``.npz``, by the suffix of ``path``."""
    suffix = Path(path).suffix
    if suffix not in SUFFIXES:
        raise InputError(f"path: expected a .pkl or .npz file name, got {str(path)!r}")
    return (write_body_pkl if suffix == ".pkl" else write_body_npz)(data, path)
