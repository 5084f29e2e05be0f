"""``coin-warp bench losses``: each loss kernel, forward + backward, against its torch reference.

Cases, per device and frame count T (windows of 128 frames where T allows, as the fitter
batches them): L2D, L3D, Lcontact, Lsmooth (joints, camera), the four body terms together
(``body_all``: the fused kernel pair in the device's default layout; ``body_all_per_frame``,
``body_all_tiled``: each layout of ``kernels.body_losses.STRATEGIES``;
``body_all_separate``: the four standalone kernels), and
L_HSR at P = 10k and 50k scene points (plus T = 2000, P = 50k on CUDA). The kernels run with
``check_values=False``, as the fitter calls them (observations are validated once on load);
the references check nothing either.  ``--graphs`` adds, on CUDA, the fused body terms and
their reference each captured once as a CUDA graph and replayed (what a fitting loop with
static buffers could do): the GPU work alone, without Python, autograd or launch costs.
"""

from __future__ import annotations

import torch

from coin_warp.bench.common import BenchReport, BenchRow, median_time, wanted_devices
from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.kernels import reference_losses as ref
from coin_warp.kernels.body_losses import STRATEGIES, body_losses
from coin_warp.kernels.contact import contact_loss
from coin_warp.kernels.joints3d import joints3d_loss
from coin_warp.kernels.reprojection import reprojection_loss
from coin_warp.kernels.scene import hsr_loss
from coin_warp.kernels.smoothness import camera_smoothness_loss, smoothness_loss

WINDOW = 128
REFERENCE = "torch reference (coin_warp.kernels.reference_losses)"


