"""A depth-tested triangle rasterizer with Lambert shading, for drawing meshes into video frames.

Camera (OpenCV pinhole, x right, y down, z forward): a world point X [m] goes to the camera
frame and to pixels as

    P = R X + t,        (u, v, 1)^T ~ K P        (R, t: world-to-camera; K: intrinsics [px])

Pixels have their origin at the image's top-left corner, so pixel (x, y) is sampled at its
centre (x + 0.5, y + 0.5). Its viewing ray is P(s) = s d with d = K^-1 (x + 0.5, y + 0.5, 1),
d_z = 1, so the ray parameter s is the camera depth z.

Coverage and depth: the ray meets triangle (P0, P1, P2) where its barycentric weights
lambda_i = e_i / (e_0 + e_1 + e_2), e_0 = d . (P1 x P2), e_1 = d . (P2 x P0), e_2 = d . (P0 x P1)
(signed volumes of tetrahedra on the camera centre), are all >= 0; the hit is
X = sum_i lambda_i P_i and its depth z = X_z. This is an exact ray-triangle test in the camera
frame, so triangles with a vertex behind the camera need no clipping: only the hit's z >= near
is required. Pixel centres on a shared edge are covered by both triangles (no cracks).

Thread layout, three launches per batch of B images of H x W pixels:

1. ``camera_vertices``: a thread per (image, vertex): P = R X + t.
2. ``rasterize_faces``: a thread per (image, triangle). It bounds the part of its triangle in
   front of the near plane (vertices with z >= near plus the edges' crossings of z = near,
   projected), tests every pixel centre in that box and writes
   ``key = round(z * 2^20) * 2^32 + triangle`` into the pixel's int64 depth buffer by atomic
   min. The key orders by depth (steps of 2^-20 m, ~1 um, up to FAR = 2047 m; the float32
   depth it is made from resolves 1 um up to 16 m, 8 um at 100 m) and then by triangle index,
   so the nearest triangle wins and ties go to the lower index on every device and in any
   thread order: the images are deterministic.
3. ``shade_pixels``: a thread per (image, row, column). It decodes the winning triangle,
   recomputes its hit exactly (float depth, barycentrics) and shades it:

       colour = albedo_f * (ambient + (1 - ambient) * max(0, n . l))

   with n the triangle's normal (flat) or the barycentric blend of area-weighted vertex
   normals (smooth), turned towards the camera (two-sided: open meshes such as a ground plane
   shade the same from either side, whatever their winding), and l the unit direction to a
   fixed, distant light in the camera frame (a light carried with the camera, so what the
   camera sees is lit whichever way it turns). Uncovered pixels keep the background.

Smooth normals are summed by ``vertex_normals`` (a thread per (image, triangle), atomic adds:
on CUDA the sums' last bits depend on thread order, which only moves a shade by ~1e-7).

Nothing here is differentiable (the kernels compile no adjoints): the rasterizer draws
results, it is not a loss, so its kernels are float32 only (no float64 overload for gradient
checks) and launch through ``wp.launch`` on torch's stream. Large triangles cost one thread
their whole pixel box; the meshes drawn here (a body of 13776 small triangles, a tiled
ground) keep the boxes small.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from coin_warp.validate import InputError, check_finite, check_shape
from coin_warp.warp_runtime import warp_device

wp.set_module_options({"enable_backward": False})

DEPTH_STEPS_PER_M = 2**20  # depth key resolution: 2^-20 m
FAR = 2047.0  # [m] the largest depth a key holds (2^31 steps); farther hits are not drawn
_KEY_EMPTY = wp.constant(wp.int64(0x7FFFFFFFFFFFFFFF))  # no triangle covers the pixel
_STEPS = wp.constant(float(DEPTH_STEPS_PER_M))
_FAR = wp.constant(FAR)
_TRIANGLE_FIELD = wp.constant(wp.int64(2**32))  # the key's low 32 bits hold the triangle index

DEFAULT_LIGHT = (0.4, -0.7, -1.0)  # camera-frame direction towards the light: above, right of and behind the camera
DEFAULT_AMBIENT = 0.35


@wp.func
def ray_hit(p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, d: wp.vec3):
    """Where the ray s d (d_z = 1) meets triangle (p0, p1, p2): (lambda_0, lambda_1, lambda_2, z).

    z = -1 where it misses (outside the triangle, or a triangle edge-on to the camera centre).
    """
    e0 = wp.dot(d, wp.cross(p1, p2))
    e1 = wp.dot(d, wp.cross(p2, p0))
    e2 = wp.dot(d, wp.cross(p0, p1))
    total = e0 + e1 + e2
    inside = (e0 >= 0.0 and e1 >= 0.0 and e2 >= 0.0) or (e0 <= 0.0 and e1 <= 0.0 and e2 <= 0.0)
    if total == 0.0 or not inside:
        return wp.vec4(0.0, 0.0, 0.0, -1.0)
    l0 = e0 / total
    l1 = e1 / total
    l2 = e2 / total
    return wp.vec4(l0, l1, l2, l0 * p0[2] + l1 * p1[2] + l2 * p2[2])


@wp.func
def segment_box(a: wp.vec3, b: wp.vec3, near: float, k: wp.mat33, box: wp.vec4):
    """``box`` (u_min, v_min, u_max, v_max) [px] grown by segment ab's part with z >= near.

    That part's projection is bounded by its end points in front and its crossing of z = near.
    """
    out = box
    if a[2] >= near:
        out = box_add(out, k, a)
    if (a[2] - near) * (b[2] - near) < 0.0:
        out = box_add(out, k, a + (b - a) * ((near - a[2]) / (b[2] - a[2])))
    return out


@wp.func
def box_add(box: wp.vec4, k: wp.mat33, p: wp.vec3):
    """``box`` (u_min, v_min, u_max, v_max) [px] grown to hold camera point p's projection K p."""
    q = k * p
    u = q[0] / q[2]
    v = q[1] / q[2]
    return wp.vec4(wp.min(box[0], u), wp.min(box[1], v), wp.max(box[2], u), wp.max(box[3], v))


