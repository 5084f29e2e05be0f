"""Fixtures of the fitting tests: one torch thread (the priors are in tests/conftest.py)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _single_thread(one_torch_thread):
    # The shipped prior's forward pass is ~30x slower on two oversubscribed threads than on one.
    yield
