"""Plain-torch references of the loss kernels: the same math, written the obvious way.

The tests check every Warp kernel against these (value and gradient) and the benchmark
times them as the baseline. They take the same arguments as the kernels' public functions
(after the kernels' own input checks, so they check nothing themselves).
"""

from __future__ import annotations

import functools

import torch

from coin_warp.body.skeleton import CONTACT_JOINTS


def reprojection_loss(points_world, R_w2c, t_w2c, K, keypoints2d, conf, *, sigma=100.0, conf_threshold=0.3, near=0.05):
    """L2D: (1/N) sum w rho(|pi(R X + t) - x|^2), Geman-McClure rho, near-plane culling."""
    cam = torch.einsum("...ij,...kj->...ki", R_w2c, points_world) + t_w2c.unsqueeze(-2)
    z = cam[..., 2]
    z_safe = z.clamp(min=near)
    if K.dim() == 2:
        f = torch.stack([K[0, 0], K[1, 1]])
        c = torch.stack([K[0, 2], K[1, 2]])
    else:
        f = torch.stack([K[..., 0, 0], K[..., 1, 1]], dim=-1).unsqueeze(-2)
        c = torch.stack([K[..., 0, 2], K[..., 1, 2]], dim=-1).unsqueeze(-2)
    uv = f * cam[..., :2] / z_safe.unsqueeze(-1) + c
    e = ((uv - keypoints2d) ** 2).sum(-1)
    rho = sigma**2 * e / (sigma**2 + e)
    keep = (conf >= conf_threshold) & (conf > 0) & (z >= near)
    w = torch.where(keep, conf, torch.zeros_like(conf))
    frames = points_world[..., 0, 0].numel()
    return (w * rho).sum() / frames


def joints3d_loss(joints, target, conf, *, rotation=None, root=0):
    """L3D: (1/N) sum_j w_j |A (X_j - X_root) - (Y_j - Y_root)|^2."""
    local = joints - joints[..., root : root + 1, :]
    if rotation is not None:
        local = torch.einsum("...ij,...kj->...ki", rotation, local)
    diff = local - (target - target[..., root : root + 1, :])
    frames = joints[..., 0, 0].numel()
    return (conf * (diff**2).sum(-1)).sum() / frames


@functools.cache
def _index(joints: tuple, device: torch.device) -> torch.Tensor:
    # made once per device, so a CUDA graph capture (bench losses --graphs) copies nothing from the host
    return torch.tensor(joints, dtype=torch.int64, device=device)


def contact_loss(joints, contact, *, contact_joints=CONTACT_JOINTS):
    """Lcontact: (1/(B (T-1))) sum c_t c_{t+1} |X_{t+1} - X_t|^2 over the contact joints."""
    if joints.dim() == 3:
        joints, contact = joints.unsqueeze(0), contact.unsqueeze(0)
    feet = joints.index_select(2, _index(tuple(contact_joints), joints.device))
    step = feet[:, 1:] - feet[:, :-1]
    w = contact[:, 1:] * contact[:, :-1]
    return (w * (step**2).sum(-1)).sum() / (joints.shape[0] * (joints.shape[1] - 1))


def smoothness_loss(x):
    """Lsmooth: (1/(B (T-2))) sum_t |x_{t+1} - 2 x_t + x_{t-1}|^2 over (B, T, ...) features."""
    if x.dim() == 2:
        x = x.unsqueeze(0)
    x = x.reshape(x.shape[0], x.shape[1], -1)
    acc = x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]
    return (acc**2).sum() / (x.shape[0] * (x.shape[1] - 2))