@wp.func
def pixel_ray(inv_k: wp.mat33, x: int, y: int):
    """The ray d = K^-1 (x + 0.5, y + 0.5, 1) through pixel (x, y)'s centre, d_z = 1."""
    return inv_k * wp.vec3(float(x) + 0.5, float(y) + 0.5, 1.0)


@wp.kernel
def camera_vertices(
    vertices: wp.array2d(dtype=wp.vec3),  # (B, V) world positions [m]
    rotation: wp.array(dtype=wp.mat33),  # (B,) world-to-camera R
    translation: wp.array(dtype=wp.vec3),  # (B,) world-to-camera t [m]
    # outputs
    camera_out: wp.array2d(dtype=wp.vec3),  # (B, V) camera-frame positions [m]
):
    """P = R X + t for vertex v of image b."""
    b, v = wp.tid()
    camera_out[b, v] = rotation[b] * vertices[b, v] + translation[b]


@wp.kernel
def vertex_normals(
    camera: wp.array2d(dtype=wp.vec3),  # (B, V) camera-frame positions [m]
    faces: wp.array(dtype=wp.vec3i),  # (F,) vertex indices
    # accumulators, zero on entry
    normals_out: wp.array2d(dtype=wp.vec3),  # (B, V) area-weighted normal sums [m^2]
):
    """Add triangle f's area-weighted normal to its three vertices' sums (image b)."""
    b, f = wp.tid()
    face = faces[f]
    p0 = camera[b, face[0]]
    n = wp.cross(camera[b, face[1]] - p0, camera[b, face[2]] - p0)  # |n| = twice the area
    wp.atomic_add(normals_out, b, face[0], n)
    wp.atomic_add(normals_out, b, face[1], n)
    wp.atomic_add(normals_out, b, face[2], n)


