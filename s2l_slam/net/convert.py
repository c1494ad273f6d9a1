"""Range image (softmax over range classes per column) -> ranges and confidences (a LaserScan).

Per column: the most probable range class i gives the range (i + 0.5) cm (class_to_range);
its confidence is the probability mass within `window_bins` classes of it (0 = the paper's
rule: the probability of the argmax class alone). The column is a return when the confidence is
at least `threshold`. Otherwise, for the paper's 500 classes, its range is +inf (no return,
REP-117). With an explicit no-return class (the 501st; never the argmax's candidate) the model
can say so itself: +inf only where the no-return class holds at least `threshold` too, and NaN
(REP-117: no valid measurement) where the model is sure of neither, so that a consumer such as
the SLAM does not clear free space along a beam the model merely could not place. Confidences
go into intensities.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2l_slam.conventions import RANGE_CLASS_COUNT, class_to_range


@dataclass(frozen=True)
class ConvertConfig:
    threshold: float = 0.5
    """Minimum confidence for a return (and, with a no-return class, for +inf; below both NaN)."""
    window_bins: int = 2
    """Confidence = probability within this many range classes of the argmax (0: argmax only;
    a wider window suits a model trained with label smoothing, whose mass spreads over
    neighbouring classes)."""


def range_image_to_scan(
    probabilities: np.ndarray, config: ConvertConfig = ConvertConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """(..., A, K) class probabilities (K = 500 or 501) -> (ranges m, confidences), each
    (..., A) float32; below the threshold, ranges are +inf or NaN (see the module's doc)."""
    p = np.asarray(probabilities, dtype=np.float32)
    if p.shape[-1] not in (RANGE_CLASS_COUNT, RANGE_CLASS_COUNT + 1):
        raise ValueError(
            f"range image: expected {RANGE_CLASS_COUNT} or {RANGE_CLASS_COUNT + 1} classes on the "
            f"last axis, got shape {p.shape}"
        )
    if config.window_bins < 0:
        raise ValueError(f"convert config: window_bins must be >= 0, got {config.window_bins}")
    p_range = p[..., :RANGE_CLASS_COUNT]
    best = p_range.argmax(axis=-1)
    # the window's classes only (not a cumulative sum over all of them: this runs per scan)
    window = best[..., None] + np.arange(-config.window_bins, config.window_bins + 1)
    inside = (window >= 0) & (window < RANGE_CLASS_COUNT)
    confidence = np.where(
        inside, np.take_along_axis(p_range, np.clip(window, 0, RANGE_CLASS_COUNT - 1), -1), 0.0
    ).sum(axis=-1, dtype=np.float64)
    no_return = p[..., RANGE_CLASS_COUNT] >= config.threshold if p.shape[-1] > RANGE_CLASS_COUNT else True
    ranges = np.where(confidence >= config.threshold, class_to_range(best), np.where(no_return, np.inf, np.nan))
    return ranges.astype(np.float32), confidence.astype(np.float32)
