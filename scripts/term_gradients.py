r"""How hard does each loss term pull? The weighted terms' gradients at the start of a stage.

A term's weight only means something against the others' gradients: a term whose gradient is
a thousandth of the rest does nothing, whatever its loss reads. This synthesises a sequence
(keep its seed away from the benchmark you report), makes the fit's init (lift, gauge,
denoised motion), and prints, for every weighted term of the chosen stage, its value and the
norms of its gradients on the body pose, root translation and root orientation, over a few
draws (COIN-SDS's t and noise differ per draw).

    python scripts/term_gradients.py --seed 543 --motion run --camera tracking --stage 1 \
        --set stages.1.terms.coin_sds=100
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=543)
    parser.add_argument("--motion", default="run")
    parser.add_argument("--camera", default="tracking")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--stage", type=int, default=1, help="stage index (0-based; 1: the first with COIN-SDS)")
    parser.add_argument("--draws", type=int, default=3)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a FitConfig override")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)

    import torch

    from coin_warp.body import load_body_model
    from coin_warp.config import load_config
    from coin_warp.data.synth.world import SequenceSpec, synthesize
    from coin_warp.fit import fitter
    from coin_warp.fit.config import FitConfig

    torch.set_num_threads(1)
    spec = SequenceSpec(seed=args.seed, motion=args.motion, camera=args.camera, num_frames=args.frames, num_points=5000)
    obs, _ = synthesize(spec, body=load_body_model())  # the simulator's body, on the CPU
    config = load_config(FitConfig, None, args.set, base=FitConfig(seed=0, checkpoint_every=0, device=args.device))
    body, prior = fitter._models(config, None, None, fps=obs.fps)  # on the fit's device, checked
    run = fitter.prepare(obs, config, body, prior)
    fitter.initialise(run)
    objective = fitter.build_objective(run)
    stage = config.stages[args.stage]
    v = run.variables
    wrt = {"body_pose": v.body_pose, "root_transl": v.root_transl, "root_orient": v.root_orient}
    print(f"{stage.name}, {args.motion} seed {args.seed} ({args.camera}, {args.frames} frames): weighted term,"
          f" value, |gradient| on {', '.join(wrt)}")  # fmt: skip
    for draw in range(args.draws):
        losses = objective(stage)
        print(f"draw {draw}")
        for name, loss in losses.items():
            grads = torch.autograd.grad(loss, list(wrt.values()), retain_graph=True, allow_unused=True)
            norms = "  ".join(f"{0.0 if g is None else float(g.norm()):10.4g}" for g in grads)
            print(f"  {name:14s} {float(loss.detach()):10.4g}  {norms}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
