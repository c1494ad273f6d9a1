"""Laser scans turned into points: input sanity (REP-117) and the geometry SLAM needs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2l_slam.slam.pose import compose, inverse, transform_points, wrap_angle

# a turn and a half: a 360-degree scan deskewed while the robot turns spans a turn plus the
# turn during the sweep (2.84 rad/s over a 5 Hz sweep adds 0.57 rad); angles in degrees span far
# more (any scan wider than 9.5 deg)
MAX_BEAM_SPAN = 3.0 * np.pi


@dataclass(frozen=True)
class Scan:
    """One scan in the robot (base) frame.

    points: (N, 2) valid returns within max_laser_range; normals: (N, 2) unit surface normals
    of those points (from their neighbours in the same scan); free_ends: (M, 2) where beams that
    saw nothing up to the clearing range stop; origin: the sensor position (2,), or for a run of
    sparse scans merged for the map, where each ray started (N + M, 2: points, then free ends).
    Points keep the beam order, so neighbours in the array are neighbours on the sampled surface.
    """

    stamp: float
    points: np.ndarray
    normals: np.ndarray
    free_ends: np.ndarray
    origin: np.ndarray

    @property
    def surface_points(self) -> np.ndarray:
        """Points on sampled surfaces (with a neighbour close enough for a normal). Isolated far
        returns are left out of the correlative search: each is a blob in the likelihood field,
        and a scan taken where a keyframe was would match all of them at once."""
        return self.points[np.any(self.normals != 0.0, axis=1)]


def beam_angles(count: int, angles=None, angle_min=None, angle_increment=None) -> np.ndarray:
    """The beams' angles (rad), given or as angle_min + k * angle_increment; ValueError where
    they are not finite or span more than MAX_BEAM_SPAN (degrees, most likely)."""
    if angles is not None:
        angles = np.asarray(angles, dtype=np.float64)
        if angles.shape != (count,):
            raise ValueError(f"angles: expected {count} values (one per range), got {angles.shape}")
    elif angle_min is None or angle_increment is None:
        raise ValueError("give either angles or both angle_min and angle_increment")
    else:
        angles = angle_min + angle_increment * np.arange(count)
    if not np.isfinite(angles).all():
        raise ValueError("beam angles are not all finite")
    span = float(np.ptp(angles)) if count else 0.0
    if span > MAX_BEAM_SPAN:
        raise ValueError(f"beam angles span {span:.1f} rad, more than a turn and a half: are they in degrees? "
                         "(radians expected)")
    return angles


def deskewed(ranges: np.ndarray, angles: np.ndarray, sensor_pose, motion: np.ndarray,
             range_min: float = 0.0, range_max: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """A scan swept while the robot moved, as its sensor would have seen every beam from where
    it was at the scan's time: beam i was taken with the base at motion[i] (N, 3), its pose
    relative to the base at the scan's time. Returns (ranges, angles); a reading that is no
    point (+inf, NaN, not above range_min, above range_max) keeps its value and turns with the
    sensor, and a point stays within (range_min, range_max], so no reading changes kind."""
    ranges, angles = np.asarray(ranges, dtype=np.float64), np.asarray(angles, dtype=np.float64)
    sensor = np.asarray(sensor_pose, dtype=np.float64)
    # where the sensor was at each beam, in the sensor's frame at the scan's time
    at_beam = compose(inverse(sensor), compose(motion, sensor))
    with np.errstate(invalid="ignore"):
        point = np.isfinite(ranges) & (ranges > range_min) & (ranges <= range_max)
    r = np.where(point, ranges, 0.0)
    seen = transform_points(at_beam, np.column_stack([r * np.cos(angles), r * np.sin(angles)]))
    # each angle kept next to its beam's, so the beams' order (and a scan's seam) stays
    turned = angles + wrap_angle(np.where(point, np.arctan2(seen[:, 1], seen[:, 0]) - angles, at_beam[:, 2]))
    moved = np.clip(np.hypot(seen[:, 0], seen[:, 1]), np.nextafter(range_min, np.inf), range_max)
    return np.where(point, moved, ranges), turned


def at_range_max(ranges: np.ndarray, range_max: float) -> np.ndarray:
    """Which readings are range_max itself: the "no return" of many drivers (ROS 1's, a SICK's
    in its 8 m mode; a real surface exactly there is all but impossible), compared as LaserScan
    holds them (float32)."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(ranges) & (np.float32(ranges) == np.float32(range_max))


