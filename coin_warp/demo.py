"""``coin-warp demo``: a tour of what coin-warp does today, on its built-in body and data.

The demo runs coin-warp's parts end to end on its own body, data and prior (COIN-SDS and HSR
among them, each on its own) and writes what a person would want to look at into ``--out``;
the whole fitter (``coin-warp fit``) takes minutes on a CPU and is left to its own command.
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch

from coin_warp.warp_runtime import cuda_available


def register(sub) -> None:
    """Add the ``demo`` command to the CLI's subparsers."""
    parser = sub.add_parser("demo", help="run what coin-warp does on its built-in body, data and prior")
    parser.add_argument("--out", default="coin-warp-demo", help="folder for the pictures and files it writes")
    parser.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when present, else cpu")
    parser.add_argument("--frames", type=int, default=90, help="length of the demo motion (frames at 30 fps)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--fit-steps",
        type=int,
        default=10,
        help="Adam steps of each stage of the demo's short fit (the paper: 500; 0 skips the fit)",
    )
    parser.set_defaults(run=run)


def _step(title: str):
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def _done(start: float, what: str = "") -> None:
    print(f"   done in {time.perf_counter() - start:.2f} s{(' - ' + what) if what else ''}", flush=True)


def run(args) -> int:
    """Run the demo from parsed arguments; returns the exit status."""
    from coin_warp.body import load_body_model
    from coin_warp.body.render import render_body_sheet
    from coin_warp.data.observations import Observations
    from coin_warp.data.synth.motions import generate_motion
    from coin_warp.data.synth.simulate import GroundTruth
    from coin_warp.data.synth.world import SequenceSpec, write_sequence
    from coin_warp.prior.model import load_default_prior
    from coin_warp.prior.samples import write_prior_samples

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
        for _ in range(2):  # the second run is timed: the first compiles and warms caches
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
        f"joints match the clip's to {joint_gap:.1e} m; forward+backward warp {tw * 1e3:.1f} ms, torch {tt * 1e3:.1f} "
        "ms",
    )
    np.savez(
        os.path.join(args.out, "walk.npz"),
        vertices=ow.vertices.detach().cpu().numpy(),
        joints=ow.joints.detach().cpu().numpy(),
        faces=body.faces.cpu().numpy(),
        contacts=clip.contacts,
    )

    t = _step("5. A synthetic video's observations (HybrIK/ViTPose/DROID-SLAM-like errors) with ground truth")
    spec = SequenceSpec(seed=args.seed, motion="walk", camera="tracking", num_frames=args.frames, num_points=20000)
    paths = write_sequence(os.path.join(args.out, "synthetic"), spec, body=body)
    obs = Observations.load(paths["observations"])
    paths_obs, paths_truth = paths["observations"], paths["ground_truth"]
    truth = GroundTruth.load(paths["ground_truth"])
    _done(t, f"SLAM scale unknown to the fitter (truly {truth.slam_scale:.3f}); {paths['preview']}")

    t = _step("6. The human-scene relation loss pins the SLAM scale (Warp HSR kernel, scale swept)")
    picture = os.path.join(args.out, "hsr_scale.png")
    sweep = hsr_scale_sweep(body, obs, truth.slam_scale, device, picture)
    low = sweep["ratio"][int(np.argmax(sweep["loss"] <= 1e-9))] if (sweep["loss"] <= 1e-9).any() else float("nan")
    _done(t, f"L_HSR is large for small scales and vanishes from {low:.2f} x the true scale up; {picture}")

    t = _step(
        "7. Motions sampled from the shipped diffusion prior (DDPM, every one of its 1000 steps: ~1 min on a 2-core "
        "CPU)"
    )
    prior = load_default_prior(device=device)
    # A continued prior lists its earlier runs: show the whole lineage of presets.
    runs = [*prior.info.get("continued_from", []), prior.info]
    trained = " -> ".join(str(run.get("preset", "unknown")) for run in runs)
    paths = write_prior_samples(
        prior, os.path.join(args.out, "prior_samples"), num=4, seed=args.seed, device=device, with_video=False
    )
    _done(t, f"prior trained with the preset(s) {trained}; {paths['strip']}")

    t = _step("8. COIN-SDS (Alg. 1: 10 controlled DDIM steps, soft inpainting) pulls a jittery walk toward the prior")
    picture = os.path.join(args.out, "coin_sds.png")
    result = coin_sds_smoothing(prior, args.seed, picture)
    _done(
        t,
        f"mean joint acceleration {result['noisy']:.3f} -> {result['after']:.3f} m/frame^2 in {result['steps']} "
        f"Adam steps (clean walk: {result['clean']:.3f}); with no data term to anchor it the root also moved "
        f"{result['root_shift']:.2f} m on average; {picture}",
    )

    if args.fit_steps > 0:
        t = _step(f"9. The COIN fitter on a short synthetic video, {args.fit_steps} steps a stage (the paper: 500), "
                  "drawn over the video and in a report")  # fmt: skip
        page = short_fit(args, body, prior, device)
        _done(t, f"{page} (open it in a browser)")

    print(
        "\nThe whole COIN fitter (three stages combining these terms over a video's windows) is its own\n"
        f"command, minutes on a CPU: coin-warp fit {paths_obs} --out fit-run --truth {paths_truth}\n"
        "then coin-warp export fit-run/result.npz --out fit-run/export --gltf --overlay --observations OBS\n"
        "(SMPL motion, TUM cameras, a Blender-ready glTF, the fit over the video) and coin-warp report fit-run;\n"
        "coin-warp fit-dataset and coin-warp eval run folders of sequences. docs/fit.md says what they measured."
    )
    return 0


