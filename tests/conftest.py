"""Shared fixtures: the devices kernels run on, and the built-in body, built once."""
from __future__ import annotations

import os

import pytest

os.environ.setdefault("WARP_CACHE_PATH", os.path.join(os.path.dirname(__file__), "..", ".warp-cache"))

from coin_warp.warp_runtime import cuda_available  # noqa: E402

DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not cuda_available(), reason="no CUDA device"))]


@pytest.fixture(params=DEVICES)
def device(request) -> str:
    """Each kernel test runs on the CPU and, where present, on CUDA (skipped cleanly otherwise)."""
    return request.param


@pytest.fixture
def one_torch_thread():
    """Small tensors run fastest on one torch thread, and the test machines have two cores."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def builtin_data():
    from coin_warp.body import load_body_data

    return load_body_data()

