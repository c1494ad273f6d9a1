"""The robot: a unicycle that drives the world's waypoint loop, and its wheel odometry.

Ground truth (the world-frame pose) and odometry (the odom-frame pose integrated from noisy
wheel increments, starting at the origin as REP-105 has it) are kept apart.

Odometry model, per control step with true travel ds and true rotation dtheta:
    ds_measured     = ds * (1 + distance_scale_error) + N(0, distance_noise^2 * |ds|)
    dtheta_measured = dtheta + heading_bias * |ds|
                      + N(0, heading_noise^2 * |ds| + turn_noise^2 * |dtheta|)
The systematic terms stand for a wrong wheel radius (scale) and unequal wheel radii (a heading
bias per metre driven); the random terms grow with the square root of the motion, as a random
walk does, so their statistics do not depend on the control rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2l_slam.config import check_signs
from s2l_slam.sim.geometry import wrap_angle
from s2l_slam.sim.world import World


@dataclass(frozen=True)
class RobotConfig:
    """Motion and odometry parameters."""

    speed: float = 0.7
    """Cruise speed along the route (m/s)."""
    max_turn_rate: float = 1.0
    """Largest turn rate (rad/s)."""
    heading_gain: float = 2.0
    """Turn rate per radian of heading error (1/s)."""
    waypoint_radius: float = 0.25
    """The robot heads for the next waypoint once it is this close to the current one (m)."""
    control_rate_hz: float = 50.0
    """Rate of the kinematics and odometry integration (Hz)."""
    distance_scale_error: float = 0.02
    """Systematic relative error of measured distance (wheel radius off by this fraction)."""
    heading_bias: float = 0.004
    """Systematic heading drift per metre driven (rad/m): unequal wheel radii."""
    distance_noise: float = 0.01
    """Random distance error (m per sqrt(m) driven)."""
    heading_noise: float = 0.005
    """Random heading error from driving (rad per sqrt(m) driven)."""
    turn_noise: float = 0.01
    """Random heading error from turning (rad per sqrt(rad) turned)."""

    def __post_init__(self) -> None:
        # a speed of 0 never finishes the route; a negative one drives it backwards, for ever
        check_signs(self, "robot.", positive=("speed", "max_turn_rate", "heading_gain", "waypoint_radius", "control_rate_hz"),
                    non_negative=("distance_noise", "heading_noise", "turn_noise"))
        if not self.distance_scale_error > -1.0:
            raise ValueError(f"robot.distance_scale_error must be > -1, got {self.distance_scale_error}")


def integrate(pose: np.ndarray, ds: float, dtheta: float) -> np.ndarray:
    """Pose (x, y, theta) after driving ds along an arc that turns by dtheta (midpoint rule)."""
    mid = pose[2] + 0.5 * dtheta
    heading = float(wrap_angle(pose[2] + dtheta))
    return np.array([pose[0] + ds * math.cos(mid), pose[1] + ds * math.sin(mid), heading])


class Odometry:
    """Wheel odometry: corrupts true motion increments and integrates them in the odom frame."""

    def __init__(self, config: RobotConfig, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        self.pose = np.zeros(3)
        self.covariance = np.zeros((3, 3))
        """Of the pose, to first order in the random terms alone: the systematic ones are errors
        a robot does not know it has."""
        self.step_variance = (0.0, 0.0)
        """Of the last measured increment (ds, dtheta)."""

    def measure(self, ds: float, dtheta: float) -> tuple[float, float]:
        """Measured (ds, dtheta) for a true increment, following the model in the module doc."""
        c = self.config
        noise = self.rng.standard_normal(2)
        ds_m = ds * (1.0 + c.distance_scale_error) + c.distance_noise * math.sqrt(abs(ds)) * noise[0]
        turn_std = math.sqrt(c.heading_noise**2 * abs(ds) + c.turn_noise**2 * abs(dtheta))
        dtheta_m = dtheta + c.heading_bias * abs(ds) + turn_std * noise[1]
        return ds_m, dtheta_m

    def update(self, ds: float, dtheta: float) -> tuple[float, float]:
        """Take one true increment; returns the measured one and advances the odom pose."""
        ds_m, dtheta_m = self.measure(ds, dtheta)
        c = self.config
        self.step_variance = (c.distance_noise**2 * abs(ds_m), c.heading_noise**2 * abs(ds_m) + c.turn_noise**2 * abs(dtheta_m))
        # integrate()'s Jacobians in the pose and in the increment
        mid = self.pose[2] + 0.5 * dtheta_m
        cos, sin = math.cos(mid), math.sin(mid)
        by_pose = np.array([[1.0, 0.0, -ds_m * sin], [0.0, 1.0, ds_m * cos], [0.0, 0.0, 1.0]])
        by_step = np.array([[cos, -0.5 * ds_m * sin], [sin, 0.5 * ds_m * cos], [0.0, 1.0]])
        self.covariance = by_pose @ self.covariance @ by_pose.T + (by_step * self.step_variance) @ by_step.T
        self.pose = integrate(self.pose, ds_m, dtheta_m)
        return ds_m, dtheta_m


class Robot:
    """Drives the world's waypoint loop `world.laps` times and stops at its last waypoint."""

    def __init__(self, world: World, config: RobotConfig, rng: np.random.Generator):
        self.config = config
        self.route = np.tile(world.waypoints, (world.laps, 1))
        self.laps = world.laps
        self._waypoints_per_lap = len(world.waypoints)
        self.pose = np.array(world.start, dtype=np.float64)  # ground truth, world frame
        self.odometry = Odometry(config, rng)
        self.target = 0  # index into route
        self.velocity = (0.0, 0.0)  # true (v, omega)
        self.odom_velocity = (0.0, 0.0)  # measured (v, omega)
        self.odom_velocity_variance = (0.0, 0.0)  # of the measured (v, omega)

    @property
    def done(self) -> bool:
        return self.target >= len(self.route)

    @property
    def lap(self) -> int:
        """The lap being driven (0-based; equals laps once done)."""
        return min(self.target // self._waypoints_per_lap, self.laps)

    def _distance_to_target(self) -> float:
        return float(np.hypot(*(self.route[self.target] - self.pose[:2])))

    def step(self, dt: float) -> None:
        """Advance kinematics and odometry by dt seconds (standing still once the route is done)."""
        v = omega = 0.0
        while not self.done and self._distance_to_target() < self.config.waypoint_radius:
            self.target += 1
        if not self.done:
            c = self.config
            dx, dy = self.route[self.target] - self.pose[:2]
            error = float(wrap_angle(math.atan2(dy, dx) - self.pose[2]))
            omega = float(np.clip(c.heading_gain * error, -c.max_turn_rate, c.max_turn_rate))
            # Slow down while the heading is off; turn on the spot when facing away.
            v = c.speed * max(0.0, math.cos(error)) ** 2
        ds, dtheta = v * dt, omega * dt
        self.pose = integrate(self.pose, ds, dtheta)
        ds_m, dtheta_m = self.odometry.update(ds, dtheta)
        self.velocity = (v, omega)
        self.odom_velocity = (ds_m / dt, dtheta_m / dt)
        self.odom_velocity_variance = tuple(v / dt**2 for v in self.odometry.step_variance)
