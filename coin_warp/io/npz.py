"""Reading ``.npz`` archives so that every corrupt file is an InputError naming the file and the key.

``np.load`` reads an archive lazily: a truncated or bit-flipped member fails only when it is
read, with whichever of zipfile's, zlib's or numpy's errors that damage happens to raise.
``read_npz`` reads every member at once and turns each of those into one message, and can
refuse an oversized member from its header, before its data is allocated.
"""

from __future__ import annotations

import zipfile

import numpy as np

from coin_warp.validate import InputError


def read_npz(path, *, what: str, max_elements: int | None = None) -> dict[str, np.ndarray]:
    """All arrays of the ``.npz`` at ``path`` (no pickles), keyed by name.

    Args:
        what: what the archive should hold, for messages ("observations").
        max_elements: refuse a member with more elements than this (read from its header).

    Raises:
        InputError: not a zip archive, a member that cannot be read (truncated, corrupt,
            pickled objects) or is too large; the message names the file and the key.
    """
    try:
        is_zip = zipfile.is_zipfile(path)
    except OSError as err:
        raise InputError(f"{path}: cannot be read ({err.strerror or type(err).__name__})") from None
    if not is_zip:  # np.load would take anything else for a pickle or an .npy
        with open(path, "rb") as f:
            head = f.read(6)
        if head == b"\x93NUMPY":
            raise InputError(f"{path}: expected a .npz archive of {what}, got a single .npy array")
        raise InputError(f"{path}: not a readable .npz archive of {what} (not a zip file: empty, truncated or corrupt)")
    try:
        archive = np.load(path, allow_pickle=False)
    except MemoryError:
        raise
    except Exception as err:  # zipfile, zlib and numpy each have their own words for damage
        raise InputError(f"{path}: not a readable .npz archive of {what} ({type(err).__name__})") from None
    out: dict[str, np.ndarray] = {}
    with archive as data:
        for key in data.files:
            try:
                if max_elements is not None:
                    _check_header(data, key, max_elements)
                out[key] = np.asarray(data[key])
            except InputError as err:
                raise InputError(f"{path}: {key}: {err}") from None
            except MemoryError:
                raise
            except Exception as err:
                detail = "holds pickled objects" if "allow_pickle" in str(err) else "truncated or corrupt"
                raise InputError(f"{path}: {key}: cannot be read, {detail} ({type(err).__name__})") from None
    return out


def _check_header(data, key: str, max_elements: int) -> None:
    """Refuse a member whose header declares more than ``max_elements`` elements."""
    with data.zip.open(key + ".npy") as member:
        version = np.lib.format.read_magic(member)
        reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, _ = reader(member)
    count = int(np.prod(shape, dtype=object)) if shape else 1
    if count > max_elements:
        raise InputError(f"shape {shape} has {count} elements, more than the limit of {max_elements}")
