"""Simulator benchmarks for `s2l bench` (component "sim")."""

from __future__ import annotations

from functools import partial

import numpy as np

from s2l_slam.bench import timed
from s2l_slam.sim import sonar_bench
from s2l_slam.sim.lidar import Lidar, LidarConfig, SmokeConfig
from s2l_slam.sim.world import default_world_path, load_world


def run(quick: bool = False) -> dict:
    """lidar_ms: one 181-beam scan in the office world, in the corridor looking into the smoke
    room and inside it (the smoke model's full path); energyscape_ms: see sonar_bench."""
    world = load_world(default_world_path())
    lidar = Lidar(world, LidarConfig(), SmokeConfig(), np.random.default_rng(0))
    poses = [(8.0, 8.0, -np.pi / 2), (10.0, 3.5, 0.0)]
    repeats = 20 if quick else 200
    samples = []
    for pose in poses:
        samples += timed(partial(lidar.scan, pose), repeats // len(poses))
    return {"lidar": samples, **sonar_bench.run(quick)}