@wp.kernel
def rasterize_faces(
    camera: wp.array2d(dtype=wp.vec3),  # (B, V) camera-frame positions [m]
    faces: wp.array(dtype=wp.vec3i),  # (F,) vertex indices
    k: wp.mat33,  # intrinsics [px]
    inv_k: wp.mat33,  # K^-1
    width: int,
    height: int,
    near: float,  # [m] nearest depth drawn
    # accumulators (by atomic min), _KEY_EMPTY on entry
    keys_out: wp.array3d(dtype=wp.int64),  # (B, H, W) depth-then-triangle keys
):
    """Key (depth, then index) of triangle f into every pixel of image b whose centre it covers."""
    b, f = wp.tid()
    face = faces[f]
    p0 = camera[b, face[0]]
    p1 = camera[b, face[1]]
    p2 = camera[b, face[2]]
    box = wp.vec4(1.0e30, 1.0e30, -1.0e30, -1.0e30)
    box = segment_box(p0, p1, near, k, box)
    box = segment_box(p1, p2, near, k, box)
    box = segment_box(p2, p0, near, k, box)
    if box[0] > box[2]:  # wholly behind the near plane
        return
    # pixel centres x + 0.5 inside [u_min, u_max], clamped to the image before any int cast
    x0 = int(wp.ceil(wp.clamp(box[0] - 0.5, -1.0, float(width))))
    x1 = int(wp.floor(wp.clamp(box[2] - 0.5, -1.0, float(width))))
    y0 = int(wp.ceil(wp.clamp(box[1] - 0.5, -1.0, float(height))))
    y1 = int(wp.floor(wp.clamp(box[3] - 0.5, -1.0, float(height))))
    x0 = wp.max(x0, 0)
    y0 = wp.max(y0, 0)
    x1 = wp.min(x1, width - 1)
    y1 = wp.min(y1, height - 1)
    for y in range(y0, y1 + 1):
        for x in range(x0, x1 + 1):
            hit = ray_hit(p0, p1, p2, pixel_ray(inv_k, x, y))
            z = hit[3]
            if z >= near and z < _FAR:
                key = wp.int64(z * _STEPS + 0.5) * _TRIANGLE_FIELD + wp.int64(f)
                wp.atomic_min(keys_out, b, y, x, key)


@wp.kernel
def shade_pixels(
    keys: wp.array3d(dtype=wp.int64),  # (B, H, W) from rasterize_faces
    camera: wp.array2d(dtype=wp.vec3),  # (B, V) camera-frame positions [m]
    faces: wp.array(dtype=wp.vec3i),  # (F,)
    face_colors: wp.array(dtype=wp.vec3),  # (F,) albedo RGB in [0, 1]
    normals: wp.array2d(dtype=wp.vec3),  # (B, V) vertex normal sums (used when smooth == 1)
    smooth: int,  # 1: blend vertex normals, 0: flat triangle normals
    light: wp.array(dtype=wp.vec3),  # (B,) unit direction to the light, camera frame
    ambient: float,  # share of the albedo lit everywhere, in [0, 1]
    background: wp.array3d(dtype=wp.vec3),  # (B, H, W) RGB in [0, 1]
    inv_k: wp.mat33,
    # outputs
    color_out: wp.array3d(dtype=wp.vec3),  # (B, H, W) RGB in [0, 1]
    depth_out: wp.array3d(dtype=float),  # (B, H, W) camera z [m], +inf where empty
    face_out: wp.array3d(dtype=int),  # (B, H, W) triangle index, -1 where empty
):
    """Colour, depth and triangle of pixel (x, y) of image b: the winner's hit, Lambert-shaded."""
    b, y, x = wp.tid()
    key = keys[b, y, x]
    if key == _KEY_EMPTY:
        color_out[b, y, x] = background[b, y, x]
        depth_out[b, y, x] = wp.inf
        face_out[b, y, x] = -1
        return
    f = int(key % _TRIANGLE_FIELD)
    face = faces[f]
    p0 = camera[b, face[0]]
    p1 = camera[b, face[1]]
    p2 = camera[b, face[2]]
    hit = ray_hit(p0, p1, p2, pixel_ray(inv_k, x, y))
    n = wp.cross(p1 - p0, p2 - p0)
    if smooth == 1:
        n = hit[0] * normals[b, face[0]] + hit[1] * normals[b, face[1]] + hit[2] * normals[b, face[2]]
    n = wp.normalize(n)
    point = hit[0] * p0 + hit[1] * p1 + hit[2] * p2
    if wp.dot(n, point) > 0.0:  # facing away: light the side the camera sees
        n = -n
    shade = ambient + (1.0 - ambient) * wp.max(0.0, wp.dot(n, light[b]))
    color_out[b, y, x] = face_colors[f] * shade
    depth_out[b, y, x] = hit[3]
    face_out[b, y, x] = f


