"""Fit checkpoints: tensors and progress in one safetensors file, and a readable copy of the progress.

The safetensors file is the checkpoint: the caller's tensors, plus its JSON-able ``state``
(stage, step, config, the init snapshot, the loss history), so tensors and progress can never
disagree. ``checkpoint.json`` beside it is a human-readable copy of the state. Both are
written to a temporary name and renamed, so a crash mid-write leaves the previous checkpoint
intact.

The state's bulk goes into tensors, not into the file's header: safetensors caps the header
(its JSON metadata) at 100 MB, and a 100,000-frame fit's init alone is 9 M numbers as text.
So, within ``state``:

- a numpy array or torch tensor, and a list of numbers (nested, rectangular) of at least
  ``INLINE_LIMIT`` numbers, is stored as the tensor ``state/<path>`` (its dtype kept; a list
  as int64, float64 or bool, as ``np.asarray`` reads it);
- a list of at least ``INLINE_LIMIT`` numbers' worth of records (dicts of str -> float, such
  as the fitter's per-step loss history) is stored as one float64 table ``state/<path>``
  (records x keys) with the key names in the header, and a presence mask when records differ
  in their keys;
- everything else (numbers, strings, short lists) stays JSON in the header, where a marker
  ``{"__checkpoint_tensor__": name, ...}`` stands for each value moved out.

``load_checkpoint`` puts every value back as it was given: lists as lists (of Python
numbers), records as dicts of Python floats (float64 keeps them exact), arrays as arrays.
"""

from __future__ import annotations

import json
import os

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import safe_open, save_file

from coin_warp.atomic import atomic_path
from coin_warp.validate import InputError

CHECKPOINT_FILE = "checkpoint.safetensors"
STATE_FILE = "checkpoint.json"
STATE_PREFIX = "state/"  # tensor names of values moved out of the state
MARKER = "__checkpoint_tensor__"
INLINE_LIMIT = 64  # lists of fewer numbers stay JSON in the header (readable, and cheap)


def save_checkpoint(out_dir, tensors: dict[str, torch.Tensor], state: dict) -> str:
    """Write ``tensors`` and ``state`` (see the module doc) atomically; returns the safetensors path."""
    clash = [name for name in tensors if name.startswith(STATE_PREFIX)]
    if clash:
        raise InputError(f"tensors: names starting with {STATE_PREFIX!r} hold the state, got {clash[:3]}")
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, CHECKPOINT_FILE)
    moved: dict[str, torch.Tensor] = {}
    header_state = _pack(state, "", moved)
    text = json.dumps(header_state)
    everything = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    everything.update(moved)
    with atomic_path(path) as tmp:
        save_file(everything, str(tmp), metadata={"state": text})
    with atomic_path(os.path.join(out_dir, STATE_FILE)) as tmp, open(tmp, "w") as f:
        json.dump(header_state, f, indent=1)
    return path


def load_checkpoint(out_dir, device="cpu") -> tuple[dict[str, torch.Tensor], dict] | None:
    """The checkpoint in ``out_dir``: (tensors on ``device``, state as saved), or None without one.

    Raises:
        InputError: the file is truncated, corrupt or not a checkpoint (naming the file).
    """
    path = os.path.join(out_dir, CHECKPOINT_FILE)
    if not os.path.isfile(path):
        return None
    try:
        with safe_open(path, framework="pt", device="cpu") as f:
            metadata = f.metadata() or {}
            if "state" not in metadata:
                raise InputError(f"{path}: a safetensors file without a fit's state; not a checkpoint")
            header_state = json.loads(metadata["state"])
            stored = {name: f.get_tensor(name) for name in f.keys()}
    except InputError:
        raise
    except (SafetensorError, OSError, ValueError, RuntimeError) as err:
        detail = " ".join(str(err).split())[:200]
        raise InputError(f"{path}: not a readable checkpoint ({type(err).__name__}: {detail}); "
                         "remove it to start the fit afresh") from None  # fmt: skip
    moved = {name: stored.pop(name) for name in list(stored) if name.startswith(STATE_PREFIX)}
    state = _unpack(header_state, moved, path)
    return {name: t.to(device) for name, t in stored.items()}, state


