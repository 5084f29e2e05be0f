"""Everything an export reads, checked before the first file is written.

``prepare_inputs`` loads the fit result, the body model and (optionally) the observations,
checks that they belong together and that the output folder can take the files, and returns
one ``ExportInputs``.  Every writer of coin_warp.export takes that object, so a writer never
meets a half-checked input in the middle of an export that has already written other files.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coin_warp.body import skeleton
from coin_warp.validate import InputError

SMPL_NUM_VERTICES = 6890  # the fit's parameters pose SMPL's mesh topology (built-in body or SMPL's own)
DEFAULT_FPS = 30.0  # when neither --fps nor the observations say


@dataclass
class ExportInputs:
    """A checked fit result and what goes with it (T frames).

    Attributes:
        result: the ``FitResult`` (world SMPL motion, joints, cameras).
        result_path: where it was read from.
        fps: frame rate [1/s] of every timeline the export writes.
        body_path: the SMPL file the meshes are posed with, or None for the built-in body.
        observations: the fit's ``Observations`` (intrinsics, image size, 2D keypoints, video,
            scene points), or None.
        body_model: the ``BodyModel`` of ``body_path`` (SMPL's 6890 vertices).
        observations_path: where the observations were read from, or None.
    """

    result: object
    result_path: Path
    fps: float
    body_path: str | None
    observations: object | None
    body_model: object
    observations_path: Path | None = None

    @property
    def num_frames(self) -> int:
        """T, the number of frames of the result."""
        return int(self.result.transl.shape[0])

    def pose(self, frames=None, *, vertices: bool = True):
        """The body posed at ``frames`` (default: all), on the CPU, in the world frame [m].

        A ``BodyOutput`` with (N, V, 3) vertices (None without ``vertices``), (N, 24, 3) joints and
        (N, 24, 3, 3) world joint rotations.
        """
        import torch

        r = self.result
        frames = np.arange(self.num_frames) if frames is None else np.asarray(frames)
        as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32)[frames])  # noqa: E731
        with torch.no_grad():
            return self.body_model(
                torch.as_tensor(np.asarray(r.betas, dtype=np.float32))[None, : self.body_model.num_betas],
                as_t(r.global_orient),
                as_t(r.body_pose),
                as_t(r.transl),
                vertices=vertices,
            )


def prepare_inputs(
    result_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    fps: float | None = None,
    body_path: str | os.PathLike | None = None,
    observations_path: str | os.PathLike | None = None,
) -> ExportInputs:
    """Load and check everything an export needs; raise before anything is written.

    Args:
        result_path: a fit's ``result.npz``.
        out_dir: the folder the files go to (made if missing; must not be a file).
        fps: frame rate [1/s]; None takes the result's if it records one, else the
            observations' (else 30).
        body_path: an SMPL model file, or None for the built-in body.
        observations_path: the fit's observations ``.npz``, or None.

    Raises:
        FileNotFoundError: the result, body or observations file does not exist.
        InputError: a file is unreadable, incomplete or does not belong with the others,
            ``fps`` is not a positive number, or the output folder cannot be written.
    """
    result = load_result(result_path)
    T = int(result.transl.shape[0])
    observations = None
    if observations_path is not None:
        observations = _load_observations(observations_path, T)
    if fps is None:  # a result that records its frame rate says it best, else its observations
        fps = getattr(result, "fps", None) or (observations.fps if observations is not None else DEFAULT_FPS)
    try:
        rate = float(fps)
    except (TypeError, ValueError):
        rate = float("nan")
    if not (np.isfinite(rate) and rate > 0):
        raise InputError(f"fps: expected a positive frame rate [1/s], got {fps!r}")
    body = _load_body(body_path)
    check_out_dir(out_dir)
    return ExportInputs(
        result=result,
        result_path=Path(result_path),
        fps=rate,
        body_path=None if body_path is None else os.fspath(body_path),
        observations=observations,
        body_model=body,
        observations_path=None if observations_path is None else Path(observations_path),
    )


# (field, shape with "T" for the frame count) of a complete fit result
RESULT_FIELDS = {
    "global_orient": ("T", 3),
    "body_pose": ("T", skeleton.NUM_BODY_JOINTS, 3),
    "transl": ("T", 3),
    "contacts": ("T", len(skeleton.CONTACT_JOINTS)),
    "betas": (skeleton.NUM_BETAS,),
    "joints": ("T", skeleton.NUM_JOINTS, 3),
    "cam_to_world": ("T", 4, 4),
}


def load_result(path: str | os.PathLike):
    """A ``FitResult`` read from ``path`` and checked to be complete.

    Complete: every field present, of one frame count T >= 1, and finite.
    """
    from coin_warp.fit.fitter import FitResult

    if os.path.isdir(path):
        raise InputError(f"fit result: {path} is a folder, expected a result.npz file")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"fit result not found: {path}")
    try:
        result = FitResult.load(path)
    except (KeyError, TypeError, ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as error:
        raise InputError(
            f"{path}: not a coin-warp fit result, or an incomplete one ({type(error).__name__}: {error})"
        ) from None
    body_pose = np.asarray(result.body_pose)
    if body_pose.ndim == 2 and body_pose.shape[1] == 3 * skeleton.NUM_BODY_JOINTS:
        result.body_pose = body_pose.reshape(-1, skeleton.NUM_BODY_JOINTS, 3)
    T = np.shape(result.transl)[0] if np.ndim(result.transl) == 2 else -1
    if T < 1:
        raise InputError(
            f"{path}: field 'transl' expected shape (T, 3) with T >= 1 frames, got {np.shape(result.transl)}"
        )
    for name, shape in RESULT_FIELDS.items():
        value = np.asarray(getattr(result, name))
        want = tuple(T if s == "T" else s for s in shape)
        if value.shape != want:
            text = "(" + ", ".join(str(s) for s in shape) + ")"
            raise InputError(f"{path}: field '{name}' expected shape {text} with T = {T}, got {value.shape}")
        if not np.isfinite(value).all():
            where = tuple(int(i) for i in np.argwhere(~np.isfinite(value))[0])
            raise InputError(f"{path}: field '{name}' holds a non-finite value at index {where}")
    if not np.isfinite(result.scale):
        raise InputError(f"{path}: field 'scale' is not finite ({result.scale})")
    return result


def _load_observations(path, num_frames: int):
    from coin_warp.data.observations import Observations

    if os.path.isdir(path):
        raise InputError(f"--observations: {path} is a folder, expected an observations .npz file")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"observations not found: {path}")
    obs = Observations.load(path)
    if obs.num_frames != num_frames:
        raise InputError(f"--observations: {path} has {obs.num_frames} frames, the fit result has {num_frames}")
    return obs


def _load_body(path):
    from coin_warp.body import load_body_model

    if path is not None and not os.path.exists(path):
        raise FileNotFoundError(f"--body: SMPL model file not found: {path}")
    body = load_body_model(path)
    V = int(body.v_template.shape[0])
    if V != SMPL_NUM_VERTICES:
        raise InputError(
            f"--body: {path} has {V} vertices, expected SMPL's {SMPL_NUM_VERTICES} (a fit result holds SMPL "
            f"parameters, which pose SMPL's mesh; a body of another topology would be posed wrongly)"
        )
    return body


def check_out_dir(out_dir: str | os.PathLike) -> None:
    """Raise InputError unless ``out_dir`` is (or can be made as) a writable folder."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} is a file, expected a folder for the exported files")
    existing = out
    while not existing.exists():  # the nearest folder that exists must let us make the rest
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"--out: {existing} is a file, so the folder {out} cannot be made")
    try:  # os.access misjudges some mounts and root; a real file says for sure
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        raise InputError(f"--out: cannot write into {existing} ({error.strerror or error})") from None


