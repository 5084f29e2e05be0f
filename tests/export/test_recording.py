"""``export --rerun``: the .rrd read back with Rerun's own reader; the message without rerun-sdk.

The reader gives the entities, frames and values.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from export_helpers import T, observation_fields, posed

from coin_warp.export import export_result
from coin_warp.export.recording import ENTITIES
from coin_warp.fit.fitter import FitResult
from coin_warp.validate import InputError


def read_recording(path) -> dict[str, list]:
    """Entity path -> its chunks (``rerun.chunk.Chunk``), read with Rerun's RRD reader."""
    chunk = pytest.importorskip("rerun.chunk", reason="rerun-sdk is not installed")
    if not hasattr(chunk, "RrdReader"):
        pytest.skip("this rerun-sdk has no RrdReader (coin-warp[viz] asks for rerun-sdk >= 0.46)")
    entities: dict[str, list] = {}
    for c in chunk.RrdReader(str(path)).stream().to_chunks():
        entities.setdefault(c.entity_path, []).append(c)
    return entities


def column(chunks, name: str) -> tuple[np.ndarray, list]:
    """(frames, values) of one component column over an entity's temporal chunks, by frame."""
    frames, values = [], []
    for c in chunks:
        if c.is_static:
            continue
        batch = c.to_record_batch()
        if name not in batch.schema.names:
            continue
        frames += batch.column("frame").to_pylist()
        values += batch.column(name).to_pylist()
    order = np.argsort(frames)
    return np.asarray(frames)[order], [values[i] for i in order]


@pytest.fixture(scope="module")
def video_observations(tmp_path_factory):
    """Observations of the test result with a T-frame video next to them (relative video_path)."""
    import cv2

    from coin_warp.data.observations import Observations

    folder = tmp_path_factory.mktemp("video_obs")
    writer = cv2.VideoWriter(str(folder / "clip.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 25, (640, 480))
    for t in range(T):
        writer.write(np.full((480, 640, 3), 15 * t, np.uint8))
    writer.release()
    Observations(**observation_fields(), video_path="clip.mp4").save(folder / "observations.npz")
    return folder / "observations.npz"


def test_recording_entities_frames_and_values(result_path, video_observations, body, tmp_path):
    pytest.importorskip("rerun", reason="rerun-sdk is not installed")
    written = export_result(result_path, tmp_path, observations_path=video_observations, video=False, rerun=True)
    assert tmp_path / "motion.rrd" in written
    entities = read_recording(tmp_path / "motion.rrd")
    assert {"/" + e for e in ENTITIES} <= set(entities)
    result = FitResult.load(result_path)
    frames, positions = column(entities["/world/body/mesh"], "Mesh3D:vertex_positions")
    assert frames.tolist() == list(range(T))  # one mesh per frame
    expected = posed(body, result, slice(7, 8)).vertices[0].numpy()
    np.testing.assert_allclose(np.asarray(positions[7], np.float64), expected, atol=1e-5)
    frames, translations = column(entities["/world/camera"], "Transform3D:translation")
    assert frames.tolist() == list(range(T))
    np.testing.assert_allclose(np.asarray(translations[3]).reshape(3), result.cam_to_world[3, :3, 3], atol=1e-6)
    frames, images = column(entities["/world/camera/image"], "EncodedImage:blob")
    assert frames.tolist() == list(range(T)) and all(len(np.asarray(b).reshape(-1)) > 100 for b in images)
    frames, keypoints = column(entities["/world/camera/image/keypoints"], "Points2D:positions")
    assert frames.tolist() == list(range(T)) and len(keypoints[0]) == 17
    frames, contacts = column(entities["/world/body/contacts"], "Points3D:positions")
    assert [len(c) for c in contacts] == (result.contacts > 0.5).sum(1).tolist()
    # the SLAM points in the world frame: X_world = R0 (s X_slam) + h0 up (R0 = I, s = 2, h0 = 0.1 here)
    (static,) = [c for c in entities["/world/scene_points"] if c.is_static]
    points = np.asarray(static.to_record_batch().column("Points3D:positions").to_pylist()[0])
    np.testing.assert_allclose(points, 2.0 * observation_fields()["scene_points"] + [0, 0.1, 0], atol=1e-5)


def test_recording_without_observations_has_no_camera_view_data(result_path, tmp_path):
    pytest.importorskip("rerun", reason="rerun-sdk is not installed")
    export_result(result_path, tmp_path, video=False, rerun=True)
    entities = read_recording(tmp_path / "motion.rrd")
    assert "/world/camera/image/keypoints" not in entities and "/world/scene_points" not in entities
    assert column(entities["/world/camera/image"], "EncodedImage:blob")[0].size == 0  # a pinhole, no pictures
    assert column(entities["/world/body/joints"], "Points3D:positions")[0].tolist() == list(range(T))


def test_rerun_missing_says_how_to_install(result_path, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun now raises ImportError
    with pytest.raises(InputError, match=r"--rerun: needs the Python package 'rerun'.*pip install 'coin-warp\[viz\]'"):
        export_result(result_path, tmp_path / "out", rerun=True)
    assert not (tmp_path / "out").exists()


def test_a_bad_video_is_refused_before_anything_is_written(result_path, tmp_path):
    import cv2

    pytest.importorskip("rerun", reason="rerun-sdk is not installed")
    from coin_warp.data.observations import Observations

    writer = cv2.VideoWriter(str(tmp_path / "short.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 25, (640, 480))
    for _ in range(T - 3):
        writer.write(np.zeros((480, 640, 3), np.uint8))
    writer.release()
    (tmp_path / "broken.mp4").write_bytes(b"not a video at all")
    cases = {"short.mp4": f"has {T - 3} frames, the observations have {T}", "broken.mp4": "cannot read",
             "missing.mp4": "does not exist"}  # fmt: skip
    for name, message in cases.items():
        Observations(**observation_fields(), video_path=str(tmp_path / name)).save(tmp_path / "obs.npz")
        with pytest.raises(InputError, match=f"video_path: .*{message}"):
            export_result(result_path, tmp_path / "out", observations_path=tmp_path / "obs.npz", rerun=True)
        assert not (tmp_path / "out").exists()