def short_fit(args, body, prior, device: str):
    """Fit a short synthetic video with few steps, export it over the video and as glTF, write its report."""
    from coin_warp.data.observations import Observations
    from coin_warp.data.synth.simulate import GroundTruth
    from coin_warp.data.synth.video import DEFAULT_VIDEO_SIZE
    from coin_warp.data.synth.world import SequenceSpec, write_sequence
    from coin_warp.export import export_result
    from coin_warp.export.report import write_report
    from coin_warp.fit.cli import fit_and_write
    from coin_warp.fit.config import FitConfig

    folder = os.path.join(args.out, "fit")
    spec = SequenceSpec(seed=args.seed + 1, motion="walk", camera="tracking", num_frames=48, num_points=3000,
                        image_size=DEFAULT_VIDEO_SIZE)  # fmt: skip
    paths = write_sequence(os.path.join(folder, "video"), spec, body=body, video=True, picture=False)
    obs, truth = Observations.load(paths["observations"]), GroundTruth.load(paths["ground_truth"])
    config = FitConfig(device=device, checkpoint_every=0).with_steps(args.fit_steps)
    run = os.path.join(folder, "run")
    result, metrics = fit_and_write(obs, run, config, prior=prior, body=body, truth=truth, progress=False,
                                    observations_path=paths["observations"])  # fmt: skip
    export_result(os.path.join(run, "result.npz"), os.path.join(run, "export"), observations_path=paths["observations"],
                  gltf=True, overlay=True)  # fmt: skip
    before, after = metrics["init"]["w_mpjpe_mm"], metrics["result"]["w_mpjpe_mm"]
    print(f"   W-MPJPE {before:.0f} -> {after:.0f} mm in {config.total_steps} steps (the paper runs 1500)", flush=True)
    return write_report(run)


