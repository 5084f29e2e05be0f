"""Resumable training state: trained weights, their moving average and the optimiser.

Stored as safetensors (tensors) plus JSON (everything else) -- no pickles.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

STATE_TENSORS = "train_state.safetensors"
STATE_JSON = "train_state.json"


class ExponentialMovingAverage:
    """Shadow copy of a module's parameters, theta_ema <- decay theta_ema + (1 - decay) theta."""

    def __init__(self, module: torch.nn.Module, decay: float) -> None:
        self.decay = decay
        self.params = [p for p in module.parameters() if p.requires_grad]
        self.names = [n for n, p in module.named_parameters() if p.requires_grad]
        self.shadow = [p.detach().clone() for p in self.params]

    @torch.no_grad()
    def update(self) -> None:
        """One step of the average: theta_ema <- decay theta_ema + (1 - decay) theta."""
        torch._foreach_lerp_(self.shadow, [p.detach() for p in self.params], 1.0 - self.decay)

    @torch.no_grad()
    def copy_to_module(self) -> None:
        """Copy the averaged weights into the module's parameters."""
        for p, s in zip(self.params, self.shadow, strict=False):
            p.copy_(s)

    def swapped(self):
        """Context: the module holds the averaged weights inside, its own outside."""
        ema = self

        class _Swap:
            def __enter__(self):
                self.saved = [p.detach().clone() for p in ema.params]
                ema.copy_to_module()

            def __exit__(self, *exc):
                with torch.no_grad():
                    for p, s in zip(ema.params, self.saved, strict=False):
                        p.copy_(s)

        return _Swap()

    def tensors(self) -> dict[str, torch.Tensor]:
        """The averaged weights by parameter name."""
        return {n: s for n, s in zip(self.names, self.shadow, strict=False)}

    def load_tensors(self, tensors: dict[str, torch.Tensor]) -> None:
        """Set the averaged weights from ``tensors`` (by parameter name)."""
        with torch.no_grad():
            for n, s in zip(self.names, self.shadow, strict=False):
                s.copy_(tensors[n])


def save_train_state(
    directory: Path,
    *,
    phase: str,
    step: int,
    module: torch.nn.Module | None,
    optimizer: torch.optim.Optimizer | None,
    ema: ExponentialMovingAverage | None,
    extra: dict,
    rng: torch.Tensor | None = None,
) -> None:
    """Write the state of the phase in progress.

    module: the part being trained; rng: the batch generator's state.
    """
    tensors: dict[str, torch.Tensor] = {} if rng is None else {"train.rng": rng}
    meta = {"phase": phase, "step": step, **extra}
    if module is not None:
        tensors.update({f"train.{k}": v for k, v in module.state_dict().items()})
    if ema is not None:
        tensors.update({f"ema.{k}": v for k, v in ema.tensors().items()})
    if optimizer is not None:
        state = optimizer.state_dict()
        for idx, entry in state["state"].items():
            for key, value in entry.items():
                tensors[f"optim.{idx}.{key}"] = torch.as_tensor(value)
        meta["param_groups"] = state["param_groups"]
    tmp = directory / (STATE_TENSORS + ".tmp")
    save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp))
    tmp.replace(directory / STATE_TENSORS)
    (directory / STATE_JSON).write_text(json.dumps(meta, indent=1))


def load_train_state(directory: Path) -> tuple[dict, dict[str, torch.Tensor]]:
    """(meta, tensors) of a saved state; FileNotFoundError if there is none."""
    meta_path, tensor_path = directory / STATE_JSON, directory / STATE_TENSORS
    if not meta_path.is_file():
        raise FileNotFoundError(f"resume: no training state in {directory} (expected {STATE_JSON})")
    meta = json.loads(meta_path.read_text())
    tensors = load_file(str(tensor_path)) if tensor_path.is_file() else {}
    return meta, tensors


def restore(
    tensors: dict[str, torch.Tensor],
    meta: dict,
    *,
    module: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    ema: ExponentialMovingAverage | None,
) -> None:
    """Load a saved phase state into freshly built module, optimiser and EMA."""
    module.load_state_dict({k[len("train.") :]: v for k, v in tensors.items() if k.startswith("train.")})
    if ema is not None:
        ema.load_tensors({k[len("ema.") :]: v for k, v in tensors.items() if k.startswith("ema.")})
    if "param_groups" in meta:
        state: dict[int, dict] = {}
        for key, value in tensors.items():
            if key.startswith("optim."):
                _, idx, name = key.split(".", 2)
                state.setdefault(int(idx), {})[name] = value
        optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
