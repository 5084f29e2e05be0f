"""The ``coin-warp`` command.

Each area of the library registers its own subcommands (a ``register(subparsers)``
function in its ``cli`` module); this file only lists those modules and dispatches.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from coin_warp.validate import InputError

# Modules that add subcommands, in the order `coin-warp --help` lists them.
COMMAND_MODULES = (
    "coin_warp.demo",
    "coin_warp.body.cli",
    "coin_warp.bench.cli",
    "coin_warp.bench.profile_cli",
    "coin_warp.data.cli",
    "coin_warp.prior.cli",
    "coin_warp.fit.cli",
    "coin_warp.eval.cli",
    "coin_warp.export.cli",
)


def build_parser() -> argparse.ArgumentParser:
    """The ``coin-warp`` parser with every module's subcommands."""
    parser = argparse.ArgumentParser(
        prog="coin-warp",
        description="Global human and camera motion from video observations (COIN) on Warp kernels.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


# Exit statuses of `coin-warp` (docs/errors.md): one per kind of failure, so scripts can tell them apart.
EXIT_OK = 0
EXIT_FAILED = 1  # the command ran but reports a failure (fit-dataset: some sequences failed)
EXIT_INPUT = 2  # bad input: an argument or a file's content (InputError); also argparse's status
EXIT_FILE = 3  # a file or folder missing, of the wrong kind, or not permitted
EXIT_NON_FINITE = 4  # the loss became NaN or inf (FloatingPointError)
EXIT_MEMORY = 5  # out of memory (host or GPU)
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT, as shells report it)

# How an OSError with a file name reads, by type (Python's own "[Errno 21] Is a directory: 'x'" is not).
_FILE_WORDS = {
    FileNotFoundError: "no such file or folder",
    IsADirectoryError: "is a folder, expected a file",
    NotADirectoryError: "expected a folder, found a file on the path",
    PermissionError: "permission denied",
}


def _file_error_text(err: OSError) -> str:
    if err.filename is None:  # raised by coin-warp with its own message
        return str(err)
    words = _FILE_WORDS.get(type(err), err.strerror or type(err).__name__)
    return f"{err.filename}: {words}"


def _is_out_of_memory(err: BaseException) -> bool:
    if isinstance(err, MemoryError):
        return True
    torch = sys.modules.get("torch")  # only a command that imported torch can run out of GPU memory
    return torch is not None and isinstance(err, torch.cuda.OutOfMemoryError)


def _first_line(text: str, limit: int = 300) -> str:
    line = next((part.strip() for part in str(text).splitlines() if part.strip()), "")
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _resume_hint(args) -> str | None:
    """How to continue an interrupted command, where it can be continued."""
    hint = getattr(args, "resume_hint", None)
    if hint:
        return hint
    if hasattr(args, "resume") and getattr(args, "out", None):
        return f"run the same command with --resume and the same --out ({args.out})"
    return None


def main(argv: list[str] | None = None) -> int:
    """Run one ``coin-warp`` command; each kind of failure is one line on stderr and its own exit status."""
    args = build_parser().parse_args(argv)
    prefix = f"coin-warp {args.command}"
    try:
        return int(args.run(args) or 0)
    except InputError as err:
        # Bad input is the user's to fix: say what, not where in our code.
        print(f"{prefix}: error: {err}", file=sys.stderr)
        return EXIT_INPUT
    except FloatingPointError as err:
        print(f"{prefix}: error: non-finite loss: {_first_line(err)}", file=sys.stderr)
        return EXIT_NON_FINITE
    except KeyboardInterrupt:
        hint = _resume_hint(args)
        print(f"\n{prefix}: interrupted" + (f"; to continue, {hint}" if hint else ""), file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as err:
        print(f"{prefix}: error: {_file_error_text(err)}", file=sys.stderr)
        return EXIT_FILE
    except Exception as err:  # out of memory only; anything else is a bug: re-raised
        if not _is_out_of_memory(err):
            raise
        where = "GPU" if type(err).__name__ == "OutOfMemoryError" else "host"
        detail = _first_line(err)
        advice = "; try a shorter sequence" + (" or another --device" if hasattr(args, "device") else "")
        print(f"{prefix}: error: out of {where} memory" + (f" ({detail})" if detail else "") + advice, file=sys.stderr)
        return EXIT_MEMORY


if __name__ == "__main__":
    sys.exit(main())
