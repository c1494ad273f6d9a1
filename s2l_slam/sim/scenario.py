"""The simulation scenario: steps the robot through a world and produces its sensor readings.

`Scenario.step()` advances one control tick and returns a `SimFrame` (time, true and odometry
pose, velocities, the smoke detector's flag and, on LiDAR ticks, a scan). Other sensors (the
sonar) are sampled by the caller at their own rate from `frame.time` and `frame.true_pose`.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from s2l_slam.config import load_ros_yaml, whole_multiple
from s2l_slam.sim.lidar import Lidar, LidarConfig, LidarScan, SmokeConfig
from s2l_slam.sim.robot import Robot, RobotConfig
from s2l_slam.sim.sonar import SonarConfig
from s2l_slam.sim.geometry import ray_cast
from s2l_slam.sim.world import World, default_world_path, load_world

SIM_NODE = "sim_node"  # the node whose parameter file (config/sim.yaml) holds these configs


@dataclass(frozen=True)
class WorldConfig:
    """Which world to simulate."""

    path: str = ""
    """World YAML file; empty for the shipped office world."""
    laps: int = 0
    """Laps of the waypoint loop; 0 keeps the world file's own number."""


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulator core is configured by (config/sim.yaml mirrors it)."""

    world: WorldConfig = field(default_factory=WorldConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    smoke: SmokeConfig = field(default_factory=SmokeConfig)
    sonar: SonarConfig = field(default_factory=SonarConfig)


def load_sim_config(path: str | Path, node_config: type | None = None) -> SimConfig:
    """The simulator core's config from sim_node's parameter file (sections world, robot,
    lidar, smoke, sonar; any may be left out); an unknown or mistyped field in a section raises
    ValueError naming the file and the field. The node's own fields are left to it."""
    return load_ros_yaml(SimConfig, path, SIM_NODE, beside=node_config)


def _driven_world(world: World, config: SimConfig) -> World:
    """The world with the number of laps the config asks for (0: the world file's own)."""
    return dataclasses.replace(world, laps=config.world.laps) if config.world.laps else world


def _ticks_per_scan(config: SimConfig) -> int:
    return whole_multiple(
        config.robot.control_rate_hz, config.lidar.rate_hz,
        f"robot.control_rate_hz ({config.robot.control_rate_hz}) must be a whole multiple "
        f"of lidar.rate_hz ({config.lidar.rate_hz})",
    )


@dataclass(frozen=True)
class RouteDrive:
    """The route as the robot drives it."""

    length_m: float
    scans: int
    """LiDAR scans of a whole run (of the part driven, where it is not finished)."""
    first_smoke_scan: int | None
    """How many scans come before the first one taken in smoke (None: the robot never enters it)."""
    finished: bool
    """False where the robot was still driving at `drive_route`'s time limit."""


MAX_DRIVE_S = 7200.0
"""drive_route drives no route whose legs take longer than this at cruise speed (simulated s;
about 20 s of computing): a world in millimetres, say."""
DRIVE_SLACK_S = 600.0
"""... and gives up on a robot still driving this long after its legs' time at cruise speed."""


