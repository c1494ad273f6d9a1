"""`evaluate`: S2L-Net and the baseline on the same energyscapes, with the metrics of
s2l_slam.evaluation.net_metrics (baseline keys prefixed `baseline_`) and the network's latency
(batch 1, CPU) as latency_ms_p50 / latency_ms_p99, in the inference precision it reports."""

from __future__ import annotations

import time

import numpy as np

from s2l_slam.evaluation.net_metrics import scan_metrics, within_10cm_by_range
from s2l_slam.net.baseline import BaselineConfig, baseline_ranges, fit_threshold
from s2l_slam.net.convert import ConvertConfig
from s2l_slam.net.model import S2LNet
from s2l_slam.net.predict import Predictor


def latency_ms(predictor: Predictor, energyscapes: np.ndarray, repeats: int) -> list[float]:
    """Wall-clock ms of single-energyscape predictions (after one warm-up call)."""
    predictor(energyscapes[0])
    samples = []
    for i in range(repeats):
        start = time.perf_counter()
        predictor(energyscapes[i % len(energyscapes)])
        samples.append((time.perf_counter() - start) * 1e3)
    return samples


def evaluate(
    model: S2LNet,
    energyscapes: np.ndarray,
    true_ranges: np.ndarray,
    convert: ConvertConfig = ConvertConfig(),
    baseline: BaselineConfig = BaselineConfig(),
    batch_size: int = 64,
    latency_repeats: int = 100,
    precision: str = "auto",
) -> dict[str, float]:
    """Metrics of `model` on (N, A, R) dB energyscapes against (N, A) true ranges."""
    energyscapes = np.asarray(energyscapes)
    if len(energyscapes) != len(true_ranges) or not len(energyscapes):
        raise ValueError(
            f"evaluate: {len(energyscapes)} energyscapes and {len(true_ranges)} true scans; "
            "need the same, non-zero number"
        )
    predictor = Predictor(model, convert, precision)
    predicted = np.concatenate([
        predictor(energyscapes[i:i + batch_size])[0]
        for i in range(0, len(energyscapes), batch_size)
    ])
    threshold = baseline.threshold_db
    if threshold is None:
        threshold = fit_threshold(energyscapes, true_ranges)
    baseline_predicted = baseline_ranges(energyscapes, threshold)
    metrics = scan_metrics(predicted, true_ranges)
    metrics["within_10cm_by_range"] = within_10cm_by_range(predicted, true_ranges)
    base = scan_metrics(baseline_predicted, true_ranges)
    base["within_10cm_by_range"] = within_10cm_by_range(baseline_predicted, true_ranges)
    metrics.update({f"baseline_{k}": v for k, v in base.items()})
    metrics["baseline_threshold_db"] = threshold
    metrics["confidence_threshold"] = convert.threshold
    ms = latency_ms(predictor, energyscapes, latency_repeats)
    metrics["latency_ms_p50"] = float(np.percentile(ms, 50))
    metrics["latency_ms_p99"] = float(np.percentile(ms, 99))
    metrics["samples"] = len(energyscapes)
    metrics["precision"] = predictor.precision
    return metrics
