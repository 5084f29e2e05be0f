"""Keypoint formats: COCO-17 from SMPL joints and face vertices."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from data_fixtures import joints_only_body_data

from coin_warp.body import BodyModel, skeleton
from coin_warp.body.keypoints import COCO17_NAMES, KeypointMap, face_vertex_ids, num_keypoints
from coin_warp.validate import InputError


def test_face_vertices_sit_where_faces_are():
    data = joints_only_body_data()
    ids = face_vertex_ids(data)
    nose, leye, reye, lear, rear = data.v_template[ids]
    centre = skeleton.REST_JOINTS[15] + [0, 0.05, 0]
    assert nose[2] > centre[2] + 0.08 and abs(nose[0]) < 0.02  # in front, on the midline
    assert leye[0] > 0.005 and reye[0] < -0.005 and leye[2] > centre[2] + 0.05  # the body's left is +x
    assert lear[0] > centre[0] + 0.08 and rear[0] < centre[0] - 0.08
    assert nose[1] < leye[1]  # the nose sits below the eyes


def test_official_smpl_ids_for_smpl_topology():
    data = joints_only_body_data(name="SMPL_NEUTRAL", padding=6890 - 24 - 288)
    assert data.num_vertices == 6890
    np.testing.assert_array_equal(face_vertex_ids(data), [332, 2800, 6260, 583, 4071])


def test_coco_keypoints_from_body():
    data = joints_only_body_data()
    body = BodyModel(data)
    rng = np.random.default_rng(0)
    go = torch.as_tensor(rng.normal(scale=0.3, size=(3, 3)), dtype=torch.float32)
    bp = torch.as_tensor(rng.normal(scale=0.2, size=(3, 69)), dtype=torch.float32)
    betas, transl = torch.zeros(1, 10), torch.tensor([[0.0, 0, 3]] * 3)
    coco = KeypointMap("coco17", data).from_body(body, betas, go, bp, transl, backend="torch")
    full = body.forward(betas, go, bp, transl, backend="torch")
    assert coco.shape == (3, 17, 3) and num_keypoints("coco17") == len(COCO17_NAMES)
    ids = face_vertex_ids(data)
    torch.testing.assert_close(coco[:, :5], full.vertices[:, ids])
    torch.testing.assert_close(coco[:, COCO17_NAMES.index("left_ankle")], full.joints[:, 7])
    torch.testing.assert_close(coco[:, COCO17_NAMES.index("right_shoulder")], full.joints[:, 17])
    smpl = KeypointMap("smpl24").from_body(body, betas, go, bp, transl, backend="torch")
    torch.testing.assert_close(smpl, full.joints)


def test_keypoint_errors():
    with pytest.raises(InputError, match="keypoint format"):
        KeypointMap("openpose")
    with pytest.raises(InputError, match="needs the body"):
        KeypointMap("coco17")
