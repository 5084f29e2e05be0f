"""A Rerun recording (``motion.rrd``) of a fit: the posed body, cameras, scene and keypoints on a timeline.

Open it with ``rerun motion.rrd`` (the viewer comes with ``pip install rerun-sdk``, the
``[viz]`` extra).  Entities (world frame Y up, metres; docs/export.md):

=============================  ===========================================================
``world``                      view coordinates: right-handed, Y up (static)
``world/ground``               a 1 m grid on y = 0 under the paths (static)
``world/scene_points``         the SLAM points in the world frame, ``R0 (s X) + h0 up``
                               (static; when the observations have a scene)
``world/body/mesh``            the posed mesh of every frame (triangles static, vertices and
                               normals per frame; with pose correctives, as the fit posed it)
``world/body/skeleton``        the 23 bones as line segments, per frame
``world/body/joints``          the 24 joints, per frame
``world/body/contacts``        the foot joints the fit labels in contact (> 0.5), per frame
``world/body/trail``           the pelvis's path up to the frame
``world/camera``               the fitted camera-to-world transform, per frame
``world/camera/image``         a pinhole with the intrinsics (static; OpenCV axes) and, when
                               the observations name a video, its frame (JPEG), per frame
``world/camera/image/keypoints``  the observed 2D keypoints with confidence > 0, per frame
=============================  ===========================================================

Timelines: ``frame`` (the frame index) and ``time`` (frame / fps, seconds).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coin_warp.body import skeleton
from coin_warp.validate import InputError

RERUN_FILE = "motion.rrd"
APPLICATION_ID = "coin-warp"
CONTACT_THRESHOLD = 0.5  # a foot joint is drawn as in contact above this label value
JPEG_QUALITY = 85
ENTITIES = (
    "world/ground", "world/scene_points", "world/body/mesh", "world/body/skeleton", "world/body/joints",
    "world/body/contacts", "world/body/trail", "world/camera", "world/camera/image",
    "world/camera/image/keypoints",
)  # fmt: skip


def check_recording(inputs) -> None:
    """Raise InputError before anything is written if the observations' video cannot be drawn."""
    from coin_warp.export.inputs import check_video

    check_video(inputs)


def intrinsics_and_size(inputs) -> tuple[np.ndarray, tuple[int, int]]:
    """(3, 3) K [px] and (width, height) of the camera: the result's, the observations', or a default.

    The default is 1280 x 720 with a 60 degree horizontal field of view (coin_warp.export.gltf).
    """
    from coin_warp.export.gltf import DEFAULT_HFOV_DEG, DEFAULT_IMAGE_SIZE

    for source in (inputs.result, inputs.observations):
        K, size = getattr(source, "intrinsics", None), getattr(source, "image_size", None)
        if K is not None and size is not None:
            return np.asarray(K, np.float64), tuple(int(v) for v in np.asarray(size).reshape(2))
    width, height = DEFAULT_IMAGE_SIZE
    f = width / (2 * np.tan(np.deg2rad(DEFAULT_HFOV_DEG) / 2))
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]]), (width, height)


def world_scene_points(inputs) -> np.ndarray | None:
    """(P, 3) scene points in the world frame [m]; None without a scene.

    The result's, else the observations' SLAM points mapped by the fit's
    ``X_world = R0 (s X_slam) + h0 up``.
    """
    points = getattr(inputs.result, "scene_points", None)
    if points is not None:
        return np.asarray(points, np.float64)
    obs = inputs.observations
    if obs is None or obs.scene_points is None or not len(obs.scene_points):
        return None
    r = inputs.result
    up = np.array([0.0, 1.0, 0.0])
    return (r.scale * obs.scene_points.astype(np.float64)) @ np.asarray(r.R0, np.float64).T + r.h0 * up


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit normals: the area-weighted sum of the adjacent faces' normals."""
    face_normals = np.cross(
        vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]]
    )
    normals = np.zeros_like(vertices)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], face_normals)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def _ground_grid(inputs) -> list[np.ndarray]:
    """Line segments of a 1 m grid on y = 0 covering the person's and the camera's paths."""
    r = inputs.result
    xz = np.concatenate([r.joints[:, 0, [0, 2]], r.cam_to_world[:, [0, 2], 3]])
    low, high = np.floor(xz.min(0) - 1.0), np.ceil(xz.max(0) + 1.0)
    lines = [np.array([[x, 0, low[1]], [x, 0, high[1]]]) for x in np.arange(low[0], high[0] + 0.5)]
    lines += [np.array([[low[0], 0, z], [high[0], 0, z]]) for z in np.arange(low[1], high[1] + 0.5)]
    return lines


