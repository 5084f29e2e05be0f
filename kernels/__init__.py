"""Warp kernels of coin-warp and their torch autograd bridges (installed as coin_warp.kernels).

Kernels know arrays, not configs: each module holds @wp.func/@wp.kernel definitions and one
torch bridge per group of kernels that run together.
"""
