"""The selector on a simulated run, without ROS: for its tests, its benchmark and for measuring
switch delays, switch counts and the degraded scans that reach /scan against ground truth.

Inputs come in the lock-step order (clock, smoke flag, LiDAR scan, then the predicted scan of
the same tick). The predicted scan is a stand-in for S2L-Net: the ideal ranges ray-cast from the
sonar's pose, up to the prediction's range limit, optionally spoiled (beams dropped, range
noise) to stand for a network's errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2l_slam import conventions
from s2l_slam.frames import Mounting
from s2l_slam.selection.selector import DEFAULT_GRID, Decision, Scan, Selector, SelectorConfig
from s2l_slam.sim.geometry import compose, ray_cast
from s2l_slam.sim.scenario import Scenario, SimFrame

CORRUPTED_BEAM_TOLERANCE = 0.1
"""m: a LiDAR beam is corrupted when it is this far from the true surface (or returns where
there is none, or misses one within range): ten times the LiDAR's range noise."""


@dataclass(frozen=True)
class StandInPredictor:
    """Ideal ranges from the sonar's origin on the shared grid, as S2L-Net is trained to give."""

    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """(x, y, yaw) of the sonar in base_link."""
    max_range: float = conventions.RANGE_CLASS_MAX
    dropout: float = 0.0
    """Fraction of returns randomly reported as no return."""
    range_noise: float = 0.0
    """m, standard deviation of Gaussian noise on the returns."""
    seed: int = 0
    """Seed of the spoiling noise."""

    def ranges(self, segments: np.ndarray, robot_pose, rng: np.random.Generator) -> np.ndarray:
        x, y, heading = compose(robot_pose, self.mount)
        ranges, _ = ray_cast(segments, (x, y), heading + conventions.azimuths(), self.max_range)
        ranges = ranges + self.range_noise * rng.standard_normal(len(ranges))
        ranges[rng.random(len(ranges)) < self.dropout] = np.inf
        return np.where(ranges < self.max_range, ranges, np.inf)


def corrupted_fraction(ranges: np.ndarray, range_max: float, surface: np.ndarray) -> float:
    """Ground truth: fraction of a scan's beams that say something wrong about the true
    `surface` ranges (+inf beyond the LiDAR's reach) seen from the LiDAR: a return off the
    surface, or no return (free up to range_max) where a surface lies within range_max. NaN
    beams say nothing and count as right."""
    ranges = np.asarray(ranges, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        off_surface = np.isfinite(ranges) & ~(np.abs(ranges - surface) <= CORRUPTED_BEAM_TOLERANCE)
        missed = np.isposinf(ranges) & (surface < range_max - CORRUPTED_BEAM_TOLERANCE)
    return float((off_surface | missed).mean())


@dataclass
class SelectionRun:
    """One row per LiDAR tick, and the decisions in order."""

    times: np.ndarray
    inside_smoke: np.ndarray
    lidar_corrupted: np.ndarray
    """Ground truth: fraction of the LiDAR scan's beams that are wrong."""
    published_corrupted: np.ndarray
    """Ground truth: the same for what went out on /scan for the tick; NaN if nothing did."""
    sources: list[str]
    """Per tick, the source of what went out on /scan for it ("none" if nothing did)."""
    decisions: list[Decision]

    @property
    def final(self):
        return self.decisions[-1].state

    def switch_times(self) -> list[float]:
        """Stamps (s) of the decisions that switched the source."""
        counts = [d.state.switches for d in self.decisions]
        return [d.state.stamp_ns * 1e-9 for d, a, b in zip(self.decisions[1:], counts, counts[1:]) if b != a]

    def degraded_published(self, min_corrupted: float) -> int:
        """Ground truth: published scans with at least `min_corrupted` of their beams wrong."""
        return int(np.count_nonzero(self.published_corrupted >= min_corrupted))


def lidar_message(frame: SimFrame, scenario: Scenario) -> Scan:
    lidar = scenario.config.lidar
    return Scan(
        stamp_ns=round(frame.time * 1e9),
        frame_id=conventions.FRAME_LIDAR,
        ranges=frame.scan.ranges,
        grid=DEFAULT_GRID,
        range_min=lidar.min_range,
        range_max=lidar.max_range,
        intensities=frame.scan.intensities,
    )


def run_selection(
    scenario: Scenario,
    config: SelectorConfig = SelectorConfig(),
    predictor: StandInPredictor | None = StandInPredictor(),
    lidar_until: float = math.inf,
    predictor_until: float = math.inf,
    max_scans: int | None = None,
) -> SelectionRun:
    """Drive `scenario` to its end (or `max_scans`) through a Selector; the LiDAR stops
    publishing after `lidar_until` s and the predictor after `predictor_until` s."""
    selector = Selector(config)
    selector.set_mount(conventions.FRAME_LIDAR, Mounting(scenario.config.lidar.mount))
    if predictor is not None:
        selector.set_mount(conventions.FRAME_SONAR, Mounting(predictor.mount))
    rng = np.random.default_rng(predictor.seed if predictor is not None else 0)
    rows, decisions, published = [], [], {}
    for frame in scenario.scans():
        stamp = round(frame.time * 1e9)
        tick = selector.clock(stamp)
        selector.smoke(stamp, frame.smoke_detected)
        if frame.time <= lidar_until:
            tick += selector.lidar(lidar_message(frame, scenario))
        if predictor is not None and frame.time <= predictor_until:
            ranges = predictor.ranges(scenario.world.segments, frame.true_pose, rng)
            prediction = Scan(stamp, conventions.FRAME_SONAR, ranges, DEFAULT_GRID, 0.0, predictor.max_range, np.ones(len(ranges)))
            tick += selector.predicted(prediction)
        decisions += tick
        published.update((d.scan.stamp_ns, d) for d in tick if d.scan is not None)
        rows.append((stamp, frame))
        if max_scans is not None and len(rows) >= max_scans:
            break
    sources, published_corrupted = [], []
    for stamp, frame in rows:
        out = published.get(stamp)
        sources.append(out.state.source if out else "none")
        surface = frame.scan.surface_ranges
        published_corrupted.append(corrupted_fraction(out.scan.ranges, out.scan.range_max, surface) if out else np.nan)
    lidar_max = scenario.config.lidar.max_range
    return SelectionRun(
        times=np.array([f.time for _, f in rows]),
        inside_smoke=np.array([f.smoke_density > 0.0 for _, f in rows]),
        lidar_corrupted=np.array([corrupted_fraction(f.scan.ranges, lidar_max, f.scan.surface_ranges) for _, f in rows]),
        published_corrupted=np.array(published_corrupted),
        sources=sources,
        decisions=decisions,
    )
