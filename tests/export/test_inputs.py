"""``export`` checks every input before it writes the first file, and a failure leaves nothing behind."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from export_helpers import T, observation_fields

from coin_warp.cli import main
from coin_warp.export import export_result
from coin_warp.fit.fitter import FitResult
from coin_warp.validate import InputError


def _result_with(result_path, path, **changes):
    result = dataclasses.replace(FitResult.load(result_path), **changes)
    result.save(path)
    return path


def test_unreadable_or_incomplete_results_are_refused(result_path, tmp_path):
    out = tmp_path / "out"
    with pytest.raises(FileNotFoundError, match="fit result not found"):
        export_result(tmp_path / "nothing.npz", out)
    with pytest.raises(InputError, match="is a folder, expected a result.npz file"):
        export_result(tmp_path, out)
    (tmp_path / "truncated.npz").write_bytes(result_path.read_bytes()[:3000])
    with pytest.raises(InputError, match="truncated.npz: not a coin-warp fit result"):
        export_result(tmp_path / "truncated.npz", out)
    with np.load(result_path) as data:
        arrays = {k: data[k] for k in data.files if k != "contacts"}
    np.savez(tmp_path / "no_contacts.npz", **arrays)
    with pytest.raises(InputError, match="no_contacts.npz: not a coin-warp fit result.*contacts"):
        export_result(tmp_path / "no_contacts.npz", out)
    result = FitResult.load(result_path)
    short = _result_with(result_path, tmp_path / "short.npz", joints=result.joints[:-1])
    with pytest.raises(
        InputError, match=rf"field 'joints' expected shape \(T, 24, 3\) with T = {T}, got \({T - 1}, 24, 3\)"
    ):
        export_result(short, out)
    transl = result.transl.copy()
    transl[4, 1] = np.nan
    with pytest.raises(InputError, match=r"field 'transl' holds a non-finite value at index \(4, 1\)"):
        export_result(_result_with(result_path, tmp_path / "nan.npz", transl=transl), out)
    assert not out.exists()


def test_a_body_of_another_vertex_count_is_refused(result_path, tmp_path, builtin_data):
    from coin_warp.body import BodyModelData
    from coin_warp.body.files import body_arrays

    d, V = builtin_data, 100  # the first 100 vertices and one triangle: a valid SMPL-format file
    small = BodyModelData(
        v_template=d.v_template[:V], faces=np.array([[0, 1, 2]]), shapedirs=d.shapedirs[:V], posedirs=d.posedirs[:V],
        J_regressor=np.full((24, V), 1.0 / V), weights=np.full((V, 24), 1.0 / 24), parents=d.parents, name="small",
    )  # fmt: skip
    np.savez(tmp_path / "small.npz", **body_arrays(small))
    with pytest.raises(InputError, match=r"--body: .*small.npz has 100 vertices, expected SMPL's 6890"):
        export_result(result_path, tmp_path / "out", body_path=tmp_path / "small.npz", gltf=True)
    with pytest.raises(FileNotFoundError, match="--body: SMPL model file not found"):
        export_result(result_path, tmp_path / "out", body_path=tmp_path / "absent.npz")
    assert not (tmp_path / "out").exists()


def test_bad_out_folder_fps_and_observations_are_refused(result_path, tmp_path):
    from coin_warp.data.observations import Observations

    (tmp_path / "a_file").write_text("x")
    with pytest.raises(InputError, match="--out: .*a_file is a file, expected a folder"):
        export_result(result_path, tmp_path / "a_file")
    with pytest.raises(InputError, match="--out: .*a_file is a file, so the folder .* cannot be made"):
        export_result(result_path, tmp_path / "a_file" / "below")
    for fps in (0.0, -25.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="fps: expected a positive frame rate"):
            export_result(result_path, tmp_path / "out", fps=fps)
    fields = observation_fields()
    fields = {k: (v[:-2] if k in ("valid",) or (isinstance(v, np.ndarray) and v.ndim and v.shape[0] == T) else v)
              for k, v in fields.items()}  # fmt: skip
    fields["scene_visibility_indptr"] = fields["scene_visibility_indptr"][: T - 1]
    fields["scene_visibility_indices"] = fields["scene_visibility_indices"][: fields["scene_visibility_indptr"][-1]]
    Observations(**fields).save(tmp_path / "short_obs.npz")
    with pytest.raises(InputError, match=f"--observations: .*short_obs.npz has {T - 2} frames, the fit result has {T}"):
        export_result(result_path, tmp_path / "out", observations_path=tmp_path / "short_obs.npz")
    assert not (tmp_path / "out").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "short_obs.npz"]


def test_a_failing_writer_leaves_nothing_behind(result_path, tmp_path, monkeypatch):
    from coin_warp.export import gltf

    def broken(inputs, folder):
        (folder / "motion.glb").write_bytes(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(gltf, "write_gltf", broken)
    fresh = tmp_path / "new" / "out"
    with pytest.raises(OSError, match="disk full"):
        export_result(result_path, fresh, gltf=True)  # smpl, cameras and the video were written first
    assert not (tmp_path / "new").exists()  # the folders it made are gone too
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "smpl_world.npz").write_bytes(b"an earlier export")
    with pytest.raises(OSError, match="disk full"):
        export_result(result_path, kept, gltf=True)
    assert [p.name for p in kept.iterdir()] == ["smpl_world.npz"]  # no new files, no hidden ones
    assert (kept / "smpl_world.npz").read_bytes() == b"an earlier export"


def test_export_command_with_every_output(result_path, observations_path, tmp_path, capsys):
    out = tmp_path / "e"
    args = [
        "export",
        str(result_path),
        "--out",
        str(out),
        "--observations",
        str(observations_path),
        "--meshes",
        "6",
        "--gltf",
    ]
    try:
        import rerun  # noqa: F401

        args.append("--rerun")
    except ImportError:
        pass
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert (
        "smpl_world.npz, cameras_world.tum, motion.mp4, motion.png, motion.glb" in printed and "and 2 meshes" in printed
    )
    with np.load(out / "smpl_world.npz") as smpl:
        assert float(smpl["fps"]) == 25.0  # the observations' frame rate
    assert not [p for p in out.rglob("*") if p.name.startswith(".")]
    (tmp_path / "f").write_text("x")
    assert main(["export", str(result_path), "--out", str(tmp_path / "f"), "--gltf"]) == 2
    assert "is a file" in capsys.readouterr().err
