"""The Umeyama alignment every metric shares: known similarities recovered, per problem and batched."""

import numpy as np
import pytest
from eval_cases import similarity
from scipy.spatial.transform import Rotation

from coin_warp.eval.align import apply, umeyama
from coin_warp.validate import InputError


def test_umeyama_recovers_a_similarity_and_a_rigid_motion():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    rotvec, shift = np.array([0.3, -1.0, 0.5]), np.array([1.0, -2.0, 0.5])
    c, R, t = umeyama(x, similarity(x, 2.5, rotvec, shift))
    assert (
        c == pytest.approx(2.5) and np.allclose(R, Rotation.from_rotvec(rotvec).as_matrix()) and np.allclose(t, shift)
    )
    c, R, t = umeyama(x, similarity(x, 2.5, rotvec, shift), with_scale=False)
    assert c == 1.0 and np.allclose(R, Rotation.from_rotvec(rotvec).as_matrix())  # the best rotation ignores the scale
    assert np.allclose(apply(*umeyama(x, similarity(x, 1.0, rotvec, shift)), x), similarity(x, 1.0, rotvec, shift))


def test_umeyama_returns_a_rotation_for_a_mirrored_target():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(30, 3))
    _, R, _ = umeyama(x, x * [1.0, 1.0, -1.0])  # a reflection is the exact fit; a rotation is returned
    assert np.linalg.det(R) == pytest.approx(1.0) and np.allclose(R @ R.T, np.eye(3))


def test_umeyama_batches_one_problem_per_leading_index():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(4, 24, 3))
    scales, rotvecs, shifts = rng.uniform(0.5, 2, 4), rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    y = np.stack([similarity(x[i], scales[i], rotvecs[i], shifts[i]) for i in range(4)])
    c, R, t = umeyama(x, y)
    assert c.shape == (4,) and R.shape == (4, 3, 3) and t.shape == (4, 3)
    assert np.allclose(c, scales) and np.allclose(t, shifts)
    assert np.allclose(apply(c, R, t, x), y)


def test_umeyama_refuses_mismatched_points():
    with pytest.raises(InputError, match="source, target"):
        umeyama(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(InputError, match=r"\(\.\.\., N, 3\)"):
        umeyama(np.zeros((5, 2)), np.zeros((5, 2)))
