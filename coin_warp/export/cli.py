"""``coin-warp report RUN_DIR``: one self-contained HTML page of a fit or a fit-dataset run.

The page is made by coin_warp.export.report.
"""

from __future__ import annotations


def register(sub) -> None:
    """Add ``report`` to the ``coin-warp`` subcommands."""
    parser = sub.add_parser("report", help="one self-contained HTML page of a fit's folder or a fit-dataset run")
    parser.add_argument(
        "run_dir", help="a fit's --out folder (result.npz ...) or a fit-dataset --out folder (summary.json)"
    )
    parser.add_argument("--out", help="the page to write (default: RUN_DIR/report.html)")
    parser.set_defaults(run=run_report)


def run_report(args) -> int:
    """Write the page the arguments ask for and say where."""
    from coin_warp.export.report import write_report

    path = write_report(args.run_dir, args.out)
    print(f"wrote {path}")
    return 0
