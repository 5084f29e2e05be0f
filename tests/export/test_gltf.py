"""``export --gltf``: the .glb read back with pygltflib and checked.

Its node hierarchy is evaluated against our forward kinematics, and imported into Blender where
Blender is installed.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from export_helpers import posed

from coin_warp.body import skeleton
from coin_warp.data.adapters.trajectory import quaternion_to_matrix
from coin_warp.export import export_result
from coin_warp.export.gltf import skin_weights_top4
from coin_warp.fit.fitter import FitResult

pygltflib = pytest.importorskip("pygltflib")

FPS = 25.0
CHECK_FRAMES = (0, 5, 11)
COMPONENTS = {5126: np.float32, 5123: np.uint16, 5125: np.uint32}
WIDTH = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}


@pytest.fixture(scope="module")
def glb(result_path, observations_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("gltf")
    written = export_result(result_path, out, observations_path=observations_path, video=False, gltf=True)
    assert out / "motion.glb" in written
    return out / "motion.glb"


def read_accessor(gltf, index: int) -> np.ndarray:
    """An accessor's values as a (count, width) array, read from the file's binary chunk."""
    accessor = gltf.accessors[index]
    view = gltf.bufferViews[accessor.bufferView]
    dtype = COMPONENTS[accessor.componentType]
    start = view.byteOffset + (accessor.byteOffset or 0)
    width = WIDTH[accessor.type]
    return np.frombuffer(gltf.binary_blob(), dtype, accessor.count * width, start).reshape(accessor.count, width)


def node_trs_at(gltf, frame: int) -> list[np.ndarray]:
    """Every node's local 4x4 matrix at ``frame``: its TRS, overridden by the animation's keys."""
    trs = [
        {
            "translation": np.array(n.translation or [0.0, 0, 0], np.float64),
            "rotation": np.array(n.rotation or [0.0, 0, 0, 1], np.float64),
        }
        for n in gltf.nodes
    ]
    animation = gltf.animations[0]
    for channel in animation.channels:
        values = read_accessor(gltf, animation.samplers[channel.sampler].output)
        trs[channel.target.node][channel.target.path] = values[frame].astype(np.float64)
    matrices = []
    for local in trs:
        M = np.eye(4)
        M[:3, :3] = quaternion_to_matrix(local["rotation"][None])[0]
        M[:3, 3] = local["translation"]
        matrices.append(M)
    return matrices


def world_matrices(gltf, frame: int) -> np.ndarray:
    """(nodes, 4, 4) world matrices at ``frame``, walking the scene's node hierarchy."""
    local = node_trs_at(gltf, frame)
    world = np.zeros((len(gltf.nodes), 4, 4))

    def visit(node: int, parent: np.ndarray) -> None:
        world[node] = parent @ local[node]
        for child in gltf.nodes[node].children or []:
            visit(child, world[node])

    for root in gltf.scenes[gltf.scene].nodes:
        visit(root, np.eye(4))
    return world


def test_gltf_structure_and_joints_match_our_kinematics(glb, result_path, body):
    gltf = pygltflib.GLTF2().load(str(glb))
    result = FitResult.load(result_path)
    T = result.transl.shape[0]
    assert len(gltf.nodes) == 24 + 3  # joints, body mesh, ground, camera
    skin = gltf.skins[0]
    assert len(skin.joints) == 24 and [gltf.nodes[j].name for j in skin.joints] == list(skeleton.JOINT_NAMES)
    times = read_accessor(gltf, gltf.animations[0].samplers[0].input)[:, 0]
    assert len(times) == T
    np.testing.assert_allclose(times, np.arange(T) / FPS, atol=1e-6)  # the observations' fps
    assert {c.target.path for c in gltf.animations[0].channels} == {"rotation", "translation"}
    # the joint nodes' world positions at three frames are our forward kinematics, to 1 mm
    ours = posed(body, result, list(CHECK_FRAMES))
    for i, t in enumerate(CHECK_FRAMES):
        world = world_matrices(gltf, t)
        np.testing.assert_allclose(world[skin.joints, :3, 3], ours.joints[i].numpy(), atol=1e-3)
        np.testing.assert_allclose(world[skin.joints, :3, :3], ours.joint_rotations[i].numpy(), atol=1e-4)


