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
from s2l_slam.evaluation.net_metrics import has_return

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


def fit_threshold(energyscapes: np.ndarray, true_ranges: np.ndarray, candidates: int = 64) -> float:
    """The threshold (among quantiles of the column peaks) that gets the most beams right: a
    true return found within 10 cm, or a true no-return left empty."""
    ranges, peak = column_peaks(energyscapes)
    returns = has_return(true_ranges)
    close = returns & (np.abs(ranges - np.where(returns, true_ranges, 0.0)) <= 0.10)
    thresholds = np.unique(np.quantile(peak, np.linspace(0.0, 1.0, candidates)))
    above = peak[None] >= thresholds.reshape(-1, 1, 1)
    right = (above & close).sum((1, 2)) + (~above & ~returns).sum((1, 2))
    return float(thresholds[int(right.argmax())])
