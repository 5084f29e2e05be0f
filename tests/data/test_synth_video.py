"""``coin-warp synth --video``: the synthetic person filmed by its camera, over a checkerboard and a sky."""

import cv2
import numpy as np
import pytest

from coin_warp.cli import main
from coin_warp.data.observations import Observations
from coin_warp.data.synth.simulate import GroundTruth
from coin_warp.data.synth.video import checkerboard_ground, sky

W, H, T = 96, 64, 10


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth_video")
    code = main(["synth", "--out", str(out), "--frames", str(T), "--points", "300", "--camera", "orbiting",
                 "--video", "--video-size", str(W), str(H), "--no-picture"])  # fmt: skip
    assert code == 0
    return out


def test_video_matches_observations(sequence):
    obs = Observations.load(sequence / "observations.npz")
    assert obs.video_path == "video.mp4"  # relative to the observations' folder
    assert tuple(obs.image_size) == (W, H)
    video = cv2.VideoCapture(str(sequence / obs.video_path))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == T
    frames = []
    while True:
        ok, frame = video.read()
        if not ok:
            break
        frames.append(frame)
    video.release()
    assert len(frames) == T and frames[0].shape == (H, W, 3)
    assert not list(sequence.glob(".*tmp*"))


def test_person_is_drawn_where_the_camera_sees_them(sequence):
    """The person is drawn at the clean projections of their joints, and the frames move with the camera.

    The frame differs there from the same frame drawn without the person.
    """
    from coin_warp.body import load_body_model
    from coin_warp.data.synth.video import render_video

    truth = GroundTruth.load(sequence / "ground_truth.npz")
    video = cv2.VideoCapture(str(sequence / "video.mp4"))
    frames = [video.read()[1].astype(np.float32) for _ in range(T)]
    video.release()
    # the same sequence with the person moved far away: only the world stays
    empty = GroundTruth.load(sequence / "ground_truth.npz")
    empty.transl = empty.transl + np.array([0.0, -100.0, 0.0], dtype=np.float32)
    path = render_video(sequence / "empty.mp4", empty, load_body_model(), (W, H))
    video = cv2.VideoCapture(path)
    world = [video.read()[1].astype(np.float32) for _ in range(T)]
    video.release()
    for t in (0, T // 2, T - 1):
        difference = np.abs(frames[t] - world[t]).max(-1)
        seen = truth.keypoints_in_view[t]
        uv = truth.keypoints_2d[t][seen].astype(int)  # COCO-17 keypoints on the body's surface
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        assert inside.sum() >= 8
        # around the torso keypoints the body covers the pixel (up to video compression)
        hips = truth.keypoints_2d[t][[11, 12]].mean(0).astype(int)
        assert difference[hips[1], hips[0]] > 30
        # far from the person nothing changed (the top corners: sky or ground)
        assert difference[:4, :4].max() < 25 and difference[:4, -4:].max() < 25
    assert np.abs(world[0] - world[-1]).mean() > 1.0  # the orbiting camera moves the view


def test_checkerboard_and_sky():
    vertices, faces, colours = checkerboard_ground(np.array([0.3, -0.2]), 2.0)
    assert vertices.shape == (4 * 16, 3) and faces.shape == (2 * 16, 3) and (vertices[:, 1] == 0).all()
    # neighbouring tiles differ, the two triangles of one tile agree
    assert (colours[0] == colours[1]).all() and not (colours[0] == colours[2]).all()
    level = np.eye(4)[None]
    level[0, :3, :3] = np.diag([1.0, -1.0, -1.0])  # a level camera: image down = world down, looking along -z
    K = np.array([[50.0, 0, 48], [0, 50.0, 32], [0, 0, 1]])
    image = sky(level, K, W, H)[0]
    assert image[0, 48, 2] > image[0, 48, 0]  # blue above
    np.testing.assert_allclose(image[-1, 48], [0.70, 0.71, 0.68], atol=1e-6)  # haze below the horizon


def test_video_size_needs_video(tmp_path, capsys):
    assert main(["synth", "--out", str(tmp_path), "--frames", "4", "--video-size", "64", "48", "--no-picture"]) == 2
    assert "--video-size: only with --video" in capsys.readouterr().err
