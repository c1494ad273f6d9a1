"""Benchmark: one energyscape of the shipped office world, at poses along its route."""

from __future__ import annotations

import time

import numpy as np

from s2l_slam.sim.sonar import Sonar
from s2l_slam.sim.world import default_world_path, load_world


def run(quick: bool = False) -> dict:
    world = load_world(default_world_path())
    sonar = Sonar()
    route = np.vstack([world.start[:2], world.waypoints])
    headings = np.arctan2(*np.diff(route, axis=0, append=route[:1]).T[::-1])
    poses = np.column_stack([route, headings])
    rng = np.random.default_rng(0)
    sonar.energyscape(world, poses[0], rng)  # builds the scene (once per world)
    wall, cpu, echoes = [], [], []
    for i in range(10 if quick else 100):
        pose = poses[i % len(poses)]
        t0, c0 = time.perf_counter(), time.process_time()
        sonar.energyscape(world, pose, rng)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        echoes.append(len(sonar.echoes(world, pose)))
    # CPU time beside wall time: on a shared machine the wall time includes waiting for a core.
    return {"energyscape": wall, "energyscape_cpu": cpu, "echoes_mean": float(np.mean(echoes))}