@dataclass
class RasterImages:
    """What ``rasterize`` draws (B images of H x W; no B axis for one unbatched camera).

    Attributes:
        color: (B, H, W, 3) float32 RGB in [0, 1].
        depth: (B, H, W) float32 camera depth z [m], +inf where no triangle is drawn.
        face: (B, H, W) int32 index of the triangle drawn, -1 where none is.
    """

    color: np.ndarray | torch.Tensor
    depth: np.ndarray | torch.Tensor
    face: np.ndarray | torch.Tensor


def rasterize(
    vertices,
    faces,
    rotation,
    translation,
    intrinsics,
    image_size,
    *,
    face_colors=None,
    background=None,
    light_dir=DEFAULT_LIGHT,
    ambient: float = DEFAULT_AMBIENT,
    smooth: bool = True,
    near: float = 0.05,
    device: str | torch.device | None = None,
) -> RasterImages:
    """Draw a mesh seen by B pinhole cameras: shaded colour, depth and triangle index per pixel.

    Args:
        vertices: (V, 3) or (B, V, 3) world positions [m] (a mesh posed per image, or one mesh
            for every camera).
        faces: (F, 3) vertex indices (any winding).
        rotation: (3, 3) or (B, 3, 3) world-to-camera rotations R.
        translation: (3,) or (B, 3) world-to-camera translations t [m] (P = R X + t).
        intrinsics: (3, 3) K [px], shared by all images.
        image_size: (width, height) [px].
        face_colors: (F, 3) or (3,) albedo RGB in [0, 1] (default light grey).
        background: (H, W, 3) or (B, H, W, 3) RGB in [0, 1] where nothing is drawn (default black).
        light_dir: (3,) direction towards the light in the camera frame (x right, y down,
            z forward; normalised here), the same for every image.
        ambient: share of the albedo that every lit-or-not surface keeps, in [0, 1].
        smooth: blend area-weighted vertex normals (True) or shade each triangle flat.
        near: [m] nearest depth drawn (> 0).
        device: where the kernels run for numpy inputs ("cpu", "cuda"); torch tensors run on
            ``vertices``' device.

    Returns:
        RasterImages of numpy arrays for numpy ``vertices``, of tensors on ``vertices``'
        device for a tensor; without the B axis when ``vertices``, ``rotation`` and
        ``translation`` are all unbatched.

    Raises:
        InputError: an argument's shape, type or values are off (named in the message).
    """
    as_numpy = not isinstance(vertices, torch.Tensor)
    dev = torch.device(device) if device is not None else (torch.device("cpu") if as_numpy else vertices.device)
    unbatched = _ndim(vertices) == 2 and _ndim(rotation) == 2 and _ndim(translation) == 1
    width, height = _image_size(image_size)
    X = _float_tensor("vertices", vertices, dev)
    R = _float_tensor("rotation", rotation, dev)
    t = _float_tensor("translation", translation, dev)
    K = _float_tensor("intrinsics", intrinsics, torch.device("cpu")).double()
    B = max(X.shape[0] if X.ndim == 3 else 1, R.shape[0] if R.ndim == 3 else 1, t.shape[0] if t.ndim == 2 else 1)
    X = _batched("vertices", X, (None, 3), B)
    R = _batched("rotation", R, (3, 3), B)
    t = _batched("translation", t, (3,), B)
    check_shape("intrinsics", K, (3, 3))
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[1, 0] == 0 and K[2, 0] == 0 and K[2, 1] == 0 and K[2, 2] == 1):
        raise InputError(
            f"intrinsics: expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {K.tolist()}"
        )
    V = X.shape[1]
    F_ = _faces(faces, V, dev)
    colors = _colors(face_colors, F_.shape[0], dev)
    back = _background(background, B, height, width, dev)
    light = _float_tensor("light_dir", light_dir, dev)
    check_shape("light_dir", light, (3,))
    if float(light.norm()) == 0.0:
        raise InputError("light_dir: expected a nonzero direction, got (0, 0, 0)")
    if not (0.0 <= ambient <= 1.0):
        raise InputError(f"ambient: expected a value in [0, 1], got {ambient}")
    if not (near > 0.0 and np.isfinite(near)):
        raise InputError(f"near: expected a positive depth [m], got {near}")
    light_cam = (light / light.norm()).expand(B, 3).contiguous()

    wdev = warp_device(dev)
    camera = torch.empty((B, V, 3), dtype=torch.float32, device=dev)
    normals = torch.zeros((B, V if smooth else 1, 3), dtype=torch.float32, device=dev)
    keys = torch.full((B, height, width), torch.iinfo(torch.int64).max, dtype=torch.int64, device=dev)
    color = torch.empty((B, height, width, 3), dtype=torch.float32, device=dev)
    depth = torch.empty((B, height, width), dtype=torch.float32, device=dev)
    face = torch.empty((B, height, width), dtype=torch.int32, device=dev)
    k_wp = wp.mat33(*K.flatten().tolist())
    inv_k_wp = wp.mat33(*torch.linalg.inv(K).flatten().tolist())

    def vec(a):
        return wp.from_torch(a, dtype=wp.vec3)

    camera_wp, faces_wp = vec(camera), wp.from_torch(F_, dtype=wp.vec3i)
    stream = wp.stream_from_torch(torch.cuda.current_stream(dev)) if dev.type == "cuda" else None
    with wp.ScopedDevice(wdev), wp.ScopedStream(stream) if stream is not None else nullcontext():
        wp.launch(
            camera_vertices, dim=(B, V), inputs=[vec(X), wp.from_torch(R, dtype=wp.mat33), vec(t)], outputs=[camera_wp]
        )
        if V and F_.shape[0]:
            if smooth:
                wp.launch(vertex_normals, dim=(B, F_.shape[0]), inputs=[camera_wp, faces_wp], outputs=[vec(normals)])
            wp.launch(
                rasterize_faces,
                dim=(B, F_.shape[0]),
                inputs=[camera_wp, faces_wp, k_wp, inv_k_wp, width, height, float(near)],
                outputs=[wp.from_torch(keys)],
            )
        wp.launch(
            shade_pixels,
            dim=(B, height, width),
            inputs=[
                wp.from_torch(keys), camera_wp, faces_wp, vec(colors), vec(normals), int(bool(smooth)),
                vec(light_cam), float(ambient), vec(back), inv_k_wp,
            ],
            outputs=[vec(color), wp.from_torch(depth), wp.from_torch(face)],
        )  # fmt: skip
    if unbatched:
        color, depth, face = color[0], depth[0], face[0]
    if as_numpy:
        return RasterImages(color=color.cpu().numpy(), depth=depth.cpu().numpy(), face=face.cpu().numpy())
    return RasterImages(color=color, depth=depth, face=face)