def _frames_shape(frames: int) -> tuple[int, int]:
    """(B, T) windows of 128 frames when ``frames`` is a multiple of 128, else one window."""
    return (frames // WINDOW, WINDOW) if frames % WINDOW == 0 else (1, frames)


def body_problem(frames: int, device: str, dtype=torch.float32, seed: int = 0) -> dict:
    """A smooth random walk of 24 joints seen by a moving camera, with noisy detections."""
    g = torch.Generator().manual_seed(seed)
    nb, nt = _frames_shape(frames)
    walk = torch.cumsum(0.01 * torch.randn(nb, nt, 1, 3, generator=g), dim=1)
    joints = walk + 0.4 * torch.randn(1, 1, 24, 3, generator=g)
    R = axis_angle_to_matrix(0.1 * torch.randn(nb, nt, 3, generator=g))
    t = torch.tensor([0.0, 0.0, 4.0]) + torch.cumsum(0.01 * torch.randn(nb, nt, 3, generator=g), dim=1)
    K = torch.tensor([[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]])
    cam = torch.einsum("btij,btkj->btki", R, joints) + t.unsqueeze(-2)
    uv = 1000.0 * cam[..., :2] / cam[..., 2:] + torch.tensor([640.0, 360.0])
    data = dict(
        joints=joints,
        R=R,
        t=t,
        K=K,
        keypoints=uv + 5.0 * torch.randn(uv.shape, generator=g),
        kp_conf=torch.rand(nb, nt, 24, generator=g),
        joints3d=joints + 0.02 * torch.randn(joints.shape, generator=g),
        j3d_conf=torch.rand(nb, nt, 24, generator=g),
        contact=(torch.rand(nb, nt, 4, generator=g) > 0.5).float(),
    )
    return {k: v.to(device=device, dtype=dtype) for k, v in data.items()}


def scene_problem(frames: int, points: int, device: str, dtype=torch.float32, seed: int = 0) -> dict:
    """SLAM cameras and scene points around a person 2 m in front of the camera."""
    g = torch.Generator().manual_seed(seed)
    data = dict(
        points=torch.randn(points, 3, generator=g) * torch.tensor([2.0, 1.0, 1.0]) + torch.tensor([0.0, 0.0, 2.5]),
        R=axis_angle_to_matrix(0.05 * torch.randn(frames, 3, generator=g)),
        c=torch.cumsum(0.005 * torch.randn(frames, 3, generator=g), dim=0),
        joints=torch.randn(frames, 24, 3, generator=g) * torch.tensor([0.25, 0.5, 0.1]) + torch.tensor([0.0, 0.0, 2.0]),
        K=torch.tensor([[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]]),
        scale=torch.tensor(1.1),
    )
    out = {k: v.to(device=device, dtype=dtype) for k, v in data.items()}
    out["seen"] = (torch.rand(frames, points, generator=g) < 0.3).to(device)
    return out


def _fwd_bwd(loss_fn, leaves):
    """A callable running ``loss_fn()`` forward and backward to ``leaves`` (no .grad accumulation)."""

    def step():
        loss = loss_fn()
        torch.autograd.grad(loss, leaves, allow_unused=True)

    return step


def _body_cases(frames: int, device: str):
    d = body_problem(frames, device)
    X = d["joints"].clone().requires_grad_()
    R = d["R"].clone().requires_grad_()
    t = d["t"].clone().requires_grad_()
    c = d["contact"]
    ours = dict(
        l2d=lambda lib: lib.reprojection_loss(X, R, t, d["K"], d["keypoints"], d["kp_conf"], **lib.fast),
        l3d=lambda lib: lib.joints3d_loss(X, d["joints3d"], d["j3d_conf"], rotation=R, **lib.fast),
        contact=lambda lib: lib.contact_loss(X, c, **lib.fast),
        smooth_joints=lambda lib: lib.smoothness_loss(X, **lib.batched, **lib.fast),
        smooth_camera=lambda lib: lib.camera_smoothness_loss(R, t, **lib.fast),
    )
    # the four body terms (camera smoothness is the camera's): fused kernel vs the references' sum
    ours["body_all_separate"] = lambda lib: sum(ours[k](lib) for k in ("l2d", "l3d", "contact", "smooth_joints"))
    ours["body_all"] = lambda lib: lib.body_losses(
        X, R, t, d["K"], d["keypoints"], d["kp_conf"], d["joints3d"], d["j3d_conf"], c, **lib.fast
    ).sum()
    # the same pair in each thread layout (body_all is the device's default among them)
    for strategy in STRATEGIES:
        ours[f"body_all_{strategy}"] = lambda lib, strategy=strategy: lib.body_losses(
            X,
            R,
            t,
            d["K"],
            d["keypoints"],
            d["kp_conf"],
            d["joints3d"],
            d["j3d_conf"],
            c,
            **lib.fast,
            **lib.layout(strategy),
        ).sum()
    for name, fn in ours.items():
        yield name, _fwd_bwd(lambda fn=fn: fn(_Kernels), (X, R, t)), _fwd_bwd(lambda fn=fn: fn(_References), (X, R, t))


class _Kernels:
    """The kernels' public functions, as the fitter calls them."""

    fast = dict(check_values=False)
    batched = dict(batched=True)

    @staticmethod
    def layout(strategy: str) -> dict:
        return dict(strategy=strategy)

    reprojection_loss = staticmethod(reprojection_loss)
    joints3d_loss = staticmethod(joints3d_loss)
    contact_loss = staticmethod(contact_loss)
    smoothness_loss = staticmethod(smoothness_loss)
    camera_smoothness_loss = staticmethod(camera_smoothness_loss)
    body_losses = staticmethod(body_losses)


class _References:
    """The torch references behind the same names."""

    fast: dict = {}
    batched: dict = {}

    @staticmethod
    def layout(strategy: str) -> dict:
        return {}

    reprojection_loss = staticmethod(ref.reprojection_loss)
    joints3d_loss = staticmethod(ref.joints3d_loss)
    contact_loss = staticmethod(ref.contact_loss)
    smoothness_loss = staticmethod(ref.smoothness_loss)

    @staticmethod
    def camera_smoothness_loss(R, t):
        return ref.smoothness_loss(torch.cat([R.reshape(*R.shape[:-2], 9), t], dim=-1))

    @staticmethod
    def body_losses(X, R, t, K, keypoints, kp_conf, joints3d, j3d_conf, contact):
        return torch.stack(
            [
                ref.reprojection_loss(X, R, t, K, keypoints, kp_conf),
                ref.joints3d_loss(X, joints3d, j3d_conf, rotation=R),
                ref.contact_loss(X, contact),
                ref.smoothness_loss(X),
            ]
        )


def _hsr_case(frames: int, points: int, device: str):
    d = scene_problem(frames, points, device)
    leaves = [d[k].clone().requires_grad_() for k in ("scale", "R", "c", "joints")]
    s, R, c, J = leaves

    def ours():
        return hsr_loss(d["points"], R, c, s, J, d["K"], d["seen"], check_values=False)

    def reference():
        return ref.hsr_loss(d["points"], R, c, s, J, d["K"], d["seen"])

    return _fwd_bwd(ours, leaves), _fwd_bwd(reference, leaves)


def graph_replay(step) -> callable:
    """``step`` captured as a CUDA graph (after warm-up on a side stream); returns its replay."""
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):
        for _ in range(3):  # loads every module and records every launch before capture
            step()
    torch.cuda.current_stream().wait_stream(side)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        step()
    return graph.replay