def _video_frames(inputs):
    """Yield the observations' video frames as JPEG bytes (None where there is no video)."""
    import cv2

    from coin_warp.export.inputs import video_file

    path = video_file(inputs)
    if path is None:
        while True:
            yield None
    capture = cv2.VideoCapture(str(path))
    try:
        for t in range(inputs.num_frames):
            ok, frame = capture.read()
            if not ok:
                raise InputError(f"video_path: {path} ended at frame {t}, the observations have {inputs.num_frames}")
            ok, jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            yield jpeg.tobytes()
    finally:
        capture.release()


def write_recording(inputs, folder: Path, *, chunk: int = 64) -> list[Path]:
    """motion.rrd: the entities of the module doc, one timeline step per frame."""
    import rerun as rr

    path = folder / RERUN_FILE
    result, T, obs = inputs.result, inputs.num_frames, inputs.observations
    rec = rr.RecordingStream(APPLICATION_ID)  # a fresh recording id: the viewer would merge equal ones
    rec.save(path)
    faces = inputs.body_model.faces.cpu().numpy().astype(np.uint32)
    parents = inputs.body_model.parents.cpu().numpy()
    K, (width, height) = intrinsics_and_size(inputs)

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    rec.log("world/ground", rr.LineStrips3D(_ground_grid(inputs), colors=[[150, 150, 150]], radii=0.004), static=True)
    points = world_scene_points(inputs)
    if points is not None:
        rec.log("world/scene_points", rr.Points3D(points, colors=[[90, 130, 200]], radii=0.01), static=True)
    # static: the triangles and colour only (a static component would hide the per-frame vertices)
    rec.log(
        "world/body/mesh",
        rr.Mesh3D.from_fields(triangle_indices=faces, albedo_factor=[190, 160, 135, 255]),
        static=True,
    )
    rec.log(
        "world/camera/image",
        rr.Pinhole(
            image_from_camera=K, resolution=[width, height], camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3
        ),
        static=True,
    )

    bones = [(int(parents[j]), j) for j in range(1, skeleton.NUM_JOINTS)]
    feet = np.array(skeleton.CONTACT_JOINTS)
    frames = _video_frames(inputs)
    for start in range(0, T, chunk):  # pose a chunk of frames at a time: memory stays bounded
        ids = np.arange(start, min(start + chunk, T))
        posed = inputs.pose(ids)
        for i, t in enumerate(ids):
            rec.set_time("frame", sequence=int(t))
            rec.set_time("time", duration=float(t / inputs.fps))
            vertices = posed.vertices[i].numpy().astype(np.float64)
            joints = posed.joints[i].numpy()
            rec.log(
                "world/body/mesh",
                rr.Mesh3D.from_fields(vertex_positions=vertices, vertex_normals=_vertex_normals(vertices, faces)),
            )
            rec.log(
                "world/body/skeleton",
                rr.LineStrips3D([joints[[a, b]] for a, b in bones], colors=[[40, 40, 40]], radii=0.012),
            )
            rec.log("world/body/joints", rr.Points3D(joints, colors=[[230, 120, 30]], radii=0.02))
            touching = feet[np.asarray(result.contacts[t]) > CONTACT_THRESHOLD]
            rec.log(
                "world/body/contacts", rr.Points3D(joints[touching].reshape(-1, 3), colors=[[220, 30, 30]], radii=0.035)
            )
            rec.log(
                "world/body/trail", rr.LineStrips3D([result.joints[: t + 1, 0]], colors=[[120, 120, 120]], radii=0.006)
            )
            cam = result.cam_to_world[t].astype(np.float64)
            rec.log("world/camera", rr.Transform3D(translation=cam[:3, 3], mat3x3=cam[:3, :3]))
            jpeg = next(frames)
            if jpeg is not None:
                rec.log("world/camera/image", rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
            if obs is not None:
                seen = obs.keypoints_2d_conf[t] > 0
                rec.log(
                    "world/camera/image/keypoints",
                    rr.Points2D(obs.keypoints_2d[t][seen], colors=[[40, 200, 60]], radii=3.0),
                )
    frames.close()
    rec.flush()  # blocks until the file sink has written everything
    rec.disconnect()
    return [path]
