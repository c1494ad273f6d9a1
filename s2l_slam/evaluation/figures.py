"""Figures of runs: the paper's Fig. 3 layout, one panel per configuration with the occupancy
map, the estimated and true paths and the smoke region; and a real log's or bag's path over
its map."""

from __future__ import annotations

from pathlib import Path

import numpy as np

UNKNOWN_SHADE = 0.85
"""Grey of cells never observed, and of the area beyond a panel's grid."""


def plot_runs(results, world, path: str | Path, title: str = "") -> Path:
    """results: RunResults of one seed (one panel each); world: the simulated World. Everything
    is drawn in the map frame, which is anchored at the robot's true start pose."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from s2l_slam.slam.pose import inverse, transform_points

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(results)
    cols = min(n, 3)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.4 * rows), squeeze=False)
    start = np.asarray(world.start, float)
    extents = []
    for ax, result in zip(axes.flat, results):
        grid = result.grid
        extent = (
            grid.origin[0],
            grid.origin[0] + grid.log_odds.shape[1] * grid.resolution,
            grid.origin[1],
            grid.origin[1] + grid.log_odds.shape[0] * grid.resolution,
        )
        # the paths too: a run that lost its way may have left its map
        paths = np.vstack([result.truth_anchored[:, :2], result.final_poses[:, :2]])
        low_xy, high_xy = paths.min(axis=0) - 0.5, paths.max(axis=0) + 0.5
        extents.append((min(extent[0], low_xy[0]), max(extent[1], high_xy[0]),
                        min(extent[2], low_xy[1]), max(extent[3], high_xy[1])))
        shade = np.where(grid.observed, 1.0 - grid.probabilities(), UNKNOWN_SHADE)
        ax.set_facecolor(str(UNKNOWN_SHADE))  # beyond this map's grid, where another panel's may reach
        ax.imshow(shade, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        for region in world.smoke if result.smoke else []:
            polygon = transform_points(inverse(start), np.asarray(region.polygon))  # into the map frame
            ax.add_patch(Polygon(polygon, closed=True, color="tab:orange", alpha=0.3, label="smoke"))
        ax.plot(result.truth_anchored[:, 0], result.truth_anchored[:, 1], color="tab:green", lw=1.0, label="ground truth")
        slam_path = _broken_at_gaps(result.final_stamps, result.final_poses[:, :2])
        ax.plot(slam_path[:, 0], slam_path[:, 1], color="tab:red", lw=1.0, label="SLAM path (broken where it took no scans)")
        m = result.metrics
        ax.set_title(f"{result.configuration}\nATE {m['ate_rmse_m']:.3f} m, map F1 {m['map_f1']:.2f}", fontsize=10)
        ax.set_aspect("equal")
        # the map frame starts at the robot's start pose, x along its heading (REP-105)
        ax.set_xlabel("x in the map frame (m)")
        ax.set_ylabel("y in the map frame (m)")
    # One frame for every panel, so that maps compare at a glance and equal-aspect panels of
    # different extents do not overlap one another's titles.
    low, high = np.min(extents, axis=0), np.max(extents, axis=0)
    for ax in list(axes.flat)[:n]:
        ax.set_xlim(low[0], high[1])
        ax.set_ylim(low[2], high[3])
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    legend = {}  # every panel's entries, once each (the first panel may have no smoke)
    for ax in list(axes.flat)[:n]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(label, handle)
    fig.legend(list(legend.values()), list(legend), loc="lower center", ncol=3, frameon=False)
    if title:
        fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path



def _broken_at_gaps(stamps: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """xy with a NaN row wherever the stamps skip a scan (the SLAM took none in between, as in
    odom_smoke's smoke room): drawn as a gap, not as a chord across where it never saw."""
    steps = np.diff(np.asarray(stamps, float))
    if not len(steps):
        return xy
    return np.insert(np.asarray(xy, float), np.flatnonzero(steps > 1.5 * np.median(steps)) + 1, np.nan, axis=0)


def plot_path_on_map(grid, poses: np.ndarray, path: str | Path, truth: np.ndarray | None = None,
                     title: str = "") -> Path:
    """A real log's or bag's run: the occupancy grid, the SLAM path (red) and, where given, the
    ground truth (green: positions already in the map frame, e.g. fitted to the path)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from s2l_slam.slam.grid import OCCUPIED_THRESHOLD
    from s2l_slam.slam.io import PNG_CROP_MARGIN

    extent = (grid.origin[0], grid.origin[0] + grid.log_odds.shape[1] * grid.resolution,
              grid.origin[1], grid.origin[1] + grid.log_odds.shape[0] * grid.resolution)
    # framed on the walls and the path (long beams through windows clear far beyond them)
    probabilities = grid.probabilities()
    rows, cols = np.nonzero(grid.observed & (probabilities >= OCCUPIED_THRESHOLD))
    walls = np.asarray(grid.origin) + (np.column_stack([cols, rows]) + 0.5) * grid.resolution
    seen = np.vstack([walls, np.asarray(poses).reshape(-1, 3)[:, :2]]
                     + ([] if truth is None else [np.asarray(truth)[:, :2]]))
    if len(seen):
        low, high = seen.min(axis=0) - PNG_CROP_MARGIN, seen.max(axis=0) + PNG_CROP_MARGIN
    else:  # nothing mapped, no path: the whole grid
        low, high = np.array(extent[0::2]), np.array(extent[1::2])
    width, height = high - low
    scale = 9.0 / max(width, height)
    fig, ax = plt.subplots(figsize=(max(width * scale, 3.0) + 1.2, max(height * scale, 3.0) + 1.0))
    shade = np.where(grid.observed, 1.0 - probabilities, UNKNOWN_SHADE)
    ax.imshow(shade, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    if truth is not None:
        ax.plot(truth[:, 0], truth[:, 1], color="tab:green", lw=0.8, label="ground truth")
    ax.plot(poses[:, 0], poses[:, 1], color="tab:red", lw=0.8, label="SLAM path")
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
