"""Fit checkpoints: tensors in one safetensors file, progress in its metadata and beside it as JSON.

The safetensors file is the checkpoint (its metadata holds the JSON state, so tensors and
progress can never disagree); ``checkpoint.json`` is a human-readable copy. Both are
written to a temporary name and renamed, so a crash mid-write leaves the previous
checkpoint intact.
"""
from __future__ import annotations

import json
import os

import torch
from safetensors.torch import load_file, safe_open, save_file

from coin_warp.atomic import atomic_path

CHECKPOINT_FILE = "checkpoint.safetensors"
STATE_FILE = "checkpoint.json"


def save_checkpoint(out_dir, tensors: dict[str, torch.Tensor], state: dict) -> str:
    """Write ``tensors`` and the JSON-able ``state`` atomically; returns the safetensors path."""
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, CHECKPOINT_FILE)
    text = json.dumps(state)
    with atomic_path(path) as tmp:
        save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp), metadata={"state": text})
    with atomic_path(os.path.join(out_dir, STATE_FILE)) as tmp, open(tmp, "w") as f:
        json.dump(state, f, indent=1)
    return path


def load_checkpoint(out_dir, device="cpu") -> tuple[dict[str, torch.Tensor], dict] | None:
    """(tensors, state) of the checkpoint in ``out_dir``, or None when there is none."""
    path = os.path.join(out_dir, CHECKPOINT_FILE)
    if not os.path.isfile(path):
        return None
    with safe_open(path, framework="pt") as f:
        state = json.loads(f.metadata()["state"])
    return load_file(path, device=str(device)), state


def optimizer_tensors(optimizer: torch.optim.Optimizer, prefix: str = "adam") -> dict[str, torch.Tensor]:
    """Adam's per-parameter state as flat named tensors (``prefix.i.name``)."""
    out = {}
    for index, values in optimizer.state_dict()["state"].items():
        for name, value in values.items():
            out[f"{prefix}.{index}.{name}"] = torch.as_tensor(value)
    return out


def restore_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], prefix: str = "adam") -> None:
    """Load what ``optimizer_tensors`` saved into an optimizer over the same parameters."""
    state_dict = optimizer.state_dict()
    state: dict = {}
    for key, value in tensors.items():
        head, _, rest = key.partition(".")
        if head != prefix:
            continue
        index, _, name = rest.partition(".")
        state.setdefault(int(index), {})[name] = value
    state_dict["state"] = state
    optimizer.load_state_dict(state_dict)
