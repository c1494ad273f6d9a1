"""Typed configs (dataclasses) <-> plain dicts and ROS 2 parameter files.

The dataclass is the source of truth for names, types and defaults; config/<node>.yaml mirrors
it in the `ros__parameters` layout that `--ros-args --params-file` reads, and nodes declare one
ROS parameter per field (see S2LNode.declare_config)."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import yaml


def as_dict(config) -> dict:
    """Nested plain dict of a config (tuples as lists, as YAML and ROS parameters hold them)."""
    out = {}
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            value = as_dict(value)
        elif isinstance(value, tuple):
            value = list(value)
        out[field.name] = value
    return out


def from_dict(cls, data: dict | None, source: str = "config"):
    """Build `cls` from a (partial) nested dict; unknown keys and wrong types raise ValueError
    naming the source and the field."""
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{source}: unknown field(s) {', '.join(unknown)} (known: {', '.join(sorted(names))})")
    values = {}
    for name, value in data.items():
        hint = hints[name]
        where = f"{source}.{name}"
        if dataclasses.is_dataclass(hint):
            values[name] = from_dict(hint, value, where)
        else:
            values[name] = _coerce(hint, value, where)
    return cls(**values)


def _coerce(hint, value, where: str):
    origin = typing.get_origin(hint)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"{where}: expected a list, got {value!r}")
        (item,) = typing.get_args(hint)[:1]
        return tuple(_coerce(item, v, where) for v in value)
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint in (bool, int, float, str) and not (isinstance(value, hint) and not (hint is int and isinstance(value, bool))):
        raise ValueError(f"{where}: expected {hint.__name__}, got {value!r}")
    return value


def load_ros_yaml(cls, path: str | Path, node_name: str):
    """The config of `node_name` in a ROS 2 parameter file (missing fields keep defaults)."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML: {err}") from None
    section = (doc.get(node_name) or doc.get(f"/{node_name}") or {}).get("ros__parameters", {})
    section = {k: v for k, v in section.items() if k != "use_sim_time"}
    return from_dict(cls, _nest(section), f"{path}:{node_name}")


def _nest(params: dict) -> dict:
    """ROS parameter files may write nested fields either nested or with dotted names."""
    out: dict = {}
    for key, value in params.items():
        target = out
        *parents, leaf = key.split(".")
        for p in parents:
            target = target.setdefault(p, {})
        target[leaf] = _nest(value) if isinstance(value, dict) else value
    return out


def to_ros_yaml(node_name: str, config) -> str:
    return yaml.safe_dump({node_name: {"ros__parameters": as_dict(config)}}, sort_keys=False)
