"""`s2l bench` entry for the SLAM core: per-scan time on the Intel log (loop closures included)
and the time to redraw the whole map after a loop closure."""

from __future__ import annotations

import time
from pathlib import Path

INTEL_LOG = Path("/work/shared/datasets/intel/intel_odom.clf")


def run(quick: bool = False) -> dict[str, list[float]]:
    from s2l_slam.slam.carmen import read_carmen
    from s2l_slam.slam.slam import Slam

    if not INTEL_LOG.exists():
        raise FileNotFoundError(f"{INTEL_LOG}: the Intel log the SLAM benchmark runs on")
    scans = read_carmen(INTEL_LOG).scans
    scans = scans[:200] if quick else scans
    slam = Slam()
    scan_ms = []
    for s in scans:
        t0 = time.perf_counter()
        slam.add_scan(s.stamp, s.ranges, s.angles, odom_pose=s.odom_pose, range_max=s.range_max, sensor_pose=s.laser_pose)
        scan_ms.append((time.perf_counter() - t0) * 1e3)
    return {"scan": scan_ms, "map_rebuild": map_rebuild_ms(slam, 1 if quick else 3)}


def map_rebuild_ms(slam, repeats: int) -> list[float]:
    """Milliseconds to draw the grid of all of `slam`'s map scans (keyframes and runs of
    sparse scans) from scratch (what a loop closure that moved them costs), `repeats` times;
    kept out of the per-scan time, since the core draws the map only when asked for it."""
    from s2l_slam.slam.grid import GridBuilder

    cfg = slam.config
    out = []
    for _ in range(repeats):
        builder = GridBuilder(cfg.resolution, cfg.hit_probability, cfg.miss_probability, cfg.max_laser_range)
        t0 = time.perf_counter()
        builder.update(*slam.map_scans())
        out.append((time.perf_counter() - t0) * 1e3)
    return out
