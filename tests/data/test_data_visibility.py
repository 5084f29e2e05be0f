"""Scene visibility on import: the SLAM tool's observed points, and the occlusion-aware estimate.

The estimate is checked against the simulator's true visibility (L_HSR must see points hidden by
the person).
"""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
import trimesh
from data_fixtures import run_command

from coin_warp.data import adapters
from coin_warp.data.adapters.points import visibility_by_projection
from coin_warp.data.adapters.visibility import estimate_visibility, on_silhouette, person_regions, visibility_agreement
from coin_warp.data.synth.simulate import NoiseConfig
from coin_warp.data.synth.world import SequenceSpec, synthesize
from coin_warp.kernels.scene import hsr_violations
from coin_warp.validate import InputError

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
SIZE = (640, 480)


# ---------------------------------------------------------------- the SLAM tool's observations
@pytest.mark.parametrize("layout", ["csr", "bundle-csr", "pairs", "dense"])
def test_observed_points_layouts_read_the_same(tmp_path, layout):
    rng = np.random.default_rng(0)
    seen = rng.random((5, 40)) < 0.3
    rows, cols = np.nonzero(seen)
    indptr = np.concatenate([[0], np.cumsum(seen.sum(1))])
    arrays = {
        "csr": dict(indptr=indptr, indices=cols),
        "bundle-csr": dict(scene_visibility_indptr=indptr, scene_visibility_indices=cols.astype(np.int32)),
        "pairs": dict(frame_ids=rows[::-1].copy(), point_ids=cols[::-1].copy()),  # any order
        "dense": dict(visibility=seen),
    }[layout]
    np.savez(tmp_path / "obs.npz", **arrays)
    got, covered = adapters.read_observed_points(tmp_path / "obs.npz", num_frames=5, num_points=40)
    np.testing.assert_array_equal(got, seen)
    assert covered.all()


def test_observed_points_keyframe_export_covers_only_its_frames(tmp_path):
    # DROID-SLAM-style: keyframes 0 and 3 (their tstamps) made points 0-2 and 3-4
    np.savez(tmp_path / "kf.npz", frame_ids=[0, 0, 0, 3, 3], point_ids=[0, 1, 2, 3, 4], frames=[0, 3])
    seen, covered = adapters.read_observed_points(tmp_path / "kf.npz", num_frames=5, num_points=5)
    np.testing.assert_array_equal(covered, [True, False, False, True, False])
    np.testing.assert_array_equal(np.nonzero(seen[3])[0], [3, 4])


@pytest.mark.parametrize(
    "arrays, message",
    [
        (dict(frame_ids=[0, 1], point_ids=[0, 9]), r"point indices: expected values in \[0, 5\), got \[0, 9\]"),
        (dict(frame_ids=[0, -1], point_ids=[0, 1]), "frame ids: expected values >= 0"),
        (dict(frame_ids=[0, 1], point_ids=[0]), "equal lengths"),
        (dict(frame_ids=[0.5], point_ids=[0]), "frame_ids: expected a 1-D integer array"),
        (dict(indptr=[0, 3], indices=[0, 1]), "indptr: expected non-decreasing offsets"),
        (dict(visibility=np.zeros((2, 4), bool)), r"visibility: expected a \(T, 5\) bool array"),
        (dict(something=[1]), "expected keys indptr"),
    ],
)
def test_observed_points_errors_name_the_field(tmp_path, arrays, message):
    np.savez(tmp_path / "bad.npz", **{k: np.asarray(v) for k, v in arrays.items()})
    with pytest.raises(InputError, match=message):
        adapters.read_observed_points(tmp_path / "bad.npz", num_frames=3, num_points=5)


def test_observed_points_file_errors(tmp_path):
    with pytest.raises(IsADirectoryError, match="is a directory"):
        adapters.read_observed_points(tmp_path, num_frames=3, num_points=5)
    (tmp_path / "cut.npz").write_bytes(b"PK\x03\x04" + b"\x00" * 20)
    with pytest.raises(InputError, match="cut.npz"):
        adapters.read_observed_points(tmp_path / "cut.npz", num_frames=3, num_points=5)


# ---------------------------------------------------------------- the estimate from the cloud alone
def _identity_cams(T=1):
    return np.tile(np.eye(4), (T, 1, 1))


def test_splatting_hides_a_point_behind_a_nearer_one():
    # two points on one ray (same pixel), one beside them; no person
    points = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 5.0], [1.0, 0.0, 5.0]])
    seen = estimate_visibility(points, _identity_cams(), K, SIZE)
    np.testing.assert_array_equal(seen[0], [True, False, True])
    # within the depth tolerance both are surfaces of the same cell: both seen
    close = estimate_visibility(points[:2] * [1, 1, 1] + [[0, 0, 0], [0, 0, -2.95]], _identity_cams(), K, SIZE)
    np.testing.assert_array_equal(close[0], [True, True])


