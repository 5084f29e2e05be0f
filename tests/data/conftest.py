"""Fixtures of the data tests: a joints-only stand-in body, so these tests need no body file."""
from __future__ import annotations

import numpy as np
import pytest

from coin_warp.body import BodyModel, BodyModelData, skeleton


def joints_only_body_data() -> BodyModelData:
    """SMPL-format arrays whose 24 "vertices" sit on the built-in rest joints.

    Identity joint regressor, one-hot skinning weights, no pose correctives and shape
    directions that scale the body about the ground (beta 0: height, beta 1: width): posing
    it gives exactly the skeleton's joints, which is all the motion generator reads.
    """
    rest = skeleton.REST_JOINTS.copy()
    shapedirs = np.zeros((24, 3, skeleton.NUM_BETAS))
    shapedirs[:, :, 0] = 0.04 * rest  # +4 % size per unit of beta 0 (scaled about the ground origin)
    shapedirs[:, 0, 1] = 0.03 * rest[:, 0]  # +3 % width per unit of beta 1
    return BodyModelData(
        v_template=rest,
        faces=np.array([[0, 1, 2]], dtype=np.int64),
        shapedirs=shapedirs,
        posedirs=np.zeros((24, 3, skeleton.NUM_POSE_FEATURES)),
        J_regressor=np.eye(24),
        weights=np.eye(24),
        parents=skeleton.PARENTS.copy(),
        name="joints-only test body",
    )


@pytest.fixture(scope="session")
def joint_body() -> BodyModel:
    return BodyModel(joints_only_body_data())
