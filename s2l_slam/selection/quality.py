"""How far a LiDAR scan can be trusted, measured from the scan itself (and, when there is one,
from the predicted scan on the same grid), so that no smoke detector is needed.

Smoke fails a first-echo LiDAR in several ways (docs/SIMULATOR.md), and each has a measure:

- valid fraction: beams with a return. Reported, not scored (but a scan with no valid reading at
  all, every beam NaN, is a LiDAR that measures nothing, and scores 0): a hall larger than the LiDAR's
  range leaves as many beams empty as smoke that absorbs them would (a 30 x 20 m hall with a
  10 m LiDAR: a third of its clean scans under 40 %, and the switch sent predictions there), and
  an echo absorbed where the sonar sees a surface is the contradicted fraction's. On the shipped
  worlds it never caught a scan the other measures did not (the office's, eval_lab's and
  eval_ring's valid fractions never fall under 0.7; eval_hall's s2l_smoke and fusion_smoke runs
  came out the same to the byte without it).
- clutter fraction: beams returning closer than `clutter_range`. Seen from inside, smoke
  backscatter forms a ring of false returns a few tenths of a metre around the sensor. A clean
  scan has that many beams that close only when a surface fills the sensor's whole front within
  clutter_range / sqrt(2) (a wall at distance d covers 2 acos(d / r) of the field of view within
  range r), which a moving robot never has.
- weak-echo fraction: returns far weaker than any surface the LiDAR is built to see would give
  at their range. A Lambertian target returns power proportional to reflectance / range^2, and
  the detection threshold is what the dimmest specified target gives at range_max; so with
  intensity = received power over the threshold (as the simulator's LiDAR reports it), a
  surface at range r has intensity >= (range_max / r)^2. Smoke backscatter only just clears the
  threshold wherever it is, so a smoke echo is weak for its range, whether it is the ring around
  the sensor or a pseudo-wall at the edge of smoke seen from outside (which the other measures
  miss). Needs intensities on that scale: `weak_echo_level` 0 turns it off.
- contradicted fraction: of the beams where the predicted scan has a return, those where the
  LiDAR returns nearer by more than `agreement_tolerance`, or not at all. The sonar is not
  blinded by smoke, so a LiDAR that sees a surface in front of the predicted one is seeing smoke
  (seen from outside, smoke makes a pseudo-wall at its edge), and a LiDAR that misses a surface
  the sonar sees within its few metres has had the echo absorbed. Only the prediction's returns
  within the LiDAR's reach count (range_max less the tolerance: a LiDAR of 3.5 m rightly sees
  nothing of a wall at 4 m): where it has none it says nothing (the network may simply be unsure).

Each measure maps to a score in [0, 1] (1 at or better than its `good` level, 0 at or worse
than its `bad` level, linear in between); the quality is the lowest score.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class QualityConfig:
    """Levels of the LiDAR quality measures (fractions are of the scan's beams)."""

    clutter_range: float = 0.8
    """m: a return closer than this counts as clutter (the smoke backscatter ring lies within it)."""
    clutter_fraction_good: float = 0.25
    """Clutter fraction up to which the scan is fully trusted (a side wall at the robot's usual
    clearance covers less than this)."""
    clutter_fraction_bad: float = 0.5
    """Clutter fraction from which the scan is not trusted at all (a surface across the whole
    front within clutter_range / sqrt(2))."""
    weak_echo_level: float = 0.5
    """A return with intensity * (range / range_max)^2 below this (half the brightness of the
    dimmest specified target at that range) is a smoke echo; 0 disables the measure (for a
    LiDAR whose intensities are not received power over its detection threshold)."""
    weak_fraction_good: float = 0.25
    """Weak-echo fraction up to which the scan is fully trusted (clean air has none; a scan
    that glances into smoke from outside keeps most of its beams, and the SLAM is better off
    with them than with a prediction of shorter reach; fusion drops the weak ones per beam)."""
    weak_fraction_bad: float = 0.5
    """Weak-echo fraction from which the scan is not trusted at all (most of it is smoke)."""
    agreement_tolerance: float = 0.3
    """m: a LiDAR return within this of the predicted one agrees with it (the prediction's
    range error is well under it)."""
    contradicted_fraction_good: float = 0.2
    """Contradicted fraction up to which the scan is fully trusted (the prediction's own errors)."""
    contradicted_fraction_bad: float = 0.5
    """Contradicted fraction from which the scan is not trusted at all."""
    min_compared_beams: int = 20
    """The contradicted fraction counts only with at least this many predicted returns."""

    def __post_init__(self) -> None:
        for measure in ("clutter", "weak", "contradicted"):
            good, bad = getattr(self, f"{measure}_fraction_good"), getattr(self, f"{measure}_fraction_bad")
            if not 0.0 <= good < bad <= 1.0:
                raise ValueError(f"selector.quality: need 0 <= {measure}_fraction_good ({good}) < "
                                 f"{measure}_fraction_bad ({bad}) <= 1")
        for name in ("clutter_range", "weak_echo_level", "agreement_tolerance"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"selector.quality.{name} must be >= 0, got {getattr(self, name)}")
        if self.min_compared_beams < 1:
            raise ValueError(f"selector.quality.min_compared_beams must be >= 1, got {self.min_compared_beams}")


@dataclass(frozen=True)
class LidarQuality:
    valid_fraction: float
    """Reported only (see the module's docstring)."""
    clutter_fraction: float
    weak_fraction: float
    """NaN without intensities (or with the measure off)."""
    contradicted_fraction: float
    """NaN without a prediction with enough returns to compare."""
    disagreement: float
    """Mean |lidar - predicted| (m) over the beams where both return; NaN if there are none."""
    quality: float
    """The combined score in [0, 1]; 1 = trusted."""


def contradicted(lidar: np.ndarray, predicted: np.ndarray, tolerance: float) -> np.ndarray:
    """Per beam: the prediction has a return and the LiDAR returns nearer by more than
    `tolerance`, or not at all."""
    with np.errstate(invalid="ignore"):
        nearer = lidar < predicted - tolerance
    return np.isfinite(predicted) & (nearer | ~np.isfinite(lidar))


def agrees(lidar: np.ndarray, predicted: np.ndarray, tolerance: float) -> np.ndarray:
    """Per beam: both return, within `tolerance` of each other."""
    with np.errstate(invalid="ignore"):
        return np.abs(lidar - predicted) <= tolerance


def weak_echoes(ranges: np.ndarray, intensities: np.ndarray, range_max: float, level: float) -> np.ndarray:
    """Per beam: a return weaker than `level` times the dimmest specified target at its range."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(ranges) & (intensities * (ranges / range_max) ** 2 < level)


def _score(value: float, good: float, bad: float) -> float:
    return float(np.clip((value - bad) / (good - bad), 0.0, 1.0))


def measure(
    lidar: np.ndarray,
    predicted: np.ndarray | None,
    config: QualityConfig,
    intensities: np.ndarray | None = None,
    range_max: float = math.inf,
) -> LidarQuality:
    """Quality of a LiDAR scan (ranges, +inf = no return, NaN = invalid; its intensities and
    range_max for the weak-echo measure and the prediction's returns it can see), optionally
    against the predicted scan on the same beams."""
    lidar = np.asarray(lidar, dtype=np.float64)
    valid = np.isfinite(lidar)
    valid_fraction = float(valid.mean())
    with np.errstate(invalid="ignore"):
        clutter_fraction = float((lidar < config.clutter_range).mean())
    scores = [_score(clutter_fraction, config.clutter_fraction_good, config.clutter_fraction_bad)]
    if np.isnan(lidar).all():
        scores.append(0.0)
    weak_fraction = float("nan")
    if intensities is not None and config.weak_echo_level > 0.0 and math.isfinite(range_max):
        weak_fraction = float(weak_echoes(lidar, np.asarray(intensities, float), range_max, config.weak_echo_level).mean())
        scores.append(_score(weak_fraction, config.weak_fraction_good, config.weak_fraction_bad))
    contradicted_fraction = disagreement = float("nan")
    if predicted is not None:
        with np.errstate(invalid="ignore"):
            seen = np.asarray(predicted, dtype=np.float64) < range_max - config.agreement_tolerance
        predicted = np.where(seen, predicted, np.inf)
        both = valid & np.isfinite(predicted)
        if both.any():
            disagreement = float(np.abs(lidar[both] - predicted[both]).mean())
        compared = int(np.isfinite(predicted).sum())
        if compared >= config.min_compared_beams:
            contradicted_fraction = float(contradicted(lidar, predicted, config.agreement_tolerance).sum() / compared)
            scores.append(
                _score(contradicted_fraction, config.contradicted_fraction_good, config.contradicted_fraction_bad)
            )
    return LidarQuality(valid_fraction, clutter_fraction, weak_fraction, contradicted_fraction, disagreement, min(scores))
