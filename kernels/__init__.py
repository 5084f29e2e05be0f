"""Warp kernels and their torch autograd bridges, installed as ``coin_warp.kernels``."""
