"""The DDPM noise schedule, forward noising and the DDIM / DDPM update steps.

Knows nothing of the network (like diffusers' schedulers): the sampling loops and COIN-SDS
call the denoiser, then hand its x0 prediction to a step here.  Equation references are to
the COIN paper (Sec. 3.1-3.2) and DDIM (Song et al. 2021).

Timesteps are integer indices n = 0 .. N-1 (N = ``num_steps``); the paper's continuous
t in (0, 1] is n = round(t N) - 1 (``index_at``).  Index -1 stands for "clean data"
(alpha_bar = 1), the target of the last step.
"""

from __future__ import annotations

import math

import torch

from coin_warp.validate import InputError

SCHEDULE_KINDS = ("cosine", "linear")


class NoiseSchedule:
    """alpha_bar_n for n = 0..N-1, float64, strictly decreasing in n.

    Args:
        num_steps: N, the number of diffusion steps (MDM: 1000).
        kind: "cosine" (Nichol & Dhariwal 2021, MDM's choice) or "linear" (DDPM's betas).
    """

    def __init__(self, num_steps: int = 1000, kind: str = "cosine") -> None:
        if num_steps < 2:
            raise InputError(f"num_steps: expected at least 2, got {num_steps}")
        if kind not in SCHEDULE_KINDS:
            raise InputError(f"kind: expected one of {SCHEDULE_KINDS}, got {kind!r}")
        self.num_steps = num_steps
        self.kind = kind
        n = torch.arange(num_steps + 1, dtype=torch.float64)
        if kind == "cosine":
            f = torch.cos((n / num_steps + 0.008) / 1.008 * math.pi / 2) ** 2
            betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
        else:
            scale = 1000.0 / num_steps
            betas = torch.linspace(scale * 1e-4, scale * 0.02, num_steps, dtype=torch.float64)
        self.betas = betas  # (N,)
        self.alpha_bar = torch.cumprod(1 - betas, 0)  # (N,)
        self._tables: dict = {}

    # ------------------------------------------------------------------ lookup
    def alpha_bar_at(self, n: torch.Tensor | int, like: torch.Tensor) -> torch.Tensor:
        """alpha_bar at indices ``n`` ((B,) or scalar; -1 gives 1.0), shaped to broadcast against ``like``.

        ``like`` is (B, ...); the result is in its dtype and device.
        """
        n = torch.as_tensor(n, dtype=torch.int64, device=like.device)
        # (Checked on the CPU only: on an accelerator the check would stall the stream; and not
        # in a traced step, where it would break the graph.)
        checked = n.device.type == "cpu" and not torch.compiler.is_compiling()
        if checked and (bool((n < -1).any()) or bool((n >= self.num_steps).any())):
            raise InputError(f"timestep: expected indices in [-1, {self.num_steps}), got {n.tolist()}")
        a = self._table(like)[n]
        return a.reshape(a.shape + (1,) * (like.ndim - a.ndim))

    def _table(self, like: torch.Tensor) -> torch.Tensor:
        """[alpha_bar_0 .. alpha_bar_{N-1}, 1] in ``like``'s dtype and device (index -1 -> 1)."""
        key = (like.device, like.dtype)
        if key not in self._tables:
            full = torch.cat([self.alpha_bar, torch.ones(1, dtype=torch.float64)])
            self._tables[key] = full.to(device=like.device, dtype=like.dtype)
        return self._tables[key]

    def index_at(self, t: float) -> int:
        """The paper's continuous t in (0, 1] -> step index in [0, N)."""
        if not 0.0 < t <= 1.0:
            raise InputError(f"t: expected a diffusion time in (0, 1], got {t}")
        return max(0, min(self.num_steps - 1, round(t * self.num_steps) - 1))

    def ddim_timesteps(self, num_steps: int, start: int | None = None) -> list[tuple[int, int]]:
        """Evenly spaced (n, n_prev) pairs from ``start`` (default N-1) down to clean data (-1).

        ``num_steps`` denoiser calls; the paper's COIN-SDS uses 10 from t ~ U(0, 1).
        """
        start = self.num_steps - 1 if start is None else start
        if not 0 <= start < self.num_steps:
            raise InputError(f"start: expected a step index in [0, {self.num_steps}), got {start}")
        if num_steps < 1:
            raise InputError(f"num_steps: expected at least 1, got {num_steps}")
        num_steps = min(num_steps, start + 1)
        points = torch.linspace(start, -1, num_steps + 1, dtype=torch.float64).round().long().tolist()
        return list(zip(points[:-1], points[1:], strict=False))

    # ------------------------------------------------------------------ forward process
    def q_sample(self, x0: torch.Tensor, n: torch.Tensor | int, noise: torch.Tensor) -> torch.Tensor:
        """x_n = sqrt(alpha_bar_n) x0 + sqrt(1 - alpha_bar_n) eps   (paper Eq. 1)."""
        a = self.alpha_bar_at(n, x0)
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def eps_from_x0(self, x_t: torch.Tensor, n: torch.Tensor | int, x0: torch.Tensor) -> torch.Tensor:
        """The noise that takes x0 to x_t: eps = (x_t - sqrt(a) x0) / sqrt(1 - a)   (Alg. 1)."""
        a = self.alpha_bar_at(n, x_t)
        return (x_t - a.sqrt() * x0) / (1 - a).sqrt()

    # ------------------------------------------------------------------ reverse steps
    def ddim_step(
        self,
        x_t: torch.Tensor,
        x0: torch.Tensor,
        n: torch.Tensor | int,
        n_prev: torch.Tensor | int,
        *,
        eta: float = 0.0,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One DDIM step n -> n_prev given the (denoised or inpainted) x0 prediction.

        eta = 0 is the paper's deterministic update (Sec. 3.2, Alg. 1):
        x_prev = sqrt(a_prev) x0 + sqrt(1 - a_prev) eps, eps = eps_from_x0(x_t, n, x0).
        eta > 0 adds DDIM's stochastic part (eta = 1: DDPM's posterior variance); it needs ``noise``.
        """
        a, a_prev = self.alpha_bar_at(n, x_t), self.alpha_bar_at(n_prev, x_t)
        eps = self.eps_from_x0(x_t, n, x0)
        if eta == 0.0:
            return a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
        if noise is None:
            raise InputError("noise: expected a tensor like x_t when eta > 0")
        sigma = eta * ((1 - a_prev) / (1 - a) * (1 - a / a_prev)).clamp_min(0).sqrt()
        return a_prev.sqrt() * x0 + (1 - a_prev - sigma**2).clamp_min(0).sqrt() * eps + sigma * noise
