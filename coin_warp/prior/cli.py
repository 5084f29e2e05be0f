"""``coin-warp train-prior`` and ``coin-warp prior sample``."""

from __future__ import annotations

import logging

from coin_warp.validate import InputError

log = logging.getLogger(__name__)


def register(sub) -> None:
    """Add the ``train-prior`` and ``prior`` commands to the CLI's subparsers."""
    train = sub.add_parser("train-prior", help="train the motion diffusion prior and its control branch")
    train.add_argument("--preset", default="gpu", help="tiny (tests), cpu (a few minutes) or gpu (the shipped prior)")
    train.add_argument("--out", required=True, help="folder for the weights, config, log and loss curves")
    train.add_argument("--resume", action="store_true", help="continue the run saved in --out")
    train.add_argument("--device", help="cpu or cuda (default: cuda when present)")
    train.add_argument("--amass", help="train on an AMASS folder instead of the procedural corpus")
    train.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a training setting, e.g. --set backbone_steps=2000 "
        "or --set augmentation.noise_transl=0.05 (repeatable)",
    )
    train.add_argument(
        "--config",
        metavar="FILE",
        help="a YAML/JSON training config (e.g. a run's train_config.json), on top of --preset",
    )
    train.add_argument("--threads", type=int, help="torch CPU threads")
    train.set_defaults(run=_train)

    prior = sub.add_parser("prior", help="use the motion prior")
    which = prior.add_subparsers(dest="prior_command", metavar="ACTION")
    which.required = True
    smp = which.add_parser("sample", help="sample motions and write npz, an image strip and a video")
    smp.add_argument("--out", required=True, help="folder to write samples.npz, samples.png, samples.mp4")
    smp.add_argument("--weights", help="a trained prior's folder (default: the shipped prior)")
    smp.add_argument("--num", type=int, default=4, help="number of motions")
    smp.add_argument("--frames", type=int, help="frames per motion (default: the prior's window, 128)")
    smp.add_argument(
        "--method",
        default="ddpm",
        choices=("ddpm", "ddim"),
        help="ddpm (default): every diffusion step, motions at the data's pace; "
        "ddim: --steps deterministic steps, ~20x faster but slow, averaged-looking motions",
    )
    smp.add_argument("--steps", type=int, default=50, help="DDIM steps (ddpm uses every step)")
    smp.add_argument("--seed", type=int, default=0)
    smp.add_argument("--device", default="cpu")
    smp.add_argument("--no-video", action="store_true", help="skip the mp4")
    smp.set_defaults(run=_sample)


def train_config(preset_name: str, config_file=None, overrides=()):
    """The TrainConfig of a preset, then a YAML/JSON file's settings, then ``--set`` overrides.

    The same loader as the fitter's (``coin_warp.config``): ``--set augmentation.noise_transl=0.05``
    reaches nested settings, and an unknown key or a value of the wrong type names the key.
    """
    from coin_warp.config import load_config
    from coin_warp.prior.train_config import TrainConfig, preset

    config = load_config(TrainConfig, config_file, overrides, base=preset(preset_name), name="train config")
    config.preset = preset_name
    return config


def _train(args) -> int:
    import torch

    from coin_warp.prior.train import amass_corpus, train_prior
    from coin_warp.warp_runtime import resolve_device

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    config = train_config(args.preset, args.config, args.set)
    clips = amass_corpus(args.amass) if args.amass else None
    train_prior(config, args.out, clips=clips, resume=args.resume, device=resolve_device(args.device))
    return 0


def _sample(args) -> int:
    from coin_warp.prior.model import load_default_prior, load_prior
    from coin_warp.prior.samples import write_prior_samples
    from coin_warp.warp_runtime import resolve_device

    if args.num < 1:
        raise InputError(f"--num: expected at least 1, got {args.num}")
    args.device = resolve_device(args.device)
    prior = load_prior(args.weights, device=args.device) if args.weights else load_default_prior(device=args.device)
    write_prior_samples(
        prior,
        args.out,
        num=args.num,
        frames=args.frames,
        steps=args.steps,
        method=args.method,
        seed=args.seed,
        device=args.device,
        with_video=not args.no_video,
    )
    print(f"wrote {args.num} motions of {args.frames or prior.window} frames to {args.out}")
    return 0