def make_scan(
    stamp: float,
    ranges,
    angles: np.ndarray,
    range_max: float,
    max_laser_range: float,
    range_min: float = 0.0,
    sensor_pose=(0.0, 0.0, 0.0),
    max_point_gap: float = 0.5,
) -> Scan:
    """Valid readings become points; NaN, zero, negative, below range_min and finite readings
    beyond range_max are dropped. +inf (no return), a reading of range_max itself (at_range_max)
    and finite readings beyond max_laser_range say the beam was free up to min(range_max,
    max_laser_range)."""
    # Beam order, so that neighbours in the arrays are neighbours on the surfaces.
    order = np.argsort(angles, kind="stable")
    r, angles = np.asarray(ranges, dtype=np.float64).ravel()[order], np.asarray(angles)[order]
    clear_range = min(range_max, max_laser_range)
    with np.errstate(invalid="ignore"):
        at_max = at_range_max(r, range_max)
        hit = np.isfinite(r) & (r > max(range_min, 0.0)) & (r <= range_max) & ~at_max & (r <= max_laser_range)
        free = np.isposinf(r) | at_max | (np.isfinite(r) & (r > max_laser_range) & (r <= range_max))
    unit = np.column_stack([np.cos(angles), np.sin(angles)])
    points = transform_points(sensor_pose, unit[hit] * r[hit, None])
    free_ends = transform_points(sensor_pose, unit[free] * clear_range)
    return Scan(
        stamp=float(stamp),
        points=points,
        normals=surface_normals(points, max_point_gap),
        free_ends=free_ends,
        origin=np.asarray(sensor_pose[:2], dtype=np.float64),
    )


def surface_normals(points: np.ndarray, max_gap: float) -> np.ndarray:
    """Unit normal of each point (in beam order) from the chord between its neighbours in the
    scan; one-sided where a neighbour is farther than `max_gap` (a depth jump); zero where both
    are (an isolated return constrains nothing)."""
    n = len(points)
    if n < 2:
        return np.zeros_like(points)
    gap = np.linalg.norm(np.diff(points, axis=0), axis=1) <= max_gap
    prev_ok = np.r_[False, gap]
    next_ok = np.r_[gap, False]
    idx = np.arange(n)
    ahead = np.where(next_ok, np.minimum(idx + 1, n - 1), idx)
    behind = np.where(prev_ok, np.maximum(idx - 1, 0), idx)
    tangent = points[ahead] - points[behind]
    length = np.linalg.norm(tangent, axis=1, keepdims=True)
    normals = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def densify(points: np.ndarray, max_gap: float, spacing: float) -> np.ndarray:
    """The points of one scan (in beam order) plus points every `spacing` along the gaps of at
    most `max_gap` between neighbours: the surfaces the beams sampled, not just the samples, so
    sparse far returns do not make a likelihood field of isolated blobs."""
    if len(points) < 2:
        return points
    gap = points[1:] - points[:-1]
    length = np.linalg.norm(gap, axis=1)
    n = np.where(length <= max_gap, np.floor(length / spacing), 0).astype(np.int64)
    seg = np.repeat(np.arange(len(n)), n)
    k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + 1
    t = (k / (n[seg] + 1.0))[:, None]
    return np.vstack([points, points[seg] + gap[seg] * t])


SEEN_THROUGH_MAX_BEAM_GAP = np.radians(2.0)  # wider gaps between returns (dropped beams) say nothing
_LANE = 8.0  # bearings of different seers are kept apart by this much (rad) in one sorted array
BREAKPOINT_INCIDENCE = np.radians(10.0)  # surfaces seen more glancingly than this break into pieces
BREAKPOINT_NOISE = 0.05  # m added to the breakpoint distance (range noise)


def small_objects(scan: Scan, max_extent: float) -> np.ndarray:
    """Which of the scan's returns belong to objects at most `max_extent` across (first to last
    return): runs of returns in beam order split where neighbours lie farther apart than a
    surface seen at BREAKPOINT_INCIDENCE would put them (the adaptive breakpoint detector of
    Borges and Aldon 2004), so a wall stays one run at any range, and where beams without a
    return lie between them (nothing says a surface goes on there)."""
    p = scan.points
    if len(p) < 2:
        return np.ones(len(p), dtype=bool)
    r = p - scan.origin
    step = np.abs(np.arctan2(r[:-1, 0] * r[1:, 1] - r[:-1, 1] * r[1:, 0], np.einsum("ij,ij->i", r[:-1], r[1:])))
    beam = max(float(np.median(step)), 1e-6)  # the beams' spacing
    reach = np.hypot(r[:-1, 0], r[:-1, 1]) * np.sin(beam) / np.sin(max(BREAKPOINT_INCIDENCE - beam, 1e-3))
    breaks = (np.linalg.norm(np.diff(p, axis=0), axis=1) > reach + BREAKPOINT_NOISE) | (step > 1.5 * beam)
    starts = np.r_[0, np.nonzero(breaks)[0] + 1]
    ends = np.r_[starts[1:] - 1, len(p) - 1]
    extent = np.linalg.norm(p[ends] - p[starts], axis=1)
    return np.repeat(extent <= max_extent, ends - starts + 1)


