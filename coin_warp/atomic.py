"""Writing output files so that no reader ever sees half of one.

``atomic_path(path)`` hands out a temporary name beside ``path`` (ending in the same
suffix, since writers such as ``np.savez``, trimesh and OpenCV pick the format by it) and
renames it over ``path`` once the block has written it; if the block fails, the temporary
file is removed and ``path`` stays as it was.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
