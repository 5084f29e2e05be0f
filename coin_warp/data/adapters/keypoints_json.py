"""2D keypoints from COCO-style JSON: COCO results lists (ViTPose) and mmpose's prediction files.

Three layouts are read:

* a COCO results list: ``[{"image_id", "keypoints": [x, y, v] * 17, "score", "bbox": [x, y, w, h],
  optional "track_id"}, ...]``;
* a COCO dataset dict: ``{"images": [{"id", optional "frame_id"}], "annotations": [... as above]}``;
* mmpose's ``--save-predictions`` file: ``{"instance_info": [{"frame_id", "instances":
  [{"keypoints": [[x, y]] * 17, "keypoint_scores": [s] * 17, "bbox": [[x0, y0, x1, y1]],
  "bbox_score", optional "track_id"}]}]}`` (or that list alone).

Frames: a COCO dict's images, sorted by "frame_id" (else "id"), are frames 0, 1, ...; otherwise
the smallest frame/image id is frame 0 unless ``first_frame`` says otherwise. One
person per frame: the one with ``track_id`` if given, else the highest-scoring detection.
Confidences: values above 1 are COCO visibility flags (2 visible -> 1, 1 hidden -> 0.5, 0 -> 0).

Sizes are checked before anything is allocated: at most ``max_frames`` frames, and no gap of
more than ``max_gap`` frames between consecutive detected frames (one stray detection with
image id 3,000,000 would otherwise make a 3-million-frame track).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from coin_warp.io.files import check_file
from coin_warp.validate import InputError

NUM_COCO = 17
MAX_FRAMES = 100_000  # ~55 minutes at 30 fps
MAX_GAP = 3_000  # frames without a detection between two detected frames (100 s at 30 fps)


@dataclass
class KeypointTrack:
    """One person's 2D keypoint track over T frames.

    keypoints: (T, 17, 2) [px]; conf: (T, 17) in [0, 1] (0 where a frame had no detection);
    boxes: (T, 4) (x0, y0, x1, y1) [px]; detected: (T,) bool.
    """

    keypoints: np.ndarray
    conf: np.ndarray
    boxes: np.ndarray
    detected: np.ndarray


def read_coco_keypoints(
    path,
    *,
    num_frames: int | None = None,
    track_id=None,
    first_frame: int | None = None,
    max_frames: int = MAX_FRAMES,
    max_gap: int = MAX_GAP,
) -> KeypointTrack:
    """Read one person's COCO-17 keypoints per frame from a JSON file (see the module docstring).

    Args:
        num_frames: T (default: up to the last frame in the file).
        track_id: keep only detections with this ``track_id``.
        first_frame: the id of frame 0 (default: the smallest id in the file).
        max_frames: refuse a track of more frames than this (checked before allocating).
        max_gap: refuse detections whose consecutive frame ids are more than this apart.
    """
    check_file(path, "keypoint")
    try:
        with open(path, "rb") as f:
            data = json.loads(f.read().decode("utf-8"))
    except UnicodeDecodeError as err:
        raise InputError(f"{path}: not a JSON text file (byte {err.start} is not UTF-8 text: a binary file?)") from None
    except (json.JSONDecodeError, RecursionError) as err:
        raise InputError(f"{path}: not valid JSON ({type(err).__name__}: {err})") from None
    # list of (frame id, keypoints (17, 3), score, box xyxy or None, track); images: a COCO dict's image count
    try:
        detections, images = _detections(data, path)
    except (KeyError, TypeError, AttributeError, ValueError, IndexError, OverflowError) as err:
        if isinstance(err, InputError):
            raise
        what = f"missing key {err}" if isinstance(err, KeyError) else f"{type(err).__name__}: {err}"
        raise InputError(f"{path}: not a COCO results list, COCO dict or mmpose predictions file ({what})") from None
    if track_id is not None:
        detections = [d for d in detections if d[4] is not None and str(d[4]) == str(track_id)]
    if not detections:
        raise InputError(
            f"{path}: no person detections" + (f" with track_id {track_id}" if track_id is not None else "")
        )
    ids = np.array([d[0] for d in detections])
    if images is not None:  # the dataset's image list numbers the frames
        first, last = 0, images - 1
    else:
        first, last = (int(ids.min()) if first_frame is None else int(first_frame)), int(ids.max())
    T = last - first + 1 if num_frames is None else int(num_frames)
    _check_frame_range(path, ids, first, T, max_frames, max_gap, images is not None)
    keypoints = np.zeros((T, NUM_COCO, 2))
    conf = np.zeros((T, NUM_COCO))
    boxes = np.zeros((T, 4))
    best = np.full(T, -np.inf)
    for frame_id, kps, score, box, _ in detections:
        if not np.isfinite(score):
            raise InputError(f"{path}: frame {frame_id}: score: expected a finite number, got {score}")
        t = int(frame_id) - first
        if not 0 <= t < T or score <= best[t]:
            continue
        best[t] = score
        keypoints[t] = kps[:, :2]
        conf[t] = kps[:, 2]
        boxes[t] = box if box is not None else _box_of(kps)
    if (conf > 1).any():  # visibility flags, not scores
        conf = np.select([conf >= 2, conf >= 1], [1.0, 0.5], 0.0)
    if not (np.isfinite(keypoints).all() and np.isfinite(conf).all()):
        raise InputError(f"{path}: keypoints hold NaN or inf")
    if not np.isfinite(boxes).all():
        raise InputError(f"{path}: bbox: expected finite numbers, found NaN or inf")
    return KeypointTrack(keypoints=keypoints, conf=np.clip(conf, 0.0, 1.0), boxes=boxes, detected=np.isfinite(best))


def _check_frame_range(
    path, ids: np.ndarray, first: int, T: int, max_frames: int, max_gap: int, numbered: bool
) -> None:
    """Refuse a track too long to allocate, or whose detected frames jump a large gap (named by ids)."""
    inside = np.unique(ids[(ids >= first) & (ids < first + T)]) if T > 0 else np.zeros(0, np.int64)
    gaps = np.diff(inside)
    if gaps.size and gaps.max() > max_gap:
        at = int(np.argmax(gaps))
        kind = "frame" if numbered else "image/frame id"
        raise InputError(
            f"{path}: detections jump from {kind} {inside[at]} to {inside[at + 1]} ({int(gaps[at]) - 1} frames "
            "without one, "
            f"more than max_gap = {max_gap}); a stray detection? Pass --first-frame/--frames to select the range"
        )
    if T > max_frames:
        raise InputError(
            f"{path}: the track spans {T} frames (ids {first}..{first + T - 1}), more than max_frames = {max_frames} "
            f"(--max-frames)"
        )
    if T < 1:
        raise InputError(f"{path}: expected at least one frame, got a range of {T} frames")


def _detections(data, path):
    if isinstance(data, dict) and "instance_info" in data:
        data = data["instance_info"]
    if isinstance(data, dict) and "annotations" in data:
        frame_of = {}
        images = data.get("images", [])
        if images:
            key = "frame_id" if all("frame_id" in im for im in images) else "id"
            for rank, im in enumerate(sorted(images, key=lambda im: im[key])):
                frame_of[im["id"]] = rank
        if not isinstance(data["annotations"], list) or not isinstance(images, list):
            raise InputError(
                f"{path}: 'annotations' and 'images': expected lists, got {type(data['annotations']).__name__} and "
                f"{type(images).__name__}"
            )
        people = [_coco_annotation(a, path, frame_of) for a in data["annotations"] if _category(a, path) == 1]
        return people, (len(images) if images else None)
    if not isinstance(data, list):
        raise InputError(
            f"{path}: expected a COCO results list, a COCO dict with 'annotations', or mmpose 'instance_info'"
        )
    if data and isinstance(data[0], dict) and "instances" in data[0]:
        out = []
        for frame in data:
            for inst in frame["instances"]:
                out.append(_mmpose_instance(inst, frame["frame_id"], path))
        return out, None
    return [_coco_annotation(a, path, {}) for a in data if _category(a, path) == 1], None


def _category(a, path):
    if not isinstance(a, dict):
        raise InputError(
            f"{path}: each annotation: expected a dict with 'image_id' and 'keypoints', got {type(a).__name__}"
        )
    return a.get("category_id", 1)


def _coco_annotation(a, path, frame_of):
    kps = np.asarray(a.get("keypoints", []), dtype=np.float64)
    if kps.size != 3 * NUM_COCO:
        raise InputError(
            f"{path}: annotation of image {a.get('image_id')}: expected 51 keypoint numbers (17 x [x, y, v]), got "
            f"{kps.size}"
        )
    kps = kps.reshape(NUM_COCO, 3)
    score = float(a.get("score", kps[:, 2].mean()))
    box = None
    if "bbox" in a and len(a["bbox"]) == 4:
        x, y, w, h = (float(v) for v in a["bbox"])
        box = np.array([x, y, x + w, y + h])
    if "image_id" not in a:
        raise InputError(f"{path}: an annotation has no 'image_id'")
    frame = frame_of.get(a["image_id"], a["image_id"]) if frame_of else a["image_id"]
    return _frame_id(frame, path, "image_id"), kps, score, box, a.get("track_id")


def _frame_id(value, path, key: str) -> int:
    """An integer frame/image id, or InputError naming ``key`` (JSON may hold 1.5, "3" or 1e300)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value) or abs(value) > 2**53:
        raise InputError(f"{path}: {key}: expected an integer id, got {value!r:.40}")
    return int(value)


