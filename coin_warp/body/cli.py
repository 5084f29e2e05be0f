"""``coin-warp body export|show|info``: the body model as files, pictures and numbers."""

from __future__ import annotations

import argparse
from pathlib import Path

from coin_warp.body.loader import GENDERS, load_body_data, load_body_model
from coin_warp.validate import InputError

BUILTIN_SOURCE = "the built-in stand-in body (coin_warp.body.builtin: our own SMPL-format model, not SMPL)"


def _add_model_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--model",
        metavar="PATH",
        default=None,
        help="an SMPL .pkl/.npz file or a folder holding SMPL_<GENDER>.pkl (default: the built-in body)",
    )
    parser.add_argument("--gender", choices=GENDERS, default="neutral", help="picks the file inside a --model folder")


def _source(args: argparse.Namespace) -> str:
    if args.model is None:
        return BUILTIN_SOURCE
    from coin_warp.body.files import resolve_body_path

    return str(resolve_body_path(args.model, gender=args.gender).resolve())


def _run_export(args: argparse.Namespace) -> int:
    from coin_warp.body.files import write_body_file

    out = Path(args.path)
    if out.exists() and not args.force:
        raise InputError(f"{out}: exists; pass --force to replace it")
    data = load_body_data(args.model, gender=args.gender)
    written = write_body_file(data, out)
    print(f"wrote {written} ({data.num_vertices} vertices, {data.num_betas} shape directions) from {_source(args)}")
    return 0


def _run_show(args: argparse.Namespace) -> int:
    if args.poses < 0:
        raise InputError(f"--poses: expected a count >= 0, got {args.poses}")
    # Imported here: rendering pulls in matplotlib, which the other commands do not need.
    from coin_warp.body.render import render_body_sheet

    model = load_body_model(args.model, gender=args.gender)
    render_body_sheet(model, args.out, num_random_poses=args.poses, seed=args.seed)
    print(f"wrote {args.out}")
    return 0


def _run_info(args: argparse.Namespace) -> int:
    data = load_body_data(args.model, gender=args.gender)
    # SMPL's rest pose stands upright along +y, so the template's y extent is the standing height.
    height = float(data.v_template[:, 1].max() - data.v_template[:, 1].min())
    lines = [
        f"body:              {data.name}",
        f"source:            {_source(args)}",
        f"vertices:          {data.num_vertices}",
        f"faces:             {data.faces.shape[0]}",
        f"joints:            {data.parents.shape[0]}",
        f"shape directions:  {data.num_betas}",
        f"height:            {height:.3f} m (rest pose, betas = 0)",
    ]
    print("\n".join(lines))
    return 0


def register(sub) -> None:
    """Add ``body export|show|info`` to the ``coin-warp`` subcommands ``sub``."""
    parser = sub.add_parser("body", help="SMPL-format body models: export a file, render a sheet, print facts")
    which = parser.add_subparsers(dest="body_command", metavar="ACTION")
    which.required = True

    export = which.add_parser("export", help="write the body (built-in by default) as an SMPL-format .pkl or .npz")
    export.add_argument("path", help="output file, PATH.pkl (loads in smplx.SMPL) or PATH.npz")
    _add_model_arguments(export)
    export.add_argument("--force", action="store_true", help="replace an existing output file")
    export.set_defaults(run=_run_export)

    show = which.add_parser("show", help="render the body at rest and in random poses to a PNG sheet")
    show.add_argument("--out", required=True, metavar="FILE.png", help="image to write")
    _add_model_arguments(show)
    show.add_argument("--poses", type=int, default=4, help="number of random poses beside the rest pose")
    show.add_argument("--seed", type=int, default=0, help="seed of the random poses")
    show.set_defaults(run=_run_show)

    info = which.add_parser("info", help="print vertex/face/joint counts, height and where the body came from")
    _add_model_arguments(info)
    info.set_defaults(run=_run_info)
