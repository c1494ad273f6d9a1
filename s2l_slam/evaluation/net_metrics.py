"""Scan-prediction metrics (pure numpy), pooled over all beams of all samples.

Inputs are predicted and true ranges (N samples, A beams) in metres on the shared azimuth grid,
+inf = no return. A beam "has a return" when its range is finite and at most RANGE_CLASS_MAX
(5 m); true ranges must not be NaN. A predicted NaN (no valid reading: the model sure of neither)
counts as predicting no return, as it puts no point in a map; unsure_fraction says how many
beams are NaN (at a high confidence threshold most no-returns are, and no_return_recall then
counts beams that say nothing as rightly empty).

- within_5cm / within_10cm: fraction of truly returning beams whose prediction is a return at
  most 5 / 10 cm away (a missed return counts as a miss).
- mae_m: mean |predicted - true| over truly returning beams predicted as returns; `misses`
  counts the truly returning beams predicted as no return.
- detect_precision / detect_recall / detect_f1 / detect_mcc: return vs no return, a return being
  the positive class; no_return_recall = specificity (true no-returns predicted as no return);
  return_fraction = fraction of beams that truly have a return.
- chamfer_m: per sample, the mean of the two directed mean nearest-neighbour distances between
  the predicted and the true points (beam endpoints in the sensor plane), averaged over the
  samples where both sets are non-empty; chamfer_empty_true / chamfer_empty_pred count the
  samples left out because that set was empty (a sample may count in both).
- within_10cm_by_range: within_10cm over the truly returning beams in each one-metre band of
  the true range ("0-1m" ... "4-5m"), where a sonar's echoes grow weak.
Ratios with an empty denominator are NaN.
"""

from __future__ import annotations

import numpy as np

from s2l_slam.conventions import RANGE_CLASS_MAX, azimuths

# Samples per block in the chamfer computation: bounds the (block, A, A) distance array.
_CHAMFER_BLOCK = 64


def has_return(ranges: np.ndarray) -> np.ndarray:
    r = np.asarray(ranges, dtype=np.float64)
    return np.isfinite(r) & (r <= RANGE_CLASS_MAX)


def _ratio(num: float, den: float) -> float:
    return float(num) / float(den) if den else float("nan")


def scan_metrics(predicted: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """All metrics above for (N, A) predicted and true ranges."""
    predicted = np.asarray(predicted, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    if predicted.shape != true.shape or predicted.ndim != 2:
        raise ValueError(
            f"scan metrics: predicted {predicted.shape} and true {true.shape} ranges must both "
            "be (samples, beams)"
        )
    if np.isnan(true).any():
        raise ValueError("scan metrics: true ranges contain NaN")
    t_ret, p_ret = has_return(true), has_return(predicted)
    both = t_ret & p_ret
    error = np.abs(predicted[both] - true[both])
    n_true = int(t_ret.sum())
    tp, fp = int(both.sum()), int((p_ret & ~t_ret).sum())
    fn, tn = int((t_ret & ~p_ret).sum()), int((~t_ret & ~p_ret).sum())
    precision, recall = _ratio(tp, tp + fp), _ratio(tp, tp + fn)
    mcc_den = np.sqrt(float(tp + fp) * (tp + fn) * (tn + fp) * (tn + fn))
    return {
        "within_5cm": _ratio((error <= 0.05).sum(), n_true),
        "within_10cm": _ratio((error <= 0.10).sum(), n_true),
        "mae_m": float(error.mean()) if error.size else float("nan"),
        "misses": fn,
        "detect_precision": precision,
        "detect_recall": recall,
        "detect_f1": _ratio(2 * tp, 2 * tp + fp + fn),
        "detect_mcc": _ratio(tp * tn - fp * fn, mcc_den),
        "no_return_recall": _ratio(tn, tn + fp),
        "return_fraction": _ratio(n_true, true.size),
        "unsure_fraction": _ratio(np.isnan(predicted).sum(), predicted.size),
        **chamfer(predicted, true),
    }


def within_10cm_by_range(predicted: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """within_10cm per one-metre band of the true range (see the module docstring)."""
    predicted, true = np.asarray(predicted, dtype=np.float64), np.asarray(true, dtype=np.float64)
    returns = has_return(true)
    both = returns & has_return(predicted)
    close = np.zeros_like(returns)
    close[both] = np.abs(predicted[both] - true[both]) <= 0.10
    band = np.floor(np.where(returns, true, 0.0)).clip(0, RANGE_CLASS_MAX - 1)
    edges = range(int(RANGE_CLASS_MAX))
    return {f"{lo}-{lo + 1}m": _ratio((close & (band == lo)).sum(), (returns & (band == lo)).sum())
            for lo in edges}


def best_threshold(scores: np.ndarray, ranges: np.ndarray, true: np.ndarray,
                   candidates: int = 64) -> float:
    """The score threshold that gets the most beams right, among quantiles of the scores: a
    beam is predicted as a return at `ranges` where its score reaches the threshold, and it is
    right when it is a true return found within 10 cm or a true no-return left empty."""
    scores = np.asarray(scores, dtype=np.float64)
    returns = has_return(true)
    close = returns & (np.abs(np.where(returns, ranges - true, np.inf)) <= 0.10)
    thresholds = np.unique(np.quantile(scores, np.linspace(0.0, 1.0, candidates),
                                       method="inverted_cdf"))  # actual scores
    above = scores[None] >= thresholds.reshape((-1,) + (1,) * scores.ndim)
    axes = tuple(range(1, above.ndim))
    right = (above & close).sum(axes) + (~above & ~returns).sum(axes)
    return float(thresholds[int(right.argmax())])


def _points(ranges: np.ndarray) -> np.ndarray:
    """(N, A) ranges -> (N, A, 2) beam endpoints (NaN where there is no return)."""
    r = np.where(has_return(ranges), ranges, np.nan)
    az = azimuths()[: ranges.shape[1]]
    return np.stack([r * np.cos(az), r * np.sin(az)], axis=-1)


def chamfer(predicted: np.ndarray, true: np.ndarray) -> dict[str, float]:
    """chamfer_m, chamfer_empty_true, chamfer_empty_pred (see the module docstring)."""
    p_ret, t_ret = has_return(predicted), has_return(true)
    per_sample = []
    for start in range(0, len(true), _CHAMFER_BLOCK):
        block = slice(start, start + _CHAMFER_BLOCK)
        pp, tt = _points(predicted[block]), _points(true[block])
        d = np.linalg.norm(pp[:, :, None, :] - tt[:, None, :, :], axis=-1)  # (n, A_pred, A_true)
        d = np.where(np.isnan(d), np.inf, d)
        pm, tm = p_ret[block], t_ret[block]
        with np.errstate(invalid="ignore", divide="ignore"):
            pred_to_true = np.where(pm, d.min(axis=2), 0.0).sum(1) / pm.sum(1)
            true_to_pred = np.where(tm, d.min(axis=1), 0.0).sum(1) / tm.sum(1)
        per_sample.append(0.5 * (pred_to_true + true_to_pred))
    values = np.concatenate(per_sample) if per_sample else np.zeros(0)
    valid = p_ret.any(1) & t_ret.any(1)
    return {
        "chamfer_m": float(values[valid].mean()) if valid.any() else float("nan"),
        "chamfer_empty_true": int((~t_ret.any(1)).sum()),
        "chamfer_empty_pred": int((~p_ret.any(1)).sum()),
    }
