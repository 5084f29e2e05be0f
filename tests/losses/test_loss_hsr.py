"""L_HSR kernel: against the torch reference, a hand-computed case, finite differences, edge cases."""

from __future__ import annotations

import pytest
import torch
from loss_helpers import INTRINSICS, matches_reference

from coin_warp.geometry.rotations import axis_angle_to_matrix
from coin_warp.kernels import reference_losses as ref
from coin_warp.kernels.scene import default_lanes, hsr_loss, keypoint_boxes, visibility_from_pairs
from coin_warp.validate import InputError


def _scene(frames, npts, dtype, device, *, seen_fraction=0.3, seed=0):
    """SLAM cameras near the origin looking down +z at a person 2 m away, scene points around them."""
    g = torch.Generator().manual_seed(seed)
    f64 = dict(generator=g, dtype=torch.float64)
    R = axis_angle_to_matrix(0.05 * torch.randn(*frames, 3, **f64))
    c = 0.05 * torch.randn(*frames, 3, **f64)
    points = torch.randn(npts, 3, **f64) * torch.tensor([1.0, 1.0, 0.5]) + torch.tensor([0.0, 0.0, 1.6])
    joints = torch.randn(*frames, 24, 3, **f64) * torch.tensor([0.3, 0.6, 0.1]) + torch.tensor([0.0, 0.0, 2.0])
    seen = torch.rand(*frames, npts, generator=g) < seen_fraction
    out = [x.to(device=device, dtype=dtype) for x in (points, R, c, joints)]
    K = torch.tensor(INTRINSICS, dtype=dtype, device=device)
    scale = torch.tensor(1.2, dtype=dtype, device=device)
    return (*out, scale, K, seen.to(device))


def _with_grad(*xs):
    return [x.clone().requires_grad_() for x in xs]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("lanes", [None, 1, 5])
def test_matches_reference(device, dtype, lanes):
    points, R, c, J, s, K, seen = _scene((6,), 400, dtype, device)
    R, c, J, s = _with_grad(R, c, J, s)
    value, grads = matches_reference(
        lambda: hsr_loss(points, R, c, s, J, K, seen, lanes=lanes),
        lambda: ref.hsr_loss(points, R, c, s, J, K, seen),
        (s, R, c, J),
        dtype,
    )
    assert float(value) > 0 and all(float(g.abs().max()) > 0 for g in grads)


@pytest.mark.parametrize("region", ["box", "mask", "frames", "windows", "per_frame_K"])
def test_region_options_match_reference(device, region):
    dtype = torch.float64
    frames = (2, 3) if region == "windows" else (6,)
    points, R, c, J, s, K, seen = _scene(frames, 300, dtype, device, seed=1)
    R, c, J, s = _with_grad(R, c, J, s)
    kw = {}
    if region == "box":
        box = torch.tensor([[200.0, 100.0, 420.0, 380.0]], dtype=dtype, device=device).repeat(6, 1)
        box[2] = torch.tensor([1.0, 1.0, 0.0, 0.0])  # empty: no person in frame 2
        kw = dict(person_box=box)
    elif region == "mask":
        mask = torch.zeros(6, 480, 640, dtype=torch.bool, device=device)
        mask[:, 120:400, 250:390] = True
        mask[1, :, 300:] = False
        kw = dict(person_mask=mask, frame_mask=torch.tensor([1, 1, 1, 0, 1, 1], dtype=torch.bool, device=device))
    elif region == "frames":
        kw = dict(frame_mask=torch.tensor([1, 0, 1, 1, 0, 1], dtype=torch.uint8, device=device))
    elif region == "per_frame_K":
        K = K.expand(6, 3, 3).clone()
        K[:, 0, 0] += 30.0 * torch.arange(6, device=device, dtype=dtype)
    value, _ = matches_reference(
        lambda: hsr_loss(points, R, c, s, J, K, seen, **kw),
        lambda: ref.hsr_loss(points, R, c, s, J, K, seen, **kw),
        (s, R, c, J),
        dtype,
    )
    assert float(value) > 0


