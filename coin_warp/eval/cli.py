"""``coin-warp eval ROOT --methods coin,init,... --out DIR [--ray]``: the paper's tables (coin_warp.eval.runner)."""

from __future__ import annotations

import os


def register(sub) -> None:
    """Add the ``eval`` command to the CLI's subparsers."""
    from coin_warp.fit.cli import _add_fit_options, add_batch_option, add_ray_options
    from coin_warp.fit.methods import METHODS

    parser = sub.add_parser("eval", help="fit every sequence with every method and write the paper's tables")
    parser.add_argument("root", help="a folder with one observations.npz (+ ground_truth.npz) per sequence folder")
    parser.add_argument(
        "--out", required=True, help="folder for <method>/<sequence>/ fits, tables.md/.csv/.json, bar charts"
    )
    parser.add_argument(
        "--methods",
        default="init,no-prior,vanilla-sds,coin",
        help=f"comma-separated methods among {', '.join(sorted(METHODS))}: the rows of the paper's Tabs. 1 and 4 "
        "(coin_warp.fit.methods; guided-sampling and noise-optimization sample the motion with the prior, "
        "coin_warp.fit.baselines) (default: %(default)s)",
    )
    parser.add_argument("--no-charts", action="store_true", help="skip the bar charts")
    add_batch_option(parser)
    _add_fit_options(parser, with_method=False)
    add_ray_options(parser)
    parser.set_defaults(run=run)


def run(args) -> int:
    """Fit every sequence under ``args.root`` with every method and write the tables; returns the exit status."""
    from coin_warp.eval.runner import evaluate_methods
    from coin_warp.fit.cli import _config_and_prior, batch_request, fit_config, ray_request
    from coin_warp.fit.methods import parse_methods

    methods = parse_methods(args.methods)
    address, gpus_per_fit = ray_request(args)
    batch = batch_request(args, address)
    if address is None:
        config, prior = _config_and_prior(args)
    else:  # each Ray worker loads the prior itself
        config, prior = fit_config(args), None
    rows, files = evaluate_methods(
        args.root, args.out, methods, config, prior=prior, charts=not args.no_charts, ray=address,
        prior_path=args.prior, gpus_per_fit=gpus_per_fit, batch=batch,
    )  # fmt: skip
    failed = [r for r in rows if r.get("status") in ("failed", "failed before")]
    tables = os.path.join(args.out, "tables.md")
    if files:
        print(open(tables).read())
        print(f"wrote {tables}, the CSV/JSON tables and {sum(1 for f in files if str(f).endswith('.png'))} charts")
    else:
        print("no sequence with a ground truth was fitted: no tables written")
    if failed:
        print(f"{len(failed)} of {len(rows)} fits failed (see {os.path.join(args.out, 'runs.json')})")
    return 1 if failed else 0
