"""The denoiser's counted arithmetic against torch's FLOP counter on the same forward pass."""

import pytest
import torch
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

from coin_warp.prior.control import ControlBranch, ControlledDenoiser
from coin_warp.prior.denoiser import DenoiserConfig, MotionDenoiser
from coin_warp.prior.flops import denoiser_flops
from coin_warp.validate import InputError


def counted_flops(denoiser, batch: int, frames: int, controlled: bool) -> int:
    """torch.utils.flop_counter's count of one forward pass (math attention: its products are seen)."""
    F = denoiser.config.feature_dim
    # an input that needs its gradient keeps the encoder layers off their fused inference path
    x = torch.randn(batch, frames, F, requires_grad=True)
    control = torch.randn(batch, frames, F) if controlled else None
    mask = torch.ones(batch, frames, F) if controlled else None
    with sdpa_kernel(SDPBackend.MATH), FlopCounterMode(display=False) as counter:
        denoiser(x, 7, control, mask)
    return counter.get_total_flops()


@pytest.mark.parametrize("controlled", [False, True])
@pytest.mark.parametrize(("batch", "frames"), [(1, 8), (3, 20)])
def test_count_matches_torch_flop_counter(controlled, batch, frames):
    config = DenoiserConfig(feature_dim=13, width=32, layers=3, heads=4, ff_width=48, dropout=0.0)
    backbone = MotionDenoiser(config)
    denoiser = ControlledDenoiser(backbone, ControlBranch(backbone, copied_blocks=2)).eval()
    expected = counted_flops(denoiser, batch, frames, controlled)
    assert denoiser_flops(config, batch, frames, 2 if controlled else 0) == expected


def test_count_grows_with_the_windows_and_the_control_branch():
    config = DenoiserConfig()
    one = denoiser_flops(config, 1, 128, 4)
    assert denoiser_flops(config, 2, 128, 4) == 2 * one
    assert denoiser_flops(config, 1, 128, 0) < one
    # the shipped shape: ~2.7 GFLOP a window with its 4-block control branch
    assert 2.0e9 < one < 3.5e9


@pytest.mark.parametrize(("kwargs", "field"), [({"batch": 0}, "batch"), ({"frames": 2.5}, "frames"),
                                               ({"control_blocks": -1}, "control_blocks")])  # fmt: skip
def test_bad_sizes_name_the_field(kwargs, field):
    sizes = {"batch": 1, "frames": 8, "control_blocks": 0, **kwargs}
    with pytest.raises(InputError, match=field):
        denoiser_flops(DenoiserConfig(), sizes["batch"], sizes["frames"], sizes["control_blocks"])
