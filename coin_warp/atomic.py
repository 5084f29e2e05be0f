"""Writing output files so that no reader ever sees half of one.

``atomic_path(path)`` hands out a temporary name beside ``path`` (ending in the same
suffix, since writers such as ``np.savez``, trimesh and OpenCV pick the format by it) and
renames it over ``path`` once the block has written it; if the block fails, the temporary
file is removed and ``path`` stays as it was.

No hidden temporary file outlives a failure, whatever the writer did with the name: the name
is unique to the call (process id and a random part, so two processes writing the same file
never share one), and every file starting with it is removed, which also catches a writer
that appended its own suffix (``np.savez("x.tmp")`` writes ``x.tmp.npz``).
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to write ``path`` through (see the module doc).

    Raises:
        FileNotFoundError: the folder ``path`` goes into does not exist (checked before the
            block runs, so the error names it rather than the hidden temporary name).
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileNotFoundError(f"no folder {folder} to write {path.name} into")
    stem = f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp"
    tmp = path.with_name(stem + path.suffix)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"{path}: nothing was written under its temporary name (a writer's own suffix?)")
        os.replace(tmp, path)
    except BaseException:
        for leftover in _leftovers(folder, stem):
            leftover.unlink(missing_ok=True)
        raise


def write_json(path: str | os.PathLike, data) -> Path:
    """Write ``data`` as indented JSON to ``path`` through ``atomic_path``, making its folder first."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1) + "\n")
    return path


def _leftovers(folder: Path, stem: str) -> list[Path]:
    """Files in ``folder`` whose names start with the temporary ``stem`` (unique to one call)."""
    try:
        return [entry for entry in folder.iterdir() if entry.name.startswith(stem)]
    except OSError:
        return []
