"""Fixtures of the data tests: a joints-only stand-in body, so these tests need no body file."""

from __future__ import annotations

import pytest
from data_fixtures import joints_only_body_data

from coin_warp.body import BodyModel


@pytest.fixture(scope="session")
def joint_body() -> BodyModel:
    return BodyModel(joints_only_body_data())
