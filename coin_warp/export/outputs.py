"""``export_result``: check everything, then write the asked-for outputs, all or none.

An output is one function ``write(inputs, folder) -> list[Path]`` (coin_warp.export.files,
.gltf, .recording) registered in ``OUTPUTS`` with what it needs beyond the fit result; a new
output is a new entry there and a flag in the CLI (coin_warp.fit.cli).  The sequence:

1. ``prepare_inputs`` reads and checks the result, the body, the observations, the frame
   rate and the output folder;
2. each wanted output's requirements are checked (an optional package, the observations);
3. the writers run into a staging folder (coin_warp.export.staging), whose files move into
   the output folder only once every writer has finished.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

from coin_warp.export.inputs import ExportInputs, prepare_inputs
from coin_warp.export.staging import final_paths, staged_folder
from coin_warp.validate import InputError


@dataclass(frozen=True)
class Output:
    """One kind of exported file.

    Attributes:
        writer: "module:function" of ``write(inputs, folder, **options) -> list[Path]``.
        flag: the CLI option that asks for it (for messages).
        packages: (import name, install hint) of optional packages it needs.
        check: "module:function" of ``check(inputs)``, raising InputError before anything is
            written if the inputs cannot make this output; or None.
    """

    writer: str
    flag: str
    packages: tuple[tuple[str, str], ...] = field(default=())
    check: str | None = None


OUTPUTS: dict[str, Output] = {
    "smpl": Output("coin_warp.export.files:write_smpl", "(always)"),
    "cameras": Output("coin_warp.export.files:write_cameras", "(always)"),
    "meshes": Output("coin_warp.export.files:write_meshes", "--meshes"),
    "views": Output("coin_warp.export.files:write_views", "(unless --no-video)"),
    "gltf": Output("coin_warp.export.gltf:write_gltf", "--gltf", (("pygltflib", "pip install pygltflib"),)),
    "rerun": Output(
        "coin_warp.export.recording:write_recording",
        "--rerun",
        (("rerun", "pip install 'coin-warp[viz]' (or: pip install rerun-sdk)"),),
        check="coin_warp.export.recording:check_recording",
    ),
    "overlay": Output(
        "coin_warp.export.overlay:write_overlay", "--overlay", check="coin_warp.export.overlay:check_overlay"
    ),
}


def _function(spec: str) -> Callable:
    module, name = spec.split(":")
    return getattr(importlib.import_module(module), name)


def check_requirements(name: str, inputs: ExportInputs) -> None:
    """Raise InputError if output ``name`` cannot be made: a package missing, or its check fails."""
    output = OUTPUTS[name]
    for package, hint in output.packages:
        try:
            importlib.import_module(package)
        except ImportError:
            raise InputError(
                f"{output.flag}: needs the Python package '{package}', which is not installed: {hint}"
            ) from None
    if output.check is not None:
        _function(output.check)(inputs)


def export_result(
    result_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    fps: float | None = None,
    mesh_every: int = 0,
    body_path: str | os.PathLike | None = None,
    observations_path: str | os.PathLike | None = None,
    video: bool = True,
    gltf: bool = False,
    rerun: bool = False,
    overlay: bool = False,
) -> list[Path]:
    """Export a fit: SMPL parameters and TUM cameras always, the rest as asked.

    Args:
        result_path: a fit's ``result.npz``.
        out_dir: the folder the files go to (made if missing).
        fps: frame rate [1/s] of timestamps, videos and animations; None takes the
            observations' (else 30).
        mesh_every: an OBJ mesh of every ``mesh_every``-th frame (0: none).
        body_path: an SMPL model file for meshes and the glTF (None: the built-in body).
        observations_path: the fit's observations (intrinsics, keypoints, video, scene points).
        video: write motion.mp4 and motion.png.
        gltf: write motion.glb (coin_warp.export.gltf).
        rerun: write motion.rrd (coin_warp.export.recording; needs rerun-sdk).
        overlay: write overlay.mp4 (coin_warp.export.overlay; needs the observations and their video).

    Returns:
        The paths written, in the order of ``OUTPUTS``.

    Raises:
        FileNotFoundError, InputError: before any file is written (coin_warp.export.inputs).
    """
    if mesh_every < 0:
        raise InputError(f"mesh_every: expected 0 (no meshes) or a positive frame step, got {mesh_every}")
    wanted = {"smpl": True, "cameras": True, "meshes": mesh_every > 0, "views": video, "gltf": gltf, "rerun": rerun,
              "overlay": overlay}  # fmt: skip
    options = {"meshes": {"every": mesh_every}}
    inputs = prepare_inputs(result_path, out_dir, fps=fps, body_path=body_path, observations_path=observations_path)
    names = [name for name in OUTPUTS if wanted.get(name)]
    for name in names:
        check_requirements(name, inputs)
    return write_outputs(
        inputs, out_dir, {name: partial(_function(OUTPUTS[name].writer), **options.get(name, {})) for name in names}
    )


def write_outputs(inputs: ExportInputs, out_dir, writers: dict[str, Callable]) -> list[Path]:
    """Run ``writers`` (name -> ``write(inputs, folder)``) and move their files into ``out_dir``.

    They write into a staging folder, moved once all have finished; on failure nothing is left behind.
    """
    out = Path(out_dir)
    written: list[Path] = []
    with staged_folder(out) as stage:
        for write in writers.values():
            written += write(inputs, stage)
        written = final_paths(stage, out, written)
    return written
