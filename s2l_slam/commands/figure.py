"""`s2l figure world|smoke --out PNG`: pictures of the simulator (the ones in docs/).

- `world`: a world's walls, smoke regions and route, with the true trajectory of a run and the
  trajectory the wheel odometry alone reports.
- `smoke`: LiDAR scans at a few poses without and with smoke, true, false and missing returns marked.
"""

from __future__ import annotations

import math

# Where the office world's smoke picture looks from: the corridor facing the smoke room's west
# door, and inside the smoke room (x, y, heading in degrees).
OFFICE_SMOKE_POSES = ((8.0, 8.0, -90.0), (10.0, 3.5, 0.0))


def register(sub) -> None:
    from s2l_slam.commands import seed, world_file

    p = sub.add_parser("figure", help="draw a simulator picture (world, smoke) to a PNG")
    kinds = p.add_subparsers(dest="figure", required=True, metavar="FIGURE")
    w = kinds.add_parser("world", help="a world with its smoke regions, route and trajectories")
    source = w.add_mutually_exclusive_group()
    source.add_argument("--world", type=world_file, metavar="FILE", help="world YAML (default: the office world)")
    source.add_argument("--generated", type=seed, metavar="SEED", help="a generated world instead")
    w.add_argument("--seed", type=seed, default=0, help="seed of the odometry noise")
    w.add_argument("--out", required=True, metavar="PNG")
    w.set_defaults(func=run_world)
    s = kinds.add_parser("smoke", help="LiDAR scans without and with smoke")
    s.add_argument("--world", type=world_file, metavar="FILE", help="world YAML (default: the office world)")
    s.add_argument(
        "--pose", nargs=3, type=float, action="append", metavar=("X", "Y", "HEADING_DEG"),
        help="robot pose to scan from (repeatable; default: two poses in the office world)",
    )
    s.add_argument("--seed", type=seed, default=0, help="seed of the LiDAR noise")
    s.add_argument("--out", required=True, metavar="PNG")
    s.set_defaults(func=run_smoke)


def _axes_world(ax, world, alpha: float = 1.0) -> None:
    import numpy as np
    from matplotlib.collections import LineCollection

    for region in (r for r in world.smoke if r.sigma > 0.0):
        outline = np.vstack([region.polygon, region.polygon[:1]])
        shade = min(0.6, 0.15 + 0.15 * region.sigma)  # denser smoke is darker
        ax.fill(outline[:, 0], outline[:, 1], color="0.55", alpha=shade * alpha, lw=0)
        (xmin, ymin), (xmax, ymax) = region.polygon.min(axis=0), region.polygon.max(axis=0)
        label_at = ((xmin + xmax) / 2, ymax - 0.1 * (ymax - ymin))  # near the top, off the route
        ax.text(*label_at, f"smoke σ = {region.sigma:g} /m", ha="center", va="center", fontsize=8, alpha=alpha)
    walls = LineCollection(world.segments.reshape(-1, 2, 2), colors="k", linewidths=1.2, alpha=alpha)
    ax.add_collection(walls)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def run_world(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from s2l_slam.sim.generator import generate_world
    from s2l_slam.sim.geometry import compose
    from s2l_slam.sim.scenario import Scenario, SimConfig
    from s2l_slam.sim.world import default_world_path, load_world

    _make_parent(args.out)
    if args.generated is not None:
        world = generate_world(args.generated)
    else:
        world = load_world(args.world or default_world_path())
    scenario = Scenario(SimConfig(), world=world, seed=args.seed)
    truth, odom, smoky = [], [], []
    for frame in scenario.scans():
        truth.append(frame.true_pose)
        odom.append(compose(world.start, frame.odom_pose))
        smoky.append(frame.smoke_density > 0.0 or frame.scan.looks_into_smoke)
    truth, odom, smoky = np.array(truth), np.array(odom), np.array(smoky)
    drift = float(np.hypot(*(odom[-1, :2] - truth[-1, :2])))

    fig, ax = plt.subplots(figsize=(9, 7))
    _axes_world(ax, world)
    ax.plot(truth[:, 0], truth[:, 1], color="tab:blue", lw=1.5, label="true trajectory")
    ax.scatter(truth[smoky, 0], truth[smoky, 1], s=4, color="tab:red", zorder=3, label="scans in or looking into smoke")
    ax.plot(odom[:, 0], odom[:, 1], "--", color="tab:orange", lw=1.0, label=f"wheel odometry (ends {drift:.1f} m off)")
    ax.plot(*world.waypoints.T, "o", ms=4, mfc="none", color="tab:blue", label="waypoints")
    ax.plot(*world.start[:2], "^", ms=9, color="tab:green", label="start")
    ax.set_title(
        f"{world.name}: {len(truth)} LiDAR scans over {world.laps} laps, "
        f"{np.mean(smoky):.0%} in or looking into smoke"
    )
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=3, fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"figure: wrote {args.out} ({len(truth)} scans, {np.mean(smoky):.1%} smoky, odometry drift {drift:.2f} m)")
    return 0


