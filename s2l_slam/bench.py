"""`s2l bench`: the performance suite.

Every benchmark returns timing samples in milliseconds per metric; the report turns each into
`<component>.<metric>_ms.{p50,p90,p99}` (for example `sim.energyscape_ms.p50`). Scalar results
that are not timings (for example `graph.realtime_factor`) are reported as they are.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from s2l_slam.jsonio import to_json

# component -> "module:function"; the function takes `quick: bool` and returns
# {metric: list of milliseconds} or {metric: float} for scalar results.
BENCHMARKS: dict[str, str] = {
    "bag": "s2l_slam.bag.bench:run",
    "graph": "s2l_slam.pipeline:bench",
    "sim": "s2l_slam.sim.bench:run",
    "net": "s2l_slam.net.bench:run",
    "selector": "s2l_slam.selection.bench:run",
    "slam": "s2l_slam.slam.bench:run",
    "soak": "s2l_slam.slam.soak:run",
}
MODEL_BENCHMARKS = ("graph", "net")
"""The components that run S2L-Net: their function also takes `model` (weights; None: the shipped ones)."""


def percentiles(samples_ms) -> dict[str, float]:
    a = np.asarray(samples_ms, dtype=float)
    return {f"p{q}": float(np.percentile(a, q)) for q in (50, 90, 99)}


def timed(fn: Callable[[], object], repeats: int, warmup: int = 1) -> list[float]:
    """Wall-clock milliseconds of `repeats` calls of fn, after `warmup` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def run_benchmarks(components: list[str] | None = None, quick: bool = False, log=print,
                   model: str | Path | None = None) -> dict:
    report: dict[str, object] = {}
    for component, target in BENCHMARKS.items():
        if components and component not in components:
            continue
        module, func = target.split(":")
        options = {"model": model} if component in MODEL_BENCHMARKS else {}
        log(f"bench: {component} ..." + (f" (weights {model})" if model and options else ""))
        results = getattr(importlib.import_module(module), func)(quick=quick, **options)
        for metric, value in results.items():
            if isinstance(value, (int, float)):
                report[f"{component}.{metric}"] = float(value)
            else:
                for q, v in percentiles(value).items():
                    report[f"{component}.{metric}_ms.{q}"] = v
    return report


def write_report(report: dict, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(to_json(report, indent=2, sort_keys=True) + "\n")
