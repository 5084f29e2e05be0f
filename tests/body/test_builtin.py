"""The built-in stand-in body: SMPL's shapes, one closed surface, human proportions, a sane rig."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest
import torch
import trimesh

from coin_warp.body import BodyModel, builtin, skeleton
from coin_warp.body.render import render_body_sheet
from coin_warp.body.standin import blendshapes

J = skeleton.JOINT_NAMES.index


def _pose_features(axis_angles: np.ndarray) -> np.ndarray:
    """(23, 3) axis-angles -> (207,) vec(R - I) features, as the model computes them."""
    from coin_warp.geometry.rotations import axis_angle_to_matrix

    R = axis_angle_to_matrix(torch.as_tensor(axis_angles, dtype=torch.float64)).numpy()
    return (R - np.eye(3)).reshape(-1)


def _heights(data, betas: np.ndarray) -> np.ndarray:
    verts = data.v_template[None] + np.einsum("nb,vkb->nvk", betas, data.shapedirs)
    return verts[..., 1].max(axis=1) - verts[..., 1].min(axis=1)


def test_smpl_shapes_and_dtypes(builtin_data):
    d = builtin_data
    expected = {
        "v_template": (6890, 3),
        "faces": (13776, 3),
        "shapedirs": (6890, 3, 10),
        "posedirs": (6890, 3, 207),
        "J_regressor": (24, 6890),
        "weights": (6890, 24),
        "parents": (24,),
    }
    for field, shape in expected.items():
        assert getattr(d, field).shape == shape, field
    assert d.faces.dtype == np.int64 and d.parents.dtype == np.int64
    for field in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights"):
        assert getattr(d, field).dtype == np.float64, field
    np.testing.assert_array_equal(d.parents, skeleton.PARENTS)


def _vertex_fans(faces: np.ndarray, num_vertices: int) -> int:
    """How many fans of triangles meet at the vertices (one per vertex on a 2-manifold)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    corners = np.arange(faces.size)
    v, w = faces.reshape(-1), faces[:, [2, 0, 1]].reshape(-1)  # corner's vertex, previous vertex
    # the next corner round v is where the half-edge v -> w starts
    start = {(int(a), int(b)): c for c, (a, b) in enumerate(zip(v, faces[:, [1, 2, 0]].reshape(-1), strict=True))}
    nxt = np.array([start[(int(a), int(b))] for a, b in zip(v, w, strict=True)])
    graph = sp.coo_matrix((np.ones(faces.size), (corners, nxt)), shape=(faces.size, faces.size))
    return connected_components(graph, directed=False)[0]


def test_one_closed_outward_genus0_surface(builtin_data):
    mesh = trimesh.Trimesh(builtin_data.v_template, builtin_data.faces, process=False)
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.euler_number == 2
    assert mesh.body_count == 1
    assert _vertex_fans(builtin_data.faces, 6890) == 6890  # no pinched vertices
    assert mesh.volume > 0.04  # outward winding, and about 60 litres of body
    assert len(np.unique(np.sort(builtin_data.faces, axis=1), axis=0)) == len(builtin_data.faces)
    # no slivers: every triangle has a real area and no tiny angle
    assert mesh.area_faces.min() > 1e-6
    assert np.degrees(mesh.face_angles.min()) > 10.0


def test_cached_read_only_and_same_as_a_fresh_build(builtin_data, tmp_path, monkeypatch):
    for field in builtin.FIELDS:
        assert not getattr(builtin_data, field).flags.writeable, field
    monkeypatch.setenv("COIN_WARP_CACHE", str(tmp_path))
    builtin.builtin_body_data.cache_clear()
    try:
        fresh = builtin.builtin_body_data()  # nothing cached in tmp_path: built from scratch
        assert (tmp_path / f"builtin_body_v{builtin.GENERATOR_VERSION}.npz").is_file()
        builtin.builtin_body_data.cache_clear()
        cached = builtin.builtin_body_data()  # read back from tmp_path
        for field in builtin.FIELDS:
            np.testing.assert_array_equal(getattr(fresh, field), getattr(builtin_data, field), err_msg=field)
            np.testing.assert_array_equal(getattr(cached, field), getattr(builtin_data, field), err_msg=field)
        # a damaged cache file is ignored and replaced
        (tmp_path / f"builtin_body_v{builtin.GENERATOR_VERSION}.npz").write_bytes(b"not an npz")
        assert builtin._read_cache(builtin.cache_path()) is None
    finally:
        builtin.builtin_body_data.cache_clear()