def run_smoke(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from s2l_slam import conventions
    from s2l_slam.sim.geometry import compose
    from s2l_slam.sim.lidar import Lidar, LidarConfig, SmokeConfig
    from s2l_slam.sim.world import default_world_path, load_world

    _make_parent(args.out)
    world = load_world(args.world or default_world_path())
    clear = world.with_smoke_sigma(0.0)
    poses = [(x, y, math.radians(h)) for x, y, h in (args.pose or OFFICE_SMOKE_POSES)]
    xmin, ymin, xmax, ymax = world.bounds()
    for x, y, h in poses:
        if not (math.isfinite(h) and xmin <= x <= xmax and ymin <= y <= ymax):
            raise ValueError(f"--pose {x:g} {y:g} {math.degrees(h):g}: not a pose within the bounds of the world's "
                             f"walls (x {xmin:g} to {xmax:g}, y {ymin:g} to {ymax:g}) with a finite heading")
    lidar_config, smoke_config = LidarConfig(), SmokeConfig()
    fig, axes = plt.subplots(len(poses), 2, figsize=(11, 5.2 * len(poses)), squeeze=False)
    for row, pose in zip(axes, poses):
        origin = compose(pose, lidar_config.mount)
        directions = origin[2] + conventions.azimuths()
        unit = np.stack([np.cos(directions), np.sin(directions)], axis=1)
        for ax, w, title in ((row[0], clear, "without smoke"), (row[1], world, "with smoke")):
            scan = Lidar(w, lidar_config, smoke_config, np.random.default_rng(args.seed)).scan(pose)
            _axes_world(ax, w, alpha=0.6)
            hits = origin[:2] + np.where(np.isfinite(scan.ranges), scan.ranges, 0.0)[:, None] * unit
            surface = origin[:2] + np.where(np.isfinite(scan.surface_ranges), scan.surface_ranges, 0.0)[:, None] * unit
            marks = (
                (scan.true_return, hits, ".", "tab:green", "true return"),
                (scan.false_return, hits, ".", "tab:red", "false return (smoke)"),
                (scan.missing_return, surface, "x", "0.3", "missing return (surface not seen)"),
            )
            for mask, points, marker, colour, label in marks:
                ax.plot(*points[mask].T, marker, color=colour, ms=5, label=f"{label}: {np.count_nonzero(mask)}")
            ax.plot(*origin[:2], "^", ms=9, color="tab:blue", label="LiDAR")
            ax.set_xlim(origin[0] - 8.0, origin[0] + 8.0)
            ax.set_ylim(origin[1] - 7.0, origin[1] + 7.0)
            ax.set_title(f"{title}, LiDAR at ({pose[0]:g}, {pose[1]:g}) facing {math.degrees(pose[2]):g}°", fontsize=10)
            ax.legend(loc="lower left", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"figure: wrote {args.out}")
    return 0


def _make_parent(out: str) -> None:
    """The PNG's folder, made before the simulation rather than found missing after it."""
    from pathlib import Path

    Path(out).parent.mkdir(parents=True, exist_ok=True)
