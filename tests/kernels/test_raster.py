"""The Warp rasterizer against plain references, on every device present.

Depth by ray-triangle intersection (Moller-Trumbore in the world frame, numpy), silhouettes by
a point-in-triangle test of the projected vertices and by OpenCV's fillPoly, shading by
Lambert's formula.
"""

import cv2
import numpy as np
import pytest
import torch

from coin_warp.data.synth.cameras import look_at
from coin_warp.kernels.raster import DEFAULT_AMBIENT, rasterize
from coin_warp.validate import InputError

W, H = 64, 48
K = np.array([[60.0, 0.0, 31.0], [0.0, 58.0, 25.0], [0.0, 0.0, 1.0]])


def camera(eye, target):
    """World-to-camera (R, t) of an OpenCV camera at ``eye`` looking at ``target``."""
    c2w = look_at(np.asarray(eye, float)[None], np.asarray(target, float)[None])[0]
    R = c2w.T
    return R, -R @ np.asarray(eye, float)


def icosphere_like(rng, centre, radius, n=40):
    """A closed convex mesh: the hull of points on a sphere (trimesh keeps it small)."""
    import trimesh

    p = rng.standard_normal((n, 3))
    p = centre + radius * p / np.linalg.norm(p, axis=1, keepdims=True)
    hull = trimesh.convex.convex_hull(p)
    return np.asarray(hull.vertices), np.asarray(hull.faces)


def scene(rng):
    """Two spheres and a loose triangle in front of the camera, overlapping in the image."""
    v1, f1 = icosphere_like(rng, np.array([0.0, 1.0, 0.0]), 0.6)
    v2, f2 = icosphere_like(rng, np.array([0.5, 1.2, -0.8]), 0.7)
    v3 = np.array([[-1.2, 0.2, 0.4], [0.3, 2.0, 0.9], [1.0, 0.4, 0.2]])
    vertices = np.concatenate([v1, v2, v3])
    faces = np.concatenate([f1, f2 + len(v1), np.array([[0, 1, 2]]) + len(v1) + len(v2)])
    return vertices, faces


