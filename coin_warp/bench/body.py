"""``coin-warp bench body``: the body model's forward+backward, Warp path vs smplx.

Cases per device and frame count T: smplx's SMPL forward+backward (the reference, full
mesh), ours full mesh, ours joints-only (smplx has no joints-only path, so that ratio is
against smplx's full forward+backward, as the targets are stated), and joints-only as a
fitter's loop calls it (``check_values=False``: no NaN check, so no device sync).  The loss is a fixed
random projection of the outputs, the same for both.
"""

from __future__ import annotations

import torch

from coin_warp.bench.common import BenchReport, BenchRow, median_time, wanted_devices
from coin_warp.body import BodyModel, BodyModelData, load_body_data

DEFAULT_FRAMES = (128, 1024, 4096)
QUICK_FRAMES = (16,)


def smplx_layer(data: BodyModelData, device: str) -> torch.nn.Module:
    """The smplx package's SMPL layer on the same arrays (passed in memory, no file)."""
    import smplx
    from smplx.utils import Struct

    from coin_warp.body.files import body_arrays

    return smplx.SMPL(model_path="", data_struct=Struct(**body_arrays(data))).to(device)


def _inputs(T: int, device: str, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    make = lambda *shape, scale=1.0: (torch.randn(*shape, generator=g) * scale).to(device).requires_grad_(True)  # noqa: E731
    return dict(
        betas=make(T, 10), global_orient=make(T, 3, scale=0.5), body_pose=make(T, 69, scale=0.3), transl=make(T, 3)
    )


def _steps(ours: BodyModel, theirs: torch.nn.Module, inputs: dict, up_v: torch.Tensor, up_j: torch.Tensor) -> dict:
    """One forward+backward of each case, as callables: a fixed projection of the outputs is the loss."""

    def smplx_step():
        out = theirs(**inputs, return_verts=True)
        ((out.vertices * up_v).sum() + (out.joints[:, :24] * up_j).sum()).backward()

    def full_step():
        out = ours(**inputs)
        ((out.vertices * up_v).sum() + (out.joints * up_j).sum()).backward()

    def joints_step():
        (ours.joints(**inputs) * up_j).sum().backward()

    def joints_hot_step():  # as a fitter's loop runs it: inputs known finite, no NaN-check sync
        (ours.joints(**inputs, check_values=False) * up_j).sum().backward()

    return dict(smplx=smplx_step, full=full_step, joints=joints_step, joints_hot=joints_hot_step)


def run(args) -> None:
    """Time every case on every wanted device and frame count; print the table and write the JSON."""
    devices = wanted_devices(args)
    frames = tuple(args.frames or (QUICK_FRAMES if args.quick else DEFAULT_FRAMES))
    data = load_body_data(args.model)
    report = BenchReport("body")
    report.header()
    for device in devices:
        ours = BodyModel(data, device=device)
        theirs = smplx_layer(data, device)
        for T in frames:
            g = torch.Generator().manual_seed(1)
            up_v = torch.randn(T, data.num_vertices, 3, generator=g).to(device)
            up_j = torch.randn(T, 24, 3, generator=g).to(device)
            steps = _steps(ours, theirs, _inputs(T, device), up_v, up_j)
            reference = median_time(steps["smplx"], device)
            size = {"T": T, "V": data.num_vertices}
            ref_name = "smplx full fwd+bwd"
            report.add(
                BenchRow("full mesh fwd+bwd", device, size, median_time(steps["full"], device), reference, ref_name)
            )
            joints = median_time(steps["joints"], device)
            report.add(BenchRow("joints only fwd+bwd", device, size, joints, reference, ref_name))
            hot = median_time(steps["joints_hot"], device)
            report.add(BenchRow("joints only, no NaN check", device, size, hot, reference, ref_name))
    report.write_json(args.out)
