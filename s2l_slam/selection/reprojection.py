"""Moving a scan from one sensor's mounting onto another sensor's frame and angle grid.

The predicted scan comes from the sonar's origin; the SLAM expects every /scan in the LiDAR's
frame on the LiDAR's grid. Each return becomes a point in base_link, then in the target frame,
and is re-binned to the nearest target beam; where several land in one beam the nearest wins
(it would hide the others). A beam nothing lands in takes what the source said in its direction
(the mountings are centimetres apart): no return (+inf), or no valid reading (NaN, REP-117).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    angles: np.ndarray,
    source_mount,
    target_mount,
    target_grid: AngleGrid,
    values: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Ranges of a scan taken at `source_mount`, as seen from `target_mount` on `target_grid`.

    Mountings are (x, y, yaw) in base_link; `angles` increase. Non-finite ranges carry no
    point. Returns (ranges on the target grid, where no return lands +inf or NaN as the source
    beam nearest in direction has it; the `values` (for example intensities) of the return each
    beam kept, 0 where none; None without `values`).
    """
    ranges = np.asarray(ranges, dtype=np.float64)
    angles = np.asarray(angles, dtype=np.float64)
    hit = np.isfinite(ranges) & (ranges > 0.0)
    r, a = ranges[hit], angles[hit]
    source_to_target = compose(inverse(np.asarray(target_mount, float)), np.asarray(source_mount, float))
    points = transform_points(source_to_target, np.column_stack([r * np.cos(a), r * np.sin(a)]))
    target_ranges = np.hypot(points[:, 0], points[:, 1])
    beam = target_grid.beam_of(np.arctan2(points[:, 1], points[:, 0]))
    inside = beam >= 0
    beam, target_ranges = beam[inside], target_ranges[inside]
    out = np.full(target_grid.count, np.inf)
    np.minimum.at(out, beam, target_ranges)
    source_beam = np.rint(np.interp(target_grid.angles() + target_mount[2] - source_mount[2], angles,
                                    np.arange(len(angles)))).astype(np.int64)
    out[np.isinf(out) & np.isnan(ranges[source_beam])] = np.nan
    if values is None:
        return out, None
    # The value of the return each beam kept: of the points in a beam, the one at its minimum.
    kept_values = np.zeros(target_grid.count)
    nearest = target_ranges == out[beam]
    kept_values[beam[nearest]] = np.asarray(values, dtype=np.float64)[hit][inside][nearest]
    return out, kept_values