def coin_sds_smoothing(prior, seed: int, picture: str, steps: int = 30) -> dict:
    """Adam on a noisy copy of a procedural walk with COIN-SDS as the only loss.

    Everything observed, full confidence; the joints' acceleration before and after, and a plot.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from coin_warp.data.synth.motions import generate_motion
    from coin_warp.motion.kinematics import joint_positions
    from coin_warp.motion.layout import FEATURE_DIM
    from coin_warp.motion.representation import MotionParams
    from coin_warp.prior.sds import CoinSDS

    names = ("global_orient", "body_pose", "transl", "contacts")
    clip = generate_motion("walk", prior.window, np.random.default_rng(seed))
    device = prior.device
    clean = {k: torch.tensor(np.asarray(getattr(clip, k), dtype=np.float32), device=device)[None] for k in names}
    g = torch.Generator().manual_seed(seed)
    jitter = {"global_orient": 0.03, "body_pose": 0.05, "transl": 0.02, "contacts": 0.0}  # rad, rad, m: HybrIK-like
    variables = {
        k: (v + jitter[k] * torch.randn(v.shape, generator=g).to(device)).requires_grad_() for k, v in clean.items()
    }
    noisy = {k: v.detach().clone() for k, v in variables.items()}
    ones = torch.ones(1, 1, FEATURE_DIM, device=device)
    sds, draws = CoinSDS(prior), torch.Generator().manual_seed(seed + 1)
    optimiser = torch.optim.Adam(variables.values(), lr=0.02)
    for _ in range(steps):
        optimiser.zero_grad()
        sds.world_motion(MotionParams(**variables), ones, ones, generator=draws).loss.backward()
        optimiser.step()

    def joints(values):
        with torch.no_grad():
            return joint_positions(MotionParams(**values))[0].cpu().numpy()  # (T, 24, 3)

    def acceleration(j):
        return float(np.linalg.norm(j[2:] - 2 * j[1:-1] + j[:-2], axis=-1).mean())

    curves = {"clean": joints(clean), "noisy (input)": joints(noisy), "after COIN-SDS": joints(variables)}
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for (label, j), style in zip(curves.items(), ("k-", "r-", "b-"), strict=False):
        axes[0].plot(j[:, 7, 1], style, lw=1.2, label=label)  # left ankle height
        axes[1].plot(j[:, 20, 0], style, lw=1.2, label=label)  # left wrist, sideways
    axes[0].set(title="left ankle height [m]", xlabel="frame")
    axes[1].set(title="left wrist x [m]", xlabel="frame")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"COIN-SDS alone, {steps} Adam steps on a jittered walk (prior: '{prior.info.get('preset', '?')}' preset)"
    )
    fig.tight_layout()
    fig.savefig(picture, dpi=110)
    plt.close(fig)
    values = {k: acceleration(j) for k, j in curves.items()}
    # Alone (no data term anchors it) COIN-SDS also moves the root toward what the prior makes
    # of it; the prior's root follows its control least well (docs/prior.md), so say how far.
    root_shift = float(np.linalg.norm(curves["after COIN-SDS"][:, 0] - curves["clean"][:, 0], axis=-1).mean())
    return {
        "clean": values["clean"], "noisy": values["noisy (input)"], "after": values["after COIN-SDS"], "steps": steps,
        "root_shift": root_shift,
    }  # fmt: skip


def hsr_scale_sweep(body, obs, true_scale: float, device: str, picture: str) -> dict:
    """L_HSR over SLAM scales s (camera-space joints from the observations' SMPL init), plotted.

    With the scene too small (s below the truth), points SLAM could not see move in front of
    the person and are penalised; at and above the true scale they lie behind and L_HSR is 0.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from coin_warp.kernels.scene import hsr_loss

    as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32), device=device)  # noqa: E731
    T = obs.num_frames
    with torch.no_grad():
        joints_cam = body.joints(
            as_t(obs.smpl_betas),
            as_t(obs.smpl_global_orient),
            as_t(obs.smpl_body_pose).reshape(T, 69),
            as_t(obs.smpl_transl),
        )
    cam = as_t(obs.slam_cam_to_world)
    points, seen, K = (
        as_t(obs.scene_points),
        torch.as_tensor(obs.visibility_dense(), device=device),
        as_t(obs.intrinsics),
    )
    ratios = np.geomspace(0.25, 4.0, 41)
    losses, grads = [], []
    for ratio in ratios:
        scale = torch.tensor(float(ratio * true_scale), device=device, requires_grad=True)
        loss = hsr_loss(
            points, cam[:, :3, :3], cam[:, :3, 3], scale, joints_cam, K, seen, image_size=tuple(obs.image_size)
        )
        loss.backward()
        losses.append(float(loss.detach()))
        grads.append(float(scale.grad))
    losses, grads = np.array(losses), np.array(grads)
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    ax.plot(ratios, losses, "o-", ms=3, label="L_HSR")
    ax.axvline(1.0, color="k", ls="--", lw=1, label="true SLAM scale")
    ax.set_xscale("log")
    ax.set_xticks([0.25, 0.5, 1.0, 2.0, 4.0], ["1/4", "1/2", "1", "2", "4"])
    ax.minorticks_off()
    ax.set_xlabel("scale s / true scale")
    ax.set_ylabel("L_HSR [m per point]")
    ax.set_title("Hidden scene points must lie behind the person")
    ax.legend()
    fig.tight_layout()
    fig.savefig(picture)
    plt.close(fig)
    return {"ratio": ratios, "loss": losses, "grad": grads}
