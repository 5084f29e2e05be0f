import pytest
import torch

from coin_warp.prior.schedule import NoiseSchedule
from coin_warp.validate import InputError


@pytest.mark.parametrize("kind", ["cosine", "linear"])
def test_alpha_bar_is_strictly_decreasing_in_the_unit_interval(kind):
    s = NoiseSchedule(1000, kind)
    a = s.alpha_bar
    assert a.shape == (1000,) and a.dtype == torch.float64
    assert bool((a[1:] < a[:-1]).all())
    assert 0 < float(a[-1]) < 1e-3 and 0.99 < float(a[0]) < 1
    assert torch.allclose(a, torch.cumprod(1 - s.betas, 0))


def test_ddim_with_the_true_x0_recovers_it_exactly(device):
    s = NoiseSchedule(1000)
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(3, 16, 151, generator=g, dtype=torch.float64).to(device)
    noise = torch.randn(3, 16, 151, generator=g, dtype=torch.float64).to(device)
    for start in (999, 499, 10):
        x = s.q_sample(x0, start, noise)
        pairs = s.ddim_timesteps(10, start)
        assert pairs[0][0] == start and pairs[-1][1] == -1 and len(pairs) == min(10, start + 1)
        for n, n_prev in pairs:
            x = s.ddim_step(x, x0, n, n_prev)
            if n_prev >= 0:  # every intermediate latent is on x0's forward trajectory
                assert torch.allclose(x, s.q_sample(x0, n_prev, noise), atol=1e-10)
        assert torch.allclose(x, x0, atol=1e-12)


def test_eta_one_on_consecutive_steps_is_the_ddpm_posterior():
    s = NoiseSchedule(1000, "linear")
    x0, x_t = torch.randn(2, 4, 5, dtype=torch.float64), torch.randn(2, 4, 5, dtype=torch.float64)
    n = 300
    a, a_prev, beta = s.alpha_bar[n], s.alpha_bar[n - 1], s.betas[n]
    mean = beta * a_prev.sqrt() / (1 - a) * x0 + (1 - a_prev) * (1 - beta).sqrt() / (1 - a) * x_t
    var = beta * (1 - a_prev) / (1 - a)
    zero = torch.zeros_like(x0)
    assert torch.allclose(s.ddim_step(x_t, x0, n, n - 1, eta=1.0, noise=zero), mean, atol=1e-12)
    unit = torch.ones_like(x0)
    assert torch.allclose(s.ddim_step(x_t, x0, n, n - 1, eta=1.0, noise=unit) - mean, var.sqrt() * unit, atol=1e-12)


def test_q_sample_and_eps_from_x0_are_inverse_and_batched_per_window():
    s = NoiseSchedule(100)
    x0, eps = torch.randn(4, 8, 3), torch.randn(4, 8, 3)
    n = torch.tensor([0, 10, 50, 99])
    x_t = s.q_sample(x0, n, eps)
    assert torch.allclose(s.eps_from_x0(x_t, n, x0), eps, atol=1e-4)
    assert torch.allclose(x_t[2], s.q_sample(x0[2], 50, eps[2]))


def test_continuous_time_and_bad_indices():
    s = NoiseSchedule(1000)
    assert s.index_at(1.0) == 999 and s.index_at(0.5) == 499 and s.index_at(1e-6) == 0
    with pytest.raises(InputError, match="t:"):
        s.index_at(0.0)
    with pytest.raises(InputError, match="timestep"):
        s.q_sample(torch.zeros(2), 1000, torch.zeros(2))
    with pytest.raises(InputError, match="kind"):
        NoiseSchedule(10, "sigmoid")