def rays(scan: Scan, free: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(bearing, range, point) of each return of `scan` from its sensor, sorted by bearing; with
    `free`, of its no-return beams too (out to where they said the way was free)."""
    ends = np.vstack([scan.points, scan.free_ends]) if free else scan.points
    r = ends - scan.origin
    bearing = np.arctan2(r[:, 1], r[:, 0])
    order = np.argsort(bearing)
    return bearing[order], np.hypot(r[order, 0], r[order, 1]), ends[order]


class Seers:
    """The returns of some scans (their rays(), and their sensors' origins) for seen_through()."""

    def __init__(self, scan_rays: list[tuple[np.ndarray, np.ndarray, np.ndarray]], origins: list[np.ndarray]):
        self.bearing = np.concatenate([np.zeros(0)] + [b + _LANE * k for k, (b, _, _) in enumerate(scan_rays)])
        self.reach = np.concatenate([np.zeros(0)] + [r for _, r, _ in scan_rays])
        self.ends = np.vstack([np.zeros((0, 2))] + [e for _, _, e in scan_rays])
        self.origins = np.array(origins).reshape(-1, 2)


def _looked_past(points: np.ndarray, seer_of_point: np.ndarray, seers: Seers, margin: float):
    """(which of `points` their seer looked past: its returns on both sides of the point's
    bearing, each within SEEN_THROUGH_MAX_BEAM_GAP of it, lie more than `margin` beyond the
    point; the indices of those two returns)."""
    query = points - seers.origins[seer_of_point]
    q_bearing = np.arctan2(query[:, 1], query[:, 0]) + _LANE * seer_of_point
    q_range = np.hypot(query[:, 0], query[:, 1])
    right = np.clip(np.searchsorted(seers.bearing, q_bearing), 1, len(seers.bearing) - 1)
    left = right - 1
    bearing, reach = seers.bearing, seers.reach
    past = ((bearing[left] <= q_bearing) & (q_bearing - bearing[left] <= SEEN_THROUGH_MAX_BEAM_GAP)
            & (q_bearing <= bearing[right]) & (bearing[right] - q_bearing <= SEEN_THROUGH_MAX_BEAM_GAP)
            & (np.minimum(reach[left], reach[right]) > q_range + margin))
    return past, left, right


def seen_free(points: np.ndarray, seer_of_point: np.ndarray, seers: Seers) -> np.ndarray:
    """Which of `points` (each in the robot frame of scan seer_of_point of `seers`, whose rays
    take their no-return beams too: rays(scan, free=True)) lie in the free space their seer
    saw: it looked past them (_looked_past)."""
    if len(points) == 0 or len(seers.bearing) < 2:
        return np.zeros(len(points), dtype=bool)
    return _looked_past(points, seer_of_point, seers, 0.0)[0]


def seen_through(points: np.ndarray, normals: np.ndarray, seer_of_point: np.ndarray, seers: Seers,
                 margin: float) -> np.ndarray:
    """Which of `points` (each in the robot frame of scan seer_of_point of `seers`, with its
    surface normal) their seer looked through: it looked more than `margin` past the point
    (_looked_past), and its two returns there lie more than `margin` off the point's surface
    line. Inside a static surface one of the two returns is at most about as far; at a
    surface's end seen edge-on both may be farther, but one lies on the surface's line; a point
    without a normal (isolated) is never flagged."""
    if len(points) == 0 or len(seers.bearing) < 2:
        return np.zeros(len(points), dtype=bool)
    past, left, right = _looked_past(points, seer_of_point, seers, margin)
    ends = seers.ends

    def off_line(i):
        return np.abs(np.einsum("ij,ij->i", ends[i] - points, normals))

    return past & (np.minimum(off_line(left), off_line(right)) > margin)