def video_file(inputs: ExportInputs) -> Path | None:
    """The observations' video, or None where they name none.

    A relative ``video_path`` is taken from the observations file's folder (where ``coin-warp
    synth --video`` writes it, as a bare file name) when it is there, else from the current folder.
    """
    obs = inputs.observations
    if obs is None or not obs.video_path:
        return None
    path = Path(obs.video_path)
    if not path.is_absolute() and inputs.observations_path is not None:
        beside = inputs.observations_path.parent / path
        if beside.exists() or not path.exists():
            path = beside
    return path


def check_video(inputs: ExportInputs) -> None:
    """Raise InputError unless the observations' video (if they name one) can be read.

    It must also have their frame count and image size.
    """
    import cv2

    path = video_file(inputs)
    if path is None:
        return
    if not path.is_file():
        raise InputError(f"video_path: the observations name the video {path}, which does not exist")
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise InputError(f"video_path: OpenCV cannot read {path} as a video")
        frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        size = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        ok, _ = capture.read()
    finally:
        capture.release()
    if not ok:
        raise InputError(f"video_path: {path} holds no readable frame")
    want_size = tuple(int(v) for v in inputs.observations.image_size)
    if size != want_size:
        raise InputError(
            f"video_path: {path} has frames of {size[0]} x {size[1]} px, the observations' image_size is "
            f"{want_size[0]} x {want_size[1]}"
        )
    if frames != inputs.num_frames:
        raise InputError(f"video_path: {path} has {frames} frames, the observations have {inputs.num_frames}")
