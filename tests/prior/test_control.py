import pytest
import torch

from coin_warp.prior.control import ControlBranch, ControlledDenoiser
from coin_warp.prior.denoiser import DenoiserConfig, MotionDenoiser
from coin_warp.validate import InputError

CONFIG = DenoiserConfig(width=32, layers=6, heads=4, ff_width=64, dropout=0.0)


def model(device, seed=0) -> ControlledDenoiser:
    torch.manual_seed(seed)
    backbone = MotionDenoiser(CONFIG)
    return ControlledDenoiser(backbone, ControlBranch(backbone)).to(device).eval()


def inputs(device, B=2, T=12, seed=1):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, T, 151, generator=g).to(device)
    c = torch.randn(B, T, 151, generator=g).to(device)
    m = (torch.rand(B, T, 151, generator=g) > 0.5).float().to(device)
    return x, torch.tensor([3, 70]).to(device), c, m


def test_untrained_control_branch_leaves_the_backbone_output_unchanged(device):
    denoiser = model(device)
    x, n, c, m = inputs(device)
    assert torch.equal(denoiser(x, n, c, m), denoiser.backbone(x, n))
    assert torch.equal(denoiser(x, n), denoiser.backbone(x, n))
    # ... and the branch does act once its zero layers have moved
    with torch.no_grad():
        for layer in [denoiser.control.condition_encoder, *denoiser.control.zero_outputs]:
            layer.weight.normal_(0, 0.05)
    assert not torch.allclose(denoiser(x, n, c, m), denoiser.backbone(x, n), atol=1e-4)


def test_zero_layers_get_gradients_from_the_first_step():
    denoiser = model("cpu")
    x, n, c, m = inputs("cpu")
    denoiser(x, n, c, m).square().mean().backward()
    assert denoiser.control.zero_outputs[-1].weight.grad.abs().sum() > 0
    # the condition encoder's gradient arrives once an output layer is nonzero (ControlNet's argument)
    assert denoiser.control.condition_encoder.weight.grad is not None


def test_the_branch_is_a_copy_of_the_first_blocks_and_feeds_the_last_five():
    denoiser = model("cpu")
    control, backbone = denoiser.control, denoiser.backbone
    assert len(control.blocks) == 4 and len(control.zero_outputs) == 5
    for copy, original in zip(control.blocks, backbone.blocks[:4], strict=False):
        for (name, p), q in zip(copy.named_parameters(), original.parameters(), strict=False):
            assert torch.equal(p, q) and p.data_ptr() != q.data_ptr(), name
    # zero residuals change nothing; a residual on the last block's output reaches the head
    x, n, _, _ = inputs("cpu")
    zeros = [torch.zeros(2, 13, 32) for _ in range(5)]
    bump = [z.clone() for z in zeros]
    bump[-1][:, 1:] += 1.0
    assert torch.equal(backbone(x, n, zeros), backbone(x, n))
    assert not torch.allclose(backbone(x, n, bump), backbone(x, n))


def test_masked_control_values_are_ignored():
    denoiser = model("cpu")
    with torch.no_grad():
        for layer in [denoiser.control.condition_encoder, *denoiser.control.zero_outputs]:
            layer.weight.normal_(0, 0.05)
    x, n, c, m = inputs("cpu")
    other = c + (1 - m) * torch.randn_like(c)  # differs only where the mask hides it
    assert torch.allclose(denoiser(x, n, c, m), denoiser(x, n, other, m), atol=1e-6)


def test_bad_inputs_are_named():
    denoiser = model("cpu")
    x, n, c, m = inputs("cpu")
    with pytest.raises(InputError, match="mask"):
        denoiser(x, n, c)
    with pytest.raises(InputError, match="control"):
        denoiser(x, n, c[:, :5], m)
    with pytest.raises(InputError, match="x_t"):
        denoiser(x[..., :150], n)
    with pytest.raises(InputError, match="x_t: expected finite"):
        denoiser(torch.full_like(x, float("nan")), n)
    with pytest.raises(InputError, match="control: expected finite"):
        denoiser(x, n, torch.full_like(c, float("inf")), m)
    with pytest.raises(InputError, match="copied_blocks"):
        ControlBranch(denoiser.backbone, copied_blocks=6)
    with pytest.raises(InputError, match="control branch"):
        ControlledDenoiser(denoiser.backbone)(x, n, c, m)
