"""Typed configs (dataclasses) <-> plain dicts and ROS 2 parameter files.

The dataclass is the source of truth for names, types and defaults; config/<node>.yaml mirrors
it in the `ros__parameters` layout that `--ros-args --params-file` reads, and nodes declare one
ROS parameter per field (see S2LNode.declare_config)."""

from __future__ import annotations

import dataclasses
import numbers
import typing
from pathlib import Path

import numpy as np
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


def field_names(cls) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def from_dict(cls, data: dict | None, source: str = "config", *, tolerate: set[str] = frozenset()):
    """Build `cls` from a (partial) nested dict; unknown keys (other than `tolerate`, the fields
    of other configs sharing the same file) and wrong types raise ValueError naming the source
    and the field."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{source}: must be a mapping, got {data!r}")
    names = field_names(cls)
    unknown = sorted(set(data) - names - set(tolerate))
    if unknown:
        raise ValueError(f"{source}: unknown field(s) {', '.join(unknown)} (known: {', '.join(sorted(names))})")
    data = {k: v for k, v in data.items() if k in names}
    hints = typing.get_type_hints(cls)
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
        args = typing.get_args(hint)
        fixed = len(args) > 1 and args[1] is not Ellipsis
        if not isinstance(value, (list, tuple)) or (fixed and len(value) != len(args)):
            size = f"{len(args)} values" if fixed else "values"
            raise ValueError(f"{where}: expected a list of {size}, got {value!r}")
        return tuple(_coerce(args[0], v, where) for v in value)
    if hint is float and isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
        return float(value)
    if hint is int and isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)):
        return int(value)
    if hint is bool and isinstance(value, np.bool_):
        return bool(value)
    if hint in (bool, int, float, str) and not (isinstance(value, hint) and not (hint is int and isinstance(value, bool))):
        raise ValueError(f"{where}: expected {hint.__name__}, got {value!r}")
    return value


def check_types(config, prefix: str) -> None:
    """For a config built in code (not from a file): ValueError naming the first field whose
    value is not of its declared type (a string for a number fails later, deep in the code that
    uses it); a number of another kind (an int for a float, numpy's) becomes the declared one.
    Nested configs check their own."""
    hints = typing.get_type_hints(type(config))
    for field in dataclasses.fields(config):
        hint = hints[field.name]
        if not dataclasses.is_dataclass(hint):
            # (the frozen configs too: this runs in their __post_init__)
            object.__setattr__(config, field.name, _coerce(hint, getattr(config, field.name), prefix + field.name))


def check_signs(config, prefix: str, positive=(), non_negative=()) -> None:
    """ValueError naming the first of `config`'s fields that is not > 0 (`positive`) or not
    >= 0 (`non_negative`): such a value crashes a run, hangs it, or runs it on nonsense."""
    for names, ok, need in ((positive, lambda v: v > 0, "> 0"), (non_negative, lambda v: v >= 0, ">= 0")):
        for name in names:
            if not ok(getattr(config, name)):
                raise ValueError(f"{prefix}{name} must be {need}, got {getattr(config, name)}")


def whole_multiple(value: float, unit: float, message: str) -> int:
    """value / unit as an int, or ValueError(message) if it is not a positive whole number."""
    if not unit > 0:
        raise ValueError(message)
    ratio = value / unit
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(message)
    return round(ratio)


def load_ros_yaml(cls, path: str | Path, node_name: str, *, beside: type | None = None):
    """The config of `node_name` in a ROS 2 parameter file (missing fields keep defaults).
    beside: the other config the node's section also holds (the node's own fields beside the
    core's, or the other way round), whose fields are left to it; any other field is an error."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid YAML: {err}") from None
    node = doc.get(node_name, doc.get(f"/{node_name}")) if isinstance(doc, dict) else None
    params = (node.get("ros__parameters") or {}) if isinstance(node, dict) else None
    if not isinstance(params, dict):
        raise ValueError(f"{path}: no '{node_name}: ros__parameters:' mapping (a ROS 2 parameter file of {node_name})")
    data = _nest({k: v for k, v in params.items() if k != "use_sim_time"})
    tolerate = (set(data) & field_names(beside)) - field_names(cls) if beside is not None else set()
    source = f"{path}:{node_name}"
    try:
        return from_dict(cls, data, source, tolerate=tolerate)
    except ValueError as err:  # a config's own check (a value out of range) names the field, not the file
        if str(err).startswith(source):
            raise
        raise ValueError(f"{source}: {err}") from None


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
