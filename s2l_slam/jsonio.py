"""Strict JSON for the files users read with any parser: RFC 8259 has no NaN or infinity, so an
undefined number (a metric with nothing to measure) is written as null, and read back as NaN."""

from __future__ import annotations

import json
import math


def to_json(obj, **kwargs) -> str:
    """json.dumps with every non-finite float as null (kwargs: indent, sort_keys, ...)."""
    return json.dumps(_finite(obj), allow_nan=False, **kwargs)


def numbers_from_json(values: dict) -> dict:
    """A flat dict read from such a file with its nulls back as NaN."""
    return {k: math.nan if v is None else v for k, v in values.items()}


def _finite(obj):
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj
