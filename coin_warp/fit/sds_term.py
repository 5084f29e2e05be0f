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
        # padded slots repeat the last frame: they must not pile their gradient onto it
        self.slot_weight = plan.slot_valid(confidence.device).to(torch.float32)
        self.fixed_control = None if fixed_control is None else motion_windows(plan, fixed_control)

    def distill(self, motion: MotionParams) -> Distillation:
        """The loss of the (T, ...) world ``motion`` and its pseudo ground truth."""
        windows = motion_windows(self.plan, motion)
        result = self.sds.world_motion(
            windows, self.confidence, self.mask, generator=self.generator, check_values=False,
            slot_weight=self.slot_weight, control=self.fixed_control,
        )  # fmt: skip
        pseudo = self.sds.prior.decode_world(result.pseudo_gt, result.frame)
        return Distillation(result.loss, pseudo, result)

    def contact_labels(self, distillation: Distillation) -> torch.Tensor:
        """(T, 4) Lcontact's labels: H~0's contacts, windows blended (padded slots weigh 0)."""
        return blend(self.plan, distillation.pseudo.contacts.detach()).clamp(0.0, 1.0)


__all__ = ["Distillation", "SDSTerm"]
