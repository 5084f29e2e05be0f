"""The stateless body model: SMPL-format buffers and a differentiable forward.

Like smplx's ``SMPLLayer``, it owns no variables: the optimiser owns betas, poses and
translations and passes them in.  Two backends compute the same math:

* ``"warp"`` (default): Rodrigues, forward kinematics and skinning as Warp kernels with
  hand-written backward passes (coin_warp.kernels.body);
* ``"torch"``: the plain-torch reference (coin_warp.body.reference).

Blend shapes stay torch matmuls on both (dense products belong to BLAS/cuBLAS).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from coin_warp.body import reference, skeleton
from coin_warp.body.data import BodyModelData
from coin_warp.validate import InputError, check_all_finite, check_tensor


@dataclass
class BodyOutput:
    """What a forward pass returns (all on the model's device and dtype).

    vertices: (N, V, 3) posed mesh [m], or None from the joints-only path
    joints: (N, 24, 3) posed joints [m]
    joint_rotations: (N, 24, 3, 3) world rotation of each joint
    """

    vertices: torch.Tensor | None
    joints: torch.Tensor
    joint_rotations: torch.Tensor


class VertexSubset:
    """Some vertices of a body, prepared once for skinning them alone (``BodyModel.vertex_subset``).

    Holds the vertices' slices of the template, blend shapes and weights (and, once used, the
    Warp skinning layout), so a fitting loop that skins the same keypoint vertices every step
    pays for slicing and validation once.  Make it after moving the model to its device.
    """

    def __init__(self, model: BodyModel, ids: torch.Tensor) -> None:
        V = model.v_template.shape[0]
        self.owner = id(model)
        self.ids = ids  # (K,) int64
        self.v_template = model.v_template[ids]  # (K, 3)
        self.shapedirs = model.shapedirs[ids]  # (K, 3, B)
        self.posedirs = model.posedirs.reshape(-1, V, 3)[:, ids].reshape(model.posedirs.shape[0], -1)  # (207, K*3)
        self.lbs_weights = model.lbs_weights[ids]  # (K, 24)


class BodyModel(torch.nn.Module):
    """An SMPL-format body with exact SMPL array shapes, forward in Warp or torch."""

    def __init__(
        self,
        data: BodyModelData,
        *,
        num_betas: int = skeleton.NUM_BETAS,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        if not 1 <= num_betas <= data.num_betas:
            raise InputError(f"num_betas: expected 1..{data.num_betas} for {data.name}, got {num_betas}")
        self.name = data.name
        self.num_betas = num_betas
        as_t = lambda a: torch.tensor(np.asarray(a), dtype=dtype)  # noqa: E731  (a copy: data stays untouched)
        V = data.num_vertices
        shapedirs = data.shapedirs[:, :, :num_betas]
        self.register_buffer("v_template", as_t(data.v_template))  # (V, 3)
        self.register_buffer("shapedirs", as_t(shapedirs))  # (V, 3, B)
        # smplx's layout: (207, V * 3), so pose features (N, 207) @ posedirs is one matmul
        self.register_buffer("posedirs", as_t(data.posedirs.reshape(V * 3, -1).T))
        self.register_buffer("J_regressor", as_t(data.J_regressor))  # (24, V)
        self.register_buffer("lbs_weights", as_t(data.weights))  # (V, 24)
        self.register_buffer("faces", torch.as_tensor(data.faces.astype(np.int64)))  # (F, 3)
        self.register_buffer("parents", torch.as_tensor(data.parents.astype(np.int64)))  # (24,)
        # Joints are linear in the shaped vertices, so regress the template and the shape
        # directions once: the joints-only path then never touches the mesh.
        self.register_buffer("joint_template", as_t(data.J_regressor @ data.v_template))  # (24, 3)
        self.register_buffer("joint_shapedirs", as_t(np.einsum("jv,vkb->jkb", data.J_regressor, shapedirs)))
        self._skeleton_tree = None  # the Warp kinematic tree's tables, once prepare_skeleton built them
        self.to(device)

    # ------------------------------------------------------------------ inputs
    def _check_inputs(self, betas, global_orient, body_pose, transl, check_values: bool):
        go = check_tensor("global_orient", global_orient, (None, 3), finite=False)
        N = go.shape[0]
        if isinstance(body_pose, torch.Tensor) and body_pose.ndim == 3:
            check_tensor("body_pose", body_pose, (N, skeleton.NUM_BODY_JOINTS, 3), finite=False)
            body_pose = body_pose.reshape(N, -1)
        bp = check_tensor("body_pose", body_pose, (N, 3 * skeleton.NUM_BODY_JOINTS), finite=False)
        b = check_tensor("betas", betas, (None, self.num_betas), finite=False)
        if b.shape[0] not in (1, N):
            raise InputError(
                f"betas: expected shape ({N}, {self.num_betas}) or (1, {self.num_betas}), got {tuple(b.shape)}"
            )
        given = {"betas": b, "global_orient": go, "body_pose": bp}
        if transl is not None:
            given["transl"] = check_tensor("transl", transl, (N, 3), finite=False)
        for name, t in given.items():
            if t.device != self.v_template.device or t.dtype != self.v_template.dtype:
                raise InputError(
                    f"{name}: expected {self.v_template.dtype} on {self.v_template.device} (the model's), "
                    f"got {t.dtype} on {t.device}"
                )
        if check_values:
            check_all_finite(given)  # one device sync for all inputs
        return b.expand(N, -1), go, bp.reshape(N, skeleton.NUM_BODY_JOINTS, 3)

    # ------------------------------------------------------------------ forward
    def forward(
        self,
        betas: torch.Tensor,
        global_orient: torch.Tensor,
        body_pose: torch.Tensor,
        transl: torch.Tensor | None = None,
        *,
        backend: str = "warp",
        vertices: bool = True,
        vertex_ids: torch.Tensor | VertexSubset | None = None,
        check_values: bool = True,
    ) -> BodyOutput:
        """Pose the body.

        Args:
            betas: (N, B) or (1, B) shape coefficients.
            global_orient: (N, 3) root axis-angle [rad].
            body_pose: (N, 69) or (N, 23, 3) body joints' axis-angle [rad].
            transl: (N, 3) root translation [m], or None.
            backend: "warp" (kernels) or "torch" (plain reference).
            vertices: False for the joints-only path (no skinning at all).
            vertex_ids: (K,) vertex indices, or a VertexSubset made by ``vertex_subset`` (cheaper
                in a loop): skin only these (e.g. keypoints on vertices); ``vertices`` of the
                output is then (N, K, 3).
            check_values: check the inputs for NaN/inf (one device sync); shapes, dtypes and
                devices are always checked.  Hot loops whose inputs are known finite pass False.
        """
        if backend not in ("warp", "torch"):
            raise InputError(f"backend: expected 'warp' or 'torch', got {backend!r}")
        betas, global_orient, body_pose = self._check_inputs(betas, global_orient, body_pose, transl, check_values)
        subset = None
        if vertices and vertex_ids is not None:
            subset = vertex_ids if isinstance(vertex_ids, VertexSubset) else self.vertex_subset(vertex_ids)
            if subset.owner != id(self) or subset.v_template.device != self.v_template.device:
                raise InputError("vertex_ids: this VertexSubset was made by another body model or before .to(device)")
        ops = _warp_ops() if backend == "warp" else _TorchOps
        prepared = {"tree": self._prepared_tree(global_orient.device)} if backend == "warp" else {}
        rotations, world_rot, joints, _, transform_translation = ops.pose_skeleton(
            global_orient, body_pose, betas, self.joint_template, self.joint_shapedirs, self.parents, **prepared
        )
        verts = None
        if vertices:
            source = self if subset is None else subset  # whose template, blend shapes and weights
            v_posed = source.v_template + reference.shape_blend(betas, source.shapedirs)
            v_posed = v_posed + (reference.pose_features(rotations) @ source.posedirs).reshape(v_posed.shape)
            verts = ops.skin(source, v_posed, world_rot, transform_translation)
        if transl is not None:
            joints = joints + transl[:, None]
            verts = verts + transl[:, None] if verts is not None else None
        return BodyOutput(vertices=verts, joints=joints, joint_rotations=world_rot)

    def joints(
        self, betas, global_orient, body_pose, transl=None, *, backend: str = "warp", check_values: bool = True
    ) -> torch.Tensor:
        """(N, 24, 3) posed joints by the joints-only path (the mesh is never skinned)."""
        return self.forward(
            betas, global_orient, body_pose, transl, backend=backend, vertices=False, check_values=check_values
        ).joints

    def prepare_skeleton(self) -> None:
        """Build the Warp kinematic tree's tables now, on the model's device.

        For the same reason as ``prepare_skinning``: a traced step must find them built. The
        model keeps them and hands them to the kernel itself, so a traced step reads a plain
        attribute, not the tables' cache (whose weak references dynamo would guard on).
        """
        self._skeleton_tree = _warp_ops().kinematic_tree(self.parents, self.joint_template.device)

    def _prepared_tree(self, device: torch.device):
        """The tables ``prepare_skeleton`` built, where they are on ``device`` (None: not built there)."""
        tree = self._skeleton_tree
        return tree if tree is not None and tree.parents.device == device else None

    def prepare_skinning(self, subset: VertexSubset | None = None) -> None:
        """Build the Warp skinning layout of the mesh (or of ``subset``) now.

        A step that ``torch.compile`` traces must find it built: built there, it breaks the
        graph, and under CUDA-graph replay its tensors are outputs the next replay overwrites.
        """
        _warp_ops().skinning_layout(self if subset is None else subset)

    def vertex_subset(self, vertex_ids: torch.Tensor) -> VertexSubset:
        """Validate (K,) vertex indices once and prepare them for ``forward(vertex_ids=...)``."""
        return VertexSubset(self, self._check_vertex_ids(vertex_ids))

    def _check_vertex_ids(self, vertex_ids) -> torch.Tensor:
        if not isinstance(vertex_ids, torch.Tensor) or vertex_ids.dtype not in (torch.int32, torch.int64):
            raise InputError(f"vertex_ids: expected an integer torch.Tensor of vertex indices, got {vertex_ids!r:.60}")
        V = self.v_template.shape[0]
        if vertex_ids.ndim != 1 or vertex_ids.numel() == 0:
            raise InputError(f"vertex_ids: expected shape (K,) with K >= 1, got {tuple(vertex_ids.shape)}")
        low, high = (int(x) for x in torch.aminmax(vertex_ids))  # one device sync
        if low < 0 or high >= V:
            raise InputError(f"vertex_ids: expected indices in [0, {V}), got [{low}, {high}]")
        return vertex_ids.to(self.v_template.device, torch.int64)


class _TorchOps:
    """The reference backend, same signatures as the Warp bridge."""

    pose_skeleton = staticmethod(reference.pose_skeleton)

    @staticmethod
    def skin(source, v_posed, rotations, translations):
        return reference.skin(source.lbs_weights, v_posed, rotations, translations)


def _warp_ops():
    # Imported on first use: importing Warp and its kernels costs time the torch path need not pay.
    from coin_warp.kernels import body as warp_body

    return warp_body
