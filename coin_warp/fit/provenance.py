"""What a fit was made from: content hashes of its observations and prior, and the code version.

Written into config.json beside every result and into every checkpoint, so that a run can be
reproduced from its folder and a checkpoint is resumed only by the run it belongs to.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import subprocess
from pathlib import Path

import numpy as np
import torch

import coin_warp
from coin_warp.validate import InputError


def observations_digest(obs) -> str:
    """sha256 of an Observations bundle's content (every field, in field order)."""
    digest = hashlib.sha256()
    for f in dataclasses.fields(obs):
        value = getattr(obs, f.name)
        digest.update(f.name.encode())
        if value is None:
            digest.update(b"<none>")
        elif isinstance(value, np.ndarray):
            array = np.ascontiguousarray(value)
            digest.update(f"{array.dtype.str}{array.shape}".encode())
            digest.update(array.tobytes())
        else:
            digest.update(repr(value).encode())
    return digest.hexdigest()


def prior_digest(prior) -> str:
    """sha256 of a prior's weights and normalisation statistics (as loaded, in float32)."""
    digest = hashlib.sha256()
    tensors = {f"denoiser.{k}": v for k, v in prior.denoiser.state_dict().items()}
    for name, value in sorted(tensors.items()):
        digest.update(name.encode())
        tensor = value.detach().to("cpu")
        if tensor.is_floating_point():
            tensor = tensor.to(torch.float32)
        digest.update(tensor.contiguous().numpy().tobytes())
    for name, stat in sorted(prior.normalizer.tensors().items()):
        digest.update(name.encode())
        digest.update(stat.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    return digest.hexdigest()


def git_commit() -> str | None:
    """The source checkout's commit (with "-dirty" when it has changes), None when installed."""
    root = Path(coin_warp.__file__).resolve().parent.parent
    if not (root / ".git").exists():
        return None
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("-dirty" if dirty else "")


def provenance(obs, prior, *, observations_path=None, prior_path=None) -> dict:
    """The record written beside a result (config.json's ``provenance``)."""
    return {
        "observations": {
            "path": os.fspath(observations_path) if observations_path else None,
            "sha256": observations_digest(obs),
            "num_frames": int(obs.num_frames),
        },
        "prior": {"path": os.fspath(prior_path) if prior_path else "shipped", "sha256": prior_digest(prior)},
        "coin_warp": {"version": coin_warp.__version__, "git_commit": git_commit()},
    }


def identity(config_fingerprint: dict, record: dict) -> dict:
    """What a checkpoint must match to be resumed: config, observations, prior, code version."""
    return {
        "config": config_fingerprint,
        "observations_sha256": record["observations"]["sha256"],
        "prior_sha256": record["prior"]["sha256"],
        "coin_warp_version": record["coin_warp"]["version"],
    }


def check_same_run(saved: dict | None, current: dict, where) -> None:
    """Refuse to resume a checkpoint made by another run, naming what differs."""
    if saved is None:
        raise InputError(f"resume: the checkpoint in {where} records no run identity (written by an older coin-warp); "
                         "start afresh with --force")  # fmt: skip
    names = {
        "observations_sha256": "other observations",
        "prior_sha256": "another prior's weights",
        "coin_warp_version": "another coin-warp version",
    }
    for key, what in names.items():
        if saved.get(key) != current[key]:
            raise InputError(
                f"resume: the checkpoint in {where} was made with {what} "
                f"({key} {str(saved.get(key))[:16]} vs {str(current[key])[:16]}); start afresh with --force"
            )
    differences = _differences(saved.get("config"), current["config"])
    if differences:
        shown = "; ".join(differences[:5]) + (" ..." if len(differences) > 5 else "")
        raise InputError(f"resume: the checkpoint in {where} was made with another config ({shown}); "
                         "resume with the same settings or start afresh with --force")  # fmt: skip


def _differences(a, b, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            out += _differences(a.get(key), b.get(key), f"{path}.{key}" if path else str(key))
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=False)) for d in _differences(x, y, f"{path}.{i}")]
    return [] if a == b else [f"{path}: {a!r} -> {b!r}"]


__all__ = ["check_same_run", "git_commit", "identity", "observations_digest", "prior_digest", "provenance"]
