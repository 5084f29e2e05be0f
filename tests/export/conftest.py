"""Fixtures of the export tests: a 12-frame fit result, its observations, the built-in body."""

from __future__ import annotations

import pytest
from export_helpers import make_result, observation_fields


@pytest.fixture(autouse=True)
def _single_thread(one_torch_thread):
    yield


@pytest.fixture(scope="module")
def body():
    from coin_warp.body import load_body_model

    return load_body_model()


@pytest.fixture(scope="module")
def result_path(tmp_path_factory, body):
    path = tmp_path_factory.mktemp("fit") / "result.npz"
    make_result(body).save(path)
    return path


@pytest.fixture(scope="module")
def observations_path(tmp_path_factory):
    from coin_warp.data.observations import Observations

    path = tmp_path_factory.mktemp("obs") / "observations.npz"
    Observations(**observation_fields()).save(path)
    return path
