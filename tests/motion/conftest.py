"""The motion tests use small tensors: one torch thread each (tests/conftest.py)."""

import pytest


@pytest.fixture(autouse=True)
def _single_thread(one_torch_thread):
    yield
