"""Log-odds occupancy grid drawn from scans (keyframes, runs of sparse scans) at their optimised poses.

A beam's end point raises its cell's log-odds and the cells it passes lower theirs, each cell
counted at most once per scan; no-return beams only clear. The grid stores the plain sums and
clamps when read, so it does not depend on the order in which scans were drawn: adding new
scans to it gives the same grid as drawing everything again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from s2l_slam.slam.pose import bounds, transform_points, wrap_angle

LOG_ODDS_LIMIT = 10.0  # clamp when read: p in [4.5e-5, 0.99995]
GROW_MARGIN = 5.0  # metres added around the grid when it has to grow
RAYS_PER_CHUNK = 20000  # bounds the memory of one vectorised insertion


def log_odds(p: float) -> float:
    return math.log(p / (1.0 - p))


# map_server's trinary convention (its default thresholds)
OCCUPIED_THRESHOLD = 0.65
FREE_THRESHOLD = 0.196


@dataclass
class OccupancyGrid:
    """log_odds[row, col]: row = y, col = x; cell (0, 0) has its lower-left corner at origin."""

    log_odds: np.ndarray
    observed: np.ndarray
    origin: np.ndarray
    resolution: float

    def copy(self) -> "OccupancyGrid":
        return OccupancyGrid(self.log_odds.copy(), self.observed.copy(), self.origin.copy(), self.resolution)

    def probabilities(self) -> np.ndarray:
        """Occupancy probability per cell; 0.5 where never observed."""
        return 1.0 / (1.0 + np.exp(-np.clip(self.log_odds, -LOG_ODDS_LIMIT, LOG_ODDS_LIMIT)))

    def occupancy_values(self) -> np.ndarray:
        """nav_msgs/OccupancyGrid data, row-major from the origin, trinary as map_server and
        slam_toolbox publish it: 100 occupied, 0 free, -1 unknown or undecided. Nav2's static
        layer (trinary_costmap, lethal at 100) would read a graded 51-99 as free space."""
        p = self.probabilities()
        values = np.full(p.shape, -1, dtype=np.int8)
        values[self.observed & (p >= OCCUPIED_THRESHOLD)] = 100
        values[self.observed & (p <= FREE_THRESHOLD)] = 0
        return values


class GridBuilder:
    """Keeps the grid of a growing set of scans; redraws it when their poses moved."""

    def __init__(self, resolution: float, hit_probability: float, miss_probability: float, max_range: float):
        self.resolution = resolution
        self.hit = log_odds(hit_probability)
        self.miss = log_odds(miss_probability)
        # A drawn keyframe that moved by half a cell (at max_range, for a rotation) forces a redraw.
        self.max_shift = resolution / 2
        self.max_turn = resolution / 2 / max_range
        self.grid: OccupancyGrid | None = None
        self.drawn_poses = np.zeros((0, 3))
        self.rebuilds = 0

    def update(self, scans: list, poses: np.ndarray) -> OccupancyGrid:
        """The grid of `scans` (Scan objects) at `poses`, reusing what is already drawn: `scans`
        only ever grows at its end, the scans drawn before staying as they were."""
        n_drawn = len(self.drawn_poses)
        drawn = poses[:n_drawn]
        shift = np.abs(drawn[:, :2] - self.drawn_poses[:, :2]).max(initial=0.0)
        turn = np.abs(wrap_angle(drawn[:, 2] - self.drawn_poses[:, 2])).max(initial=0.0)
        if self.grid is None or shift > self.max_shift or turn > self.max_turn:
            self.grid, n_drawn = None, 0
            self.rebuilds += 1
        if n_drawn < len(scans) or self.grid is None:
            self._draw(scans[n_drawn:], poses[n_drawn : len(scans)])
        self.drawn_poses = poses[: len(scans)].copy()
        return self.grid

    def _draw(self, scans: list, poses: np.ndarray) -> None:
        origins, ends, is_hit, scan_id = [], [], [], []
        for k, (scan, pose) in enumerate(zip(scans, poses)):
            n_hit, n_free = len(scan.points), len(scan.free_ends)
            origins.append(np.broadcast_to(transform_points(pose, np.atleast_2d(scan.origin)), (n_hit + n_free, 2)))
            ends.append(transform_points(pose, np.vstack([scan.points, scan.free_ends])))
            is_hit.append(np.r_[np.ones(n_hit, bool), np.zeros(n_free, bool)])
            scan_id.append(np.full(n_hit + n_free, k))
        if not ends:
            if self.grid is None:
                self._grow(np.zeros((1, 2)))
            return
        origins, ends, is_hit, scan_id = map(np.concatenate, (origins, ends, is_hit, scan_id))
        self._grow(np.vstack([origins, ends]))
        # Chunks never split a scan, so each cell is counted once per scan.
        n_scans = len(scans)
        per_chunk = max(1, RAYS_PER_CHUNK * n_scans // len(ends))
        starts = np.r_[np.searchsorted(scan_id, np.arange(0, n_scans, per_chunk)), len(ends)]
        for a, b in zip(starts[:-1], starts[1:]):
            self._draw_rays(origins[a:b], ends[a:b], is_hit[a:b], scan_id[a:b])

    def _grow(self, points: np.ndarray) -> None:
        lo, hi = bounds(points)
        res = self.resolution
        if self.grid is None:
            origin = np.floor((lo - GROW_MARGIN) / res) * res
            shape = tuple(np.ceil((hi + GROW_MARGIN - origin) / res).astype(int)[::-1])
            self.grid = OccupancyGrid(np.zeros(shape, np.float32), np.zeros(shape, bool), origin, res)
            return
        g = self.grid
        top = g.origin + np.array(g.log_odds.shape[::-1]) * res
        if (lo >= g.origin).all() and (hi < top).all():
            return
        new_origin = np.where(lo < g.origin, np.floor((lo - GROW_MARGIN) / res) * res, g.origin)
        new_top = np.where(hi >= top, hi + GROW_MARGIN, top)
        before = np.rint((g.origin - new_origin) / res).astype(int)
        after = np.ceil((new_top - new_origin) / res).astype(int) - before - np.array(g.log_odds.shape[::-1])
        pad = ((before[1], after[1]), (before[0], after[0]))
        self.grid = OccupancyGrid(np.pad(g.log_odds, pad), np.pad(g.observed, pad), new_origin, res)

    def _draw_rays(self, origins, ends, is_hit, scan_id) -> None:
        g = self.grid
        rows, cols = g.log_odds.shape
        res = self.resolution
        delta = ends - origins
        length = np.linalg.norm(delta, axis=1)
        # Samples every cell length along each ray, stopping half a cell before its end.
        n = np.maximum(0, np.floor(length / res - 0.5)).astype(np.int64)
        ray = np.repeat(np.arange(len(n)), n)
        step = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        t = ((step + 0.5) * res / np.maximum(length, 1e-12)[ray])[:, None]
        samples = origins[ray] + delta[ray] * t
        free_cells = self._cell_index(samples)
        hit_cells = self._cell_index(ends[is_hit])
        # One update per cell and scan; a cell a scan hits is not also cleared by it.
        n_cells = rows * cols
        free_keys = _sorted_unique(scan_id[ray] * n_cells + free_cells)
        hit_keys = _sorted_unique(scan_id[is_hit] * n_cells + hit_cells)
        at = np.minimum(np.searchsorted(hit_keys, free_keys), max(len(hit_keys) - 1, 0))
        if len(hit_keys):
            free_keys = free_keys[hit_keys[at] != free_keys]
        free_count = np.bincount(free_keys % n_cells, minlength=n_cells)
        hit_count = np.bincount(hit_keys % n_cells, minlength=n_cells)
        flat = g.log_odds.reshape(-1)
        flat += (free_count * self.miss + hit_count * self.hit).astype(np.float32)
        g.observed.reshape(-1)[(free_count + hit_count) > 0] = True

    def _cell_index(self, points: np.ndarray) -> np.ndarray:
        g = self.grid
        c = np.floor((points - g.origin) / self.resolution).astype(np.int64)
        return c[:, 1] * g.log_odds.shape[1] + c[:, 0]


def _sorted_unique(keys: np.ndarray) -> np.ndarray:
    """np.unique for large int arrays, by sorting (much faster here than numpy's hashing)."""
    keys = np.sort(keys)
    return keys[np.r_[True, keys[1:] != keys[:-1]]] if len(keys) else keys
