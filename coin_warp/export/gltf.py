"""An animated, skinned glTF 2.0 binary (``motion.glb``) of a fit, for Blender and other DCC tools.

What the file holds (docs/export.md has the long form):

- **the body**: one skinned mesh, the body's rest mesh with the fit's betas baked in
  (``v_template + shapedirs @ betas``), with vertex normals;
- **its skeleton**: 24 joint nodes named and ordered as SMPL's joints
  (coin_warp.body.skeleton), the pelvis at the root; in the bind pose each node sits at its
  shaped rest joint with no rotation, so joint j's inverse bind matrix is a translation by
  ``-J_j``;
- **skinning weights**: glTF's ``JOINTS_0``/``WEIGHTS_0`` hold 4 influences per vertex, so each
  vertex keeps its 4 largest SMPL weights, renormalised to sum to 1 (``skin_weights_top4``);
- **one animation** (``motion``) sampled at every frame, time ``t / fps``: each joint's local
  rotation (SMPL's axis-angle as a quaternion) and the pelvis node's translation (rest pelvis
  + ``transl``), so that the joint nodes' world positions are the fit's forward kinematics;
- **the ground**: a grey square at y = 0 under the person's and the camera's paths;
- **the camera**: a node with a perspective camera (``yfov`` from the intrinsics and image
  height, ``aspectRatio`` from the image size) whose translation and rotation follow the
  fitted camera-to-world path.

Conventions: glTF's (Y up, metres, right-handed) are the project's world frame already, so
positions are written unchanged.  glTF cameras look down their -Z axis with +Y up, the
project's cameras are OpenCV's (x right, y down, z forward): the camera node's rotation is
``R_cam_to_world @ diag(1, -1, -1)``.

Not representable in plain glTF skinning: SMPL's pose-dependent blend shapes (pose
correctives), so the glTF mesh is linear blend skinning of the shaped rest mesh; the joints
are exact, the surface differs from the fit's near bent joints by the correctives (for the
built-in body at most 3.2 mm, median 0.2 mm, on the tests' poses; official SMPL's are
larger).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coin_warp.body import skeleton
from coin_warp.geometry.rotations import matrix_to_quaternion_xyzw

GLTF_FILE = "motion.glb"
INFLUENCES = 4  # glTF's JOINTS_0 / WEIGHTS_0 hold four joints per vertex
DEFAULT_IMAGE_SIZE = (1280, 720)  # (width, height) [px] when neither result nor observations say
DEFAULT_HFOV_DEG = 60.0  # horizontal field of view of the default camera [deg]
Z_NEAR, Z_FAR = 0.05, 1000.0  # camera clipping planes [m]

# glTF component types and accessor types (the spec's numbers)
FLOAT, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


def skin_weights_top4(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's 4 largest skinning weights, renormalised.

    Args:
        weights: (V, 24) SMPL skinning weights (rows sum to 1).

    Returns:
        joints (V, 4) uint16 joint indices, largest weight first; weights (V, 4) float32,
        rows summing to 1.
    """
    order = np.argsort(-weights, axis=1, kind="stable")[:, :INFLUENCES]
    kept = np.take_along_axis(weights, order, axis=1)
    total = kept.sum(1, keepdims=True)
    if (total <= 0).any():
        raise ValueError("skinning weights: a vertex has no positive weight")
    return order.astype(np.uint16), (kept / total).astype(np.float32)


def camera_intrinsics(inputs) -> tuple[float, float, str]:
    """(yfov [rad], aspect ratio, where they came from) of the glTF camera.

    The fitted intrinsics K and image size come from the result where it holds them, else
    from the observations; without either, a 16:9 image with a 60 degree horizontal field
    of view.  glTF's pinhole has one focal length and a centred principal point, so fx,
    cx and cy do not enter (yfov = 2 atan(H / (2 fy)), aspect = W / H).
    """
    for source in (inputs.result, inputs.observations):
        K, size = getattr(source, "intrinsics", None), getattr(source, "image_size", None)
        if K is not None and size is not None:
            width, height = (float(v) for v in np.asarray(size).reshape(2))
            fy = float(np.asarray(K)[1, 1])
            name = "result" if source is inputs.result else "observations"
            return 2.0 * np.arctan(height / (2.0 * fy)), width / height, name
    width, height = DEFAULT_IMAGE_SIZE
    yfov = 2.0 * np.arctan(np.tan(np.deg2rad(DEFAULT_HFOV_DEG) / 2) * height / width)
    return float(yfov), width / height, "default"


def _continuous(q: np.ndarray) -> np.ndarray:
    """(T, ..., 4) quaternions with signs flipped so neighbours in time lie on one hemisphere.

    q and -q are one rotation; interpolation between opposite signs takes the long way.
    """
    q = q.copy()
    for t in range(1, q.shape[0]):
        flip = (q[t] * q[t - 1]).sum(-1) < 0
        q[t][flip] *= -1
    return q


