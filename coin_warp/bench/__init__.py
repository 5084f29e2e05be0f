"""Benchmarks: Warp kernels against their plain-torch references, run in the same process."""
