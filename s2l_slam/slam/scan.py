"""Laser scans turned into points: input sanity (REP-117) and the geometry SLAM needs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from s2l_slam.slam.pose import transform_points

NORMAL_NEIGHBOURS = 5


@dataclass(frozen=True)
class Scan:
    """One scan in the robot (base) frame.

    points: (N, 2) valid returns within max_laser_range; normals: (N, 2) unit surface normals
    of those points (from their neighbours in the same scan); free_ends: (M, 2) where beams that
    saw nothing up to the clearing range stop; origin: the sensor position.
    """

    stamp: float
    points: np.ndarray
    normals: np.ndarray
    free_ends: np.ndarray
    origin: np.ndarray


def beam_angles(count: int, angles=None, angle_min=None, angle_increment=None) -> np.ndarray:
    if angles is not None:
        angles = np.asarray(angles, dtype=np.float64)
        if angles.shape != (count,):
            raise ValueError(f"angles: expected {count} values (one per range), got {angles.shape}")
        return angles
    if angle_min is None or angle_increment is None:
        raise ValueError("give either angles or both angle_min and angle_increment")
    return angle_min + angle_increment * np.arange(count)


def make_scan(
    stamp: float,
    ranges,
    angles: np.ndarray,
    range_max: float,
    max_laser_range: float,
    range_min: float = 0.0,
    sensor_pose=(0.0, 0.0, 0.0),
) -> Scan:
    """Valid readings become points; NaN, zero, negative, below range_min and finite readings
    beyond range_max are dropped. +inf (no return) and finite readings beyond max_laser_range
    say the beam was free up to min(range_max, max_laser_range)."""
    r = np.asarray(ranges, dtype=np.float64).ravel()
    clear_range = min(range_max, max_laser_range)
    with np.errstate(invalid="ignore"):
        hit = np.isfinite(r) & (r > max(range_min, 0.0)) & (r <= min(range_max, max_laser_range))
        free = (np.isposinf(r) | (np.isfinite(r) & (r > max_laser_range) & (r <= range_max)))
    unit = np.column_stack([np.cos(angles), np.sin(angles)])
    points = transform_points(sensor_pose, unit[hit] * r[hit, None])
    free_ends = transform_points(sensor_pose, unit[free] * clear_range)
    return Scan(
        stamp=float(stamp),
        points=points,
        normals=surface_normals(points),
        free_ends=free_ends,
        origin=np.asarray(sensor_pose[:2], dtype=np.float64),
    )


def surface_normals(points: np.ndarray) -> np.ndarray:
    """Unit normal of each point: the least-variance direction of its nearest neighbours."""
    if len(points) < 3:
        return np.zeros_like(points)
    k = min(NORMAL_NEIGHBOURS, len(points))
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    sxx, syy = (nb[..., 0] ** 2).sum(1), (nb[..., 1] ** 2).sum(1)
    sxy = (nb[..., 0] * nb[..., 1]).sum(1)
    # Principal axis angle of the 2x2 scatter matrix; the normal is perpendicular to it.
    phi = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    return np.column_stack([-np.sin(phi), np.cos(phi)])