def test_hand_computed_case(device):
    """One camera at the SLAM origin, one joint at depth 2 m, one hidden point at SLAM depth 1."""
    dtype = torch.float64
    R = torch.eye(3, dtype=dtype, device=device).unsqueeze(0).requires_grad_()
    c = torch.zeros(1, 3, dtype=dtype, device=device, requires_grad=True)
    s = torch.tensor(1.5, dtype=dtype, device=device, requires_grad=True)
    J = torch.tensor([[[0.0, 0.0, 2.0]]], dtype=dtype, device=device, requires_grad=True)
    points = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 3.0]], dtype=dtype, device=device)
    K = torch.tensor(INTRINSICS, dtype=dtype, device=device)
    seen = torch.zeros(1, 2, dtype=torch.bool, device=device)
    box = torch.tensor([[300.0, 220.0, 340.0, 260.0]], dtype=dtype, device=device)
    loss = hsr_loss(points, R, c, s, J, K, seen, person_box=box)
    loss.backward()
    # point 1 sits at 1.5 m, in front of the joint at 2 m: (2 - 1.5) / |P|; point 2 (4.5 m) is fine
    assert float(loss.detach()) == pytest.approx(0.25)
    assert float(s.grad) == pytest.approx(-0.5)  # d/ds of -(s * 1) / 2
    assert float(J.grad[0, 0, 2]) == pytest.approx(0.5)
    assert float(c.grad[0, 2]) == pytest.approx(0.75)  # z = s (p - c)_z
    assert float(R.grad[0, 2, 2]) == pytest.approx(-0.75)
    # seen in this frame: no constraint
    assert float(hsr_loss(points, R, c, s, J, K, torch.ones_like(seen), person_box=box).detach()) == 0.0


def test_boxes_are_clipped_to_the_image(device):
    """A hidden point projecting outside the image is unseen for want of a view: no constraint."""
    dtype = torch.float64
    R = torch.eye(3, dtype=dtype, device=device).unsqueeze(0)
    c = torch.zeros(1, 3, dtype=dtype, device=device)
    J = torch.tensor([[[0.0, 0.0, 2.0]]], dtype=dtype, device=device)
    K = torch.tensor(INTRINSICS, dtype=dtype, device=device)  # a 640 x 480 image
    points = torch.tensor([[0.0, 0.0, 1.0], [0.9, 0.0, 1.0]], dtype=dtype, device=device)  # u = 320 and 770
    seen = torch.zeros(1, 2, dtype=torch.bool, device=device)
    box = torch.tensor([[0.0, 0.0, 900.0, 480.0]], dtype=dtype, device=device)
    kw = dict(person_box=box)
    assert float(hsr_loss(points, R, c, 1.0, J, K, seen, **kw)) == pytest.approx(0.5)  # (2 - 1) / |P|
    assert float(hsr_loss(points, R, c, 1.0, J, K, seen, image_size=(1000, 480), **kw)) == pytest.approx(1.0)
    assert float(ref.hsr_loss(points, R, c, 1.0, J, K, seen, **kw)) == pytest.approx(0.5)
    assert float(ref.hsr_loss(points, R, c, 1.0, J, K, seen, image_size=(1000, 480), **kw)) == pytest.approx(1.0)
    with pytest.raises(InputError, match="image_size"):
        hsr_loss(points, R, c, 1.0, J, K, seen, image_size=(0, 480))


def test_finite_differences(device):
    points, R, c, J, s, K, seen = _scene((3,), 60, torch.float64, device, seed=2)
    R, c, J, s = _with_grad(R, c, J, s)
    assert float(hsr_loss(points, R, c, s, J, K, seen).detach()) > 0
    assert torch.autograd.gradcheck(lambda s, R, c, J: hsr_loss(points, R, c, s, J, K, seen), (s, R, c, J))


