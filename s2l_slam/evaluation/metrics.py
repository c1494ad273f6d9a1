"""Trajectory and map accuracy of a run against the simulator's ground truth (ROS-free).

Frames: the SLAM's map frame is anchored at the robot's true start pose (the odometry starts
there at zero), so a ground-truth pose in `world` is compared in that frame as
between(start, truth).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from s2l_slam import conventions
from s2l_slam.evaluation.relations import nearest_within
from s2l_slam.sim.geometry import points_in_polygon, ray_cast
from s2l_slam.slam.pose import between, compose

OCCUPIED_P = 0.65
MAP_TOLERANCE_M = 0.10
RECOVERED_M = 0.1


def match_by_stamp(stamps_a, stamps_b, tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) of the stamps present in both (within tol)."""
    stamps_a, stamps_b = np.asarray(stamps_a, float), np.asarray(stamps_b, float)
    if not len(stamps_b):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    j = np.clip(np.searchsorted(stamps_b, stamps_a), 0, max(len(stamps_b) - 1, 0))
    best = j.copy()
    left = np.clip(j - 1, 0, None)
    closer = np.abs(stamps_b[left] - stamps_a) < np.abs(stamps_b[j] - stamps_a)
    best[closer] = left[closer]
    ok = np.abs(stamps_b[best] - stamps_a) <= tol
    return np.flatnonzero(ok), best[ok]


def anchor(start_pose, truth_poses) -> np.ndarray:
    """Ground-truth poses (world) in the map frame anchored at the true start pose."""
    return between(np.asarray(start_pose, float), np.asarray(truth_poses, float))


def position_errors(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.asarray(estimate)[:, :2] - np.asarray(truth)[:, :2], axis=1)


def rmse(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(errors)))) if len(errors) else float("nan")


def align_se2(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """The estimate moved by the SE(2) transform that best fits its positions to the truth
    (least squares, Umeyama without scale)."""
    p, q = np.asarray(estimate)[:, :2], np.asarray(truth)[:, :2]
    mp, mq = p.mean(0), q.mean(0)
    h = (p - mp).T @ (q - mq)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, d]) @ u.T
    yaw = np.arctan2(r[1, 0], r[0, 0])
    t = mq - r @ mp
    return compose(np.array([t[0], t[1], yaw]), estimate)


