"""All of an export's files, or none of them.

Writers write into a hidden staging folder inside the output folder; only when every writer
has finished are the files moved to their places (renames within one file system).  If a
writer fails, or the export is interrupted, the staging folder is removed, and so is the
output folder if the export made it: an export that fails leaves nothing behind, and a file
that was there before it stays as it was.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def staged_folder(out_dir: str | os.PathLike) -> Iterator[Path]:
    """Yield a fresh folder to write into; on success its content lands in ``out_dir``.

    Files keep their paths relative to the staging folder (``meshes/frame_00000.obj`` goes
    to ``out_dir/meshes/frame_00000.obj``) and replace files of the same name.
    """
    out = Path(out_dir)
    made = [p for p in (out, *out.parents) if not p.exists()]  # the folders this export makes
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".export-", dir=out))
    try:
        yield stage
        _move_into(stage, out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        for folder in made:  # innermost first; only if still empty
            try:
                folder.rmdir()
            except OSError:
                break
        raise
    shutil.rmtree(stage, ignore_errors=True)


def _move_into(stage: Path, out: Path) -> None:
    for source in sorted(stage.rglob("*")):
        if source.is_dir():
            continue
        target = out / source.relative_to(stage)
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(source, target)


def final_paths(stage: Path, out: Path, written: list[Path]) -> list[Path]:
    """The places that files written under ``stage`` have once moved into ``out``."""
    return [out / Path(p).relative_to(stage) for p in written]