def test_person_box_hides_points_and_falls_back_to_the_joints_box():
    points = np.array([[0.0, 0.0, 5.0], [2.5, 0.0, 5.0]])  # u = 320 and u = 570
    box = np.array([[300.0, 200.0, 340.0, 280.0], [1.0, 1.0, 0.0, 0.0]])  # frame 1: no detection
    joints = np.zeros((2, 24, 3)) + [2.0, 0.0, 4.0]
    joints[:, :12, 1] = -0.5
    joints[:, 12:, 1] = 0.5
    seen = estimate_visibility(points, _identity_cams(2), K, SIZE, person_boxes=box, joints_cam=joints)
    np.testing.assert_array_equal(seen, [[False, True], [True, False]])
    regions = person_regions(2, K, person_boxes=box, joints_cam=joints)
    np.testing.assert_allclose(regions[0], box[0])
    assert regions[1, 0] <= 570 <= regions[1, 2]  # the joints' box around u = 570 (x = 2 m at z = 4 m)


def test_silhouette_marks_only_pixels_near_the_bones():
    joints = np.zeros((24, 3)) + [0.0, 0.0, 5.0]
    joints[:, 1] = np.linspace(-0.9, 0.9, 24)  # a vertical stick figure at u = 320
    uv = np.array([[320.0, 240.0], [330.0, 240.0], [400.0, 240.0]])
    np.testing.assert_array_equal(on_silhouette(uv, joints, K, 0.15), [True, True, False])


def _geometric_sequence(body, seed=3):
    """A synthetic sequence whose visibility is pure geometry, and the truth's camera-space joints.

    Pure geometry: no dropout, no cap; in view and not behind the person.
    """
    spec = SequenceSpec(seed=seed, motion="walk", camera="tracking", num_frames=24, num_points=3000)
    obs, gt = synthesize(spec, body=body, noise=NoiseConfig(point_dropout=0.0, max_points_per_frame=10**9))
    T = obs.num_frames
    t32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    joints_true = (
        body.joints(
            t32(np.tile(gt.betas, (T, 1))),
            t32(gt.cam_global_orient),
            t32(gt.body_pose.reshape(T, -1)),
            t32(gt.cam_transl),
            backend="torch",
        )
        .detach()
        .numpy()
    )
    joints_est = (
        body.joints(
            t32(obs.smpl_betas),
            t32(obs.smpl_global_orient),
            t32(obs.smpl_body_pose.reshape(T, -1)),
            t32(obs.smpl_transl),
            backend="torch",
        )
        .detach()
        .numpy()
    )
    return obs, gt, joints_true, joints_est


def _violations(obs, gt, joints_true, seen, factor=1.0):
    t32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    c2w = obs.slam_cam_to_world
    return hsr_violations(
        t32(obs.scene_points),
        t32(c2w[:, :3, :3]),
        t32(c2w[:, :3, 3]),
        factor * gt.slam_scale,
        t32(joints_true),
        t32(obs.intrinsics),
        torch.as_tensor(seen),
        image_size=tuple(float(v) for v in obs.image_size),
    )


def test_occlusion_aware_estimate_agrees_with_the_simulator(joint_body):
    """Projection counts every point behind the person as seen; the estimate marks most unseen.

    Projection gives no violating pair at the true scale and none of the person-hidden pairs marked
    unseen. The estimate marks most of them unseen, so L_HSR has pairs to push on below the true
    scale, and they vanish above it.
    """
    obs, gt, joints_true, joints_est = _geometric_sequence(joint_body)
    truth = obs.visibility_dense()
    P, c2w, size = obs.scene_points, obs.slam_cam_to_world.astype(np.float64), tuple(obs.image_size)
    in_view = visibility_by_projection(P, c2w, obs.intrinsics, size, max_per_frame=None)
    assert (in_view & ~truth).sum() > 100  # the person hides points in this sequence
    before = visibility_by_projection(P, c2w, obs.intrinsics, size, max_per_frame=None)
    after = estimate_visibility(
        P, c2w, obs.intrinsics, size, person_boxes=obs.boxes, joints_cam=joints_est, max_per_frame=None
    )
    agree_before = visibility_agreement(before, truth, region=in_view)
    agree_after = visibility_agreement(after, truth, region=in_view)
    assert agree_before["hidden_marked_unseen"] == 0.0
    assert agree_after["hidden_marked_unseen"] > 0.5
    assert agree_after["seen_precision"] > agree_before["seen_precision"]
    assert _violations(obs, gt, joints_true, before) == 0
    assert _violations(obs, gt, joints_true, truth, 0.7) > 0
    below, at, above = (_violations(obs, gt, joints_true, after, f) for f in (0.7, 1.0, 1.5))
    assert below > 0 and below > at >= above