def test_gltf_mesh_skin_and_camera(glb, result_path, body):
    gltf = pygltflib.GLTF2().load(str(glb))
    result = FitResult.load(result_path)
    primitive = gltf.meshes[0].primitives[0]
    positions = read_accessor(gltf, primitive.attributes.POSITION).astype(np.float64)
    # the rest mesh has the betas baked in: it is our body at zero pose (no correctives there)
    with torch.no_grad():
        rest = body(torch.as_tensor(result.betas)[None], torch.zeros(1, 3), torch.zeros(1, 69)).vertices[0].numpy()
    np.testing.assert_allclose(positions, rest, atol=1e-5)
    assert read_accessor(gltf, primitive.indices).size == 3 * body.faces.shape[0]
    joints = read_accessor(gltf, primitive.attributes.JOINTS_0).astype(int)
    weights = read_accessor(gltf, primitive.attributes.WEIGHTS_0).astype(np.float64)
    np.testing.assert_allclose(weights.sum(1), 1.0, atol=1e-6)
    smpl_weights = body.lbs_weights.numpy().astype(np.float64)
    np.testing.assert_array_equal(joints[:, 0], smpl_weights.argmax(1))  # the largest influence kept first
    # glTF skinning (joint world matrix @ inverse bind matrix) of frame 5 is SMPL's skinning up
    # to the pose correctives and the dropped fifth-and-later weights
    ibm = read_accessor(gltf, gltf.skins[0].inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    skinning = world_matrices(gltf, 5)[gltf.skins[0].joints] @ ibm  # (24, 4, 4)
    blended = np.einsum("vk,vkij->vij", weights, skinning[joints])
    skinned = np.einsum("vij,vj->vi", blended[:, :3, :3], positions) + blended[:, :3, 3]
    theirs = posed(body, result, [5]).vertices[0].numpy()
    error = np.linalg.norm(skinned - theirs, axis=1)
    assert np.median(error) < 0.01 and error.max() < 0.08, (np.median(error), error.max())
    # the camera: centre and optical axis (glTF looks down -z) follow the fitted cameras
    camera_node = next(i for i, n in enumerate(gltf.nodes) if n.camera is not None)
    for t in CHECK_FRAMES:
        world = world_matrices(gltf, t)[camera_node]
        np.testing.assert_allclose(world[:3, 3], result.cam_to_world[t, :3, 3], atol=1e-5)
        np.testing.assert_allclose(world[:3, :3] @ [0, 0, -1], result.cam_to_world[t, :3, 2], atol=1e-5)
        np.testing.assert_allclose(world[:3, :3] @ [0, 1, 0], -result.cam_to_world[t, :3, 1], atol=1e-5)
    perspective = gltf.cameras[0].perspective
    np.testing.assert_allclose(perspective.yfov, 2 * np.arctan(480 / (2 * 520.0)), rtol=1e-6)  # fy = 520, H = 480
    np.testing.assert_allclose(perspective.aspectRatio, 640 / 480, rtol=1e-6)


def test_gltf_without_observations_uses_the_default_camera(result_path, tmp_path):
    export_result(result_path, tmp_path, video=False, gltf=True)
    gltf = pygltflib.GLTF2().load(str(tmp_path / "motion.glb"))
    assert gltf.extras["camera_intrinsics"] == "default" and gltf.extras["fps"] == 30.0
    np.testing.assert_allclose(gltf.cameras[0].perspective.aspectRatio, 16 / 9)
    times = read_accessor(gltf, gltf.animations[0].samplers[0].input)[:, 0]
    np.testing.assert_allclose(times[1], 1 / 30.0, rtol=1e-6)


def test_gltf_poses_the_users_body_file(result_path, builtin_data, tmp_path):
    import dataclasses

    from coin_warp.body import load_body_model
    from coin_warp.body.files import body_arrays

    # an SMPL-format file other than the built-in body: the same topology, 5 % larger
    larger = dataclasses.replace(builtin_data, v_template=1.05 * builtin_data.v_template, name="larger")
    np.savez(tmp_path / "larger.npz", **body_arrays(larger))
    export_result(result_path, tmp_path / "out", body_path=tmp_path / "larger.npz", video=False, gltf=True)
    gltf = pygltflib.GLTF2().load(str(tmp_path / "out" / "motion.glb"))
    body = load_body_model(tmp_path / "larger.npz")
    result = FitResult.load(result_path)
    positions = read_accessor(gltf, gltf.meshes[0].primitives[0].attributes.POSITION)
    with torch.no_grad():
        rest = body(torch.as_tensor(result.betas)[None], torch.zeros(1, 3), torch.zeros(1, 69)).vertices[0].numpy()
    np.testing.assert_allclose(positions, rest, atol=1e-5)
    ours = posed(body, result, [5]).joints[0].numpy()
    np.testing.assert_allclose(world_matrices(gltf, 5)[gltf.skins[0].joints, :3, 3], ours, atol=1e-3)


def test_top4_weights():
    weights = np.array([[0.5, 0.2, 0.1, 0.1, 0.06, 0.04] + [0.0] * 18, [0.0] * 23 + [1.0]])
    joints, kept = skin_weights_top4(weights)
    assert joints[0].tolist() == [0, 1, 2, 3] and joints[1, 0] == 23
    np.testing.assert_allclose(kept[0], np.array([0.5, 0.2, 0.1, 0.1]) / 0.9, rtol=1e-6)
    np.testing.assert_allclose(kept[1], [1, 0, 0, 0])


# ---------------------------------------------------------------------- Blender
BLENDER_SCRIPT = r"""
import json, sys
import numpy
if not hasattr(numpy, "bool"):  # Blender 3.4's glTF importer uses np.bool, gone since numpy 1.24
    numpy.bool = bool
import bpy

glb, fps, frames = sys.argv[-3], int(sys.argv[-2]), json.loads(sys.argv[-1])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = fps, 1.0  # keys land on whole frames
bpy.ops.import_scene.gltf(filepath=glb)
armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
start, end = armature.animation_data.action.frame_range
camera = next(o for o in bpy.data.objects if o.type == "CAMERA")
heads, cameras = {}, {}
for t in frames:
    bpy.context.scene.frame_set(int(round(start)) + t)
    heads[t] = {b.name: list(armature.matrix_world @ b.head) for b in armature.pose.bones}
    cameras[t] = [list(row) for row in camera.matrix_world]
print("RESULT" + json.dumps({"bones": len(armature.data.bones), "start": start, "end": end, "heads": heads,
                             "cameras": cameras, "lens_fov": camera.data.angle_y}))
"""


@pytest.mark.skipif(shutil.which("blender") is None, reason="Blender is not installed")
def test_blender_imports_the_gltf(result_path, body, tmp_path):
    export_result(result_path, tmp_path, fps=FPS, video=False, gltf=True)
    script = tmp_path / "check.py"
    script.write_text(BLENDER_SCRIPT)
    run = subprocess.run(
        [
            "blender",
            "-b",
            "--factory-startup",
            "--python",
            str(script),
            "--",
            str(tmp_path / "motion.glb"),
            str(int(FPS)),
            json.dumps(list(CHECK_FRAMES)),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    lines = [line for line in run.stdout.splitlines() if line.startswith("RESULT")]
    assert lines, f"Blender failed (exit {run.returncode}):\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}"
    seen = json.loads(lines[-1][len("RESULT") :])
    result = FitResult.load(result_path)
    T = result.transl.shape[0]
    assert seen["bones"] == 24
    gltf = pygltflib.GLTF2().load(str(tmp_path / "motion.glb"))
    np.testing.assert_allclose(seen["lens_fov"], gltf.cameras[0].perspective.yfov, rtol=1e-4)  # the field of view kept
    assert round(seen["end"] - seen["start"]) + 1 == T  # one key per frame, at the file's fps
    ours = posed(body, result, list(CHECK_FRAMES)).joints.numpy()
    for i, t in enumerate(CHECK_FRAMES):
        heads = np.array([seen["heads"][str(t)][name] for name in skeleton.JOINT_NAMES])
        # Blender is Z-up: its (x, y, z) is glTF's (x, -z, y)
        np.testing.assert_allclose(np.stack([heads[:, 0], heads[:, 2], -heads[:, 1]], 1), ours[i], atol=1e-3)
        # Blender's camera looks down its -z with +y up too: its centre and optical axis are the fit's
        camera = np.array(seen["cameras"][str(t)])
        to_ours = lambda v: np.array([v[0], v[2], -v[1]])  # noqa: E731
        np.testing.assert_allclose(to_ours(camera[:3, 3]), result.cam_to_world[t, :3, 3], atol=1e-4)
        np.testing.assert_allclose(to_ours(camera[:3, :3] @ [0, 0, -1]), result.cam_to_world[t, :3, 2], atol=1e-4)
        np.testing.assert_allclose(to_ours(camera[:3, :3] @ [0, 1, 0]), -result.cam_to_world[t, :3, 1], atol=1e-4)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
