"""coin-warp: global human and camera motion from a video's observations (COIN, ECCV 2024).

Hot paths are NVIDIA Warp kernels (``coin_warp.kernels``) bridged to PyTorch autograd.
"""
import os as _os

__version__ = "0.1.0"

# Installed, the kernels sit in coin_warp/kernels.  In a source checkout they sit in the
# top-level kernels/ folder beside this package (see setup.py); `python -m pytest` from the
# repository root imports this source package first, so let it find them there too.
_source_root = _os.path.dirname(_os.path.dirname(_os.path.abspath(__file__)))
if not _os.path.isdir(_os.path.join(_os.path.dirname(__file__), "kernels")) and _os.path.isfile(
    _os.path.join(_source_root, "kernels", "__init__.py")
):
    __path__.append(_source_root)  # noqa: F821  (package __path__)

from coin_warp.body import BodyModel, BodyOutput, load_body_model  # noqa: E402

__all__ = ["BodyModel", "BodyOutput", "load_body_model", "__version__"]
