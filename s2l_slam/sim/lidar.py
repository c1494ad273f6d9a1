"""A 2D LiDAR on the shared azimuth grid, with smoke modelled as the real failure.

Powers are relative to the transmitted power and the receiver constant (they cancel in the
threshold). Along each beam, with optical depth tau(s) = integral of sigma from 0 to s:

- a Lambertian surface of reflectance rho at range r returns  rho / pi * exp(-2 tau(r)) / r^2;
- smoke backscatters: a range cell [s, s + L] (L the pulse length) returns
  integral of beta(s) * exp(-2 tau(s)) * O(s) / s^2 ds, with backscatter beta = sigma / S
  (S the lidar ratio) and O(s) = (1 - exp(-(s / s0)^2))^2 the transmitter/receiver overlap of a
  biaxial sensor, which hides the sensor's immediate surroundings. Turbulent smoke is patchy,
  so each cell's return fluctuates by a gamma-distributed factor of mean 1;
- the detection threshold is the return of a target of reflectance rho_min at the maximum range.

The sensor reports the first echo above the threshold: a smoke cell before the surface gives a
false return (at the power-weighted range of the cell), so dense smoke seen from outside makes
a pseudo-wall at its near edge and, from inside, a ring close to the sensor that moves with the
robot; a surface whose attenuated return falls under the threshold gives no return (+inf).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2l_slam import conventions
from s2l_slam.config import check_signs, whole_multiple
from s2l_slam.sim.geometry import compose, ray_cast
from s2l_slam.sim.world import World


@dataclass(frozen=True)
class LidarConfig:
    """The LiDAR itself (angles come from the shared grid in s2l_slam.conventions)."""

    rate_hz: float = 10.0
    """Scan rate (Hz)."""
    max_range: float = 10.0
    """Largest reported range (m); the detection threshold is set at this range."""
    min_range: float = 0.05
    """Echoes closer than this are not reported (m)."""
    range_noise: float = 0.01
    """Standard deviation of the range error of every return (m)."""
    mount: tuple[float, float, float] = (0.1, 0.0, 0.0)
    """Pose (x, y, yaw) of lidar_link in base_link (m, m, rad)."""
    surface_reflectance: float = 0.6
    """Lambertian reflectance of walls and furniture."""
    detection_reflectance: float = 0.1
    """Reflectance of a target that is just detected at max_range: fixes the threshold."""

    def __post_init__(self) -> None:
        check_signs(self, "lidar.", positive=("rate_hz", "max_range", "surface_reflectance", "detection_reflectance"),
                    non_negative=("min_range", "range_noise"))
        if not self.min_range < self.max_range:
            raise ValueError(f"lidar.min_range ({self.min_range}) must be below lidar.max_range ({self.max_range})")


@dataclass(frozen=True)
class SmokeConfig:
    """How smoke affects the LiDAR, and the smoke detector."""

    lidar_ratio: float = 50.0
    """Extinction-to-backscatter ratio S of the smoke (sr); backscatter beta = sigma / S."""
    pulse_length: float = 0.3
    """Range cell of one pulse, c * tau_pulse / 2 (m)."""
    overlap_range: float = 0.9
    """s0 of the overlap function O(s) = (1 - exp(-(s/s0)^2))^2 (m)."""
    fluctuation_shape: float = 3.0
    """Gamma shape k of the per-cell smoke return fluctuation (relative spread 1/sqrt(k))."""
    step: float = 0.05
    """Integration step along each beam (m); pulse_length must be a whole number of steps."""
    detector_threshold: float = 0.05
    """The smoke detector trips above this extinction coefficient at the robot (1/m)."""
    detector_delay: float = 2.0
    """Response delay of the smoke detector (s)."""

    def __post_init__(self) -> None:
        check_signs(self, "smoke.", positive=("lidar_ratio", "pulse_length", "overlap_range", "fluctuation_shape", "step"),
                    non_negative=("detector_threshold", "detector_delay"))


@dataclass(frozen=True, eq=False)
class LidarScan:
    """One scan on the shared grid, with the simulator's knowledge of what each beam saw."""

    ranges: np.ndarray
    """(181,) reported ranges (m), +inf for no return."""
    intensities: np.ndarray
    """(181,) received power over the detection threshold (>= 1 for returns, 0 for none)."""
    surface_ranges: np.ndarray
    """(181,) true distance to the first surface, +inf beyond max_range (ground truth)."""
    false_return: np.ndarray
    """(181,) bool: the return came from smoke, not a surface."""
    optical_depth: np.ndarray
    """(181,) tau along the beam up to its surface or max_range."""

    @property
    def true_return(self) -> np.ndarray:
        return np.isfinite(self.ranges) & ~self.false_return

    @property
    def looks_into_smoke(self) -> bool:
        """At least a tenth of the beams pass through smoke."""
        return bool(np.mean(self.optical_depth > 0.0) >= 0.1)

    @property
    def missing_return(self) -> np.ndarray:
        """A surface within range that gave no return."""
        return ~np.isfinite(self.ranges) & np.isfinite(self.surface_ranges)


