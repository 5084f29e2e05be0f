"""One config system: typed dataclass trees, loaded from YAML/JSON, overridden with ``a.b=v``.

Every run's settings are a tree of dataclasses (the fitter's ``coin_warp.fit.config.FitConfig``,
the prior's ``coin_warp.prior.train_config.TrainConfig``). This module turns such a tree into
plain data and back, strictly: an unknown key or a value of the wrong type is an InputError
naming its dotted path, never a silently ignored setting.

    config = load_config(FitConfig, "run/config.json", ["stages.1.lr=0.005", "seed=3"])
    write_resolved(config, "run/config.json", provenance={...})

Overrides address list items by index (``stages.0.steps=10``) and dict entries by key
(``stages.2.terms.hsr=0``); a value is parsed as YAML (``1e-3``, ``true``, ``[1, 2]``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from coin_warp.validate import InputError

C = TypeVar("C")


def to_data(value: Any) -> Any:
    """A dataclass tree -> JSON-able dicts, lists and scalars (tuples become lists)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_data(getattr(value, f.name)) for f in dataclasses.fields(value) if f.init}
    if isinstance(value, dict):
        return {str(k): to_data(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_data(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return value.item()
    return value


def from_data(cls: type[C], data: Any, path: str = "") -> C:
    """Build ``cls`` (a dataclass) from plain data, checking every key and type on the way."""
    return _convert(cls, data, path or cls.__name__)


def _convert(kind: Any, data: Any, path: str) -> Any:
    if dataclasses.is_dataclass(kind):
        if isinstance(data, kind):
            return data
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a mapping of {kind.__name__}'s fields, got {type(data).__name__}")
        hints = typing.get_type_hints(kind)
        fields = {f.name: f for f in dataclasses.fields(kind) if f.init}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise InputError(f"{path}: unknown keys {unknown} (expected among {sorted(fields)})")
        values = {name: _convert(hints[name], value, f"{path}.{name}") for name, value in data.items()}
        return kind(**values)
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        if data is None and type(None) in args:
            return None
        errors = []
        for option in (a for a in args if a is not type(None)):
            try:
                return _convert(option, data, path)
            except InputError as error:
                errors.append(str(error))
        raise InputError(errors[0] if len(errors) == 1 else f"{path}: {data!r} matches none of {args}")
    if origin in (list, tuple):
        if not isinstance(data, (list, tuple)):
            raise InputError(f"{path}: expected a list, got {data!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(data) != len(args):
                raise InputError(f"{path}: expected {len(args)} items, got {len(data)}")
            return tuple(_convert(a, v, f"{path}.{i}") for i, (a, v) in enumerate(zip(args, data, strict=False)))
        item = args[0] if args else Any
        items = [_convert(item, v, f"{path}.{i}") for i, v in enumerate(data)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(data, dict):
            raise InputError(f"{path}: expected a mapping, got {data!r}")
        value_kind = args[1] if args else Any
        return {str(k): _convert(value_kind, v, f"{path}.{k}") for k, v in data.items()}
    if kind is Any:
        return data
    if kind is bool:
        if not isinstance(data, bool):
            raise InputError(f"{path}: expected true or false, got {data!r}")
        return data
    if kind is int:
        if isinstance(data, bool) or not isinstance(data, int):
            raise InputError(f"{path}: expected an integer, got {data!r}")
        return data
    if kind is float:
        if isinstance(data, bool) or not isinstance(data, (int, float)):
            raise InputError(f"{path}: expected a number, got {data!r}")
        return float(data)
    if kind is str:
        if not isinstance(data, str):
            raise InputError(f"{path}: expected a string, got {data!r}")
        return data
    return data


def read_file(path: str | os.PathLike) -> dict:
    """A YAML or JSON file's top-level mapping (a resolved config.json's ``config`` key if present)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"--config: {path} is a folder; expected a .yaml or .json file")
    if not path.is_file():
        raise InputError(f"--config: no file {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as error:
        raise InputError(f"--config: {path} is not YAML or JSON ({str(error).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise InputError(f"--config: {path} holds {type(data).__name__}, expected a mapping of settings")
    if "config" in data and "provenance" in data:  # a resolved config written beside a result
        data = data["config"]
    return data


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...]) -> dict:
    """``data`` (plain, as from ``to_data``) with each ``a.b.c=value`` applied, in order."""
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set: expected KEY=VALUE (e.g. stages.0.steps=10), got {item!r}")
        value = _parse_value(raw)
        parts = key.strip().split(".")
        node = data
        for depth, part in enumerate(parts):
            last = depth == len(parts) - 1
            where = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                if not part.lstrip("-").isdigit() or not -len(node) <= int(part) < len(node):
                    raise InputError(f"--set {key}: {where} expected an index below {len(node)}, got {part!r}")
                index = int(part)
                if last:
                    node[index] = value
                else:
                    node = node[index]
            elif isinstance(node, dict):
                if last:
                    node[part] = value
                elif part not in node:
                    raise InputError(f"--set {key}: no setting {where} (expected among {sorted(node)})")
                else:
                    node = node[part]
            else:
                raise InputError(f"--set {key}: {'.'.join(parts[:depth])} is a value, not a group of settings")
    return data


def _parse_value(raw: str) -> Any:
    """A --set value as YAML, and "5e-3" as the number YAML 1.1 would leave as a string."""
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        return raw
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def load_config(cls: type[C], path=None, overrides=(), *, base: C | None = None, name: str = "config") -> C:
    """``cls`` from ``base`` (or its defaults), then the file at ``path``, then ``overrides``.

    A file's settings replace the defaults key by key at the top level (a file that names
    ``stages`` gives all the stages); overrides then change single values anywhere.
    """
    data = to_data(base if base is not None else cls())
    if path is not None:
        data.update(read_file(path))
    return from_data(cls, apply_overrides(data, list(overrides)), name)


def write_resolved(config: Any, path: str | os.PathLike, provenance: dict | None = None) -> None:
    """Write ``{"config": ..., "provenance": ...}`` as JSON (temporary file, then rename)."""
    from coin_warp.atomic import atomic_path

    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump({"config": to_data(config), "provenance": provenance or {}}, f, indent=1)


__all__ = ["apply_overrides", "from_data", "load_config", "read_file", "to_data", "write_resolved"]