def _mmpose_instance(inst, frame_id, path):
    xy = np.asarray(inst["keypoints"], dtype=np.float64)
    if xy.size != 2 * NUM_COCO:
        raise InputError(f"{path}: frame {frame_id}: expected 17 keypoints [x, y], got {xy.size} numbers")
    xy = xy.reshape(NUM_COCO, 2)
    scores = np.asarray(inst.get("keypoint_scores", np.ones(len(xy))), dtype=np.float64).reshape(-1)
    if xy.shape[0] != NUM_COCO or scores.shape[0] != NUM_COCO:
        raise InputError(
            f"{path}: frame {frame_id}: expected 17 keypoints and 17 scores, got {xy.shape[0]} and {scores.shape[0]}"
        )
    bbox = np.asarray(inst.get("bbox", []), dtype=np.float64).reshape(-1)
    box = bbox[:4] if bbox.size >= 4 else None
    score = float(np.asarray(inst.get("bbox_score", scores.mean())).reshape(-1)[0])
    return (
        _frame_id(frame_id, path, "frame_id"),
        np.concatenate([xy, scores[:, None]], 1),
        score,
        box,
        inst.get("track_id"),
    )


def _box_of(kps):
    seen = kps[:, 2] > 0
    pts = kps[seen, :2] if seen.any() else kps[:, :2]
    return np.concatenate([pts.min(0), pts.max(0)])
