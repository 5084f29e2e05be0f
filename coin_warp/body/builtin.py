"""The built-in stand-in body: an SMPL-format model generated here, from no licensed data.

It has exactly SMPL's array shapes (6890 vertices, 13776 triangles of one closed genus-0
surface, SMPL's 24-joint tree, 10 shape directions, 207 pose correctives), so every part of
coin-warp runs and is tested without SMPL's files.  It is a stand-in, not SMPL: users who
have SMPL point ``load_body_model`` at their own files.  See docs/body.md.

Generation (coin_warp.body.standin) is deterministic float64 numpy on the CPU plus Warp's CPU
marching cubes, and takes seconds; the result is cached in memory and in a compressed
``.npz`` (5 MB) under ``$COIN_WARP_CACHE`` (default ``~/.cache/coin_warp``), keyed by
``GENERATOR_VERSION``.
"""

from __future__ import annotations

import functools
import logging
import os
import tempfile
import warnings

import numpy as np
from tqdm import tqdm

from coin_warp.body import skeleton
from coin_warp.body.data import BodyModelData
from coin_warp.body.standin import blendshapes, rig, surface
from coin_warp.body.standin.shape import BodySDF
from coin_warp.validate import InputError

log = logging.getLogger(__name__)

# Bump whenever the generated arrays change: old cache files are then ignored.
GENERATOR_VERSION = 1
NAME = "builtin stand-in body"
NUM_VERTICES = 6890  # SMPL's; with a closed genus-0 surface, 2 * 6890 - 4 = 13776 faces
FIELDS = ("v_template", "faces", "shapedirs", "posedirs", "J_regressor", "weights", "parents")


def cache_path() -> str:
    """Where the generated arrays are cached (``$COIN_WARP_CACHE`` or ``~/.cache/coin_warp``)."""
    folder = os.environ.get("COIN_WARP_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "coin_warp")
    return os.path.join(folder, f"builtin_body_v{GENERATOR_VERSION}.npz")


def build_body_arrays(*, progress: bool | None = None) -> dict[str, np.ndarray]:
    """Generate the stand-in body from scratch (no cache): SMPL's field names -> arrays.

    Args:
        progress: show a progress bar (None: only on a terminal).
    """
    sdf = BodySDF()
    with tqdm(total=4, desc="building the stand-in body", disable=None if progress is None else not progress) as bar:
        bar.set_postfix_str("surface")
        verts, faces = surface.build_surface(sdf, NUM_VERTICES)
        bar.update()
        bar.set_postfix_str("skinning")
        weights = rig.skinning_weights(sdf, verts, faces)
        regressor = rig.joint_regressor(verts)
        bar.update()
        bar.set_postfix_str("shape directions")
        shapedirs, _ = blendshapes.shape_directions(verts, weights)
        bar.update()
        bar.set_postfix_str("pose correctives")
        posedirs = blendshapes.pose_correctives(verts, surface.vertex_normals(verts, faces), weights)
        bar.update()
    arrays = {
        "v_template": verts,
        "shapedirs": shapedirs,
        "posedirs": posedirs,
        "J_regressor": regressor,
        "weights": weights,
    }
    # Round to float32 precision (kept as float64, SMPL's dtype): machines whose maths
    # libraries differ in the last bit of a float64 then still give the same arrays.
    arrays = {k: a.astype(np.float32).astype(np.float64) for k, a in arrays.items()}
    return arrays | {"faces": faces.astype(np.int64), "parents": skeleton.PARENTS.copy()}


def _read_cache(path: str) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as npz:
            if int(npz["generator_version"]) != GENERATOR_VERSION:
                return None
            return {k: npz[k] for k in FIELDS}
    except FileNotFoundError:
        return None
    except (OSError, KeyError, ValueError) as err:  # a truncated or foreign file: rebuild
        log.info("ignoring unreadable stand-in body cache %s (%s)", path, err)
        return None


def _write_cache(path: str, arrays: dict[str, np.ndarray]) -> None:
    """Write atomically (a temporary file renamed into place), so readers never see half a file."""
    folder = os.path.dirname(path)
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".builtin_body_", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez_compressed(f, generator_version=np.int64(GENERATOR_VERSION), **arrays)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError as err:
        warnings.warn(
            f"could not cache the stand-in body at {path} ({err}); it will be rebuilt next time", stacklevel=2
        )


@functools.lru_cache(maxsize=1)
def builtin_body_data() -> BodyModelData:
    """The built-in stand-in body (read-only arrays, built once per machine and cached)."""
    path = cache_path()
    arrays = _read_cache(path)
    if arrays is not None:
        try:
            data = BodyModelData(**arrays, name=NAME)
        except InputError as err:
            log.info("ignoring stand-in body cache %s (%s)", path, err)
            arrays = None
    if arrays is None:
        arrays = build_body_arrays()
        _write_cache(path, arrays)
        data = BodyModelData(**arrays, name=NAME)
    for field in FIELDS:  # one shared object: nobody may change it in place
        getattr(data, field).flags.writeable = False
    return data
