"""``load_body_model``: the one way to get a body, built-in or from a user's SMPL files."""

from __future__ import annotations

import os

import torch

from coin_warp.body.data import BodyModelData
from coin_warp.body.model import BodyModel
from coin_warp.validate import InputError

GENDERS = ("neutral", "male", "female")


def load_body_data(path: str | os.PathLike | None = None, *, gender: str = "neutral") -> BodyModelData:
    """The SMPL-format arrays of a body model.

    Args:
        path: None for the built-in stand-in body; an SMPL ``.pkl`` or ``.npz`` file; or a
            smplx-style folder holding ``SMPL_NEUTRAL.pkl``, ``SMPL_MALE.pkl``, ...
        gender: "neutral", "male" or "female"; picks the file inside a folder.
    """
    if gender not in GENDERS:
        raise InputError(f"gender: expected one of {GENDERS}, got {gender!r}")
    if path is None:
        from coin_warp.body.builtin import builtin_body_data

        return builtin_body_data()
    from coin_warp.body.files import read_body_file

    return read_body_file(path, gender=gender)


def load_body_model(
    path: str | os.PathLike | None = None,
    *,
    gender: str = "neutral",
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    num_betas: int = 10,
) -> BodyModel:
    """A stateless SMPL-format body (buffers only, like smplx's SMPLLayer) on ``device``.

    With ``path=None`` this is the built-in stand-in body: our own procedurally generated
    SMPL-format model (see coin_warp.body.builtin), not SMPL itself.
    """
    return BodyModel(load_body_data(path, gender=gender), num_betas=num_betas, dtype=dtype, device=device)
