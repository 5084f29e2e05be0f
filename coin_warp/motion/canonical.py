"""The canonical frame of a motion window: first frame at the origin, on the ground, facing +z.

Which heading faces +z is the prior's choice (``heading_from``): the first frame's ("first",
the original priors) or the window's mean heading ("mean").  With "first" every training
window's first frame faces +z exactly, so the denoiser cannot turn that frame: it keeps
whatever heading it was given.  With "mean" no single frame is pinned.

World frame Y-up with the ground at y = 0 (ARCHITECTURE.md).  Canonicalising is a rotation
about the vertical axis through the first frame's root plus a horizontal shift, so heights
above the ground are unchanged and the whole window moves rigidly.  Rotating the translation
``transl`` instead of SMPL's pelvis joint (transl + J_0(beta)) changes the result only by a
constant horizontal shift of the whole window, R J_0 - J_0, so it is still a rigid motion of
the body and needs no body shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from coin_warp.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from coin_warp.validate import InputError, check_tensor

# Below this horizontal length the body's forward axis points (almost) straight up or down
# and its heading is read from the left axis instead.
_MIN_HORIZONTAL = 0.2
# Below this length of the mean heading vector (a window that turns nearly full circle) the
# mean heading is ill-defined and the first frame's heading is used instead.
_MIN_MEAN_RESULTANT = 0.3
HEADING_SOURCES = ("first", "mean")


@dataclass
class CanonicalFrame:
    """World -> canonical: x_c = R_y(-yaw) (x - origin).

    yaw: (...,) the heading [rad] about +y that faces +z (the first frame's or the window's mean)
    origin: (..., 3) the first frame's translation, dropped to the ground (y = 0) [m]
    """

    yaw: torch.Tensor
    origin: torch.Tensor


def yaw_matrix(yaw: torch.Tensor) -> torch.Tensor:
    """(...,) angles [rad] -> (..., 3, 3) rotations about +y."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    o, i = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, o, s, o, i, o, -s, o, c], dim=-1).unflatten(-1, (3, 3))


def heading(root_rotation: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) root rotations -> (...,) yaw [rad] of the body's forward (+z) axis about +y."""
    forward = root_rotation[..., :, 2]
    left = root_rotation[..., :, 0]
    # A pure yaw a maps +x to (cos a, 0, -sin a): the forward direction is (-left_z, left_x).
    from_forward = torch.stack([forward[..., 0], forward[..., 2]], -1)
    from_left = torch.stack([-left[..., 2], left[..., 0]], -1)
    use_forward = torch.linalg.norm(from_forward, dim=-1, keepdim=True) > _MIN_HORIZONTAL
    direction = torch.where(use_forward, from_forward, from_left)
    return torch.atan2(direction[..., 0], direction[..., 1])


def check_heading_source(heading_from: str, name: str = "heading_from") -> str:
    """``heading_from`` if it is one of HEADING_SOURCES, else an InputError naming ``name``."""
    if heading_from not in HEADING_SOURCES:
        raise InputError(f"{name}: expected one of {HEADING_SOURCES}, got {heading_from!r}")
    return heading_from


def canonicalise(
    global_orient: torch.Tensor, transl: torch.Tensor, heading_from: str = "first"
) -> tuple[torch.Tensor, torch.Tensor, CanonicalFrame]:
    """Move a window into its canonical frame.

    Args:
        global_orient: (..., T, 3) root axis-angle in the world [rad].
        transl: (..., T, 3) root translation in the world [m] (ground at y = 0).
        heading_from: "first" or "mean" (see the module docstring).

    Returns:
        global_orient_c: (..., T, 3), transl_c: (..., T, 3) in the canonical frame, and the
        CanonicalFrame that ``uncanonicalise`` undoes.
    """
    check_tensor("global_orient", global_orient, (None,) * (global_orient.ndim - 1) + (3,))
    check_tensor("transl", transl, tuple(global_orient.shape))
    return canonicalise_unchecked(global_orient, transl, check_heading_source(heading_from))


def mean_heading(yaw: torch.Tensor) -> torch.Tensor:
    """(..., T) per-frame headings [rad] -> (...,) their circular mean.

    Where the mean direction is too short to trust (the window turns nearly full circle) it is
    the first frame's heading; a ``torch.where``, so no device sync.
    """
    direction = torch.stack([torch.sin(yaw).mean(-1), torch.cos(yaw).mean(-1)], -1)
    mean = torch.atan2(direction[..., 0], direction[..., 1])
    return torch.where(torch.linalg.norm(direction, dim=-1) > _MIN_MEAN_RESULTANT, mean, yaw[..., 0])


def canonical_frame(global_orient: torch.Tensor, transl: torch.Tensor, heading_from: str = "first") -> CanonicalFrame:
    """The CanonicalFrame of (..., T, 3) world root poses: its heading (``heading_from``) and the first ground point."""
    if heading_from == "first":
        yaw = heading(axis_angle_to_matrix(global_orient[..., 0, :]))
    else:
        yaw = mean_heading(heading(axis_angle_to_matrix(global_orient)))
    first = transl[..., 0, :]
    origin = torch.stack([first[..., 0], torch.zeros_like(first[..., 1]), first[..., 2]], dim=-1)  # on the ground
    return CanonicalFrame(yaw=yaw, origin=origin)


def with_heading_gradient(frame: CanonicalFrame, share: float) -> CanonicalFrame:
    """``frame`` (read from differentiable poses), its origin a constant, its yaw passing ``share`` of its gradient.

    The values are unchanged; 1 keeps the yaw's own gradient, 0 makes the whole frame a constant.
    """
    yaw = frame.yaw.detach()
    if share != 0:
        yaw = yaw + share * (frame.yaw - yaw)
    return CanonicalFrame(yaw=yaw, origin=frame.origin.detach())


def to_frame(
    global_orient: torch.Tensor, transl: torch.Tensor, frame: CanonicalFrame
) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., T, 3) world root poses in a given canonical ``frame`` (``uncanonicalise`` undoes it).

    With a frame taken from detached poses (``canonical_frame(x.detach(), ...)``), the result's
    gradient reaches each frame only through that frame's own pose.
    """
    to_canonical = yaw_matrix(-frame.yaw)[..., None, :, :]  # (..., 1, 3, 3)
    transl_c = (to_canonical @ (transl - frame.origin[..., None, :])[..., None])[..., 0]
    return matrix_to_axis_angle(to_canonical @ axis_angle_to_matrix(global_orient)), transl_c


def canonicalise_unchecked(
    global_orient: torch.Tensor, transl: torch.Tensor, heading_from: str = "first"
) -> tuple[torch.Tensor, torch.Tensor, CanonicalFrame]:
    """``canonicalise`` without the input checks (each a device sync on CUDA).

    For data validated once up front (coin_warp.motion.windows.FrameBank).
    """
    frame = canonical_frame(global_orient, transl, heading_from)
    return (*to_frame(global_orient, transl, frame), frame)


def uncanonicalise(
    global_orient_c: torch.Tensor, transl_c: torch.Tensor, frame: CanonicalFrame
) -> tuple[torch.Tensor, torch.Tensor]:
    """The inverse of ``canonicalise``: (..., T, 3) canonical root pose -> world root pose."""
    to_world = yaw_matrix(frame.yaw)[..., None, :, :]
    transl = (to_world @ transl_c[..., None])[..., 0] + frame.origin[..., None, :]
    return matrix_to_axis_angle(to_world @ axis_angle_to_matrix(global_orient_c)), transl
