"""Importing ``coin_warp.kernels`` from a source checkout, where it is the top-level ``kernels/``.

setup.py installs the top-level ``kernels/`` folder as ``coin_warp.kernels`` (a top-level
import name ``kernels`` would collide with an existing PyPI package).  A source checkout has
no ``coin_warp/kernels`` folder, so ``python -m pytest`` from the repository root, which
imports this source package, needs that one name mapped onto the folder.  The finder below
answers for exactly ``coin_warp.kernels``; its submodules then resolve through the package's
``__path__`` as usual, and nothing else of the repository root (``setup.py``, ``scripts/``)
becomes importable under ``coin_warp``.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys

PACKAGE = "coin_warp.kernels"


class SourceKernelsFinder(importlib.abc.MetaPathFinder):
    """A meta-path finder that maps ``coin_warp.kernels`` to a source checkout's ``kernels/``.

    Args:
        folder: The checkout's ``kernels/`` folder (it holds ``__init__.py``).
    """

    def __init__(self, folder: str) -> None:
        self.folder = folder

    def find_spec(self, fullname, path=None, target=None) -> importlib.machinery.ModuleSpec | None:
        """The spec of the kernels package for ``coin_warp.kernels``; None for any other name."""
        if fullname != PACKAGE:
            return None
        init = os.path.join(self.folder, "__init__.py")
        return importlib.util.spec_from_file_location(fullname, init, submodule_search_locations=[self.folder])


def source_kernels_folder(package: str | None = None) -> str | None:
    """The top-level ``kernels/`` folder when this package runs from a source checkout, else None.

    A source checkout is recognised by what it has: no ``kernels`` folder inside the package
    folder, and a ``kernels/__init__.py`` next to it.

    Args:
        package: The ``coin_warp`` package folder (default: the one this module is in).
    """
    package = package or os.path.dirname(os.path.abspath(__file__))
    if os.path.isdir(os.path.join(package, "kernels")):
        return None  # installed (a wheel, or an editable install's mapping): nothing to do
    folder = os.path.join(os.path.dirname(package), "kernels")
    return folder if os.path.isfile(os.path.join(folder, "__init__.py")) else None


def install_source_kernels_finder() -> None:
    """Put a SourceKernelsFinder first on ``sys.meta_path`` in a source checkout (once).

    First, not last: an editable install of another checkout registers a finder of its own for
    ``coin_warp.kernels``, which must not win over the checkout this package was imported from.
    """
    folder = source_kernels_folder()
    if folder is None or any(isinstance(f, SourceKernelsFinder) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, SourceKernelsFinder(folder))
