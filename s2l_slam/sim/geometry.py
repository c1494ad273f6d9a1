"""2D geometry for the simulator: ray casting against wall segments and polygon tests.

Segments are rows [x1, y1, x2, y2] in metres; polygons are (M, 2) vertex arrays (closed
implicitly: the last vertex joins the first). Everything is vectorised over rays and segments.
"""

from __future__ import annotations

import numpy as np

# Rays times segments handled in one broadcast; bounds the temporary arrays to a few MB.
_CHUNK_ELEMENTS = 1 << 17
# A hit closer than this to the ray's origin is the surface the origin lies on, not a return.
_MIN_HIT_DISTANCE = 1e-9


def point_segment_distance(point, segments: np.ndarray) -> np.ndarray:
    """Distance (N,) from one point (2,) to each segment of (N, 4)."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    p = np.asarray(point, dtype=np.float64)
    a, e = seg[:, :2], seg[:, 2:] - seg[:, :2]
    length2 = np.einsum("ij,ij->i", e, e)
    u = np.einsum("ij,ij->i", p - a, e) / np.where(length2 > 0.0, length2, 1.0)
    closest = a + np.clip(u, 0.0, 1.0)[:, None] * e
    return np.hypot(*(p - closest).T)


def ray_hits(segments: np.ndarray, origin, angles) -> np.ndarray:
    """Distance (K, N) along each ray from `origin` at `angles` (K,) to each of `segments`
    (N, 4); +inf where the ray misses the segment."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    theta = np.asarray(angles, dtype=np.float64).reshape(-1)
    a = seg[:, :2] - np.asarray(origin, dtype=np.float64).reshape(2)  # first endpoints, relative
    e = seg[:, 2:] - seg[:, :2]  # segment directions
    dx, dy = np.cos(theta)[:, None], np.sin(theta)[:, None]
    # origin + t d = a + u e, solved with 2D cross products: t = (a x e)/(d x e), u = (a x d)/(d x e)
    denom = dx * e[:, 1] - dy * e[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0]) / denom
        u = (a[:, 0] * dy - a[:, 1] * dx) / denom
    return np.where((denom != 0.0) & (u >= 0.0) & (u <= 1.0) & (t > _MIN_HIT_DISTANCE), t, np.inf)


def ray_cast(segments: np.ndarray, origin, angles, max_range: float):
    """Cast rays from `origin` (2,) at world-frame `angles` (K,) against `segments` (N, 4).

    Returns (ranges, seg_index): ranges (K,) float64, the distance to the first segment hit,
    +inf where nothing is hit within max_range; seg_index (K,) int64, the hit segment's row,
    -1 where there is no hit.
    """
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    theta = np.asarray(angles, dtype=np.float64).reshape(-1)
    ranges = np.full(theta.shape, np.inf)
    index = np.full(theta.shape, -1, dtype=np.int64)
    # Only segments that come within max_range of the origin can be hit.
    near = np.flatnonzero(point_segment_distance(origin, seg) <= max_range) if len(seg) else []
    if len(near) == 0 or len(theta) == 0:
        return ranges, index
    chunk = max(1, _CHUNK_ELEMENTS // len(near))
    for start in range(0, len(theta), chunk):
        sl = slice(start, start + chunk)
        t = ray_hits(seg[near], origin, theta[sl])
        best = np.argmin(t, axis=1)
        best_t = t[np.arange(len(best)), best]
        hit = best_t <= max_range
        ranges[sl] = np.where(hit, best_t, np.inf)
        index[sl] = np.where(hit, near[best], -1)
    return ranges, index


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Boolean (P,): which of `points` (P, 2) lie inside `polygon` (M, 2) (even-odd rule)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    v = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
    inside = np.zeros(len(p), dtype=bool)
    lo, hi = v.min(axis=0), v.max(axis=0)
    candidates = np.flatnonzero(np.all((p >= lo) & (p <= hi), axis=1))
    if len(candidates) == 0:
        return inside
    x, y = p[candidates, 0:1], p[candidates, 1:2]
    x1, y1 = v[:, 0], v[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    # Count edges a horizontal ray to +x crosses; an odd count means inside.
    straddles = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    crossings = np.count_nonzero(straddles & (x < x_cross), axis=1)
    inside[candidates] = crossings % 2 == 1
    return inside


def polygon_segments(polygon: np.ndarray) -> np.ndarray:
    """The closed outline of a polygon (M, 2) as segments (M, 4)."""
    v = np.asarray(polygon, dtype=np.float64).reshape(-1, 2)
    return np.hstack([v, np.roll(v, -1, axis=0)])


def polyline_segments(points: np.ndarray) -> np.ndarray:
    """An open polyline (M, 2) as segments (M - 1, 4)."""
    v = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.hstack([v[:-1], v[1:]])


def arc_points(centre, radius: float, start: float, end: float, max_chord: float = 0.2) -> np.ndarray:
    """Points along a circular arc from angle `start` to `end` (radians, CCW if end > start),
    spaced so that no chord is longer than max_chord metres."""
    n = max(2, int(np.ceil(abs(end - start) * radius / max_chord)) + 1)
    a = np.linspace(start, end, n)
    return np.asarray(centre, dtype=np.float64) + radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def polygon_crosses_itself(polygon) -> bool:
    """Whether two edges of the closed polygon (P, 2) that do not share a corner cross."""
    p = np.asarray(polygon, dtype=np.float64)
    n = len(p)
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))  # the last edge shares a corner with the first
    a, b = p, np.roll(p, -1, axis=0)
    i, j = i[keep], j[keep]

    def side(p0, p1, q):
        return np.sign((p1[:, 0] - p0[:, 0]) * (q[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (q[:, 0] - p0[:, 0]))

    apart_j = side(a[i], b[i], a[j]) * side(a[i], b[i], b[j]) < 0
    apart_i = side(a[j], b[j], a[i]) * side(a[j], b[j], b[i]) < 0
    return bool(np.any(apart_i & apart_j))


def circle_polygon(centre, radius: float, sides: int = 12) -> np.ndarray:
    """A regular polygon (sides, 2) approximating a circle (round columns)."""
    a = np.arange(sides) * (2.0 * np.pi / sides)
    return np.asarray(centre, dtype=np.float64) + radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def rotation(theta: float) -> np.ndarray:
    """2x2 counter-clockwise rotation matrix."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def compose(pose, offset):
    """SE(2) composition pose * offset of (x, y, theta) tuples: where a sensor mounted at
    `offset` on a body at `pose` is, in the body's parent frame."""
    x, y, theta = pose
    dx, dy, dtheta = offset
    c, s = np.cos(theta), np.sin(theta)
    return np.array([x + c * dx - s * dy, y + s * dx + c * dy, float(wrap_angle(theta + dtheta))])