def test_import_estimates_occlusion_or_reads_observed_points(tmp_path, joint_body, monkeypatch):
    """`coin-warp import`: by default nothing inside the person's box is seen.

    With --observed-points the file's visibility is used as given; --visibility projection is the
    old rule.
    """
    spec = SequenceSpec(seed=2, motion="walk", camera="tracking", num_frames=12, num_points=400)
    obs, _ = synthesize(spec, body=joint_body, noise=NoiseConfig.clean())
    T = obs.num_frames
    pose = np.concatenate([obs.smpl_global_orient, obs.smpl_body_pose.reshape(T, 69)], 1)
    with open(tmp_path / "wham_output.pkl", "wb") as f:
        pickle.dump(
            {0: {"pose": pose, "trans": obs.smpl_transl, "betas": obs.smpl_betas, "frame_ids": np.arange(T)}}, f
        )
    dets = []
    for t in range(T):
        x0, y0, x1, y1 = (float(v) for v in obs.boxes[t])
        kps = np.concatenate([obs.keypoints_2d[t], np.full((17, 1), 0.9)], 1).reshape(-1).tolist()
        dets.append(
            {"image_id": t, "category_id": 1, "keypoints": kps, "score": 0.9, "bbox": [x0, y0, x1 - x0, y1 - y0]}
        )
    (tmp_path / "vitpose.json").write_text(json.dumps(dets))
    adapters.write_tum(tmp_path / "traj.txt", np.arange(T), obs.slam_cam_to_world.astype(np.float64))
    trimesh.PointCloud(obs.scene_points).export(tmp_path / "map.ply")
    np.savez(tmp_path / "observed.npz", indptr=obs.scene_visibility_indptr, indices=obs.scene_visibility_indices)

    import coin_warp.body

    monkeypatch.setattr(coin_warp.body, "load_body_model", lambda path=None, **kw: joint_body)
    Kb = obs.intrinsics
    base = ["import", "--smpl", str(tmp_path / "wham_output.pkl"), "--keypoints", str(tmp_path / "vitpose.json"),
            "--trajectory", str(tmp_path / "traj.txt"), "--points", str(tmp_path / "map.ply"),
            "--intrinsics", str(Kb[0, 0]), str(Kb[1, 1]), str(Kb[0, 2]), str(Kb[1, 2]),
            "--image-size", *map(str, obs.image_size)]  # fmt: skip

    def imported(name, *extra):
        assert run_command([*base, "--out", str(tmp_path / name), *extra]) == 0
        return type(obs).load(tmp_path / name)

    observed = imported("observed.npz", "--observed-points", str(tmp_path / "observed.npz"))
    np.testing.assert_array_equal(observed.visibility_dense(), obs.visibility_dense())
    occlusion = imported("occlusion.npz").visibility_dense()
    projection = imported("projection.npz", "--visibility", "projection").visibility_dense()
    uv_in_box = np.zeros_like(occlusion)
    from coin_warp.data.synth.cameras import project, to_camera

    for t in range(T):
        uv = project(
            to_camera(obs.scene_points[None].astype(np.float64), obs.slam_cam_to_world[t : t + 1].astype(np.float64))[
                0
            ],
            Kb,
        )
        x0, y0, x1, y1 = obs.boxes[t]
        uv_in_box[t] = (uv[:, 0] >= x0) & (uv[:, 0] <= x1) & (uv[:, 1] >= y0) & (uv[:, 1] <= y1)
    assert (projection & uv_in_box).any()  # the old rule saw points on the person
    assert not (occlusion & uv_in_box).any()
    assert (occlusion & ~uv_in_box).sum() > 0.5 * (projection & ~uv_in_box).sum()
    out = ["--out", str(tmp_path / "refused.npz")]
    with pytest.raises(InputError, match=r"--frames: expected 1..5 \(--max-frames\), got 12"):
        run_command([*base, *out, "--frames", "12", "--max-frames", "5"])
    with pytest.raises(InputError, match=r"spans 12 frames \(ids 0..11\), more than max_frames = 5"):
        run_command([*base, *out, "--max-frames", "5"])
    with pytest.raises(InputError, match="declares 400 vertices, more than max_points = 10"):
        run_command([*base, *out, "--max-points", "10"])
    assert not (tmp_path / "refused.npz").exists()
    silhouette = imported("silhouette.npz", "--person-region", "silhouette").visibility_dense()
    assert (silhouette & ~occlusion).any() and silhouette.sum() <= projection.sum()