def local_rotations(result) -> np.ndarray:
    """(T, 24, 3, 3) each joint's rotation relative to its parent (SMPL's axis-angles)."""
    import torch

    from coin_warp.geometry.rotations import axis_angle_to_matrix

    T = result.transl.shape[0]
    aa = np.concatenate([result.global_orient.reshape(T, 1, 3), result.body_pose.reshape(T, 23, 3)], 1)
    return axis_angle_to_matrix(torch.as_tensor(aa, dtype=torch.float64)).numpy()


def opencv_to_gltf_camera(cam_to_world: np.ndarray) -> np.ndarray:
    """(T, 4, 4) OpenCV camera-to-world -> (T, 3, 3) glTF camera node rotation.

    glTF cameras have x right, y up and look down -z: flip the camera's y and z axes.
    """
    return cam_to_world[:, :3, :3].astype(np.float64) * np.array([1.0, -1.0, -1.0])


class _Binary:
    """The one buffer of the file, built view by view (4-byte aligned, as glTF asks)."""

    def __init__(self, gltf) -> None:
        self.gltf, self.blob = gltf, bytearray()

    def accessor(self, array: np.ndarray, kind: str, *, target: int | None = None, bounds: bool = False) -> int:
        import pygltflib as g

        array = np.ascontiguousarray(array)
        component = {
            np.dtype(np.float32): FLOAT,
            np.dtype(np.uint16): UNSIGNED_SHORT,
            np.dtype(np.uint32): UNSIGNED_INT,
        }
        offset = len(self.blob)
        self.blob += array.tobytes()
        self.blob += b"\0" * (-len(self.blob) % 4)
        self.gltf.bufferViews.append(g.BufferView(buffer=0, byteOffset=offset, byteLength=array.nbytes, target=target))
        count = array.shape[0]
        flat = array.reshape(count, -1)
        extra = {"min": flat.min(0).tolist(), "max": flat.max(0).tolist()} if bounds else {}
        self.gltf.accessors.append(
            g.Accessor(
                bufferView=len(self.gltf.bufferViews) - 1,
                componentType=component[array.dtype],
                count=count,
                type=kind,
                **extra,
            )
        )
        return len(self.gltf.accessors) - 1


