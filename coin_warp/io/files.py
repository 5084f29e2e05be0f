"""Path checks that say what is wrong with a path a user gave as an input file."""

from __future__ import annotations

import os

from coin_warp.validate import InputError


def check_file(path, what: str) -> None:
    """Raise FileNotFoundError when ``path`` does not exist, IsADirectoryError for a folder.

    Anything else that is not a regular file is an InputError. (The CLI gives the first two
    exit status 3, a file problem: docs/errors.md.)

    Args:
        what: what the file should hold ("trajectory", "keypoints"), for the message.
    """
    if os.path.isdir(path):
        raise IsADirectoryError(f"{what} file: {path} is a directory, expected a file")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{what} file not found: {path}")
    if not os.path.isfile(path):
        raise InputError(f"{what} file: {path} is not a regular file")
