"""coin-warp: global human and camera motion from a video's observations (COIN, ECCV 2024).

Hot paths are NVIDIA Warp kernels (``coin_warp.kernels``) bridged to PyTorch autograd.
"""

from coin_warp._source_kernels import install_source_kernels_finder

__version__ = "0.1.0"

# Installed, the kernels sit in coin_warp/kernels.  In a source checkout they sit in the
# top-level kernels/ folder (see setup.py): map that one package name onto the folder.
install_source_kernels_finder()

from coin_warp.body import BodyModel, BodyOutput, load_body_model  # noqa: E402  (after the finder)

__all__ = ["BodyModel", "BodyOutput", "__version__", "load_body_model"]
