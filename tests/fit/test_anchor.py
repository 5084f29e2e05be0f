"""The denoised init's root anchored to the lifted one (coin_warp.fit.anchor)."""

import math

import torch

from coin_warp.fit.anchor import anchored_translation, gaussian_smooth
from coin_warp.geometry.rotations import axis_angle_to_matrix


def test_smoothing_keeps_a_constant_and_a_line_to_the_ends():
    T = 80
    weights = torch.ones(T, dtype=torch.float64)
    constant = torch.full((T, 2), 3.0, dtype=torch.float64)
    torch.testing.assert_close(gaussian_smooth(constant, weights, 5.0), constant)
    line = torch.arange(T, dtype=torch.float64)[:, None] * 0.1
    smoothed = gaussian_smooth(line, weights, 5.0)
    # a symmetric kernel keeps a line in the middle (six sigmas from the ends); at the ends it is one-sided
    torch.testing.assert_close(smoothed[30:50], line[30:50], atol=1e-6, rtol=0)
    assert smoothed[0, 0] > line[0, 0] and smoothed[-1, 0] < line[-1, 0]


def test_smoothing_ignores_weightless_frames_and_averages_noise():
    T = 60
    generator = torch.Generator().manual_seed(0)
    noise = torch.randn(T, 1, generator=generator, dtype=torch.float64)
    values = 1.0 + noise
    weights = torch.ones(T, dtype=torch.float64)
    weights[20:30] = 0.0
    values[20:30] = 1e6  # invalid frames' values must not leak into their neighbours
    smoothed = gaussian_smooth(values, weights, 6.0)
    assert (smoothed - 1.0).abs().max() < 1.0
    assert (smoothed[35:] - 1.0).std() < 0.5 * noise[35:].std()
    torch.testing.assert_close(gaussian_smooth(values, weights, 0.0), values)


def test_smoothing_in_row_chunks_equals_the_whole_kernel(monkeypatch):
    from coin_warp.fit import anchor

    T = 70
    generator = torch.Generator().manual_seed(2)
    values = torch.randn(T, 3, generator=generator, dtype=torch.float64)
    weights = (torch.rand(T, generator=generator) > 0.2).to(torch.float64)
    t = torch.arange(T, dtype=torch.float64)
    kernel = torch.exp(-0.5 * ((t[:, None] - t[None, :]) / 4.0) ** 2) * weights[None, :]
    whole = kernel @ values / kernel.sum(1, keepdim=True)
    monkeypatch.setattr(anchor, "ROW_CHUNK", 16)  # five chunks, the last one short
    torch.testing.assert_close(gaussian_smooth(values, weights, 4.0), whole, atol=1e-12, rtol=0)


def test_a_constant_offset_is_removed_under_turning_and_still_cameras():
    T = 50
    generator = torch.Generator().manual_seed(1)
    # an orbiting camera: 2 degrees of yaw a frame, tilted down 10 degrees
    yaw = torch.stack([torch.zeros(T), torch.arange(T) * math.radians(2.0), torch.zeros(T)], 1).double()
    tilt = axis_angle_to_matrix(torch.tensor([math.radians(10.0), 0.0, 0.0], dtype=torch.float64))
    R_w2c = tilt @ axis_angle_to_matrix(yaw)
    lifted = torch.randn(T, 3, generator=generator, dtype=torch.float64)
    denoised = lifted - torch.tensor([0.3, -0.2, 0.7], dtype=torch.float64)
    valid = torch.ones(T, dtype=torch.bool)
    out = anchored_translation(denoised, lifted, R_w2c, valid, 30.0, 0.2, 1.0)
    # constant in the world, the difference turns in the cameras; smoothed in the world, it passes whole
    torch.testing.assert_close(out, lifted)
    fixed = torch.eye(3, dtype=torch.float64).expand(T, 3, 3)
    torch.testing.assert_close(anchored_translation(denoised, lifted, fixed, valid, 30.0, 0.2, 1.0), lifted)


def test_depth_is_smoothed_longer_than_the_lateral_position():
    T = 90
    # a camera looking along world +x: its z axis is the world's x
    R_w2c = axis_angle_to_matrix(torch.tensor([0.0, -math.pi / 2, 0.0], dtype=torch.float64)).expand(T, 3, 3)
    wiggle = torch.sin(torch.arange(T, dtype=torch.float64) * 2 * math.pi / 10)  # a 10-frame period
    lifted = torch.zeros(T, 3, dtype=torch.float64)
    depth_axis = R_w2c[0].T @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    side_axis = R_w2c[0].T @ torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    lifted = wiggle[:, None] * (depth_axis + side_axis)
    denoised = torch.zeros(T, 3, dtype=torch.float64)
    out = anchored_translation(denoised, lifted, R_w2c, torch.ones(T, dtype=torch.bool), 30.0, 0.02, 1.0)
    in_camera = out @ R_w2c[0].T
    middle = slice(30, 60)
    # the lateral wiggle passes (sigma 0.6 frames), the depth wiggle is averaged out (sigma 30)
    assert (in_camera[middle, 0] - wiggle[middle]).abs().max() < 0.1
    assert in_camera[middle, 2].abs().max() < 0.05
