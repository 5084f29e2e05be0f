"""The motion diffusion prior, with its shipped weights.

Schedule, MDM-style denoiser, ControlNet-style control branch, sampling loops and training.
"""

from coin_warp.prior.control import ControlBranch, ControlledDenoiser
from coin_warp.prior.denoiser import DenoiserConfig, MotionDenoiser
from coin_warp.prior.model import MotionPrior, load_default_prior, load_prior, save_prior
from coin_warp.prior.sampling import ddim_control_step, denoise, sample
from coin_warp.prior.schedule import NoiseSchedule

__all__ = [
    "ControlBranch", "ControlledDenoiser", "DenoiserConfig", "MotionDenoiser", "MotionPrior", "NoiseSchedule",
    "ddim_control_step", "denoise", "load_default_prior", "load_prior", "sample", "save_prior",
]  # fmt: skip
