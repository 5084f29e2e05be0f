"""Builders shared by the data tests: a joints-only stand-in body and valid observation fields."""

from __future__ import annotations

import argparse

import numpy as np

from coin_warp.body import BodyModelData, skeleton


def joints_only_body_data(name: str = "joints-only test body", padding: int = 0) -> BodyModelData:
    """SMPL-format arrays whose first 24 "vertices" sit on the built-in rest joints, plus a head.

    Identity joint regressor on those 24, one-hot skinning weights, no pose correctives and
    shape directions that scale the body about the ground (beta 0: height, beta 1: width):
    posing it gives exactly the skeleton's joints, which is all the motion generator reads.
    A 0.09 m sphere of vertices skinned to the head gives COCO's face keypoints something to
    sit on; ``padding`` extra vertices (at the pelvis) reach a wanted vertex count.
    """
    rest = skeleton.REST_JOINTS.copy()
    u, v = np.meshgrid(np.linspace(0.1, np.pi - 0.1, 12), np.linspace(0, 2 * np.pi, 24, endpoint=False))
    sphere = np.stack([np.sin(u) * np.sin(v), np.cos(u), np.sin(u) * np.cos(v)], -1).reshape(-1, 3)
    head = rest[15] + [0, 0.05, 0.0] + 0.09 * sphere
    verts = np.concatenate([rest, head, np.zeros((padding, 3)) + rest[0]])
    V = len(verts)
    owner = np.concatenate([np.arange(24), np.full(len(head), 15), np.zeros(padding, dtype=int)])
    weights = np.zeros((V, 24))
    weights[np.arange(V), owner] = 1
    regressor = np.zeros((24, V))
    regressor[np.arange(24), np.arange(24)] = 1
    shapedirs = np.zeros((V, 3, skeleton.NUM_BETAS))
    shapedirs[:, :, 0] = 0.04 * verts  # +4 % size per unit of beta 0 (scaled about the ground origin)
    shapedirs[:, 0, 1] = 0.03 * verts[:, 0]  # +3 % width per unit of beta 1
    return BodyModelData(
        v_template=verts,
        faces=np.array([[0, 1, 2]], dtype=np.int64),
        shapedirs=shapedirs,
        posedirs=np.zeros((V, 3, skeleton.NUM_POSE_FEATURES)),
        J_regressor=regressor,
        weights=weights,
        parents=skeleton.PARENTS.copy(),
        name=name,
    )


def tiny_observation_fields(T: int = 6, K: int = 17, P: int = 50, seed: int = 0) -> dict:
    """A dict of valid Observations fields with random content (coco17 keypoints, a scene)."""
    import torch

    from coin_warp.data.observations import visibility_to_csr
    from coin_warp.geometry.rotations import axis_angle_to_matrix

    rng = np.random.default_rng(seed)
    R = axis_angle_to_matrix(torch.as_tensor(rng.normal(scale=0.3, size=(T, 3)))).numpy()
    cam = np.tile(np.eye(4), (T, 1, 1))
    cam[:, :3, :3] = R
    cam[:, :3, 3] = rng.normal(size=(T, 3))
    indptr, indices = visibility_to_csr(rng.random((T, P)) < 0.3)
    return dict(
        fps=30.0,
        image_size=np.array([640, 480]),
        intrinsics=np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
        valid=np.ones(T, dtype=bool),
        smpl_global_orient=rng.normal(scale=0.2, size=(T, 3)),
        smpl_body_pose=rng.normal(scale=0.1, size=(T, 23, 3)),
        smpl_betas=rng.normal(size=(T, 10)),
        smpl_transl=rng.normal(size=(T, 3)) + [0, 0, 4],
        keypoints_2d=rng.uniform(0, 480, size=(T, K, 2)),
        keypoints_2d_conf=rng.random((T, K)),
        keypoints_2d_format="coco17" if K == 17 else "smpl24",
        joints_3d=rng.normal(scale=0.3, size=(T, 24, 3)),
        joints_3d_conf=rng.random((T, 24)),
        slam_cam_to_world=cam,
        scene_points=rng.normal(size=(P, 3)),
        scene_visibility_indptr=indptr,
        scene_visibility_indices=indices,
        boxes=np.tile([10.0, 20.0, 200.0, 400.0], (T, 1)),
    )


def run_command(argv: list[str]) -> int:
    """Run a `coin-warp synth|import` command line through the data CLI's own parser."""
    from coin_warp.data import cli

    parser = argparse.ArgumentParser(prog="coin-warp")
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.run(args)


def write_amass_file(path, clip, body, fps_key="mocap_framerate"):
    """Store a Y-up MotionClip as AMASS would: Z-up, SMPL-H's 52 joints, 16 betas."""
    import torch

    from coin_warp.data.amass import Z_UP_TO_Y_UP
    from coin_warp.geometry.rotations import axis_angle_to_matrix, matrix_to_axis_angle

    T = clip.num_frames
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    pelvis_rest = (
        body.joints(t(clip.betas[None]), t(np.zeros((1, 3))), t(np.zeros((1, 69))), backend="torch")[0, 0]
        .double()
        .numpy()
    )
    R_go = axis_angle_to_matrix(torch.as_tensor(clip.global_orient, dtype=torch.float64)).numpy()
    go_z = matrix_to_axis_angle(torch.from_numpy(Z_UP_TO_Y_UP.T @ R_go)).numpy()
    trans_z = (clip.transl.astype(np.float64) + pelvis_rest) @ Z_UP_TO_Y_UP - pelvis_rest
    poses = np.zeros((T, 156))
    poses[:, :3] = go_z
    poses[:, 3:66] = clip.body_pose[:, :21].reshape(T, 63)
    betas = np.zeros(16)
    betas[:10] = clip.betas
    np.savez(path, poses=poses, trans=trans_z, betas=betas, gender="neutral", **{fps_key: np.array(clip.fps)})
