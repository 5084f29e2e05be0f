"""Package layout that pyproject.toml cannot express on its own.

The Warp kernels live in the top-level ``kernels/`` folder but are installed as
``coin_warp.kernels``: a top-level import name ``kernels`` would collide with an
existing PyPI package.
"""

from setuptools import find_packages, setup

library = find_packages(include=["coin_warp", "coin_warp.*"])
kernels = ["coin_warp.kernels"] + ["coin_warp.kernels." + p for p in find_packages("kernels")]

setup(packages=library + kernels, package_dir={"coin_warp.kernels": "kernels"})