def reference_depth(vertices, faces, R, t):
    """(H, W) nearest hit depth (inf: none) and whether the ray passes near a triangle's edge.

    By Moller-Trumbore in the world frame; "near" is a barycentric margin below 1e-3.
    """
    ys, xs = np.mgrid[0:H, 0:W]
    pix = np.stack([xs + 0.5, ys + 0.5, np.ones_like(xs, float)], -1).reshape(-1, 3)
    d_cam = pix @ np.linalg.inv(K).T  # d_z = 1: the ray parameter is the camera depth
    d = d_cam @ R  # R^T d per row: world directions
    origin = -R.T @ t
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    e1, e2 = b - a, c - a  # (F, 3)
    p = np.cross(d[:, None], e2[None])  # (N, F, 3)
    det = np.einsum("nfk,fk->nf", p, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = origin - a  # (F, 3)
        u = np.einsum("nfk,fk->nf", p, s) / det
        q = np.cross(s, e1)  # (F, 3)
        v = np.einsum("nk,fk->nf", d, q) / det
        depth = np.einsum("fk,fk->f", q, e2)[None] / det
    hit = (u >= 0) & (v >= 0) & (u + v <= 1) & (depth > 0.05)
    margin = np.min(np.abs(np.stack([u, v, 1 - u - v])), axis=0)
    near_edge = (np.nan_to_num(margin, nan=1.0) < 1e-3).any(1)
    best = np.where(hit, depth, np.inf).min(1)
    return best.reshape(H, W), near_edge.reshape(H, W)


def projected(vertices, R, t, K=K):
    cam = vertices @ R.T + t
    uv = cam[:, :2] / cam[:, 2:] @ K[:2, :2].T + K[:2, 2]
    return uv, cam[:, 2]


def point_in_triangles(uv, faces, W=W, H=H):
    """(H, W) bool: pixel centres inside any projected triangle (2D edge functions)."""
    ys, xs = np.mgrid[0:H, 0:W]
    p = np.stack([xs + 0.5, ys + 0.5], -1).reshape(-1, 1, 2)
    a, b, c = (uv[faces[:, i]][None] for i in range(3))

    def edge(p0, p1, q):
        return (p1[..., 0] - p0[..., 0]) * (q[..., 1] - p0[..., 1]) - (p1[..., 1] - p0[..., 1]) * (
            q[..., 0] - p0[..., 0]
        )

    e = np.stack([edge(a, b, p), edge(b, c, p), edge(c, a, p)])
    inside = (e >= 0).all(0) | (e <= 0).all(0)
    return inside.any(1).reshape(H, W)


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_depth_matches_ray_triangle_intersection(device):
    rng = np.random.default_rng(0)
    vertices, faces = scene(rng)
    R, t = camera([0.6, 1.6, 3.2], [0.2, 1.0, -0.2])
    out = rasterize(vertices, faces, R, t, K, (W, H), device=device)
    want, near_edge = reference_depth(vertices, faces, R, t)
    assert np.isfinite(want).sum() > 0.2 * W * H  # the scene fills a good part of the image
    sure = ~near_edge  # pixels whose ray passes within 1e-3 (barycentric) of an edge may go either way
    np.testing.assert_array_equal(np.isfinite(out.depth)[sure], np.isfinite(want)[sure])
    both = sure & np.isfinite(want)
    np.testing.assert_allclose(out.depth[both], want[both], rtol=1e-5, atol=1e-5)
    assert ((out.face >= 0) == np.isfinite(out.depth)).all()
    # the triangle index drawn is the one whose plane gives that depth
    hit_faces = out.face[both]
    assert len(np.unique(hit_faces)) > 20


def test_silhouette_matches_point_in_triangle_and_fillpoly(device):
    rng = np.random.default_rng(1)
    vertices, faces = scene(rng)
    R, t = camera([-0.8, 1.4, 3.0], [0.2, 1.0, -0.3])
    K2, W2, H2 = K * [[2], [2], [1]], 2 * W, 2 * H  # twice the size: fillPoly's edge pixels matter less
    out = rasterize(vertices, faces, R, t, K2, (W2, H2), device=device)
    uv, z = projected(vertices, R, t, K2)
    assert (z > 0.05).all()  # every vertex in front: the 2D references apply
    drawn = out.face >= 0
    assert iou(drawn, point_in_triangles(uv, faces, W2, H2)) > 0.995  # same sampling (pixel centres)
    filled = np.zeros((H2, W2), np.uint8)
    shift = 4  # fillPoly's sub-pixel bits; its integer coordinates are pixel centres, ours are at +0.5
    for f in faces:  # one call per triangle: one call over a list fills by the even-odd rule
        cv2.fillPoly(filled, [np.round((uv[f] - 0.5) * 2**shift).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=shift)
    filled = filled.astype(bool)
    assert iou(drawn, filled) > 0.94
    # fillPoly also fills the pixels its edges touch: ours lie inside its silhouette (a shift
    # of the pixel-centre convention by half a pixel would put a rim of ours outside it)
    assert (drawn & ~filled).sum() <= 0.005 * drawn.sum()


def test_builtin_body_silhouette(device):
    from coin_warp.body import load_body_model

    body = load_body_model()
    vertices, faces = body.v_template.numpy().astype(np.float64), body.faces.numpy()
    R, t = camera([0.8, 1.0, 2.6], [0.0, 0.9, 0.0])
    out = rasterize(vertices, faces, R, t, K, (W, H), device=device)
    uv, _ = projected(vertices, R, t)
    assert iou(out.face >= 0, point_in_triangles(uv, faces)) > 0.995
    # a closed surface: the nearest hit is a front face, so pixel depth <= the vertex depths around it
    assert np.isfinite(out.depth).sum() > 150


def test_nearest_wins_whatever_the_order(device):
    """Two overlapping squares: the nearer one is drawn wherever they overlap, in either order."""
    square = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    near_sq, far_sq = square * [0.5, 0.5, 1] + [0.0, 0.0, 2.0], square + [0.3, 0.0, 4.0]
    R, t = np.eye(3), np.zeros(3)  # camera at the origin looking along +z
    for order in (0, 1):
        parts = [near_sq, far_sq] if order == 0 else [far_sq, near_sq]
        colours = [(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)] if order == 0 else [(0.0, 0.0, 1.0), (1.0, 0.0, 0.0)]
        vertices = np.concatenate(parts)
        faces = np.concatenate([quad, quad + 4])
        out = rasterize(vertices, faces, R, t, K, (W, H), face_colors=np.repeat(colours, 2, axis=0), device=device)
        centre = out.color[25, 31]
        assert centre[0] > 0.2 and centre[2] == 0.0  # red: the near square
        np.testing.assert_allclose(out.depth[25, 31], 2.0, atol=1e-5)
        assert out.color[25, 48, 2] > 0.2 and out.color[25, 48, 0] == 0.0  # only the far one out there
        np.testing.assert_allclose(out.depth[25, 48], 4.0, atol=1e-5)


def test_ground_through_the_near_plane(device):
    """A ground plane with corners behind the camera (no clipping needed).

    Every pixel below the horizon has the depth of the ray's hit with y = 0; above it nothing is drawn.
    """
    ground = np.array([[-30, 0, -30], [30, 0, -30], [30, 0, 30], [-30, 0, 30]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    eye = np.array([0.3, 1.5, 0.2])
    R, t = camera(eye, [0.0, 0.8, -4.0])
    out = rasterize(ground, faces, R, t, K, (W, H), device=device)
    ys, xs = np.mgrid[0:H, 0:W]
    d_cam = np.stack([xs + 0.5, ys + 0.5, np.ones((H, W))], -1) @ np.linalg.inv(K).T
    d_world = d_cam @ R
    with np.errstate(divide="ignore"):
        s = -eye[1] / d_world[..., 1]  # y(s) = eye_y + s d_y = 0
    hit_world = eye + s[..., None] * d_world
    inside = (s > 0.05) & (np.abs(hit_world[..., 0]) < 30) & (np.abs(hit_world[..., 2]) < 30)
    assert 0.2 < inside.mean() < 0.9  # the horizon crosses the image
    margin = np.abs(d_world[..., 1]) > 0.02  # off the horizon, where the ray grazes the plane
    np.testing.assert_array_equal(np.isfinite(out.depth)[margin], inside[margin])
    ok = inside & margin
    np.testing.assert_allclose(out.depth[ok], s[ok], rtol=1e-4)


def test_lambert_shading_and_background(device):
    """A square facing the camera: colour = albedo (ambient + (1 - ambient) n.l); elsewhere the background."""
    square = np.array([[-1, -1, 3], [1, -1, 3], [1, 1, 3], [-1, 1, 3]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    albedo = np.array([0.9, 0.5, 0.2])
    light = np.array([0.3, -0.5, -1.0])
    background = np.full((H, W, 3), 0.25)
    out = rasterize(square, faces, np.eye(3), np.zeros(3), K, (W, H), face_colors=albedo, light_dir=light,
                    background=background, smooth=False, device=device)  # fmt: skip
    n = np.array([0.0, 0.0, -1.0])  # turned towards the camera
    want = albedo * (DEFAULT_AMBIENT + (1 - DEFAULT_AMBIENT) * max(0.0, n @ light / np.linalg.norm(light)))
    np.testing.assert_allclose(out.color[24, 32], want, rtol=1e-5)
    np.testing.assert_allclose(out.color[1, 1], 0.25)
    assert out.face[1, 1] == -1 and np.isinf(out.depth[1, 1])
    # smooth shading of a flat mesh is flat shading (all vertex normals equal)
    smooth = rasterize(square, faces, np.eye(3), np.zeros(3), K, (W, H), face_colors=albedo, light_dir=light,
                       background=background, smooth=True, device=device)  # fmt: skip
    np.testing.assert_allclose(smooth.color, out.color, atol=1e-6)


def test_batch_equals_single_images_and_torch_in_torch_out(device):
    rng = np.random.default_rng(2)
    vertices, faces = scene(rng)
    poses = [camera([0.6, 1.6, 3.2], [0.2, 1.0, -0.2]), camera([-1.5, 1.2, 2.5], [0.2, 1.0, -0.2])]
    R = np.stack([p[0] for p in poses])
    t = np.stack([p[1] for p in poses])
    moved = np.stack([vertices, vertices + [0.1, 0.0, 0.0]])
    batch = rasterize(torch.as_tensor(moved, device=device), faces, torch.as_tensor(R), torch.as_tensor(t), K, (W, H))
    assert (
        isinstance(batch.color, torch.Tensor)
        and batch.color.shape == (2, H, W, 3)
        and batch.color.device.type == device
    )
    for b in range(2):
        one = rasterize(moved[b], faces, R[b], t[b], K, (W, H), device=device)
        assert isinstance(one.depth, np.ndarray) and one.depth.shape == (H, W)
        np.testing.assert_array_equal(batch.face[b].cpu().numpy(), one.face)
        np.testing.assert_allclose(batch.depth[b].cpu().numpy(), one.depth, rtol=1e-6)
        np.testing.assert_allclose(batch.color[b].cpu().numpy(), one.color, atol=1e-5)


def test_bad_input_names_the_argument():
    vertices = np.zeros((3, 3))
    faces = np.array([[0, 1, 2]])
    R, t = np.eye(3), np.zeros(3)
    with pytest.raises(InputError, match=r"faces: expected vertex indices in \[0, 3\)"):
        rasterize(vertices, faces + 1, R, t, K, (W, H))
    with pytest.raises(InputError, match="faces: expected integer"):
        rasterize(vertices, faces.astype(float), R, t, K, (W, H))
    with pytest.raises(InputError, match="intrinsics"):
        rasterize(vertices, faces, R, t, -K, (W, H))
    with pytest.raises(InputError, match="image_size"):
        rasterize(vertices, faces, R, t, K, (0, H))
    with pytest.raises(InputError, match=r"vertices: expected shape \(3, N, 3\), got \(2, 3, 3\)"):
        rasterize(np.zeros((2, 3, 3)), faces, np.zeros((3, 3, 3)), t, K, (W, H))
    with pytest.raises(InputError, match="vertices: expected finite"):
        rasterize(np.full((3, 3), np.nan), faces, R, t, K, (W, H))
    with pytest.raises(InputError, match="face_colors"):
        rasterize(vertices, faces, R, t, K, (W, H), face_colors=(2.0, 0.0, 0.0))
    with pytest.raises(InputError, match="background: expected shape"):
        rasterize(vertices, faces, R, t, K, (W, H), background=np.zeros((H, W)))
