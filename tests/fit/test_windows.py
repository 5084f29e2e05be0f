"""Windows of a long sequence: plan, gather, cross-fade back."""

import pytest
import torch

from coin_warp.fit.windows import batch, blend, plan_windows
from coin_warp.validate import InputError


def smooth_signal(T):
    t = torch.linspace(0, 3, T, dtype=torch.float64)
    return torch.stack([torch.sin(t), torch.cos(2 * t), t**2], -1)  # (T, 3)


@pytest.mark.parametrize("T", [1, 50, 128, 129, 240, 300, 1000])
def test_round_trip_and_coverage(T):
    plan = plan_windows(T, 128, 16)
    x = smooth_signal(T)
    windows = batch(plan, x)
    assert windows.shape == (plan.num_windows, 128, 3)
    torch.testing.assert_close(blend(plan, windows), x)
    assert plan.starts[0] == 0 and (plan.padded or plan.starts[-1] + 128 == T)
    # neighbours overlap by at least the requested 16 frames, and every frame is covered
    assert all(b - a <= 112 for a, b in zip(plan.starts, plan.starts[1:], strict=False))
    weights = torch.zeros(T, dtype=torch.float64).index_add_(
        0, plan.indices().reshape(-1), plan.weights(dtype=torch.float64).reshape(-1)
    )
    torch.testing.assert_close(weights, torch.ones(T, dtype=torch.float64))


def test_exactly_one_window_and_padding():
    plan = plan_windows(128)
    assert plan.starts == (0,) and not plan.padded
    short = plan_windows(50)
    assert short.padded and short.num_windows == 1
    idx = short.indices()
    assert idx[0, 49] == 49 and (idx[0, 50:] == 49).all()  # padded by repeating the last frame
    assert not short.slot_valid()[0, 50:].any() and (short.weights()[0, 50:] == 0).all()


def test_overlap_is_a_linear_cross_fade():
    plan = plan_windows(240, 128, 16)  # windows at 0 and 112: frames 112..127 shared
    assert plan.starts == (0, 112)
    windows = torch.stack([torch.zeros(128), torch.ones(128)])[..., None]  # window 0 says 0, window 1 says 1
    out = blend(plan, windows)[:, 0]
    assert (out[:112] == 0).all() and (out[128:] == 1).all()
    ramp = out[112:128]
    assert (ramp.diff() > 0).all() and 0 < ramp[0] < 0.1 and 0.9 < ramp[-1] < 1
    torch.testing.assert_close(ramp.diff(), torch.full((15,), float(ramp.diff()[0])))  # linear


def test_gradient_reaches_shared_frames_from_both_windows():
    plan = plan_windows(240, 128, 16)
    x = torch.zeros(240, 1, requires_grad=True)
    batch(plan, x).sum().backward()
    assert x.grad[120, 0] == 2 and x.grad[0, 0] == 1


def test_bad_arguments_name_the_field():
    with pytest.raises(InputError, match="overlap"):
        plan_windows(100, 32, 32)
    with pytest.raises(InputError, match="num_frames"):
        plan_windows(0)
    with pytest.raises(InputError, match="values"):
        batch(plan_windows(100), torch.zeros(99, 3))
