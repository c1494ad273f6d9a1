"""`s2l bench` entry "soak": a long LiDAR-only run of the SLAM core, to see whether the time per
scan stays flat and the memory bounded as the graph grows.

The shipped office world, clean air, the robot driving its loop lap after lap (10,000 scans,
about 13 laps and 1000 s; quick: 600 scans), its clean 181-beam LiDAR and noisy wheel odometry
from the simulator core (no ROS), fed to the SLAM core as slam_node feeds it: the parameters of
config/slam.yaml, float32 ranges as in a LaserScan, the LiDAR's range limits and mounting.

Reported (as the `slam` benchmark, the map is left out of the per-scan time: the core draws it
only on demand, and its redraw after a loop closure is timed on its own):
  first_scan, last_scan     ms per add_scan call over the first and the last `window` scans
  first_scan_cpu, last_scan_cpu   the same in process CPU time (less disturbed by other jobs)
  last_over_first_p50       last_scan p50 / first_scan p50 (and _cpu for CPU time)
  keyframe_last_over_first_p50_cpu   the same ratio over the scans that became keyframes (the
                            ones that reach the pose graph, where any growth with its size shows)
  rss_start_mb, rss_end_mb, rss_growth_mb   resident memory after the first window and at the end
  flat_ok                   1.0 when last_over_first_p50_cpu <= 2, else 0.0: CPU time, because on
                            a shared machine the wall-clock ratio measures the other jobs' load
  memory_ok                 1.0 when rss_growth_mb < 200, else 0.0
  scans, window, keyframes, loop_closures, wall_s, map_rebuild (ms, all keyframes once, at the end)
"""

from __future__ import annotations

import dataclasses
import math
import resource
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from s2l_slam.conventions import azimuths

SCANS = 10_000
QUICK_SCANS = 600
WINDOW = 1000
QUICK_WINDOW = 200
MAX_RATIO = 2.0
MAX_GROWTH_MB = 200.0
SLAM_YAML = Path(__file__).resolve().parents[2] / "config" / "slam.yaml"
SIM_YAML = Path(__file__).resolve().parents[2] / "config" / "sim.yaml"


