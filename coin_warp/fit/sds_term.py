"""L_COIN-SDS as the fitter sees it: the per-frame motion in, the loss and H~0 out (Sec. 3.2-3.3).

The fitter's motion is one (T, ...) sequence; the prior sees windows of its length gathered
from it (``windows.batch``). ``SDSTerm.distill`` gathers the windows, runs the score
distillation (``coin_warp.prior.sds.CoinSDS``) and hands back, as values, the unweighted loss
and the pseudo ground truth decoded to world motion; Lcontact's labels are the pseudo ground
truth's contacts, blended back to T frames (``contact_labels``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from coin_warp.fit.windows import WindowPlan, blend, motion_windows
from coin_warp.motion.representation import MotionParams
from coin_warp.prior.sds import CoinSDS, SDSResult
from coin_warp.prior.sds_evidence import check_evidence
from coin_warp.validate import InputError


@dataclass
class Distillation:
    """One COIN-SDS evaluation: the loss, the pseudo-target H~0 and the raw result.

    ``loss`` () unweighted and differentiable in the motion; ``pseudo`` H~0 as world SMPL windows
    (B, window, ...), no gradient; ``result`` the raw SDSResult.
    """

    loss: torch.Tensor
    pseudo: MotionParams
    result: SDSResult


@dataclass
class DenoisingInputs:
    """What one fit hands the denoising loop in a step: its windows' features and draws.

    ``features`` (B, window, F) H, differentiable; ``frame`` the windows' canonical frames;
    ``control`` the fixed control's features (None: c = H); ``t``, ``steps`` (B,) and ``noise``
    (B, window, F) the step's draws from the fit's generator.
    """

    features: torch.Tensor
    frame: object
    control: torch.Tensor | None
    t: torch.Tensor
    steps: torch.Tensor
    noise: torch.Tensor


def distill_together(
    terms: list[SDSTerm], motions: list[MotionParams], draws: list | None = None
) -> list[Distillation]:
    """Several fits' COIN-SDS with one denoising pass over all their windows.

    Each fit draws from its own generator in its own order, and the denoiser treats every
    window alone, so each fit's Distillation equals its own ``distill`` (up to float rounding
    of the larger batch). The terms must share one CoinSDS configuration. ``draws``: each
    fit's draws made beforehand (``SDSTerm.draw``), or None to draw them now.
    """
    draws = [None] * len(terms) if draws is None else draws
    inputs = [term.inputs(m, d) for term, m, d in zip(terms, motions, draws, strict=True)]
    controls = [x.control for x in inputs]
    if any(c is None for c in controls) and not all(c is None for c in controls):
        raise InputError("terms: expected all with a fixed control or none (one COIN-SDS configuration)")

    def joined(parts: list[torch.Tensor]) -> torch.Tensor:
        return parts[0] if len(parts) == 1 else torch.cat(parts)  # one fit alone: no copy

    pseudo_gt = terms[0].sds.pseudo_ground_truth(
        joined([x.features for x in inputs]), joined([t.confidence for t in terms]),
        joined([t.mask for t in terms]), joined([x.steps for x in inputs]), joined([x.noise for x in inputs]),
        control=None if controls[0] is None else joined(controls),
    )  # fmt: skip
    sizes = [x.features.shape[0] for x in inputs]
    return [term.finish(x, part) for term, x, part in zip(terms, inputs, pseudo_gt.split(sizes), strict=True)]


class SDSTerm:
    """COIN-SDS (or a variant, by its ``CoinSDS`` settings) over a fit's windows.

    Args:
        sds: the configured score distillation.
        plan: the windows of the sequence.
        confidence, mask: (B, window, F) S and M (``coin_warp.fit.init.evidence``), checked here once.
        generator: the draws of t and the noise (checkpointed with the fit).
        fixed_control: optional (T, ...) world motion used as the control signal throughout
            (the "w/o dynamic control" ablation); None: c = H of the step.
    """

    name = "coin_sds"

    def __init__(
        self,
        sds: CoinSDS,
        plan: WindowPlan,
        confidence: torch.Tensor,
        mask: torch.Tensor,
        generator: torch.Generator | None = None,
        fixed_control: MotionParams | None = None,
    ) -> None:
        if not isinstance(sds, CoinSDS):
            raise InputError(f"sds: expected a CoinSDS, got {type(sds).__name__}")
        shape = (plan.num_windows, plan.length, confidence.shape[-1])
        self.confidence, self.mask = check_evidence(confidence, mask, shape)
        self.sds, self.plan, self.generator = sds, plan, generator
        plan.prepare(confidence.device)  # its gather and blend tables, before any traced or captured step
        # padded slots repeat the last frame: they must not pile their gradient onto it
        self.slot_weight = plan.slot_valid(confidence.device).to(torch.float32)
        self.fixed_control = None if fixed_control is None else motion_windows(plan, fixed_control)

    def draw(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The next evaluation's draws of t, its DDIM steps and the noise, from the generator in its order.

        A step that is traced or captured whole (torch.compile, CUDA graphs) draws before it and
        passes the draws in, so that the traced part holds no generator call (dynamo cannot
        trace one) and the draws are inputs of the graph, alive for the whole call; the numbers
        are those the evaluation would have drawn itself.
        """
        return self.sds.draw(tuple(self.confidence.shape), self.generator, self.confidence.device)

    def distill(self, motion: MotionParams, draws=None) -> Distillation:
        """The loss of the (T, ...) world ``motion`` and its pseudo ground truth (``draws``: see ``draw``)."""
        return distill_together([self], [motion], [draws])[0]

    def inputs(self, motion: MotionParams, draws=None) -> DenoisingInputs:
        """The windows of ``motion`` in the prior's features and this evaluation's draws of t and noise.

        The canonical origins are constants and the headings pass ``heading_gradient`` of their
        gradient (``CoinSDS.world_motion`` says why). The motion is the fit's own, so its values
        are not scanned (a device sync each): a NaN in it makes the loss NaN, which the fitter's
        finiteness check of the losses names. ``draws``: made beforehand (``draw``), or None to
        draw now.
        """
        windows = motion_windows(self.plan, motion)
        features, frame, control = self.sds.world_features(windows, self.fixed_control, check_values=False)
        if draws is None:
            draws = self.sds.draw(tuple(features.shape), self.generator, features.device)
        t, steps, noise = draws
        return DenoisingInputs(features, frame, control, t, steps, noise)

    def finish(self, inputs: DenoisingInputs, pseudo_gt: torch.Tensor) -> Distillation:
        """The Distillation of ``inputs`` given their pseudo ground truth (B, window, F)."""
        result = self.sds.result(inputs.features, pseudo_gt, inputs.t, inputs.steps, self.slot_weight)
        result.frame = inputs.frame
        pseudo = self.sds.prior.decode_world(result.pseudo_gt, inputs.frame, finite=False)
        return Distillation(result.loss, pseudo, result)

    def contact_labels(self, distillation: Distillation) -> torch.Tensor:
        """(T, 4) Lcontact's labels: H~0's contacts, windows blended (padded slots weigh 0)."""
        return blend(self.plan, distillation.pseudo.contacts.detach()).clamp(0.0, 1.0)


__all__ = ["DenoisingInputs", "Distillation", "SDSTerm", "distill_together"]