def build_gltf(inputs):
    """The ``pygltflib.GLTF2`` of ``inputs`` (module doc); ``write_gltf`` saves it."""
    import pygltflib as g
    import torch
    import trimesh

    result, body, T = inputs.result, inputs.body_model, inputs.num_frames
    J = skeleton.NUM_JOINTS
    parents = body.parents.cpu().numpy()
    betas = torch.as_tensor(np.asarray(result.betas, dtype=np.float32))[: body.num_betas]
    with torch.no_grad():  # betas baked into the rest mesh and the rest joints
        rest_vertices = (body.v_template + torch.einsum("vkb,b->vk", body.shapedirs, betas)).numpy().astype(np.float64)
        rest_joints = (
            (body.joint_template + torch.einsum("jkb,b->jk", body.joint_shapedirs, betas)).numpy().astype(np.float64)
        )
    faces = body.faces.cpu().numpy().astype(np.uint32)
    normals = trimesh.Trimesh(rest_vertices, faces, process=False).vertex_normals.astype(np.float32)
    joint_ids, weights = skin_weights_top4(body.lbs_weights.cpu().numpy().astype(np.float64))

    gltf = g.GLTF2(asset=g.Asset(version="2.0", generator="coin-warp export"))
    gltf.buffers.append(g.Buffer())
    binary = _Binary(gltf)

    # ---- skeleton: node j is joint j
    offsets = rest_joints - np.where(parents[:, None] >= 0, rest_joints[np.maximum(parents, 0)], 0.0)
    for j in range(J):
        children = [int(c) for c in np.flatnonzero(parents == j)]
        gltf.nodes.append(g.Node(name=skeleton.JOINT_NAMES[j], translation=offsets[j].tolist(), children=children))
    inverse_bind = np.tile(np.eye(4), (J, 1, 1))
    inverse_bind[:, :3, 3] = -rest_joints
    # glTF matrices are column-major: the transpose's rows are the columns
    ibm = binary.accessor(inverse_bind.transpose(0, 2, 1).astype(np.float32).reshape(J, 16), "MAT4")
    gltf.skins.append(g.Skin(name="smpl_skeleton", joints=list(range(J)), skeleton=0, inverseBindMatrices=ibm))

    # ---- the body mesh
    gltf.materials.append(
        g.Material(
            name="body",
            pbrMetallicRoughness=g.PbrMetallicRoughness(
                baseColorFactor=[0.75, 0.62, 0.52, 1.0], metallicFactor=0.0, roughnessFactor=0.8
            ),
        )
    )
    attributes = g.Attributes(
        POSITION=binary.accessor(rest_vertices.astype(np.float32), "VEC3", target=ARRAY_BUFFER, bounds=True),
        NORMAL=binary.accessor(normals, "VEC3", target=ARRAY_BUFFER),
        JOINTS_0=binary.accessor(joint_ids, "VEC4", target=ARRAY_BUFFER),
        WEIGHTS_0=binary.accessor(weights, "VEC4", target=ARRAY_BUFFER),
    )
    indices = binary.accessor(faces.reshape(-1), "SCALAR", target=ELEMENT_ARRAY_BUFFER)
    gltf.meshes.append(
        g.Mesh(name="body", primitives=[g.Primitive(attributes=attributes, indices=indices, material=0)])
    )
    body_node = len(gltf.nodes)
    gltf.nodes.append(g.Node(name="body", mesh=0, skin=0))

    # ---- the ground: a square at y = 0 under the person's and the camera's paths
    xz = np.concatenate([result.joints[:, 0, [0, 2]], result.cam_to_world[:, [0, 2], 3]])
    low, high = xz.min(0) - 1.0, xz.max(0) + 1.0
    corners = np.array(
        [[low[0], 0, low[1]], [high[0], 0, low[1]], [high[0], 0, high[1]], [low[0], 0, high[1]]], np.float32
    )
    gltf.materials.append(
        g.Material(
            name="ground",
            doubleSided=True,
            pbrMetallicRoughness=g.PbrMetallicRoughness(
                baseColorFactor=[0.55, 0.55, 0.55, 1.0], metallicFactor=0.0, roughnessFactor=1.0
            ),
        )
    )
    ground_attributes = g.Attributes(
        POSITION=binary.accessor(corners, "VEC3", target=ARRAY_BUFFER, bounds=True),
        NORMAL=binary.accessor(np.tile(np.float32([0, 1, 0]), (4, 1)), "VEC3", target=ARRAY_BUFFER),
    )
    ground_indices = binary.accessor(np.array([0, 2, 1, 0, 3, 2], np.uint32), "SCALAR", target=ELEMENT_ARRAY_BUFFER)
    gltf.meshes.append(
        g.Mesh(
            name="ground", primitives=[g.Primitive(attributes=ground_attributes, indices=ground_indices, material=1)]
        )
    )
    ground_node = len(gltf.nodes)
    gltf.nodes.append(g.Node(name="ground", mesh=1))

    # ---- the camera
    yfov, aspect, source = camera_intrinsics(inputs)
    gltf.cameras.append(
        g.Camera(
            name="camera",
            type="perspective",
            perspective=g.Perspective(yfov=float(yfov), aspectRatio=float(aspect), znear=Z_NEAR, zfar=Z_FAR),
        )
    )
    camera_rotation = _continuous(matrix_to_quaternion_xyzw(opencv_to_gltf_camera(result.cam_to_world)))
    camera_node = len(gltf.nodes)
    gltf.nodes.append(
        g.Node(
            name="camera",
            camera=0,
            translation=result.cam_to_world[0, :3, 3].astype(float).tolist(),
            rotation=camera_rotation[0].tolist(),
        )
    )

    # ---- one animation: every joint's rotation, the pelvis's and the camera's motion
    times = binary.accessor((np.arange(T) / inputs.fps).astype(np.float32), "SCALAR", bounds=True)
    rotations = _continuous(matrix_to_quaternion_xyzw(local_rotations(result)))  # (T, 24, 4)
    tracks = [(j, "rotation", rotations[:, j], "VEC4") for j in range(J)]
    tracks.append((0, "translation", rest_joints[0] + result.transl.astype(np.float64), "VEC3"))
    tracks.append((camera_node, "translation", result.cam_to_world[:, :3, 3].astype(np.float64), "VEC3"))
    tracks.append((camera_node, "rotation", camera_rotation, "VEC4"))
    animation = g.Animation(name="motion")
    for node, path, values, kind in tracks:
        output = binary.accessor(values.astype(np.float32), kind)
        animation.samplers.append(g.AnimationSampler(input=times, output=output, interpolation="LINEAR"))
        animation.channels.append(
            g.AnimationChannel(
                sampler=len(animation.samplers) - 1, target=g.AnimationChannelTarget(node=node, path=path)
            )
        )
    gltf.animations.append(animation)

    gltf.scenes.append(g.Scene(name="coin-warp fit", nodes=[0, body_node, ground_node, camera_node]))
    gltf.scene = 0
    gltf.extras = {
        "fps": inputs.fps, "frames": T, "up_axis": "y", "units": "metres", "camera_intrinsics": source,
        "skin_influences": INFLUENCES,
        "pose_correctives": "not included (linear blend skinning of the shaped rest mesh)",
    }  # fmt: skip
    gltf.buffers[0].byteLength = len(binary.blob)
    gltf.set_binary_blob(bytes(binary.blob))
    return gltf


def write_gltf(inputs, folder: Path) -> list[Path]:
    """motion.glb: the animated, skinned body, the ground and the camera (module doc)."""
    path = folder / GLTF_FILE
    if not build_gltf(inputs).save_binary(str(path)):
        raise OSError(f"pygltflib could not write {path}")
    return [path]