def paired_with_truth(stamps, poses, truth_stamps, truth_poses, max_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(estimated poses, truth poses) paired in time: each estimated pose with the truth pose
    nearest to it within max_dt (as evo associates them: one pair per estimated pose, however
    dense the truth); ValueError where fewer than two pair up."""
    order = np.argsort(truth_stamps)
    truth_stamps, truth_poses = np.asarray(truth_stamps, float)[order], np.asarray(truth_poses, float)[order]
    nearest = nearest_within(truth_stamps, np.asarray(stamps, float), max_dt)
    paired = nearest >= 0
    if paired.sum() < 2:
        raise ValueError(f"ground truth: only {int(paired.sum())} of the {len(paired)} estimated poses have a "
                         f"truth pose within {max_dt} s (are the clocks the same?)")
    return np.asarray(poses, float)[paired], truth_poses[nearest[paired]]


def ate_against_truth(estimate: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """Absolute trajectory error of an estimate against a ground-truth trajectory in frames of
    their own (a recorded robot's: motion capture, a reference SLAM), paired pose by pose
    (paired_with_truth). aligned: after the SE(2) fit of the estimate to the truth; anchored:
    both seen from their first pose."""
    aligned = position_errors(align_se2(estimate, truth), truth)
    anchored = position_errors(between(estimate[0], estimate), between(truth[0], truth))
    return {"poses_paired": len(estimate), "ate_rmse_aligned_m": rmse(aligned),
            "ate_max_aligned_m": float(aligned.max()), "ate_rmse_anchored_m": rmse(anchored)}


@dataclass(frozen=True)
class TrajectoryMetrics:
    ate_rmse_m: float
    final_ate_rmse_m: float
    ate_rmse_aligned_m: float
    max_error_in_smoke_m: float
    time_to_recover_s: float


def trajectory_metrics(
    truth_stamps,
    truth_world,
    start_pose,
    online_stamps,
    online_poses,
    final_stamps,
    final_poses,
    smoke_polygons: list[np.ndarray],
) -> TrajectoryMetrics:
    """Online = what the robot believes at each stamp (map->odom as the SLAM had it then,
    composed with odometry); final = the optimised path at the end (final_at: carried on through
    the stamps the SLAM took no scan at). Both are scored at every ground-truth stamp; the
    aligned error is the final path's.
    max_error_in_smoke_m: largest online error while the robot is inside a smoke polygon (NaN if it
    never is: a run without smoke, or a route that misses it, has nothing to measure);
    time_to_recover_s: the longest, over the robot's exits from smoke, from its first stamp
    outside until the online error is under 0.1 m (0 where it already is); NaN where an exit
    never recovers, or where the run has no exit to measure (it never entered smoke, or ends
    in the smoke it entered)."""
    truth = anchor(start_pose, truth_world)
    truth_stamps = np.asarray(truth_stamps, float)
    io, it = match_by_stamp(online_stamps, truth_stamps)
    online = np.asarray(online_poses, float)[io]
    online_err = position_errors(online, truth[it])
    final = final_at(np.asarray(online_stamps, float)[io], online, final_stamps, final_poses)
    inside = np.zeros(len(it), bool)
    for polygon in smoke_polygons:
        inside |= points_in_polygon(np.asarray(truth_world)[it, :2], polygon)
    in_smoke_err = online_err[inside]
    exits = np.flatnonzero(inside[:-1] & ~inside[1:]) + 1  # each pass's first stamp out of the smoke
    recoveries = []
    for first_out in exits:
        back = np.flatnonzero(online_err[first_out:] < RECOVERED_M)
        recoveries.append(truth_stamps[it[first_out + back[0]]] - truth_stamps[it[first_out]] if len(back) else np.nan)
    return TrajectoryMetrics(
        ate_rmse_m=rmse(online_err),
        final_ate_rmse_m=rmse(position_errors(final, truth[it])),
        ate_rmse_aligned_m=rmse(position_errors(align_se2(final, truth[it]), truth[it])) if np.isfinite(final).all() else float("nan"),
        max_error_in_smoke_m=float(in_smoke_err.max()) if len(in_smoke_err) else float("nan"),
        time_to_recover_s=float(np.max(recoveries)) if recoveries else float("nan"),
    )


def final_at(stamps, online, final_stamps, final_poses) -> np.ndarray:
    """The final path at each of `stamps` (the online estimate `online` is at each): where the
    SLAM took no scan (odom_smoke's smoke room, a pause of both sources), its optimised pose at
    the last stamp before that it took (the first, before any), moved on as the online estimate
    moved from there: by the odometry, corrected as the SLAM corrects it, as the robot rode on
    it. Without it the final path's error would be scored only where the SLAM saw."""
    has, at = match_by_stamp(stamps, final_stamps)
    if not len(has):  # the SLAM took no scan at all (a run cut short in smoke)
        return np.full_like(online, np.nan)
    source = np.full(len(stamps), -1)
    source[has] = at
    last = np.maximum.accumulate(np.where(source >= 0, np.arange(len(stamps)), -1))
    last[last < 0] = has[0]
    return compose(np.asarray(final_poses, float)[source[last]], between(online[last], online))


@dataclass(frozen=True)
class MapMetrics:
    map_f1: float
    map_precision: float
    map_recall: float


def visible_wall_points(segments: np.ndarray, truth_world: np.ndarray, lidar_mount, max_range: float) -> np.ndarray:
    """The wall points a clean LiDAR sees from the true path (world frame)."""
    sensors = compose(np.asarray(truth_world, float), np.asarray(lidar_mount, float))
    points = []
    for x, y, yaw in sensors:
        angles = yaw + conventions.azimuths()
        r, _ = ray_cast(segments, np.array([x, y]), angles, max_range)
        hit = np.isfinite(r)
        points.append(np.column_stack([x + r[hit] * np.cos(angles[hit]), y + r[hit] * np.sin(angles[hit])]))
    return np.unique(np.round(np.vstack(points), 3), axis=0) if points else np.zeros((0, 2))


def occupied_points(probabilities: np.ndarray, observed: np.ndarray, origin, resolution: float) -> np.ndarray:
    """Centres (map frame) of the cells with p >= 0.65."""
    rows, cols = np.nonzero(observed & (probabilities >= OCCUPIED_P))
    return np.column_stack([origin[0] + (cols + 0.5) * resolution, origin[1] + (rows + 0.5) * resolution])


def map_metrics(occupied_map: np.ndarray, start_pose, wall_points_world: np.ndarray, tolerance: float = MAP_TOLERANCE_M) -> MapMetrics:
    """Occupied cells (map frame, moved into the world with the start-pose anchoring) against
    the visible walls: precision = share of occupied cells within `tolerance` of a wall point,
    recall = share of wall points within `tolerance` of an occupied cell."""
    if len(occupied_map) == 0 or len(wall_points_world) == 0:
        return MapMetrics(0.0, 0.0, 0.0)
    start = np.asarray(start_pose, float)
    c, s = np.cos(start[2]), np.sin(start[2])
    occupied = occupied_map @ np.array([[c, s], [-s, c]]) + start[:2]
    d_occ, _ = cKDTree(wall_points_world).query(occupied, distance_upper_bound=tolerance)
    d_wall, _ = cKDTree(occupied).query(wall_points_world, distance_upper_bound=tolerance)
    precision = float(np.mean(np.isfinite(d_occ)))
    recall = float(np.mean(np.isfinite(d_wall)))
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return MapMetrics(map_f1=f1, map_precision=precision, map_recall=recall)

