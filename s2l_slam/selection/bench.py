"""Selector benchmark for `s2l bench` (component "selector")."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from s2l_slam import conventions
from s2l_slam.frames import Mounting
from s2l_slam.selection.selector import DEFAULT_GRID, Scan, Selector, SelectorConfig
from s2l_slam.selection.simulate import StandInPredictor, lidar_message
from s2l_slam.sim.scenario import Scenario, SimConfig
from s2l_slam.sim.world import default_world_path, load_world


def run(quick: bool = False) -> dict[str, list[float]]:
    """scan_ms: deciding one LiDAR scan with its predicted scan (quality measures, hysteresis,
    reprojection of the prediction, fusion in fusion mode), over the office run's first scans
    (clean air, then the smoke room), in switch and fusion modes."""
    world = dataclasses.replace(load_world(default_world_path()), laps=1)
    scenario = Scenario(SimConfig(), world=world, seed=0)
    predictor = StandInPredictor(mount=(0.1, -0.08, 0.0))
    count = 60 if quick else 300
    rng = np.random.default_rng(predictor.seed)
    inputs = []
    for frame in scenario.scans():
        ranges = predictor.ranges(world.segments, frame.true_pose, rng)
        stamp = round(frame.time * 1e9)
        prediction = Scan(stamp, conventions.FRAME_SONAR, ranges, DEFAULT_GRID, 0.0, predictor.max_range, np.ones(len(ranges)))
        inputs.append((lidar_message(frame, scenario), prediction))
        if len(inputs) >= count:
            break
    samples = []
    for mode in ("switch", "fusion"):
        selector = Selector(SelectorConfig(mode=mode))
        selector.set_mount(conventions.FRAME_SONAR, Mounting(predictor.mount))
        for lidar, prediction in inputs:
            t0 = time.perf_counter()
            selector.lidar(lidar)
            selector.predicted(prediction)
            samples.append((time.perf_counter() - t0) * 1e3)
    return {"scan": samples}
