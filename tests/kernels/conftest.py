"""Every kernel launch in these tests NaN-fills its outputs first.

An output element that a kernel should write but never does then fails the test's comparison
by construction (see ``FILL_OUTPUTS_WITH_NAN`` in kernels/launching.py).
"""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def nan_filled_outputs(monkeypatch):
    """Switch on ``coin_warp.kernels.launching.FILL_OUTPUTS_WITH_NAN`` for one test."""
    from coin_warp.kernels import launching

    monkeypatch.setattr(launching, "FILL_OUTPUTS_WITH_NAN", True)