def hsr_loss(
    points_slam, R_c2w, t_c2w, scale, joints_cam, K, seen, *,
    person_box=None, person_mask=None, frame_mask=None, box_margin=0.1, image_size=None, near=0.05, chunk=64,
):  # fmt: skip
    """L_HSR by dense (frame, point) tensors, ``chunk`` frames at a time (never T x P x J at once).

    The nearest joint is found by argmin over a (chunk, P, J) distance tensor; everything
    else is the paper's formula term by term, differentiated by autograd.
    """
    frames = joints_cam.shape[:-2]
    n, nj, npts = int(torch.tensor(frames).prod()) if frames else 1, joints_cam.shape[-2], points_slam.shape[0]
    R = R_c2w.reshape(n, 3, 3)
    c = t_c2w.reshape(n, 3)
    joints = joints_cam.reshape(n, nj, 3)
    seen = seen.reshape(n, npts).bool()
    K = K.expand(n, 3, 3) if K.dim() == 2 else K.reshape(n, 3, 3)
    s = torch.as_tensor(scale, dtype=joints_cam.dtype).reshape(())
    total = (joints.sum() + s + R.sum() + c.sum()) * 0.0
    if npts == 0:
        return total
    for start in range(0, n, chunk):
        sl = slice(start, min(n, start + chunk))
        Kc = K[sl]
        f = torch.stack([Kc[:, 0, 0], Kc[:, 1, 1]], -1)
        pp = torch.stack([Kc[:, 0, 2], Kc[:, 1, 2]], -1)
        # scene points in the metric camera: s R^T (p - c)
        cam = s * torch.einsum("tji,tpj->tpi", R[sl], points_slam.unsqueeze(0) - c[sl].unsqueeze(1))
        z = cam[..., 2]
        in_front = z >= near
        uv = f.unsqueeze(1) * cam[..., :2] / z.clamp(min=near).unsqueeze(-1) + pp.unsqueeze(1)
        jz = joints[sl, :, 2]
        jvalid = jz >= near
        juv = f.unsqueeze(1) * joints[sl, :, :2] / jz.clamp(min=near).unsqueeze(-1) + pp.unsqueeze(1)
        with torch.no_grad():
            if person_mask is not None:
                m = person_mask.reshape(n, *person_mask.shape[-2:])[sl].bool()
                h, w = m.shape[-2:]
                col = torch.floor(uv[..., 0]).long()
                row = torch.floor(uv[..., 1]).long()
                inside = (col >= 0) & (row >= 0) & (col < w) & (row < h)
                t_idx = torch.arange(m.shape[0], device=m.device).unsqueeze(1).expand_as(col)
                on_person = inside & m[t_idx, row.clamp(0, h - 1), col.clamp(0, w - 1)]
            else:
                if person_box is not None:
                    box = person_box.reshape(n, 4)[sl]
                    lo, hi = box[:, None, 0:2], box[:, None, 2:4]
                else:
                    big = torch.tensor(float("inf"), dtype=juv.dtype)
                    lo = torch.where(jvalid.unsqueeze(-1), juv, big).amin(1)
                    hi = torch.where(jvalid.unsqueeze(-1), juv, -big).amax(1)
                    size = (hi - lo).clamp(min=0)
                    lo, hi = (lo - box_margin * size).unsqueeze(1), (hi + box_margin * size).unsqueeze(1)
                # clipped to the image [0, W] x [0, H] (default W, H = 2 cx, 2 cy)
                size_wh = (
                    2 * pp
                    if image_size is None
                    else torch.tensor(image_size, dtype=pp.dtype).to(pp.device).expand_as(pp)
                )
                lo, hi = lo.clamp(min=0), torch.minimum(hi, size_wh.unsqueeze(1))
                on_person = ((uv >= lo) & (uv <= hi)).all(-1)
            if frame_mask is not None:
                on_person = on_person & frame_mask.reshape(n)[sl].bool().unsqueeze(1)
            d2 = ((uv.unsqueeze(2) - juv.unsqueeze(1)) ** 2).sum(-1)  # (chunk, P, J)
            d2 = torch.where(jvalid.unsqueeze(1), d2, torch.full_like(d2, float("inf")))
            nearest = d2.argmin(-1)  # (chunk, P)
            selected = (~seen[sl]) & in_front & on_person & jvalid.any(-1, keepdim=True)
        z_joint = torch.gather(jz, 1, nearest)
        total = total - torch.where(selected, torch.clamp(z - z_joint, max=0.0), torch.zeros_like(z)).sum()
    return total / npts