# ---------------------------------------------------------------------------- the state's bulk
def _pack(value, where: str, moved: dict[str, torch.Tensor]):
    """``value`` with its bulk moved into ``moved`` (name -> tensor) and markers left in its place."""
    if isinstance(value, np.generic):  # a numpy scalar: a Python number, as JSON would have kept it
        return value.item()
    if isinstance(value, (np.ndarray, torch.Tensor)):
        kind = "tensor" if isinstance(value, torch.Tensor) else "ndarray"
        if kind == "ndarray" and value.dtype.kind not in "biuf":
            raise InputError(f"state{where}: expected an array of numbers, got dtype {value.dtype}")
        tensor = value.detach().cpu() if kind == "tensor" else torch.from_numpy(np.ascontiguousarray(value))
        return _move(tensor, where, kind, moved)
    if isinstance(value, dict):
        if MARKER in value:
            raise InputError(f"state{where or ''}: the key {MARKER!r} is reserved for the checkpoint's own use")
        bad = [k for k in value if not isinstance(k, str)]
        if bad:
            raise InputError(f"state{where}: expected str keys (JSON), got {bad[:3]}")
        return {key: _pack(item, f"{where}/{key}", moved) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        records = _as_records(value)
        if records is not None:
            keys, table, present = records
            marker = _move(torch.from_numpy(table), where, "records", moved)
            marker["keys"] = keys
            if present is not None:
                moved[f"{STATE_PREFIX}{where.lstrip('/')}:present"] = torch.from_numpy(present)
                marker["masked"] = True
            return marker
        numbers = _as_number_array(value)
        if numbers is not None:
            return _move(torch.from_numpy(numbers), where, "list", moved)
        return [_pack(item, f"{where}/{i}", moved) for i, item in enumerate(value)]
    return value


def _move(tensor: torch.Tensor, where: str, kind: str, moved: dict[str, torch.Tensor]) -> dict:
    name = STATE_PREFIX + where.lstrip("/")
    if name in moved:  # {"a/b": x} beside {"a": {"b": y}}
        raise InputError(f"state{where}: two values of the state would share the tensor name {name!r}")
    moved[name] = tensor.contiguous()
    return {MARKER: name, "as": kind, "dtype": str(tensor.dtype).replace("torch.", ""), "shape": list(tensor.shape)}


def _as_records(value) -> tuple[list[str], np.ndarray, np.ndarray | None] | None:
    """A long list of {str: float} dicts as (keys, table, presence); None for anything else.

    The table is (N, K) float64; the presence (N, K) bool, or None when every record has every key.
    """
    if not value or not all(isinstance(r, dict) for r in value):
        return None
    keys = list(dict.fromkeys(k for r in value for k in r))
    if len(value) * len(keys) < INLINE_LIMIT:
        return None
    if not all(isinstance(k, str) for k in keys) or not all(type(v) is float for r in value for v in r.values()):
        return None
    table = np.array([[r.get(k, 0.0) for k in keys] for r in value], dtype=np.float64).reshape(len(value), len(keys))
    present = np.array([[k in r for k in keys] for r in value], dtype=bool).reshape(table.shape)
    return keys, table, None if present.all() else present


def _as_number_array(value) -> np.ndarray | None:
    """A long rectangular list of numbers as an int64, float64 or bool array; None otherwise."""
    if not value or isinstance(value[0], dict):
        return None
    try:
        array = np.asarray(value)
    except (ValueError, TypeError, OverflowError):  # ragged, or not numbers
        return None
    if array.ndim == 0 or array.size < INLINE_LIMIT or array.dtype not in (np.int64, np.float64, np.bool_):
        return None
    return array


def _unpack(value, moved: dict[str, torch.Tensor], path: str):
    """Inverse of ``_pack``: markers replaced by the values they stand for."""
    if isinstance(value, list):
        return [_unpack(item, moved, path) for item in value]
    if not isinstance(value, dict):
        return value
    if MARKER not in value:
        return {key: _unpack(item, moved, path) for key, item in value.items()}
    name = value[MARKER]
    if name not in moved:
        raise InputError(f"{path}: its state refers to the tensor {name!r}, which the file does not hold")
    tensor = moved[name]
    kind = value.get("as")
    if kind == "tensor":
        return tensor
    if kind == "ndarray":
        return tensor.numpy()
    if kind == "list":
        return tensor.numpy().tolist()
    if kind == "records":
        keys, rows = value["keys"], tensor.numpy().tolist()
        if not value.get("masked"):
            return [dict(zip(keys, row, strict=True)) for row in rows]
        present = moved[f"{name}:present"].numpy().tolist()
        return [
            {k: v for k, v, here in zip(keys, row, mask, strict=True) if here}
            for row, mask in zip(rows, present, strict=True)
        ]
    raise InputError(f"{path}: unknown kind {kind!r} of the stored state value {name!r}")


# ---------------------------------------------------------------------------- Adam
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