def rss_mb() -> float:
    """Resident memory of this process now (MB; the peak where /proc is missing)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def configs():
    """(SlamConfig, SimConfig) from the nodes' parameter files, the defaults where absent (the
    files mirror the defaults; tests check that)."""
    from s2l_slam.nodes.sim_node import SimNodeConfig  # only to leave the nodes' own fields alone
    from s2l_slam.nodes.slam_node import SlamNodeConfig
    from s2l_slam.sim.scenario import SimConfig, load_sim_config
    from s2l_slam.slam.config import SlamConfig, load_slam_config

    slam = load_slam_config(SLAM_YAML, SlamNodeConfig) if SLAM_YAML.exists() else SlamConfig()
    sim = load_sim_config(SIM_YAML, SimNodeConfig) if SIM_YAML.exists() else SimConfig()
    return slam, sim


def frames(n_scans: int, sim_config, seed: int = 0) -> Iterator:
    """The first n_scans LiDAR frames of the robot driving the default world's loop in clean
    air, as many laps as it takes."""
    from s2l_slam.sim.scenario import Scenario, WorldConfig
    from s2l_slam.sim.world import default_world_path, load_world

    world = load_world(sim_config.world.path or default_world_path()).with_smoke_sigma(0.0)
    # Laps: the scans per lap from the route's length and the cruise speed, and one to spare.
    route = np.vstack([world.waypoints, world.waypoints[:1]])
    lap_s = np.hypot(*np.diff(route, axis=0).T).sum() / sim_config.robot.speed
    laps = math.ceil(n_scans / max(1.0, lap_s * sim_config.lidar.rate_hz)) + 1
    scenario = Scenario(dataclasses.replace(sim_config, world=WorldConfig()), dataclasses.replace(world, laps=laps), seed=seed)
    count = 0
    for frame in scenario.scans():
        yield frame
        count += 1
        if count == n_scans:
            return
    raise RuntimeError(f"the route ended after {count} of {n_scans} scans")


def run(quick: bool = False, scans: int | None = None, window: int | None = None, progress: bool = True) -> dict:
    from s2l_slam.slam.bench import map_rebuild_ms
    from s2l_slam.slam.slam import Slam

    n_scans = scans or (QUICK_SCANS if quick else SCANS)
    window = window or (QUICK_WINDOW if quick else WINDOW)
    if n_scans < 2 * window:
        raise ValueError(f"{n_scans} scans cannot hold two windows of {window}")
    slam_config, sim_config = configs()
    lidar = sim_config.lidar
    angles = azimuths()
    slam = Slam(slam_config)
    wall_ms = np.zeros(n_scans)
    cpu_ms = np.zeros(n_scans)
    keyframe = np.zeros(n_scans, dtype=bool)
    closures = 0
    rss_start = None
    t_start = time.perf_counter()
    for i, frame in enumerate(frames(n_scans, sim_config)):
        ranges = frame.scan.ranges.astype(np.float32)  # as a LaserScan carries them
        c0, t0 = time.process_time(), time.perf_counter()
        result = slam.add_scan(frame.time, ranges, angles, odom_pose=frame.odom_pose, range_min=lidar.min_range,
                               range_max=lidar.max_range, sensor_pose=lidar.mount)
        wall_ms[i] = (time.perf_counter() - t0) * 1e3
        cpu_ms[i] = (time.process_time() - c0) * 1e3
        closures += len(result.loop_closures)
        keyframe[i] = result.accepted
        if i + 1 == window:
            rss_start = rss_mb()
        if progress and ((i + 1) % 1000 == 0 or i + 1 == n_scans):
            recent = wall_ms[max(0, i + 1 - 1000) : i + 1]
            print(f"soak: {i + 1}/{n_scans} scans, {len(slam.keyframes)} keyframes, {closures} loop closures, "
                  f"p50 {np.median(recent):.1f} ms (last 1000), RSS {rss_mb():.0f} MB, "
                  f"{time.perf_counter() - t_start:.0f} s", file=sys.stderr, flush=True)
    wall_s = time.perf_counter() - t_start
    rss_end = rss_mb()
    first, last = wall_ms[:window], wall_ms[-window:]
    ratio = _ratio(first, last)
    ratio_cpu = _ratio(cpu_ms[:window], cpu_ms[-window:])
    ratio_keyframe = _ratio(cpu_ms[:window][keyframe[:window]], cpu_ms[-window:][keyframe[-window:]])
    growth = rss_end - rss_start
    return {
        "first_scan": first.tolist(),
        "last_scan": last.tolist(),
        "first_scan_cpu": cpu_ms[:window].tolist(),
        "last_scan_cpu": cpu_ms[-window:].tolist(),
        "last_over_first_p50": ratio,
        "last_over_first_p50_cpu": ratio_cpu,
        "keyframe_last_over_first_p50_cpu": ratio_keyframe,
        "rss_start_mb": rss_start,
        "rss_end_mb": rss_end,
        "rss_growth_mb": growth,
        "flat_ok": float(ratio_cpu <= MAX_RATIO),
        "memory_ok": float(growth < MAX_GROWTH_MB),
        "scans": n_scans,
        "window": window,
        "keyframes": len(slam.keyframes),
        "loop_closures": closures,
        "wall_s": wall_s,
        "map_rebuild": map_rebuild_ms(slam, 1),
    }


def _ratio(first: np.ndarray, last: np.ndarray) -> float:
    """Median of `last` over median of `first` (NaN when either is empty)."""
    if len(first) == 0 or len(last) == 0:
        return float("nan")
    return float(np.median(last) / max(float(np.median(first)), 1e-9))
