"""Keypoint formats and how to read each from an SMPL-format body.

Two named formats: ``"smpl24"`` (SMPL's 24 joints, in their order) and ``"coco17"`` (the COCO
person keypoints ViTPose and mmpose predict). COCO's shoulders, elbows, wrists, hips, knees
and ankles are taken as the matching SMPL joints; its nose, eyes and ears lie on the surface,
so they are mesh vertices: SMPL's published vertex ids for official SMPL files, and for the
built-in stand-in body (or any other topology) the vertex nearest a point just outside the
head, found from the rest mesh's geometry.
"""

from __future__ import annotations

import numpy as np
import torch

from coin_warp.body import skeleton
from coin_warp.validate import InputError

COCO17_NAMES = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # fmt: skip
KEYPOINT_FORMATS = {"smpl24": skeleton.JOINT_NAMES, "coco17": COCO17_NAMES}
# limb segments for drawing (COCO's own skeleton, 0-based)
COCO17_EDGES = (
    (15, 13), (13, 11), (16, 14), (14, 12), (11, 12), (5, 11), (6, 12), (5, 6), (5, 7), (6, 8),
    (7, 9), (8, 10), (1, 2), (0, 1), (0, 2), (1, 3), (2, 4), (3, 5), (4, 6),
)  # fmt: skip

FACE_KEYPOINTS = COCO17_NAMES[:5]  # on the surface: vertices
# COCO keypoints 5..16 from SMPL joints
COCO17_BODY_JOINTS = (16, 17, 18, 19, 20, 21, 1, 2, 4, 5, 7, 8)
# Official SMPL (6890 vertices) face vertices, as published with smplx (vertex_ids.py).
SMPL_FACE_VERTEX_IDS = {"nose": 332, "left_eye": 2800, "right_eye": 6260, "left_ear": 583, "right_ear": 4071}
BUILTIN_BODY_NAME = "builtin stand-in body"


def num_keypoints(fmt: str) -> int:
    """Number of keypoints of a named format."""
    check_format(fmt)
    return len(KEYPOINT_FORMATS[fmt])


def edges(fmt: str) -> tuple[tuple[int, int], ...]:
    """Pairs of keypoint indices to draw as limbs."""
    check_format(fmt)
    if fmt == "coco17":
        return COCO17_EDGES
    return tuple((j, int(p)) for j, p in enumerate(skeleton.PARENTS) if p >= 0)


def check_format(fmt: str) -> None:
    """Raise InputError unless ``fmt`` names one of KEYPOINT_FORMATS."""
    if fmt not in KEYPOINT_FORMATS:
        raise InputError(f"keypoint format: expected one of {tuple(KEYPOINT_FORMATS)}, got {fmt!r}")


def face_vertex_ids(data) -> np.ndarray:
    """(5,) int64 vertex ids of nose, left eye, right eye, left ear, right ear on this body.

    ``data`` is a BodyModelData or a BodyModel (its rest template and joint regressor are read).

    Official SMPL topology (6890 vertices, not the built-in body) uses SMPL's published ids;
    otherwise each is the rest-mesh vertex nearest a point placed just outside the head:
    in front of the face for the nose, on its front for the eyes, beside the head for the ears.
    """
    verts, regressor = (np.asarray(_numpy(getattr(data, k)), dtype=np.float64) for k in ("v_template", "J_regressor"))
    if verts.shape[0] == 6890 and data.name != BUILTIN_BODY_NAME:
        return np.array([SMPL_FACE_VERTEX_IDS[k] for k in FACE_KEYPOINTS], dtype=np.int64)
    joints = regressor @ verts
    neck_y = joints[skeleton.JOINT_NAMES.index("neck"), 1]
    head = verts[(verts[:, 1] > neck_y + 0.04) & (np.abs(verts[:, 0]) < 0.15)]
    if len(head) < 5:
        raise InputError(f"{data.name}: cannot find a head above the neck joint to place face keypoints on")
    top = head[:, 1].max()
    height = top - neck_y
    x_half = 0.5 * (head[:, 0].max() - head[:, 0].min())
    z_front, z_mid = head[:, 2].max(), 0.5 * (head[:, 2].max() + head[:, 2].min())
    eye_y, nose_y = top - 0.48 * height, top - 0.65 * height
    targets = np.array(
        [
            [0.0, nose_y, z_front + 0.02],  # nose: just in front of the face
            [0.4 * x_half, eye_y, z_front - 0.015],  # left eye (the body's left is +x), set back from the front
            [-0.4 * x_half, eye_y, z_front - 0.015],
            [x_half + 0.05, eye_y, z_mid],  # left ear: beside the head
            [-x_half - 0.05, eye_y, z_mid],
        ]
    )
    return np.argmin(np.linalg.norm(verts[None] - targets[:, None], axis=-1), axis=1).astype(np.int64)


def _numpy(x):
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x


class KeypointMap:
    """Keypoints of one named format from a body's joints (and, for COCO, a few vertices).

    Args:
        fmt: "smpl24" or "coco17".
        data: the body, a BodyModelData or BodyModel (needed for "coco17": picks the face vertices).
    """

    def __init__(self, fmt: str, data=None) -> None:
        check_format(fmt)
        self.fmt = fmt
        self.vertex_ids = None
        # the body joints' index on each device, built once: indexing by the tuple itself would
        # copy a host index to the device every call, which a captured CUDA graph cannot hold
        self._joint_index: dict[torch.device, torch.Tensor] = {}
        if fmt == "coco17":
            if data is None:
                raise InputError("data: the coco17 format needs the body's arrays to place the face keypoints")
            self.vertex_ids = face_vertex_ids(data)

    @property
    def names(self) -> tuple[str, ...]:
        """The format's keypoint names, in its order."""
        return KEYPOINT_FORMATS[self.fmt]

    def from_body(self, body, betas, global_orient, body_pose, transl=None, *, backend: str = "warp") -> torch.Tensor:
        """(N, K, 3) keypoints [m] of the posed body; only the face vertices are skinned."""
        return self.joints_and_keypoints(body, betas, global_orient, body_pose, transl, backend=backend)[1]

    def joints_and_keypoints(
        self, body, betas, global_orient, body_pose, transl=None, *, backend: str = "warp"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 24, 3) joints and (N, K, 3) keypoints [m] of the posed body, from one pass of it."""
        if self.vertex_ids is None:
            joints = body.joints(betas, global_orient, body_pose, transl, backend=backend)
            return joints, joints
        ids = torch.as_tensor(self.vertex_ids, device=body.v_template.device)
        out = body.forward(betas, global_orient, body_pose, transl, backend=backend, vertex_ids=ids)
        return out.joints, self.combine(out.joints, out.vertices)

    def combine(self, joints: torch.Tensor, face_vertices: torch.Tensor | None = None) -> torch.Tensor:
        """(N, K, 3) keypoints from (N, 24, 3) joints and (N, 5, 3) face vertices (COCO only)."""
        if self.vertex_ids is None:
            return joints
        if face_vertices is None or face_vertices.shape[-2] != len(FACE_KEYPOINTS):
            raise InputError("face_vertices: coco17 needs the (N, 5, 3) nose, eye and ear vertices")
        return torch.cat([face_vertices, joints.index_select(1, self.prepare(joints.device))], dim=1)

    def prepare(self, device) -> torch.Tensor:
        """The body joints' index on ``device``, built at the first call (before any traced or captured step)."""
        device = torch.device(device)
        if device not in self._joint_index:
            self._joint_index[device] = torch.tensor(COCO17_BODY_JOINTS, dtype=torch.int64, device=device)
        return self._joint_index[device]
