"""`s2l slam-log LOG [--relations FILE] [--max-dt 0.01] [--out DIR] --json OUT`: offline SLAM on a
CARMEN log; writes the TUM trajectory, the map (PGM + YAML + PNG) and the relations metric."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("slam-log", help="run SLAM on a CARMEN log and score it with the relations metric")
    p.add_argument("log", metavar="LOG", help="CARMEN log (.clf)")
    p.add_argument("--relations", metavar="FILE", help="ground-truth relations (t1 t2 x y z roll pitch yaw)")
    p.add_argument("--max-dt", type=float, default=0.01, help="largest stamp offset of a relation end (s)")
    p.add_argument("--config", metavar="YAML", help="SLAM parameters (default: the built-in defaults, as config/slam.yaml)")
    p.add_argument("--out", metavar="DIR", default="out/slam_log", help="output folder")
    p.add_argument("--json", required=True, metavar="OUT", help="metrics JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    import time
    from pathlib import Path

    import numpy as np
    from tqdm import tqdm

    from s2l_slam.commands import SLAM_OUTPUTS, check_outputs
    from s2l_slam.evaluation.figures import plot_path_on_map
    from s2l_slam.jsonio import to_json
    from s2l_slam.slam.carmen import read_carmen
    from s2l_slam.slam.config import SlamConfig, load_slam_config
    from s2l_slam.slam.io import write_map_png, write_map_server, write_tum
    from s2l_slam.slam.slam import Slam

    if args.config:
        from s2l_slam.nodes.slam_node import SlamNodeConfig

        config = load_slam_config(args.config, SlamNodeConfig)
    else:
        config = SlamConfig()
    out = Path(args.out)
    # before the run, the errors it would otherwise end in
    check_outputs([out / name for name in SLAM_OUTPUTS] + [Path(args.json)], inputs=[args.log, args.relations, args.config])
    log = read_carmen(args.log)
    relations = None
    if args.relations:
        from s2l_slam.evaluation.relations import load_relations, relation_errors, scored_relations, summarize

        relations = load_relations(args.relations)
        # every scan gets a pose, so what the metric can score is known now
        if not scored_relations(np.sort([reading.stamp for reading in log.scans]), relations, args.max_dt).any():
            raise ValueError(f"{args.relations}: none of its {len(relations)} relations has both ends within "
                             f"--max-dt {args.max_dt} s of two scans of {args.log} (are the clocks the same?)")
    slam = Slam(config)
    scan_ms, closures = [], 0
    t_start = time.perf_counter()
    for reading in tqdm(log.scans, desc="slam-log", unit="scan"):
        t0 = time.perf_counter()
        result = slam.add_scan(reading.stamp, reading.ranges, reading.angles, odom_pose=reading.odom_pose,
                               range_max=reading.range_max, sensor_pose=reading.laser_pose)
        scan_ms.append((time.perf_counter() - t0) * 1e3)
        closures += len(result.loop_closures)
    if not slam.keyframes:
        raise ValueError(f"{args.log}: no scan had minimum_valid_points ({config.minimum_valid_points}) valid readings "
                         f"within max_laser_range ({config.max_laser_range:g} m): nothing to map, nothing written")
    t0 = time.perf_counter()
    grid = slam.occupancy_grid()
    map_ms = (time.perf_counter() - t0) * 1e3
    wall_s = time.perf_counter() - t_start

    stamps, poses = slam.path()
    write_tum(out / "trajectory.tum", stamps, poses)
    write_map_server(grid, out / "map")
    write_map_png(grid, out / "map.png")
    plot_path_on_map(grid, poses, out / "map_path.png", title=Path(args.log).name)
    report = {
        "scans": len(log.scans),
        "odometry": any(reading.odom_pose is not None for reading in log.scans),  # false: scan matching alone
        "path_poses": len(stamps),
        "scans_rejected": len(log.scans) - len(stamps),  # stamps not after the last (a line logged twice)
        "keyframes": len(slam.keyframes),
        "loop_closures": closures,
        "wall_s": wall_s,
        "ms_per_scan_p50": float(np.percentile(scan_ms, 50)),
        "ms_per_scan_p99": float(np.percentile(scan_ms, 99)),
        "map_build_ms": map_ms,
    }
    if relations is not None:
        report.update(summarize(relation_errors(stamps, poses, relations, args.max_dt)))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(to_json(report, indent=2) + "\n")
    print(to_json(report, indent=2))
    return 0