def _graph_rows(frames: int, device: str, timing: dict):
    """(name, ours, reference) median seconds of the fused body terms replayed as CUDA graphs."""
    for name, ours, reference in _body_cases(frames, device):
        if name.startswith("body_all") and name != "body_all_separate":
            yield (
                f"{name}, CUDA graph",
                median_time(graph_replay(ours), device, **timing),
                median_time(graph_replay(reference), device, **timing),
            )


def run(args) -> int:
    """Run the benchmark; print a table and write ``args.out`` (JSON)."""
    quick = bool(getattr(args, "quick", False))
    frame_counts = args.frames or ([32] if quick else [1024])
    scene_points = [200] if quick else [10_000, 50_000]
    timing = dict(warmup=1, repeats=3, max_seconds=2.0) if quick else dict(warmup=2, repeats=7, max_seconds=10.0)
    report = BenchReport("losses")
    report.header()
    for device in wanted_devices(args):
        for frames in frame_counts:
            nb, nt = _frames_shape(frames)
            for name, ours, reference in _body_cases(frames, device):
                report.add(
                    BenchRow(
                        name,
                        device,
                        dict(T=frames, windows=nb),
                        median_time(ours, device, **timing),
                        median_time(reference, device, **timing),
                        REFERENCE,
                    )
                )
            if device.startswith("cuda") and getattr(args, "graphs", False):
                try:
                    for name, ours_s, reference_s in _graph_rows(frames, device, timing):
                        report.add(BenchRow(name, device, dict(T=frames, windows=nb), ours_s, reference_s, REFERENCE))
                except RuntimeError as error:  # capture is best effort: say why and go on
                    print(f"CUDA graph capture failed: {error}")
            sizes = [(frames, p) for p in scene_points]
            if device.startswith("cuda") and not quick:
                sizes.append((2000, 50_000))
            for hsr_frames, points in sizes:
                ours, reference = _hsr_case(hsr_frames, points, device)
                # the dense reference is slow on a CPU: time it once there (it still runs twice
                # through the kernel's warm-up budget on CUDA)
                slow = dict(warmup=0, repeats=1) if device == "cpu" and not quick else timing
                report.add(
                    BenchRow(
                        "hsr",
                        device,
                        dict(T=hsr_frames, P=points),
                        median_time(ours, device, **timing),
                        median_time(reference, device, **slow),
                        REFERENCE,
                    )
                )
    report.write_json(args.out)
    return 0
