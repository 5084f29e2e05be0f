"""Shared fixtures: the devices kernels run on, the built-in body, and the priors.

The priors are a tiny one trained here and the shipped one.
"""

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


@pytest.fixture(scope="session")
def tiny_prior_dir(tmp_path_factory):
    """The folder of a prior of the "tiny" preset, for ``load_prior(dir, device=...)``.

    The preset has 32-frame windows, 100 diffusion steps and a control branch; it is trained on a
    small procedural corpus.
    """
    from coin_warp.prior.train import train_prior
    from coin_warp.prior.train_config import preset

    out = tmp_path_factory.mktemp("tiny_prior")
    train_prior(preset("tiny"), out, device="cpu", progress=False)
    return out


@pytest.fixture
def tiny_prior(tiny_prior_dir, device):
    from coin_warp.prior import load_prior

    return load_prior(tiny_prior_dir, device=device)


@pytest.fixture(scope="session")
def shipped_prior():
    from coin_warp.prior import load_default_prior

    return load_default_prior()


@pytest.fixture(scope="session")
def load_script():
    """``load_script("name")``: the module of scripts/name.py, imported from its file (scripts/ is no package)."""
    import importlib.util

    scripts = os.path.join(os.path.dirname(__file__), "..", "scripts")

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, os.path.join(scripts, f"{name}.py"))
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