def test_every_point_seen_gives_zero(device):
    points, R, c, J, s, K, seen = _scene((4,), 200, torch.float32, device)
    s, J = _with_grad(s, J)
    loss = hsr_loss(points, R, c, s, J, K, torch.ones_like(seen))
    loss.backward()
    assert float(loss.detach()) == 0.0 and float(s.grad) == 0.0 and float(J.grad.abs().max()) == 0.0


def test_points_behind_the_camera_are_ignored(device):
    points, R, c, J, s, K, seen = _scene((4,), 200, torch.float64, device)
    behind = points * torch.tensor([1.0, 1.0, -1.0], dtype=points.dtype, device=device)
    both = torch.cat([points, behind])
    seen2 = torch.cat([seen, torch.zeros_like(seen)], dim=1)
    # the mirrored points (behind the cameras) add nothing; only the normaliser |P| changes
    assert float(hsr_loss(both, R, c, s, J, K, seen2)) * 2 == pytest.approx(
        float(hsr_loss(points, R, c, s, J, K, seen))
    )
    assert float(hsr_loss(behind, R, c, s, J, K, torch.zeros_like(seen))) == 0.0


def test_frame_without_a_person(device):
    points, R, c, J, s, K, seen = _scene((4,), 200, torch.float64, device)
    full = float(hsr_loss(points, R, c, s, J, K, seen))
    per_frame = [
        float(hsr_loss(points, R[i : i + 1], c[i : i + 1], s, J[i : i + 1], K, seen[i : i + 1])) for i in range(4)
    ]
    assert sum(per_frame) == pytest.approx(full)
    absent = torch.tensor([True, False, True, True], device=device)
    assert float(hsr_loss(points, R, c, s, J, K, seen, frame_mask=absent)) == pytest.approx(full - per_frame[1])
    # all joints behind the camera: the person cannot be placed in the image, the frame adds nothing
    J_behind = J.clone()
    J_behind[1, :, 2] = -1.0
    assert float(hsr_loss(points, R, c, s, J_behind, K, seen)) == pytest.approx(full - per_frame[1])


def test_empty_point_cloud_gives_zero_with_a_graph(device):
    _, R, c, J, s, K, _ = _scene((3,), 1, torch.float32, device)
    s, J = _with_grad(s, J)
    loss = hsr_loss(torch.zeros(0, 3, device=device), R, c, s, J, K, torch.zeros(3, 0, dtype=torch.bool, device=device))
    loss.backward()
    assert float(loss.detach()) == 0.0 and float(s.grad) == 0.0


def test_helpers(device):
    seen = visibility_from_pairs(torch.tensor([0, 2, 2], device=device), torch.tensor([1, 0, 3], device=device), 3, 4)
    assert seen.dtype == torch.uint8 and seen.tolist() == [[0, 1, 0, 0], [0, 0, 0, 0], [1, 0, 0, 1]]
    with pytest.raises(InputError, match="points"):
        visibility_from_pairs(torch.tensor([0]), torch.tensor([4]), 3, 4)
    kp = torch.tensor([[[100.0, 50.0], [200.0, 250.0], [900.0, 900.0]], [[0.0, 0.0]] * 3], device=device)
    conf = torch.tensor([[0.9, 0.8, 0.1], [0.0, 0.0, 0.0]], device=device)
    boxes = keypoint_boxes(kp, conf, margin=0.1)
    assert boxes[0].tolist() == pytest.approx([90.0, 30.0, 210.0, 270.0])
    assert boxes[1, 2] < boxes[1, 0]  # no confident keypoint: empty box


