"""``coin-warp export --overlay``: the fitted body drawn over the video by the fitted camera, and its errors.

The fit result here is the synthetic sequence's ground truth, so the drawn mesh must cover
the person the video shows (both are drawn from the same camera by the same rasterizer).
"""

import cv2
import numpy as np
import pytest
from export_helpers import result_from_truth

from coin_warp.cli import main
from coin_warp.data.observations import Observations
from coin_warp.data.synth.simulate import GroundTruth
from coin_warp.export.overlay import OVERLAY_FILE, render_overlay
from coin_warp.fit.fitter import FitResult
from coin_warp.validate import InputError

W, H, T = 96, 64, 8


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """A synthetic sequence with its video, and a 'fit' that found exactly its ground truth."""
    from coin_warp.data.synth.world import SequenceSpec, write_sequence

    out = tmp_path_factory.mktemp("overlay")
    spec = SequenceSpec(seed=3, motion="walk", camera="tracking", num_frames=T, num_points=400, image_size=(W, H))
    write_sequence(out / "seq", spec, picture=False, video=True)
    truth = GroundTruth.load(out / "seq" / "ground_truth.npz")
    result_from_truth(truth, {"stage1": [{"total": 2.0}, {"total": 1.0}]}).save(out / "result.npz")
    return out


def read_frames(path):
    video = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = video.read()
        if not ok:
            break
        frames.append(frame.astype(np.float32))
    video.release()
    return frames


def test_overlay_draws_the_fit_over_the_video(sequence, tmp_path):
    obs = Observations.load(sequence / "seq" / "observations.npz")
    # no keypoint confident enough to be drawn (all below the 0.3 the overlay draws from; a
    # bundle whose confidences are all 0 is refused): the mesh alone changes the picture
    quiet = _observations_with(sequence, tmp_path, keypoints_2d_conf=np.full_like(obs.keypoints_2d_conf, 0.1),
                               video_path=str(sequence / "seq" / "video.mp4"))  # fmt: skip
    path = render_overlay(sequence / "result.npz", quiet, tmp_path / "out")
    assert path == tmp_path / "out" / OVERLAY_FILE
    frames = read_frames(path)
    source = read_frames(sequence / "seq" / "video.mp4")
    assert len(frames) == T and frames[0].shape == (H, 2 * W, 3)
    truth = GroundTruth.load(sequence / "seq" / "ground_truth.npz")
    for t in (0, T - 1):
        left, world = frames[t][:, :W], frames[t][:, W:]
        change = np.abs(left - source[t]).max(-1)
        # the torso's middle (between shoulders and hips, away from the keypoint dots): the mesh
        # (light blue, blended) covers it
        x, y = truth.keypoints_2d[t][[5, 6, 11, 12]].mean(0).astype(int)
        assert change[y, x] > 30
        b, _, r = left[y, x]
        assert b > r + 40  # bluish
        # away from the person the video shows through unchanged (up to compression)
        assert np.median(change[:, :10]) < 12
        assert world.std() > 10  # the world view is drawn, not blank
    assert not list((tmp_path / "out").glob(".*tmp*"))


def test_export_command_writes_the_overlay(sequence, tmp_path, capsys):
    code = main(["export", str(sequence / "result.npz"), "--out", str(tmp_path / "e"), "--no-video", "--overlay",
                 "--observations", str(sequence / "seq" / "observations.npz")])  # fmt: skip
    assert code == 0
    assert OVERLAY_FILE in capsys.readouterr().out
    # the observed keypoints are drawn (red dots) where confident
    obs = Observations.load(sequence / "seq" / "observations.npz")
    t = T // 2
    left = read_frames(tmp_path / "e" / OVERLAY_FILE)[t][:, :W]
    confident = np.flatnonzero(obs.keypoints_2d_conf[t] > 0.5)
    pixels = [
        (round(v), round(u)) for u, v in obs.keypoints_2d[t][confident] if 0 <= round(u) < W and 0 <= round(v) < H
    ]
    red = [left[y, x, 2] - left[y, x, 0] for y, x in pixels]
    assert len(red) >= 5 and np.median(red) > 60