class Lidar:
    """Scans a world from given robot poses."""

    def __init__(self, world: World, config: LidarConfig, smoke: SmokeConfig, rng: np.random.Generator):
        self.steps_per_cell = whole_multiple(
            smoke.pulse_length, smoke.step,
            f"smoke.pulse_length ({smoke.pulse_length}) must be a whole number of smoke.step ({smoke.step})",
        )
        self.world = world
        self.config = config
        self.smoke = smoke
        self.rng = rng
        self.threshold = config.detection_reflectance / math.pi / config.max_range**2
        n_cells = math.ceil(config.max_range / smoke.pulse_length)
        self.sample_ranges = (np.arange(n_cells * self.steps_per_cell) + 0.5) * smoke.step
        s = self.sample_ranges
        # Backscatter geometry per unit beta: overlap over range squared, times the step length.
        overlap = (1.0 - np.exp(-((s / smoke.overlap_range) ** 2))) ** 2
        self.sample_gain = overlap / s**2 * smoke.step

    def scan(self, robot_pose) -> LidarScan:
        """The scan a LiDAR on a robot at `robot_pose` (x, y, theta in world) sees now."""
        c = self.config
        x, y, heading = compose(robot_pose, c.mount)
        directions = heading + conventions.azimuths()
        surface, _ = ray_cast(self.world.segments, (x, y), directions, c.max_range)
        with np.errstate(divide="ignore"):
            surface_power = c.surface_reflectance / math.pi / surface**2  # 0 where there is no surface
        optical_depth = np.zeros(len(directions))
        false_range = np.full(len(directions), np.inf)
        false_power = np.zeros(len(directions))
        if self.world.smoke:
            s = self.sample_ranges
            sigma = self.world.smoke_along_rays((x, y), directions, self.smoke.step, len(s))
            sigma[s[None, :] > surface[:, None]] = 0.0  # nothing behind the surface counts
            step_depth = sigma * self.smoke.step
            optical_depth = step_depth.sum(axis=1)
            surface_power = surface_power * np.exp(-2.0 * optical_depth)
            smoky = np.flatnonzero(optical_depth > 0.0)
            if len(smoky):
                false_range[smoky], false_power[smoky] = self._smoke_echoes(sigma[smoky], step_depth[smoky])
        # Smoke cells lie before the surface (sigma is zeroed behind it), so a smoke echo is first.
        false_return = np.isfinite(false_range)
        detected = surface_power >= self.threshold
        ranges = np.where(false_return, false_range, np.where(detected, surface, np.inf))
        power = np.where(false_return, false_power, np.where(detected, surface_power, 0.0))
        ranges = ranges + c.range_noise * self.rng.standard_normal(len(ranges))
        too_close = ranges < c.min_range
        ranges[too_close] = np.inf
        power[too_close] = 0.0
        return LidarScan(ranges, power / self.threshold, surface, false_return & ~too_close, optical_depth)

    def _smoke_echoes(self, sigma: np.ndarray, step_depth: np.ndarray):
        """First range cell whose smoke return exceeds the threshold, per beam (B, n samples).

        Returns (range (B,), power (B,)): the echo's power-weighted range, +inf where no cell is
        above the threshold, and its received power (0 where none)."""
        # Optical depth at each sample's centre: everything before it plus half its own step.
        tau = np.cumsum(step_depth, axis=1) - 0.5 * step_depth
        sample_power = sigma / self.smoke.lidar_ratio * np.exp(-2.0 * tau) * self.sample_gain
        b, n = sample_power.shape
        cells = sample_power.reshape(b, n // self.steps_per_cell, self.steps_per_cell)
        k = self.smoke.fluctuation_shape
        cell_power = cells.sum(axis=2) * self.rng.gamma(k, 1.0 / k, size=cells.shape[:2])
        above = cell_power >= self.threshold
        hit = above.any(axis=1)
        first = np.argmax(above, axis=1)
        rows = np.arange(b)
        weights = cells[rows, first]
        centres = self.sample_ranges.reshape(-1, self.steps_per_cell)[first]
        with np.errstate(invalid="ignore", divide="ignore"):
            echo_range = (weights * centres).sum(axis=1) / weights.sum(axis=1)
        return np.where(hit, echo_range, np.inf), np.where(hit, cell_power[rows, first], 0.0)
