"""Fixtures of the fitting tests: a tiny prior trained here (seconds), the shipped prior, one torch thread."""
from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _single_thread(one_torch_thread):
    # The shipped prior's forward pass is ~30x slower on two oversubscribed threads than on one.
    yield


@pytest.fixture(scope="session")
def tiny_prior_dir(tmp_path_factory):
    """A prior of the "tiny" preset (32-frame windows, 100 diffusion steps, control branch),
    trained on a small procedural corpus; its folder, for ``load_prior(dir, device=...)``."""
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
