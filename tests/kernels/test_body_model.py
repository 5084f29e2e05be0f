"""BodyModel's Warp path against its torch reference and finite differences.

(Agreement with smplx on the same model file, Warp and torch paths: tests/body/test_files.py.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from coin_warp.body import BodyModel, BodyModelData
from coin_warp.body.skeleton import PARENTS
from coin_warp.validate import InputError

V = 6890  # smplx's SMPL picks extra joints by SMPL vertex ids, so keep SMPL's vertex count


def random_smpl_data(seed: int = 0, num_vertices: int = V) -> BodyModelData:
    """A random but valid SMPL-shaped model: what matters here is the math, not the shape."""
    rng = np.random.default_rng(seed)
    joints = rng.normal(size=(24, 3)) * 0.3
    owner = rng.integers(0, 24, num_vertices)
    v_template = joints[owner] + rng.normal(size=(num_vertices, 3)) * 0.05
    weights = np.zeros((num_vertices, 24))
    weights[np.arange(num_vertices), owner] = 1.0
    second = rng.integers(0, 24, num_vertices)
    weights[np.arange(num_vertices), second] += rng.uniform(0, 1, num_vertices)
    weights /= weights.sum(1, keepdims=True)
    regressor = rng.uniform(0, 1, (24, num_vertices)) * (rng.uniform(size=(24, num_vertices)) < 0.01)
    regressor[np.arange(24), rng.integers(0, num_vertices, 24)] += 1.0  # no empty row
    regressor /= regressor.sum(1, keepdims=True)
    return BodyModelData(
        v_template=v_template,
        faces=rng.integers(0, num_vertices, (2 * num_vertices - 4, 3)),
        shapedirs=rng.normal(size=(num_vertices, 3, 10)) * 0.01,
        posedirs=rng.normal(size=(num_vertices, 3, 207)) * 0.001,
        J_regressor=regressor,
        weights=weights,
        parents=PARENTS.copy(),
        name="random",
    )


def random_inputs(n: int, dtype, device, seed: int = 0, near_pi: bool = True):
    g = torch.Generator().manual_seed(seed)
    pose = torch.randn(n, 24, 3, generator=g, dtype=torch.float64)
    angle = torch.rand(n, 24, 1, generator=g, dtype=torch.float64) * math.pi
    if near_pi:  # rotations up to and near pi, where axis-angle is hardest
        angle[:, ::3] = math.pi - 1e-4
    pose = torch.nn.functional.normalize(pose, dim=-1) * angle
    betas = torch.randn(n, 10, generator=g, dtype=torch.float64)
    transl = torch.randn(n, 3, generator=g, dtype=torch.float64)
    cast = lambda t: t.to(dtype=dtype, device=device)  # noqa: E731
    return dict(
        betas=cast(betas),
        global_orient=cast(pose[:, 0]),
        body_pose=cast(pose[:, 1:].reshape(n, 69)),
        transl=cast(transl),
    )


@pytest.fixture(scope="module")
def data() -> BodyModelData:
    return random_smpl_data()


def _leaf_inputs(inputs):
    return {k: v.clone().requires_grad_(True) for k, v in inputs.items()}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_warp_backend_matches_torch_backend(data, device, dtype):
    model = BodyModel(data, dtype=dtype, device=device)
    inputs = random_inputs(4, dtype, device)
    a, b = _leaf_inputs(inputs), _leaf_inputs(inputs)
    out_w = model(**a, backend="warp")
    out_t = model(**b, backend="torch")
    tol = dict(atol=1e-5, rtol=1e-4) if dtype == torch.float32 else dict(atol=1e-11, rtol=1e-9)
    torch.testing.assert_close(out_w.vertices, out_t.vertices, **tol)
    torch.testing.assert_close(out_w.joints, out_t.joints, **tol)
    g = torch.Generator().manual_seed(7)
    up_v = torch.randn(out_w.vertices.shape, generator=g, dtype=torch.float64).to(dtype=dtype, device=device)
    up_j = torch.randn(out_w.joints.shape, generator=g, dtype=torch.float64).to(dtype=dtype, device=device)
    ((out_w.vertices * up_v).sum() + (out_w.joints * up_j).sum()).backward()
    ((out_t.vertices * up_v).sum() + (out_t.joints * up_j).sum()).backward()
    grad_tol = dict(atol=2e-3, rtol=1e-3) if dtype == torch.float32 else dict(atol=1e-9, rtol=1e-8)
    for name in inputs:
        torch.testing.assert_close(a[name].grad, b[name].grad, **grad_tol, msg=lambda m, n=name: f"{n}: {m}")


def test_joints_only_and_subset_paths_agree_with_full_mesh(data, device):
    model = BodyModel(data, dtype=torch.float64, device=device)
    inputs = random_inputs(3, torch.float64, device, seed=2)
    full = model(**inputs)
    joints = model.joints(**inputs)
    torch.testing.assert_close(joints, full.joints, atol=1e-12, rtol=0)
    ids = torch.tensor([0, 17, 331, 4000, V - 1], device=device)
    for backend in ("warp", "torch"):
        for given in (ids, model.vertex_subset(ids)):  # raw indices, or prepared once for a loop
            subset = model(**inputs, vertex_ids=given, backend=backend)
            torch.testing.assert_close(subset.vertices, full.vertices[:, ids], atol=1e-12, rtol=0)


def test_vertex_subset_belongs_to_its_model(data):
    model, other = BodyModel(data), BodyModel(data)
    inputs = dict(betas=torch.zeros(1, 10), global_orient=torch.zeros(1, 3), body_pose=torch.zeros(1, 69))
    with pytest.raises(InputError, match="another body model"):
        model(**inputs, vertex_ids=other.vertex_subset(torch.tensor([1, 2])))


def test_check_values_false_skips_only_the_finiteness_check(data):
    model = BodyModel(data)
    inputs = dict(
        betas=torch.zeros(1, 10), global_orient=torch.full((1, 3), float("nan")), body_pose=torch.zeros(1, 69)
    )
    assert torch.isnan(model.joints(**inputs, check_values=False)).any()  # no sync, no check: the caller's promise
    with pytest.raises(InputError, match="body_pose: expected shape"):
        model.joints(**dict(inputs, body_pose=torch.zeros(1, 68)), check_values=False)


def test_full_forward_gradcheck(device):
    # A small random body keeps the float64 finite differences quick; the math is the same.
    model = BodyModel(random_smpl_data(seed=3, num_vertices=80), dtype=torch.float64, device=device)
    inputs = _leaf_inputs(random_inputs(2, torch.float64, device, seed=4))
    g = torch.Generator().manual_seed(0)
    up_v = torch.randn(2, 80, 3, generator=g, dtype=torch.float64).to(device)
    up_j = torch.randn(2, 24, 3, generator=g, dtype=torch.float64).to(device)

    def scalar(betas, global_orient, body_pose, transl):
        out = model(betas, global_orient, body_pose, transl)
        return (out.vertices * up_v).sum() + (out.joints * up_j).sum()

    args = (inputs["betas"], inputs["global_orient"], inputs["body_pose"], inputs["transl"])
    assert torch.autograd.gradcheck(scalar, args, eps=1e-6, atol=1e-6)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("body_pose", torch.zeros(2, 70), "body_pose: expected shape (2, 69)"),
        ("global_orient", torch.zeros(2, 3, 1), "global_orient: expected shape (N, 3)"),
        ("betas", torch.zeros(3, 10), "betas: expected shape (2, 10) or (1, 10)"),
        ("transl", torch.full((2, 3), float("nan")), "transl: expected finite values"),
        ("betas", np.zeros((2, 10)), "betas: expected a torch.Tensor"),
        ("body_pose", torch.zeros(2, 69, dtype=torch.float64), "body_pose: expected torch.float32"),
    ],
)
def test_bad_inputs_name_the_argument(data, field, value, message):
    model = BodyModel(data)
    inputs = dict(
        betas=torch.zeros(2, 10),
        global_orient=torch.zeros(2, 3),
        body_pose=torch.zeros(2, 69),
        transl=torch.zeros(2, 3),
    )
    inputs[field] = value
    with pytest.raises(InputError, match=__import__("re").escape(message)):
        model(**inputs)


def test_bad_vertex_ids_and_backend(data):
    model = BodyModel(data)
    inputs = dict(betas=torch.zeros(1, 10), global_orient=torch.zeros(1, 3), body_pose=torch.zeros(1, 69))
    with pytest.raises(InputError, match="vertex_ids: expected indices in"):
        model(**inputs, vertex_ids=torch.tensor([0, V]))
    with pytest.raises(InputError, match="backend: expected"):
        model(**inputs, backend="jax")
