"""``coin-warp export``: a fit's SMPL motion, TUM cameras, meshes and pictures, read back."""

import numpy as np
import pytest
from export_helpers import posed

from coin_warp.cli import main
from coin_warp.data.adapters.trajectory import read_tum
from coin_warp.export import export_result
from coin_warp.fit.fitter import FitResult
from coin_warp.validate import InputError


def test_export_writes_motion_cameras_meshes_and_pictures(result_path, body, tmp_path):
    import cv2
    import trimesh

    result = FitResult.load(result_path)
    written = export_result(result_path, tmp_path, fps=25.0, mesh_every=5)
    names = sorted(p.name for p in written)
    assert names == sorted(
        [
            "smpl_world.npz",
            "cameras_world.tum",
            "frame_00000.obj",
            "frame_00005.obj",
            "frame_00010.obj",
            "motion.mp4",
            "motion.png",
        ]
    )
    with np.load(tmp_path / "smpl_world.npz") as smpl:
        np.testing.assert_array_equal(smpl["poses"][:, :3], result.global_orient)
        np.testing.assert_array_equal(smpl["poses"][:, 3:], result.body_pose.reshape(12, 69))
        np.testing.assert_array_equal(smpl["trans"], result.transl)
        assert smpl["body_pose"].shape == (12, 23, 3) and float(smpl["fps"]) == 25.0 and str(smpl["up_axis"]) == "y"
    poses = read_tum(tmp_path / "cameras_world.tum")
    np.testing.assert_allclose(poses.timestamps, np.arange(12) / 25.0, atol=1e-9)
    np.testing.assert_allclose(poses.cam_to_world, result.cam_to_world, atol=1e-5)  # float32 rotations
    # the mesh of frame 5 is the body posed as the fit says, in the world frame
    mesh = trimesh.load(tmp_path / "meshes" / "frame_00005.obj", process=False)
    expected = posed(body, result, slice(5, 6)).vertices[0].numpy()
    np.testing.assert_allclose(np.asarray(mesh.vertices), expected, atol=1e-5)
    assert len(mesh.faces) == 13776
    picture = cv2.imread(str(tmp_path / "motion.png"))
    assert picture.shape == (6 * 360, 2 * 360, 3) and picture.std() > 5  # six frames drawn, not blank
    video = cv2.VideoCapture(str(tmp_path / "motion.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 12
    video.release()
    assert not list(tmp_path.rglob("*.tmp*"))  # nothing half-written left behind


def test_export_command_and_its_errors(result_path, tmp_path, capsys):
    assert main(["export", str(result_path), "--out", str(tmp_path / "e"), "--no-video"]) == 0
    assert "smpl_world.npz, cameras_world.tum" in capsys.readouterr().out
    assert not (tmp_path / "e" / "motion.mp4").exists() and not (tmp_path / "e" / "meshes").exists()
    with pytest.raises(FileNotFoundError, match="fit result not found"):
        export_result(tmp_path / "nothing.npz", tmp_path)
    with pytest.raises(InputError, match="fps: expected a positive frame rate"):
        export_result(result_path, tmp_path, fps=0.0)
    with pytest.raises(InputError, match="mesh_every"):
        export_result(result_path, tmp_path, mesh_every=-1)
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(InputError, match="not a coin-warp fit result"):
        export_result(tmp_path / "other.npz", tmp_path)