def test_standing_height_for_any_betas(builtin_data):
    assert _heights(builtin_data, np.zeros((1, 10)))[0] == pytest.approx(skeleton.STANDING_HEIGHT, abs=0.01)
    # height is a maximum of linear functions minus a minimum of them: convex in betas, so its
    # largest value over the box is at a corner -- test all 1024 of them, and random insides.
    corners = np.array(list(itertools.product((-2.0, 2.0), repeat=10)))
    random = np.random.default_rng(0).uniform(-2.0, 2.0, size=(500, 10))
    heights = np.concatenate([_heights(builtin_data, corners), _heights(builtin_data, random)])
    assert heights.min() >= 1.5 and heights.max() <= 1.9, (heights.min(), heights.max())
    # stature is the first direction, and one unit of it is several centimetres
    step = _heights(builtin_data, np.eye(10)) - skeleton.STANDING_HEIGHT
    assert 0.04 < step[0] < 0.08


def test_feet_on_the_ground(builtin_data):
    assert abs(builtin_data.v_template[:, 1].min()) < 0.003
    betas = np.random.default_rng(1).uniform(-2.0, 2.0, size=(50, 10))
    verts = builtin_data.v_template[None] + np.einsum("nb,vkb->nvk", betas, builtin_data.shapedirs)
    assert np.abs(verts[..., 1].min(axis=1)).max() < 0.01


def test_regressor_reproduces_the_rest_joints(builtin_data):
    R = builtin_data.J_regressor
    np.testing.assert_allclose(R.sum(axis=1), 1.0, atol=1e-6)
    assert np.abs(R @ builtin_data.v_template - skeleton.REST_JOINTS).max() < 1e-3
    assert R.min() > -0.05  # close to a convex combination: joints stay inside under shape changes
    # each joint's support is local: within 20 cm of the joint
    for j in range(skeleton.NUM_JOINTS):
        support = builtin_data.v_template[np.abs(R[j]) > 0]
        assert np.linalg.norm(support - skeleton.REST_JOINTS[j], axis=1).max() < 0.2, skeleton.JOINT_NAMES[j]


def test_weights_valid_and_smooth_over_the_mesh(builtin_data):
    W = builtin_data.weights
    assert W.min() >= 0.0
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-6)
    assert (W > 0).sum(axis=1).max() <= 4
    edges = trimesh.Trimesh(builtin_data.v_template, builtin_data.faces, process=False).edges_unique
    assert np.abs(W[edges[:, 0]] - W[edges[:, 1]]).max() < 0.3
    assert (W > 0.5).any(axis=0).all()  # every joint owns some of the body


@pytest.mark.parametrize(
    "name, radius",
    [("left_hip", 0.10), ("right_knee", 0.08), ("left_shoulder", 0.065), ("right_elbow", 0.05)],
)
def test_limbs_lie_along_their_bones(builtin_data, name, radius):
    j = J(name)
    a = skeleton.REST_JOINTS[j]
    b = skeleton.REST_JOINTS[skeleton.children()[j][0]]
    verts = builtin_data.v_template[builtin_data.weights[:, j] > 0.9]
    assert len(verts) > 50
    t = (verts - a) @ (b - a) / ((b - a) @ (b - a))
    dist = np.linalg.norm(verts - (a + np.clip(t, 0, 1)[:, None] * (b - a)), axis=1)
    assert dist.max() < radius
    assert t.min() > -0.25 and t.max() < 1.25


def test_sides_and_facing(builtin_data):
    v, W = builtin_data.v_template, builtin_data.weights
    assert (v[W[:, J("left_wrist")] > 0.5, 0] > 0.5).all()  # left side at +x
    assert (v[W[:, J("right_ankle")] > 0.5, 0] < 0).all()
    head = v[v[:, 1] > 1.5]
    nose = head[np.argmax(head[:, 2])]
    assert abs(nose[0]) < 0.01 and nose[2] > 0.1  # the face looks along +z
    toes = v[W[:, J("left_foot")] > 0.5]
    assert toes[:, 2].mean() > skeleton.REST_JOINTS[J("left_ankle"), 2] + 0.1  # toes forward too


def test_shape_directions_ordered_and_distinct(builtin_data):
    S = builtin_data.shapedirs
    rms = np.sqrt((S**2).sum(axis=1).mean(axis=0))
    assert (rms > 1e-3).all()
    assert (np.diff(rms) <= 0).all(), dict(zip(blendshapes.SHAPE_NAMES, rms, strict=True))
    flat = S.reshape(-1, 10) / np.linalg.norm(S.reshape(-1, 10), axis=0)
    cosines = flat.T @ flat - np.eye(10)
    assert np.abs(cosines).max() < 0.9  # no direction is a copy of another