def drive_route(world: World, config: SimConfig, limit_factor: float = 20.0) -> RouteDrive:
    """Drive the route without sensors, as a run would: the true path does not depend on the
    seed (the odometry's noise only corrupts what it measures). Gives up after `limit_factor`
    times the time its waypoint legs take at cruise speed, or DRIVE_SLACK_S more than it,
    whichever comes first (a robot that circles a waypoint it cannot reach); a route of legs
    longer than MAX_DRIVE_S is not driven (its length is the legs', unfinished)."""
    world, ticks_per_scan = _driven_world(world, config), _ticks_per_scan(config)
    robot = Robot(world, config.robot, np.random.default_rng(0))
    dt = 1.0 / config.robot.control_rate_hz
    legs = float(np.hypot(*np.diff(np.vstack([world.start[:2], robot.route]), axis=0).T).sum())
    cruise = legs / config.robot.speed
    if cruise > MAX_DRIVE_S:
        return RouteDrive(legs, 0, None, False)
    limit = int(min(limit_factor * cruise, cruise + DRIVE_SLACK_S) / dt) + 1
    length, tick, first_smoke = 0.0, 0, None
    while not robot.done and tick < limit:
        before = robot.pose[:2].copy()
        robot.step(dt)
        tick += 1
        length += float(np.hypot(*(robot.pose[:2] - before)))
        if first_smoke is None and tick % ticks_per_scan == 0 and world.smoke_density(robot.pose[:2])[0] > 0.0:
            first_smoke = tick // ticks_per_scan - 1
    return RouteDrive(length, tick // ticks_per_scan, first_smoke, robot.done)


def route_notes(world: World, config: SimConfig, max_steps: int | None = None) -> tuple[str, list[str]]:
    """Before a long run: (how long the route is, in metres, scans and simulated time; warnings
    of what would spoil the run: no wall within the LiDAR's reach of the start, as a world in
    millimetres has none; a robot that does not finish its route; `max_steps` scans ending the
    run before the route reaches its smoke)."""
    drive = drive_route(world, config)
    minutes = drive.scans / config.lidar.rate_hz / 60
    about = f"the route is {drive.length_m:.0f} m long: {drive.scans} scans, {minutes:.1f} min simulated"
    warnings = []
    directions = np.linspace(-np.pi, np.pi, 72, endpoint=False)
    if not np.isfinite(ray_cast(world.segments, world.start[:2], directions, config.lidar.max_range)[0]).any():
        warnings.append(f"no wall lies within the LiDAR's {config.lidar.max_range:g} m of the start: is the world "
                        "in metres?")
    if not drive.finished and not drive.scans:
        about = f"the route's legs are {drive.length_m:.0f} m long, more than {MAX_DRIVE_S / 3600:g} h to drive"
    elif not drive.finished:
        about = f"the robot has driven {drive.length_m:.0f} m of its route after {drive.scans} scans ({minutes:.0f} min simulated)"
        warnings.append(f"the robot has not finished its route after {minutes:.0f} min simulated: is every "
                        "waypoint within reach (robot.waypoint_radius, max_turn_rate)?")
    if max_steps is not None and drive.first_smoke_scan is not None and max_steps <= drive.first_smoke_scan:
        warnings.append(f"--max-steps {max_steps} ends each run before the route reaches its smoke "
                        f"(at scan {drive.first_smoke_scan + 1})")
    return about, warnings


class SmokeDetector:
    """A smoke detector at the robot: trips when the smoke density there exceeds a threshold,
    reporting what it sensed `delay` seconds ago (smoke takes time to enter its chamber)."""

    def __init__(self, threshold: float, delay: float):
        self.threshold = threshold
        self.delay = delay
        self._history: deque[tuple[float, bool]] = deque()
        self._state = False

    def update(self, time: float, density: float) -> bool:
        self._history.append((time, density > self.threshold))
        while self._history and self._history[0][0] <= time - self.delay + 1e-9:
            self._state = self._history.popleft()[1]
        return self._state


@dataclass(frozen=True, eq=False)
class SimFrame:
    """The state of the simulation after one control tick."""

    time: float  # seconds since the start
    true_pose: np.ndarray  # (3,) x, y, theta of base_link in world (ground truth)
    odom_pose: np.ndarray  # (3,) x, y, theta of base_link in odom (wheel odometry)
    true_velocity: tuple[float, float]  # (v m/s, omega rad/s), ground truth
    odom_velocity: tuple[float, float]  # (v m/s, omega rad/s), measured by odometry
    odom_covariance: np.ndarray  # (3, 3) of odom_pose, from the odometry's random errors
    odom_velocity_variance: tuple[float, float]  # of odom_velocity
    smoke_density: float  # extinction coefficient at the robot (1/m), ground truth
    smoke_detected: bool  # the smoke detector's output
    lap: int  # lap being driven (0-based)
    scan: LidarScan | None  # the LiDAR scan taken at this tick, None between scans


class Scenario:
    """A robot driving its world's route with LiDAR, odometry and smoke detector.

    Random streams for odometry and LiDAR are drawn from `seed`, so a run is reproducible.
    """

    def __init__(self, config: SimConfig = SimConfig(), world: World | None = None, seed: int = 0):
        if world is None:
            world = load_world(config.world.path or default_world_path())
        world, self.ticks_per_scan = _driven_world(world, config), _ticks_per_scan(config)
        self.config = config
        self.world = world
        self.dt = 1.0 / config.robot.control_rate_hz
        robot_rng, lidar_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
        self.robot = Robot(world, config.robot, robot_rng)
        self.lidar = Lidar(world, config.lidar, config.smoke, lidar_rng)
        self.detector = SmokeDetector(config.smoke.detector_threshold, config.smoke.detector_delay)
        self.tick = 0

    @property
    def time(self) -> float:
        return self.tick * self.dt

    @property
    def done(self) -> bool:
        """The route has been driven to its end."""
        return self.robot.done

    def step(self) -> SimFrame:
        """Advance one control tick (1 / robot.control_rate_hz seconds)."""
        self.robot.step(self.dt)
        self.tick += 1
        pose = self.robot.pose.copy()
        density = float(self.world.smoke_density(pose[:2])[0])
        return SimFrame(
            time=self.time,
            true_pose=pose,
            odom_pose=self.robot.odometry.pose.copy(),
            true_velocity=self.robot.velocity,
            odom_velocity=self.robot.odom_velocity,
            odom_covariance=self.robot.odometry.covariance.copy(),
            odom_velocity_variance=self.robot.odom_velocity_variance,
            smoke_density=density,
            smoke_detected=self.detector.update(self.time, density),
            lap=self.robot.lap,
            scan=self.lidar.scan(pose) if self.tick % self.ticks_per_scan == 0 else None,
        )

    def scans(self) -> Iterator[SimFrame]:
        """The frames with a LiDAR scan, until the route is done."""
        while not self.done:
            frame = self.step()
            if frame.scan is not None:
                yield frame


def smoke_return_fractions(
    sigma: float, config: SimConfig = SimConfig(), seed: int = 0, every: int = 10
) -> dict[str, float]:
    """How the LiDAR fares in smoke of extinction coefficient `sigma` (1/m).

    The configured world (the office by default) with every smoke region set to `sigma`; the
    robot drives one lap of its route and scans at every `every`-th LiDAR tick. Counted are the
    beams that pass through smoke on the way to a surface within range; the result gives the
    fractions of them that return from the surface ("true"), from the smoke ("false"), or not at
    all ("missing"), and the number of such beams ("beams").
    """
    base = load_world(config.world.path or default_world_path())
    world = dataclasses.replace(base.with_smoke_sigma(sigma), laps=1)
    scenario = Scenario(dataclasses.replace(config, world=WorldConfig()), world=world, seed=seed)
    robot, lidar = scenario.robot, scenario.lidar  # driven directly: most ticks need no scan
    ticks = every * scenario.ticks_per_scan
    kinds = ("true", "false", "missing")
    counts = np.zeros(len(kinds), dtype=np.int64)
    tick = 0
    while not robot.done:
        robot.step(scenario.dt)
        tick += 1
        if tick % ticks:
            continue
        scan = lidar.scan(robot.pose)
        counted = (scan.optical_depth > 0.0) & np.isfinite(scan.surface_ranges)
        masks = (scan.true_return, scan.false_return, scan.missing_return)
        counts += [np.count_nonzero(mask & counted) for mask in masks]
    total = int(counts.sum())
    return {**{k: float(n / max(total, 1)) for k, n in zip(kinds, counts)}, "beams": total}
