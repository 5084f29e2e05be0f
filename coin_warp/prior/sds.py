"""COIN-SDS: the control-inpainting score distillation loss (paper Sec. 3.2, Alg. 1).

Each evaluation noises the current motion H to a random time t, denoises it back to t = 0 in
a few DDIM steps with the controlled denoiser, and pulls H towards the result H~0:

    H_t  = sqrt(a_t) H + sqrt(1 - a_t) eps,                t ~ U(t_min, t_max)
    for t' = t, t - dt, ..., dt:                            (``ddim_steps`` denoiser calls)
        unknown = D(H_t', t', c = H * M)                    dynamic control: c is the current H
        M~      = w(t') S * M,  w(t') = max(0, (t' - 0.5) / 0.5)
        x0      = M~ * H + (1 - M~) * unknown               soft inpainting
        H_t'-dt = sqrt(a_t'-dt) x0 + sqrt(1 - a_t'-dt) eps(H_t', x0)
    L = mean over windows, frames, dims of  omega(t) sqrt(a_t) / sqrt(1 - a_t) (H - H~0)^2

H~0 is a constant (computed without gradients), so dL/dH = 2 weight (H - H~0) / numel: the
network is never differentiated. Where the paper is silent (omega, the t range, the
reduction) the choices are documented in docs/coin-sds.md and on the fields below.

Times: the paper's continuous t in (0, 1] maps to the schedule's step index n = round(t N) - 1
(``NoiseSchedule.index_at``); the soft-inpainting weight reads the normalised time
t' = (n + 1) / N of each step. Each window draws its own t.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from coin_warp.cuda_graphs import GraphedFunction
from coin_warp.motion.canonical import CanonicalFrame, canonical_frame, with_heading_gradient
from coin_warp.motion.layout import FEATURE_DIM
from coin_warp.motion.representation import MotionParams
from coin_warp.prior.model import MotionPrior
from coin_warp.prior.sampling import draw_device, eval_mode, gaussian
from coin_warp.prior.sds_evidence import check_evidence
from coin_warp.validate import InputError, check_finite, check_shape

# omega(t) of the loss weight omega(t) sqrt(a_t) / sqrt(1 - a_t):
#   "1-alpha_bar": omega = 1 - a_t (DreamFusion's): weight sqrt(a_t (1 - a_t)), at most 1/2,
#       vanishing at both ends of the schedule, where H~0 carries least information
#       (t -> 0: H~0 -> H; t -> 1: H~0 forgets H except through control and inpainting).
#   "constant": omega = 1, the formula read literally: weight sqrt(a_t / (1 - a_t)), which
#       grows without bound as t -> 0 and is capped at ``max_weight``.
WEIGHTINGS = ("1-alpha_bar", "constant")


def _capturing() -> bool:
    """Whether a CUDA graph is being recorded on the current stream (a captured fit step)."""
    return torch.cuda.is_available() and torch.cuda.is_current_stream_capturing()


def observation_weight(t: torch.Tensor) -> torch.Tensor:
    """w(t) = max(0, (t - 0.5) / 0.5): the observations' share of x0, for normalised times t in [0, 1].

    It falls from 1 at t = 1 to 0 at t = 0.5 and below (Sec. 3.2, Soft Inpainting).
    """
    return ((t - 0.5) / 0.5).clamp_min(0.0)


def soft_mask(confidence: torch.Tensor, mask: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """M~ = w(t) S * M for (B, T, F) confidence S and mask M at (B,) normalised times t."""
    return observation_weight(t).reshape(-1, 1, 1).to(confidence.dtype) * confidence * mask


def soft_inpaint(known: torch.Tensor, unknown: torch.Tensor, soft: torch.Tensor) -> torch.Tensor:
    """x0 = M~ * known + (1 - M~) * unknown (Alg. 1).

    The observed motion where M~ = 1, the denoiser's prediction where M~ = 0, blended in between.
    """
    return soft * known + (1 - soft) * unknown


def sds_weight(alpha_bar: torch.Tensor, weighting: str = "1-alpha_bar", max_weight: float = 10.0) -> torch.Tensor:
    """omega(t) sqrt(a_t) / sqrt(1 - a_t) for alpha_bar a_t in (0, 1), capped at ``max_weight``."""
    if weighting == "1-alpha_bar":
        weight = (alpha_bar * (1 - alpha_bar)).sqrt()
    elif weighting == "constant":
        weight = (alpha_bar / (1 - alpha_bar)).sqrt()
    else:
        raise InputError(f"weighting: expected one of {WEIGHTINGS}, got {weighting!r}")
    return weight.clamp(max=max_weight)


@dataclass
class SDSResult:
    """One evaluation of an SDS loss.

    Attributes:
        loss: () scalar, differentiable in the motion.
        pseudo_gt: (B, T, F) H~0, normalised features (no gradient).
        t: (B,) the sampled continuous diffusion times; step: (B,) their step indices n.
        weight: (B,) omega(t) sqrt(a_t) / sqrt(1 - a_t) after the cap.
        frame: the windows' canonical frames when the loss came from world-frame motion
            (``prior.decode_world(pseudo_gt, frame)`` gives H~0 as world SMPL motion), else None.
    """

    loss: torch.Tensor
    pseudo_gt: torch.Tensor
    t: torch.Tensor
    step: torch.Tensor
    weight: torch.Tensor
    frame: CanonicalFrame | None = None


@dataclass
class CoinSDS:
    """The COIN-SDS loss around a trained prior (Alg. 1).

    Attributes:
        prior: the motion prior; needs its control branch when ``use_control``.
        ddim_steps: denoiser calls from t down to 0 (paper: 10).
        t_min, t_max: t ~ U(t_min, t_max) (paper: U(0, 1)). The defaults leave out the ends:
            near 0 the pseudo ground truth is H itself and teaches nothing; near 1 the latent
            is pure noise. t_min must leave room for ``ddim_steps`` distinct steps.
        use_control: dynamic controlled sampling, c = H (False: the backbone alone, the
            paper's "w/o dynamic control" ablation).
        soft_inpainting: blend the observations into x0 (False: "w/o soft inpainting").
        weighting, max_weight: omega(t) and the cap on the loss weight (see WEIGHTINGS).
        cuda_graphs: on CUDA, replay the denoising loop as a CUDA graph (one capture per
            window count): the same math without its ~2000 kernel launches from the host,
            which on a GPU are most of an evaluation's time. No effect on the CPU.
        bf16: the denoiser's matrix products (linear layers, attention) in bfloat16 under
            torch.autocast; the DDIM update, the inpainting and H~0 stay float32.
        heading_gradient: the share of the loss's gradient on each window's canonical heading
            that reaches the root orientation it is read from (``world_motion`` says why; 0:
            the canonical frame is a constant, as its origin always is).
    """

    prior: MotionPrior
    ddim_steps: int = 10
    t_min: float = 0.02
    t_max: float = 0.98
    use_control: bool = True
    soft_inpainting: bool = True
    weighting: str = "1-alpha_bar"
    max_weight: float = 10.0
    cuda_graphs: bool = True
    bf16: bool = False
    heading_gradient: float = 1.0
    _graphed: GraphedFunction | None = field(default=None, init=False, repr=False, compare=False)
    _tables: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        schedule = self.prior.schedule
        if self.use_control and not self.prior.has_control:
            raise InputError(
                "prior: COIN-SDS with use_control=True needs a prior with a control branch; this one has none"
            )
        if not 0.0 < self.t_min <= self.t_max <= 1.0:
            raise InputError(f"t_min, t_max: expected 0 < t_min <= t_max <= 1, got {self.t_min}, {self.t_max}")
        if self.ddim_steps < 1:
            raise InputError(f"ddim_steps: expected at least 1, got {self.ddim_steps}")
        if schedule.index_at(self.t_min) + 1 < self.ddim_steps:
            raise InputError(
                f"t_min: {self.t_min} is step {schedule.index_at(self.t_min)} of {schedule.num_steps}, too few for "
                f"{self.ddim_steps} DDIM steps; raise t_min to at least {self.ddim_steps / schedule.num_steps}"
            )
        if self.weighting not in WEIGHTINGS:
            raise InputError(f"weighting: expected one of {WEIGHTINGS}, got {self.weighting!r}")
        if not self.max_weight > 0:
            raise InputError(f"max_weight: expected a positive cap, got {self.max_weight}")
        if not 0.0 <= self.heading_gradient <= 1.0:
            raise InputError(f"heading_gradient: expected a share in [0, 1], got {self.heading_gradient}")

    def __call__(
        self,
        features: torch.Tensor,
        confidence: torch.Tensor,
        mask: torch.Tensor,
        *,
        generator: torch.Generator | None = None,
        check_values: bool = True,
        slot_weight: torch.Tensor | None = None,
        control: torch.Tensor | None = None,
    ) -> SDSResult:
        """L_COIN-SDS of normalised motion features.

        Args:
            features: (B, T, F) the current motion H in the prior's normalised features,
                T = prior.window (differentiable).
            confidence: S in [0, 1], mask: M in {0, 1}; each (B, T, F) or broadcastable to it
                (``sds_evidence.evidence_from_confidences`` builds them from observations).
            generator: the generator of t and the noise: a CPU one gives the same draws on
                every device; one on the features' GPU draws there (no host work, no copy: what
                a captured step needs); None uses torch's default generator of that device.
            check_values: False skips the value scans (finite H, S's range, M's 0/1), each
                a device sync; shapes are always checked.
            slot_weight: optional (B, T) weight of each window slot in the mean (0 on the
                padded slots of a sequence shorter than a window: they repeat its last frame,
                and would otherwise pile their gradient onto it).
            control: optional (B, T, F) fixed control signal (the "w/o dynamic control"
                ablation: the initial motion); None uses c = H, the dynamic control.
        """
        shape = self._check_features(features, check_values)
        confidence, mask = check_evidence(confidence, mask, shape, values=check_values)
        if control is not None:
            check_shape("control", control, shape)
        if slot_weight is not None:
            check_shape("slot_weight", slot_weight, shape[:2])
        t, steps, noise = self.draw(shape, generator, features.device)
        pseudo_gt = self.pseudo_ground_truth(features, confidence, mask, steps, noise, control=control)
        return self.result(features, pseudo_gt, t, steps, slot_weight)

    def draw(self, shape: tuple[int, int, int], generator: torch.Generator | None, device):
        """One evaluation's draws, in their fixed order: (B,) t, (B,) step indices, (B, T, F) noise."""
        t, steps = self.sample_times(shape[0], generator, device=device)
        return t, steps, gaussian(shape, generator, device)

    def result(
        self,
        features: torch.Tensor,
        pseudo_gt: torch.Tensor,
        t: torch.Tensor,
        steps: torch.Tensor,
        slot_weight: torch.Tensor | None = None,
    ) -> SDSResult:
        """The SDSResult of H (differentiable) against its pseudo ground truth H~0 drawn at ``steps``.

        Split from ``__call__`` so that several fits' windows can share one denoising pass
        (coin_warp.fit.batch) and each still takes its own loss.
        """
        pseudo_gt = pseudo_gt.to(features.dtype)
        alpha_bar = self.prior.schedule.alpha_bar_at(steps, features).reshape(-1)
        weight = sds_weight(alpha_bar, self.weighting, self.max_weight)
        residual = weight.reshape(-1, 1, 1) * (features - pseudo_gt).square()
        if slot_weight is None:
            loss = residual.mean()
        else:
            slot = slot_weight.to(residual)[..., None]
            loss = (slot * residual).sum() / (slot.sum() * features.shape[2]).clamp_min(1e-12)
        return SDSResult(loss=loss, pseudo_gt=pseudo_gt, t=t, step=steps, weight=weight)

    def world_motion(
        self,
        motion: MotionParams,
        confidence: torch.Tensor,
        mask: torch.Tensor,
        *,
        generator: torch.Generator | None = None,
        check_values: bool = True,
        slot_weight: torch.Tensor | None = None,
        control: MotionParams | None = None,
    ) -> SDSResult:
        """L_COIN-SDS of world-frame SMPL windows (B, T, ...), through ``prior.encode_world``.

        The gradient thus reaches translation, root orientation, body pose and contacts.

        The windows' canonical origins (each window's first ground point) are taken as
        constants: H~0 is compared with H in the frame H is in now, so each frame's translation
        gradient comes from its own residual alone. Differentiating through the origin would
        hand a window's first frame minus the sum of every other frame's residual (measured:
        ~100x the median frame's translation gradient), opening a step after it.

        The canonical heading keeps ``heading_gradient`` of its gradient (default all of it).
        A prior canonicalised at the first frame always turns out that frame facing its
        canonical heading, so H~0 can never turn it: with the heading a constant, a window's
        first frame is held only by the data terms, and the fit keeps the detector's heading
        error there (frame 0 of the video, which no earlier window covers, most of all). Through
        the heading, that frame is turned by what the rest of its window's residuals say about
        the window's rotation. ``control``: optional fixed world-frame control windows, put in
        the same frames.
        """
        features, frame, fixed = self.world_features(motion, control, check_values=check_values)
        result = self(
            features,
            confidence,
            mask,
            generator=generator,
            check_values=check_values,
            slot_weight=slot_weight,
            control=fixed,
        )
        result.frame = frame
        return result

    def world_features(
        self, motion: MotionParams, control: MotionParams | None = None, *, check_values: bool = True
    ) -> tuple[torch.Tensor, CanonicalFrame, torch.Tensor | None]:
        """World-frame windows as (B, T, F) features, with their canonical frames and the control's.

        The frames' origins are constants and their headings pass ``heading_gradient`` of their
        gradient to H's features (``world_motion`` says why); the frames returned, and a fixed
        ``control``'s features (None without one), are constants. ``check_values=False`` skips
        the motion's NaN/inf scans (device syncs).
        """
        live = canonical_frame(motion.global_orient, motion.transl, self.prior.canonical_heading)
        frame, turning = with_heading_gradient(live, 0.0), with_heading_gradient(live, self.heading_gradient)
        features = self.prior.encode_world(motion, frame=turning, finite=check_values)[0]
        fixed = None if control is None else self.prior.encode_world(control, frame=frame, finite=check_values)[0]
        return features, frame, fixed

    def sample_times(
        self, windows: int, generator: torch.Generator | None = None, device=None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B,) float64 times t ~ U(t_min, t_max) and (B,) int64 step indices.

        Drawn and returned on the generator's device (None: on ``device``, default the CPU).
        """
        where = draw_device(generator, "cpu" if device is None else device)
        u = torch.rand(windows, generator=generator, dtype=torch.float64, device=where)
        t = self.t_min + (self.t_max - self.t_min) * u
        N = self.prior.schedule.num_steps
        # NoiseSchedule.index_at for every window at once (round half to even, as Python's round)
        steps = (torch.round(t * N) - 1).clamp(0, N - 1).to(torch.int64)
        return t, steps

    @torch.no_grad()
    def pseudo_ground_truth(
        self,
        features: torch.Tensor,
        confidence: torch.Tensor,
        mask: torch.Tensor,
        steps: torch.Tensor,
        noise: torch.Tensor,
        control: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """H~0 (Alg. 1's loop): noise H to each window's step, then ``ddim_steps`` DDIM steps to 0.

        Args:
            features: (B, T, F) H (read, not differentiated: H~0 is a stop-gradient target).
            confidence, mask: (B, T, F) S and M.
            steps: (B,) starting step index per window; noise: (B, T, F) eps.
            control: (B, T, F) a fixed control c (None: c = H, dynamic control).
        Returns: (B, T, F) in the denoiser's dtype.
        """
        denoiser = self.prior.denoiser
        dtype = next(denoiser.parameters()).dtype
        h = features.detach().to(dtype)
        c = h if control is None else control.detach().to(dtype)
        confidence, mask = confidence.to(h), mask.to(h)
        n_table, prev_table = self._step_tables(steps, h.device)
        inputs = (h, c, confidence, mask, n_table, prev_table, noise.to(h))
        with eval_mode(denoiser):
            # not while the compiler traces (its own graphs) or a whole step is being captured (one graph then)
            if self.cuda_graphs and h.is_cuda and not torch.compiler.is_compiling() and not _capturing():
                if self._graphed is None:
                    self._graphed = GraphedFunction(self._denoising_loop)
                # The graph bakes in the weights' addresses: a moved or reloaded denoiser
                # (new storage) must be captured afresh.
                weights = tuple(p.data_ptr() for p in denoiser.parameters())
                return self._graphed(*inputs, key=(weights, self.use_control, self.soft_inpainting, self.bf16))
            return self._denoising_loop(*inputs)

    def _denoising_loop(
        self,
        h: torch.Tensor,
        control: torch.Tensor,
        confidence: torch.Tensor,
        mask: torch.Tensor,
        n_table: torch.Tensor,
        prev_table: torch.Tensor,
        noise: torch.Tensor,
    ) -> torch.Tensor:
        """Alg. 1's loop on device tensors only (no host syncs: CUDA graphs replay it)."""
        denoiser, schedule = self.prior.denoiser, self.prior.schedule
        x = schedule.q_sample(h, n_table[0], noise)
        # bf16: the weights' casts are not cached, since a cache made inside a CUDA graph's capture
        # would not be refreshed by its replays
        low = torch.autocast(h.device.type, dtype=torch.bfloat16, enabled=self.bf16, cache_enabled=False)
        for n, n_prev in zip(n_table, prev_table, strict=False):
            # Inputs were checked once in __call__; the denoiser's own NaN scans would sync every call.
            with low:
                if self.use_control:
                    unknown = denoiser(x, n, control, mask, check_finite=False)  # c = H unless a fixed control
                else:
                    unknown = denoiser(x, n, check_finite=False)
            unknown = unknown.to(h.dtype)
            if self.soft_inpainting:
                x0 = soft_inpaint(h, unknown, soft_mask(confidence, mask, (n + 1).to(h.dtype) / schedule.num_steps))
            else:
                x0 = unknown
            x = schedule.ddim_step(x, x0, n, n_prev)
        return x  # the last step goes to index -1 (alpha_bar = 1): x is that step's x0

    def prepare(self, device) -> None:
        """Build the DDIM step tables on ``device`` now.

        A step that ``torch.compile`` traces must find them built: built there, they break the
        graph, and under CUDA-graph replay they are outputs the next replay overwrites.
        """
        self._all_step_tables(torch.device(device))
        self.prior.normalizer.prepare(device)

    def _step_tables(self, steps: torch.Tensor, device) -> tuple[torch.Tensor, torch.Tensor]:
        """(K, B) step indices n and n_prev of each window's DDIM steps, K = ddim_steps."""
        key = torch.device(device)
        tables = self._tables.get(key)
        if tables is None:
            tables = self._all_step_tables(key)
        table = tables[steps.to(key)].permute(1, 2, 0)  # (K, 2, B)
        return table[:, 0], table[:, 1]

    @torch.compiler.disable
    def _all_step_tables(self, key: torch.device) -> torch.Tensor:
        """(N, K, 2) every start's steps on ``key``, built once per device (a gather per call after)."""
        if key not in self._tables:
            schedule, K = self.prior.schedule, self.ddim_steps
            first = K - 1  # t_min keeps every drawn start at or above it (checked in __post_init__)
            rows = [schedule.ddim_timesteps(K, max(n, first)) for n in range(schedule.num_steps)]
            self._tables[key] = torch.tensor(rows, dtype=torch.int64, device=key)
        return self._tables[key]

    def _check_features(self, features: torch.Tensor, check_values: bool) -> tuple[int, int, int]:
        if not isinstance(features, torch.Tensor) or not features.is_floating_point():
            raise InputError(
                f"features: expected a floating-point torch.Tensor (B, T, {FEATURE_DIM}), got {features!r:.80}"
            )
        check_shape("features", features, (None, None, FEATURE_DIM))
        if features.shape[1] != self.prior.window:
            # The denoiser was trained on windows of exactly this length; shorter ones are
            # out of its distribution (pad or overlap windows instead).
            raise InputError(
                f"features: expected windows of the prior's {self.prior.window} frames, got {features.shape[1]} "
                f"(shape {tuple(features.shape)})"
            )
        if check_values:
            check_finite("features", features)
        return tuple(features.shape)