def test_pose_correctives_small_and_local(builtin_data):
    P = builtin_data.posedirs.reshape(-1, 207)
    for name in ("left_knee", "right_elbow", "left_shoulder", "spine1", "neck"):
        pose = np.zeros((23, 3))
        pose[J(name) - 1] = (np.pi / 2, 0.0, 0.0)
        offset = (P @ _pose_features(pose)).reshape(-1, 3)
        size = np.linalg.norm(offset, axis=1)
        assert 0.002 < size.max() < 0.015, name
        far = np.linalg.norm(builtin_data.v_template - skeleton.REST_JOINTS[J(name)], axis=1) > 0.3
        assert size[far].max() < 1e-4, name


def test_bent_knee_keeps_edges_sane(builtin_data, device):
    model = BodyModel(builtin_data, dtype=torch.float64, device=device)
    pose = torch.zeros(1, 23, 3, dtype=torch.float64, device=device)
    pose[0, J("left_knee") - 1, 0] = np.pi / 2
    pose[0, J("left_elbow") - 1, 1] = -np.pi / 2
    zeros = torch.zeros(1, 3, dtype=torch.float64, device=device)
    out = model(torch.zeros(1, 10, dtype=torch.float64, device=device), zeros, pose, backend="torch")
    posed = out.vertices[0].cpu().numpy()
    edges = trimesh.Trimesh(builtin_data.v_template, builtin_data.faces, process=False).edges_unique
    rest_len = np.linalg.norm(np.diff(builtin_data.v_template[edges], axis=1)[:, 0], axis=1)
    posed_len = np.linalg.norm(np.diff(posed[edges], axis=1)[:, 0], axis=1)
    ratio = posed_len / rest_len
    # the outside of each bend stretches, the inside folds (linear blend skinning), but no
    # edge tears across the joint
    assert ratio.max() < 2.0, ratio.max()
    assert np.median(ratio) == pytest.approx(1.0, abs=0.01)
    # the lower leg really turned: the left ankle is now behind the knee
    ankle, knee = out.joints[0, J("left_ankle")], out.joints[0, J("left_knee")]
    assert float(knee[2] - ankle[2]) > 0.3


def test_picture_is_written_and_not_blank(builtin_data, tmp_path):
    out = tmp_path / "sub" / "body.png"
    model = BodyModel(builtin_data)
    render_body_sheet(model, out, num_random_poses=2, seed=3)
    image = cv2.imread(str(out))
    assert image is not None and image.shape[0] > 200 and image.shape[1] > 600
    background = (image == image[0, 0]).all(axis=2)
    assert 0.05 < 1.0 - background.mean() < 0.8  # bodies drawn, not a filled frame
    assert image[~background].std() > 10  # shaded, not flat


def test_picture_rejects_bad_pose_count(builtin_data, tmp_path):
    from coin_warp.validate import InputError

    with pytest.raises(InputError, match="num_random_poses"):
        render_body_sheet(BodyModel(builtin_data), tmp_path / "x.png", num_random_poses=-1)


def test_regressed_joints_follow_the_shaped_skeleton(builtin_data):
    _, skeleton_dirs = blendshapes.shape_directions(builtin_data.v_template, builtin_data.weights)
    regressed = np.einsum("jv,vkb->jkb", builtin_data.J_regressor, builtin_data.shapedirs)
    # within 1 cm per unit beta of where the parametric body puts each joint
    assert np.linalg.norm(regressed - skeleton_dirs, axis=1).max() < 0.01


def test_rest_joints_lie_inside_the_body(builtin_data):
    # generalised winding number (Van Oosterom & Strackee solid angles): 1 inside, 0 outside
    tri = builtin_data.v_template[builtin_data.faces][None] - skeleton.REST_JOINTS[:, None, None]
    a, b, c = tri[:, :, 0], tri[:, :, 1], tri[:, :, 2]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    num = np.einsum("jfk,jfk->jf", a, np.cross(b, c))
    den = la * lb * lc + np.einsum("jfk,jfk->jf", a, b) * lc + np.einsum("jfk,jfk->jf", b, c) * la
    den += np.einsum("jfk,jfk->jf", c, a) * lb
    winding = np.arctan2(num, den).sum(axis=1) / (2.0 * np.pi)
    np.testing.assert_allclose(winding, 1.0, atol=1e-6)
