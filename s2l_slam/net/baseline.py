"""The simple baseline S2L-Net must beat: per direction, the strongest energyscape peak, if it
is at least `threshold_db`, else no return (+inf)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2l_slam.conventions import (
    ENERGYSCAPE_RANGE_BINS,
    ENERGYSCAPE_RANGE_MAX,
    ENERGYSCAPE_RANGE_MIN,
)
from s2l_slam.evaluation.net_metrics import best_threshold

BIN_WIDTH = (ENERGYSCAPE_RANGE_MAX - ENERGYSCAPE_RANGE_MIN) / ENERGYSCAPE_RANGE_BINS


@dataclass(frozen=True)
class BaselineConfig:
    threshold_db: float | None = None
    """Minimum peak energy (dB) for a return. None: fit it on the evaluated data itself
    (`fit_threshold`), which gives the baseline its best chance."""


def column_peaks(energyscapes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, A, R) energyscapes -> (peak range m at the bin centre, peak energy), each (N, A)."""
    e = np.asarray(energyscapes, dtype=np.float32)
    best = e.argmax(axis=-1)
    peak = np.take_along_axis(e, best[..., None], -1)[..., 0]
    return ENERGYSCAPE_RANGE_MIN + (best + 0.5) * BIN_WIDTH, peak


def baseline_ranges(energyscapes: np.ndarray, threshold_db: float) -> np.ndarray:
    """(N, A) ranges: the strongest peak per direction where it reaches threshold_db."""
    ranges, peak = column_peaks(energyscapes)
    return np.where(peak >= threshold_db, ranges, np.inf)


def fit_threshold(energyscapes: np.ndarray, true_ranges: np.ndarray) -> float:
    """The peak threshold (dB) that gets the most beams right (net_metrics.best_threshold)."""
    ranges, peak = column_peaks(energyscapes)
    return best_threshold(peak, ranges, true_ranges)
