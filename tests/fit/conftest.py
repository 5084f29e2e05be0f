"""Fixtures of the fitting tests: one torch thread (the priors are in tests/conftest.py)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _single_thread(one_torch_thread):
    # The shipped prior's forward pass is ~30x slower on two oversubscribed threads than on one.
    yield


@pytest.fixture(scope="session")
def body():
    """The built-in body on the CPU, built once for the fitting tests."""
    from coin_warp.body import load_body_model

    return load_body_model()