def _observations_with(sequence, tmp_path, **changes):
    obs = Observations.load(sequence / "seq" / "observations.npz")
    for name, value in changes.items():
        setattr(obs, name, value)
    path = tmp_path / "obs.npz"
    obs.save(path)
    return path


def _write_video(path, frames, size):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, size)
    for _ in range(frames):
        writer.write(np.zeros((size[1], size[0], 3), np.uint8))
    writer.release()


@pytest.mark.parametrize(
    "case, message",
    [
        ("no video", "name no video_path"),
        ("missing video", "which does not exist"),
        ("unreadable video", "cannot read"),
        ("short video", f"has 5 frames, the observations have {T}"),
        ("video size", f"has frames of 80 x 64 px, the observations' image_size is {W} x {H}"),
        ("frame count", "frames, the fit result"),
        ("out is a file", "is a file, expected a folder"),
        ("body vertices", "has 100 vertices"),
    ],
)
def test_bad_input_is_named_and_leaves_nothing(sequence, tmp_path, case, message, monkeypatch):
    result = sequence / "result.npz"
    obs = sequence / "seq" / "observations.npz"
    out = tmp_path / "out"
    if case == "no video":
        obs = _observations_with(sequence, tmp_path, video_path=None)
    elif case == "missing video":
        obs = _observations_with(sequence, tmp_path, video_path="nowhere.mp4")
    elif case == "unreadable video":
        (tmp_path / "junk.mp4").write_bytes(b"not a video at all" * 10)
        obs = _observations_with(sequence, tmp_path, video_path="junk.mp4")
    elif case == "short video":
        _write_video(tmp_path / "short.mp4", 5, (W, H))
        obs = _observations_with(sequence, tmp_path, video_path="short.mp4")
    elif case == "video size":
        _write_video(tmp_path / "wide.mp4", T, (80, H))
        obs = _observations_with(sequence, tmp_path, video_path="wide.mp4")
    elif case == "frame count":
        r = FitResult.load(result)
        cut = FitResult(*(getattr(r, k)[:-1] for k in ("global_orient", "body_pose", "transl", "contacts")), r.betas,
                        r.joints[:-1], r.cam_to_world[:-1], r.scale, r.R0, r.h0, r.history, r.init)  # fmt: skip
        result = tmp_path / "short_result.npz"
        cut.save(result)
    elif case == "out is a file":
        out.write_text("a file")
    elif case == "body vertices":
        import coin_warp.body as body_module

        real = body_module.load_body_model

        class Small:
            def __init__(self, body):
                self.v_template = body.v_template[:100]

        monkeypatch.setattr(body_module, "load_body_model", lambda path=None: Small(real(path)))
    with pytest.raises(InputError, match=message):
        render_overlay(result, obs, out)
    if case != "out is a file":
        assert not out.exists()  # nothing written, no folder made


def test_unwritable_out_folder(sequence, tmp_path):
    import os

    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK) and os.geteuid() == 0:
            # root writes anywhere: make the parent of the out folder a file instead
            target = tmp_path / "file" / "out"
            (tmp_path / "file").write_text("x")
        else:
            target = locked / "out"
        with pytest.raises(InputError, match="--out"):
            render_overlay(sequence / "result.npz", sequence / "seq" / "observations.npz", target)
    finally:
        locked.chmod(0o700)


def test_video_ending_early_leaves_no_file(sequence, tmp_path, monkeypatch):
    """A container that says T frames but holds fewer: the error comes mid-way, and nothing is left."""
    import coin_warp.export.inputs as inputs

    short = tmp_path / "short.mp4"
    _write_video(short, 3, (W, H))
    obs = _observations_with(sequence, tmp_path, video_path=str(short))
    monkeypatch.setattr(inputs, "check_video", lambda _: None)  # as if the container had promised T frames
    with pytest.raises(InputError, match="ended after 3 frames"):
        render_overlay(sequence / "result.npz", obs, tmp_path / "out")
    assert not (tmp_path / "out").exists()
