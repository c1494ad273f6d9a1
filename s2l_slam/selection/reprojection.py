"""Moving a scan from one sensor's mounting onto another sensor's frame and angle grid.

The predicted scan comes from the sonar's origin; the SLAM expects every /scan in the LiDAR's
frame on the LiDAR's grid. Each return becomes a point in base_link, then in the target frame,
and is re-binned to the nearest target beam; where several land in one beam the nearest wins
(it would hide the others). A beam nothing lands in is +inf (no return) only where the source
said no return in its direction (the mountings are centimetres apart); where the source had a
return there that landed in a neighbouring beam, had no valid reading, or did not look, it is NaN
(no valid reading, REP-117): it must not clear free space through a wall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from s2l_slam.frames import Mounting
from s2l_slam.slam.pose import compose, inverse, transform_points


@dataclass(frozen=True)
class AngleGrid:
    """A scan's beam directions: angle_min + angle_increment * i for i < count."""

    angle_min: float
    angle_increment: float
    count: int

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.count)

    def beam_of(self, angles: np.ndarray) -> np.ndarray:
        """Index of the nearest beam to each angle (wrapped to within pi of the grid's
        centre), -1 where that is more than half an increment outside the grid."""
        centre = self.angle_min + 0.5 * self.angle_increment * (self.count - 1)
        wrapped = centre + (np.asarray(angles) - centre + np.pi) % (2.0 * np.pi) - np.pi
        index = np.rint((wrapped - self.angle_min) / self.angle_increment).astype(np.int64)
        return np.where((index >= 0) & (index < self.count), index, -1)


def reproject(
    ranges: np.ndarray,
    source_grid: AngleGrid,
    source_mount: Mounting,
    target_mount: Mounting,
    target_grid: AngleGrid,
    values: np.ndarray | None = None,
    fill_gaps: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Ranges of a scan taken at `source_mount`, as seen from `target_mount` on `target_grid`.

    Mountings are in base_link (either sensor may be upside down). Non-finite ranges carry no
    point. Returns (ranges on the target grid, +inf or NaN where no return lands (see the
    module's doc); the `values` (for example intensities) of the return each beam kept, 0 where
    none; None without `values`).
    fill_gaps: a beam beside the returns, whose source direction has a return that landed in a
    neighbouring beam, takes that return's range (a beam or so off its direction: for training
    labels nearer the truth than no reading; a SLAM is better served by the NaN).
    """
    ranges = np.asarray(ranges, dtype=np.float64)
    angles = source_grid.angles()
    hit = np.isfinite(ranges) & (ranges > 0.0)
    # in each sensor's upright equivalent (the same place, z up) a beam's angle is
    # handedness * its own
    r, a = ranges[hit], source_mount.handedness * angles[hit]
    source_to_target = compose(inverse(np.asarray(target_mount.pose)), np.asarray(source_mount.pose))
    points = transform_points(source_to_target, np.column_stack([r * np.cos(a), r * np.sin(a)]))
    hit_ranges = np.hypot(points[:, 0], points[:, 1])
    beam = target_grid.beam_of(target_mount.handedness * np.arctan2(points[:, 1], points[:, 0]))
    inside = beam >= 0
    beam, target_ranges = beam[inside], hit_ranges[inside]
    out = np.full(target_grid.count, np.inf)
    np.minimum.at(out, beam, target_ranges)
    in_base = target_mount.pose[2] + target_mount.handedness * target_grid.angles()
    source_beam = source_grid.beam_of(source_mount.handedness * (in_base - source_mount.pose[2]))
    said_free = np.zeros(target_grid.count, bool)
    said_free[source_beam >= 0] = np.isposinf(ranges[source_beam[source_beam >= 0]])
    out[np.isinf(out) & ~said_free] = np.nan
    if fill_gaps:
        seen_from_target = np.full(len(ranges), np.nan)
        seen_from_target[hit] = hit_ranges
        gap = np.isnan(out) & (source_beam >= 0)
        out[gap] = seen_from_target[source_beam[gap]]
    if values is None:
        return out, None
    # The value of the return each beam kept: of the points in a beam, the one at its minimum.
    kept_values = np.zeros(target_grid.count)
    nearest = target_ranges == out[beam]
    kept_values[beam[nearest]] = np.asarray(values, dtype=np.float64)[hit][inside][nearest]
    return out, kept_values
