"""``coin-warp demo``: a tour of what coin-warp does today, on its built-in body and data.

The COIN fitter itself (three-stage optimisation with COIN-SDS and HSR) is not built yet;
until it is, the demo runs the parts that exist end to end and writes what a person would
want to look at into ``--out``.
"""
from __future__ import annotations

import os
import time

import numpy as np
import torch

from coin_warp.warp_runtime import cuda_available


def register(sub) -> None:
    parser = sub.add_parser("demo", help="run what coin-warp does on its built-in body, data and prior")
    parser.add_argument("--out", default="coin-warp-demo", help="folder for the pictures and files it writes")
    parser.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when present, else cpu")
    parser.add_argument("--frames", type=int, default=90, help="length of the demo motion (frames at 30 fps)")
    parser.add_argument("--seed", type=int, default=0)
    parser.set_defaults(run=run)


def _step(title: str):
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def _done(start: float, what: str = "") -> None:
    print(f"   done in {time.perf_counter() - start:.2f} s{(' - ' + what) if what else ''}", flush=True)


def run(args) -> int:
    from coin_warp.body import load_body_model
    from coin_warp.body.render import render_body_sheet
    from coin_warp.data.synth.motions import generate_motion

    device = args.device or ("cuda" if cuda_available() else "cpu")
    if device == "cuda" and not cuda_available():
        print("coin-warp demo: --device cuda asked for, but torch or Warp sees no CUDA device; using cpu")
        device = "cpu"
    os.makedirs(args.out, exist_ok=True)
    print(f"coin-warp demo on {device}; writing into {os.path.abspath(args.out)}")

    t = _step("1. The built-in stand-in body (our own SMPL-format model; generated once, then cached)")
    body = load_body_model(device=device)
    height = float(body.v_template[:, 1].max() - body.v_template[:, 1].min())
    _done(t, f"{body.v_template.shape[0]} vertices, {body.faces.shape[0]} triangles, 24 joints, height {height:.2f} m")

    t = _step("2. A picture of the body: rest pose and random poses")
    sheet = os.path.join(args.out, "body.png")
    render_body_sheet(body, sheet, num_random_poses=4, seed=args.seed)
    _done(t, sheet)

    t = _step(f"3. A procedural walk of {args.frames} frames (feet planted on contact)")
    clip = generate_motion("walk", args.frames, np.random.default_rng(args.seed), body=body)
    _done(t, f"{clip.num_frames} frames, contact on {100 * clip.contacts.mean():.0f}% of foot-frames")

    t = _step("4. The body's Warp kernels on that motion: forward+backward against the torch reference")
    as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32), device=device)  # noqa: E731
    T = clip.num_frames
    inputs = dict(
        betas=as_t(clip.betas)[None].expand(T, -1).contiguous(),
        global_orient=as_t(clip.global_orient),
        body_pose=as_t(clip.body_pose).reshape(T, 69),
        transl=as_t(clip.transl),
    )
    results = {}
    for backend in ("warp", "torch"):
        leaves = {k: v.clone().requires_grad_(True) for k, v in inputs.items()}
        start = time.perf_counter()
        out = body(**leaves, backend=backend)
        (out.vertices.square().sum() + out.joints.square().sum()).backward()
        if device == "cuda":
            torch.cuda.synchronize()
        results[backend] = (out, leaves, time.perf_counter() - start)
    (ow, lw, tw), (ot, lt, tt) = results["warp"], results["torch"]
    vertex_gap = float((ow.vertices - ot.vertices).detach().abs().max())
    grad_gap = max(float((lw[k].grad - lt[k].grad).abs().max() / (lt[k].grad.abs().max() + 1e-12)) for k in inputs)
    joint_gap = float(np.abs(ow.joints.detach().cpu().numpy() - clip.joints).max()) if clip.joints is not None else 0.0
    _done(
        t,
        f"vertices agree to {vertex_gap:.1e} m, gradients to {grad_gap:.1e} (relative); "
        f"joints match the clip's to {joint_gap:.1e} m; first-call times warp {tw * 1e3:.0f} ms, torch {tt * 1e3:.0f} ms",
    )
    np.savez(
        os.path.join(args.out, "walk.npz"),
        vertices=ow.vertices.detach().cpu().numpy(),
        joints=ow.joints.detach().cpu().numpy(),
        faces=body.faces.cpu().numpy(),
        contacts=clip.contacts,
    )

    print(
        "\nNot in this demo yet: the COIN fitter (the three-stage optimisation with COIN-SDS and the\n"
        "human-scene relation loss) is still to be built; see the README's status table."
    )
    return 0