def to_uint8(color) -> np.ndarray:
    """RGB in [0, 1] (array or tensor, any leading axes) -> uint8 numpy image(s)."""
    if isinstance(color, torch.Tensor):
        color = color.detach().cpu().numpy()
    return np.clip(np.asarray(color) * 255.0 + 0.5, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------- argument checks
def _ndim(value) -> int:
    return value.ndim if isinstance(value, torch.Tensor) else np.ndim(value)


def _float_tensor(name: str, value, device: torch.device, *, finite: bool = True) -> torch.Tensor:
    if isinstance(value, torch.Tensor):
        if not (value.is_floating_point() or value.dtype in (torch.int32, torch.int64)):
            raise InputError(f"{name}: expected numbers, got a tensor of dtype {value.dtype}")
        tensor = value.detach()
    else:
        array = np.asarray(value)
        if array.dtype.kind not in "iuf":
            raise InputError(f"{name}: expected numbers, got dtype {array.dtype}")
        tensor = torch.as_tensor(array)
    if finite:
        check_finite(name, tensor)
    return tensor.to(device=device, dtype=torch.float32).contiguous()


def _batched(name: str, x: torch.Tensor, shape: tuple, B: int) -> torch.Tensor:
    """``x`` of ``shape`` or (B, *shape) -> (B, *shape) (one value repeated for every image)."""
    if x.ndim == len(shape):
        check_shape(name, x, shape)
        return x.expand(B, *x.shape).contiguous()
    check_shape(name, x, (B, *shape))
    return x


def _image_size(image_size) -> tuple[int, int]:
    size = np.asarray(image_size)
    if size.shape != (2,) or size.dtype.kind not in "iu" or (size < 1).any():
        raise InputError(f"image_size: expected (width, height) positive integers [px], got {image_size!r}")
    return int(size[0]), int(size[1])


def _faces(faces, num_vertices: int, device: torch.device) -> torch.Tensor:
    array = faces.detach().cpu().numpy() if isinstance(faces, torch.Tensor) else np.asarray(faces)
    if array.dtype.kind not in "iu":
        raise InputError(f"faces: expected integer vertex indices, got dtype {array.dtype}")
    check_shape("faces", array, (None, 3))
    if array.size and (array.min() < 0 or array.max() >= num_vertices):
        raise InputError(f"faces: expected vertex indices in [0, {num_vertices}), got [{array.min()}, {array.max()}]")
    return torch.as_tensor(array.astype(np.int32), device=device).contiguous()


def _colors(face_colors, num_faces: int, device: torch.device) -> torch.Tensor:
    if face_colors is None:
        face_colors = (0.8, 0.8, 0.8)
    colors = _float_tensor("face_colors", face_colors, device)
    if colors.ndim != 1:
        check_shape("face_colors", colors, (num_faces, 3))
    else:
        check_shape("face_colors", colors, (3,))
    low, high = torch.aminmax(colors) if colors.numel() else (torch.zeros(()), torch.zeros(()))
    if low < 0 or high > 1:  # checked before a single colour is repeated for every triangle
        raise InputError(f"face_colors: expected RGB values in [0, 1], got [{float(low)}, {float(high)}]")
    return colors.expand(num_faces, 3).contiguous() if colors.ndim == 1 else colors


def _background(background, B: int, height: int, width: int, device: torch.device) -> torch.Tensor:
    if background is None:
        return torch.zeros((B, height, width, 3), dtype=torch.float32, device=device)
    # not checked for NaN (a background is copied, never computed with; the check would cost
    # as much as the drawing)
    back = _float_tensor("background", background, device, finite=False)
    return _batched("background", back, (height, width, 3), B)