def test_bad_input_is_rejected(device):
    points, R, c, J, s, K, seen = _scene((4,), 50, torch.float32, device)
    with pytest.raises(InputError, match="seen"):
        hsr_loss(points, R, c, s, J, K, seen[:, :10])
    with pytest.raises(InputError, match="seen"):
        hsr_loss(points, R, c, s, J, K, seen.float())
    with pytest.raises(InputError, match="scale"):
        hsr_loss(points, R, c, -s, J, K, seen)
    if device != "cpu":
        with pytest.raises(InputError, match="seen"):
            hsr_loss(points, R, c, s, J, K, seen.cpu())
    with pytest.raises(InputError, match="points_slam"):
        hsr_loss(points.double(), R, c, s, J, K, seen)
    with pytest.raises(InputError, match="person_box, person_mask"):
        hsr_loss(
            points,
            R,
            c,
            s,
            J,
            K,
            seen,
            person_box=torch.zeros(4, 4, device=device),
            person_mask=torch.zeros(4, 8, 8, dtype=torch.bool, device=device),
        )


def test_default_lanes():
    cuda, cpu = torch.device("cuda"), torch.device("cpu")
    assert default_lanes(cpu, 2000, 50_000) == 1
    assert default_lanes(cuda, 2000, 50_000) == 131
    assert default_lanes(cuda, 128, 50_000) == 1024
    assert default_lanes(cuda, 100_000, 50_000) == 32
    assert default_lanes(cuda, 128, 10) == 10


def test_violations_count_the_penalised_pairs(device):
    # one frame, camera at the SLAM origin looking down +z; joints 2 m away around the optical
    # axis; three points on the axis 1, 1.5 and 4 SLAM units away, all hidden
    from coin_warp.kernels.scene import hsr_violations

    dtype = torch.float64
    R = torch.eye(3, dtype=dtype, device=device)[None]
    c = torch.zeros(1, 3, dtype=dtype, device=device)
    J = torch.tensor([[[-0.3, -0.5, 2.0], [0.3, 0.5, 2.0], [0.0, 0.0, 2.0]]], dtype=dtype, device=device)
    points = torch.tensor([[0.0, 0.0, 1.0], [0.01, 0.0, 1.5], [0.0, 0.01, 4.0]], dtype=dtype, device=device)
    K = torch.tensor(INTRINSICS, dtype=dtype, device=device)
    hidden = torch.zeros(1, 3, dtype=torch.bool, device=device)
    count = lambda s, seen=hidden: hsr_violations(points, R, c, s, J, K, seen)  # noqa: E731
    # a point at depth s * d is penalised while s * d < 2 m (its nearest joint's depth)
    assert [count(s) for s in (0.4, 1.0, 1.6, 2.5)] == [3, 2, 1, 0]
    assert count(1.0, torch.ones_like(hidden)) == 0  # seen points are never penalised
    # the count is what the loss sums over: at s = 1.0 the two penalised points give 1 + 0.5 m
    assert float(hsr_loss(points, R, c, 1.0, J, K, hidden)) == pytest.approx(1.5 / 3)
    empty = points[:0]
    assert hsr_violations(empty, R, c, 1.0, J, K, hidden[:, :0]) == 0


@pytest.mark.parametrize("image_size", [(640.0, 480.0), None])
def test_clip_boxes_by_the_image_size_or_the_principal_point(image_size):
    from coin_warp.kernels.scene import clip_boxes

    box = torch.tensor([[-5.0, 10.0, 700.0, 300.0], [20.0, -1.0, 100.0, 900.0]], dtype=torch.float64)
    K = torch.tensor([[500.0, 500.0, 320.0, 240.0]] * 2, dtype=torch.float64)
    clipped = clip_boxes(box, K, image_size)
    expected = torch.tensor([[0.0, 10.0, 640.0, 300.0], [20.0, 0.0, 100.0, 480.0]], dtype=torch.float64)
    assert torch.equal(clipped, expected)
    with pytest.raises(InputError, match="image_size"):
        clip_boxes(box, K, (640.0, 0.0))
