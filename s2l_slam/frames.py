"""Sensor mountings from the static transform tree (/tf_static), projected onto the plane.

A robot description rarely gives base_link -> laser in one step: robot_state_publisher
publishes a tree (base_footprint -> base_link -> lidar_mount -> laser, say). A mounting is the
whole chain from the robot's base frame to a sensor's frame, composed in 3-D and then
projected onto the base frame's plane: the position (x, y), the heading yaw (where the sensor's
x axis points) and whether the sensor is mounted upside down (its z axis pointing down). An
upside-down sensor's scans are mirrored: its beam at angle a looks along yaw - a, not yaw + a
(what slam_toolbox calls an inverted laser). A tilt off the plane beyond that flip is reported,
not corrected: a planar SLAM cannot use a tilted scan's geometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Mounting:
    """Where a sensor sits in the base frame: pose (x, y, yaw) in m and rad."""

    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    upside_down: bool = False
    tilt: float = 0.0
    """Angle (rad) between the sensor's scan plane and the base frame's plane, after any flip."""

    def __post_init__(self) -> None:
        pose = tuple(float(v) for v in self.pose)
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise ValueError(f"a mounting is a finite (x, y, yaw), got {self.pose}")
        object.__setattr__(self, "pose", pose)

    @property
    def handedness(self) -> float:
        """+1 upright, -1 upside down: a beam at angle a in the sensor looks along
        yaw + handedness * a in the base frame."""
        return -1.0 if self.upside_down else 1.0

    def upright(self, ranges: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A scan's (ranges, angles) as an upright sensor at `pose` would give them: an
        upside-down sensor's beams mirrored, and reversed so that they run in the same sense as
        before (reprojection.reproject applies the same rule through `handedness`)."""
        if not self.upside_down:
            return ranges, angles
        return ranges[::-1], -angles[::-1]


class StaticTransforms:
    """The static transform tree: for each child frame, its transform from its parent (the last
    one given wins, as in tf2). Frame names are taken without a leading "/" (ROS 1's style,
    which tf2 refuses), so a converted ROS 1 bag's tree still connects."""

    def __init__(self) -> None:
        self._parents: dict[str, tuple[str, Rotation, np.ndarray]] = {}
        self._mountings: dict[tuple[str, str], Mounting | None] = {}  # looked up since the last add

    def add(self, parent: str, child: str, translation, quaternion_xyzw) -> None:
        """One transform parent -> child; raises ValueError (and keeps the tree as it was) for a
        non-finite one, a quaternion of zero length or a frame that would become its own
        ancestor."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        translation = np.asarray(translation, dtype=np.float64)
        quaternion = np.asarray(quaternion_xyzw, dtype=np.float64)
        if translation.shape != (3,) or quaternion.shape != (4,):
            raise ValueError(f"{parent} -> {child}: a translation needs 3 values and a quaternion 4")
        if not (np.isfinite(translation).all() and np.isfinite(quaternion).all()):
            raise ValueError(f"{parent} -> {child}: non-finite transform {translation}, {quaternion}")
        if not np.linalg.norm(quaternion) > 1e-9:
            raise ValueError(f"{parent} -> {child}: the rotation quaternion has zero length")
        if parent == child or child in self._ancestors(parent):
            raise ValueError(f"{parent} -> {child}: would make {child} its own ancestor")
        self._parents[child] = (parent, Rotation.from_quat(quaternion), translation)
        self._mountings.clear()

    def mounting(self, base: str, frame: str) -> Mounting | None:
        """`frame`'s mounting in `base`; None when the tree does not connect them."""
        base, frame = base.lstrip("/"), frame.lstrip("/")
        if (base, frame) not in self._mountings:
            self._mountings[base, frame] = self._mounting(base, frame)
        return self._mountings[base, frame]

    def _mounting(self, base: str, frame: str) -> Mounting | None:
        from_frame = self._ancestors(frame)
        from_base = self._ancestors(base)
        common = next((a for a in from_base if a in from_frame), None)
        if common is None:
            return None
        # T(base <- frame) = T(common <- base)^-1 * T(common <- frame)
        base_r, base_t = from_base[common]
        frame_r, frame_t = from_frame[common]
        rotation = base_r.inv() * frame_r
        translation = base_r.inv().apply(frame_t - base_t)
        m = rotation.as_matrix()
        return Mounting(
            pose=(float(translation[0]), float(translation[1]), math.atan2(m[1, 0], m[0, 0])),
            upside_down=bool(m[2, 2] < 0.0),
            tilt=math.acos(min(1.0, abs(m[2, 2]))),
        )

    def _ancestors(self, frame: str) -> dict[str, tuple[Rotation, np.ndarray]]:
        """Each ancestor of `frame`, nearest first, with `frame`'s transform from it (itself
        first, with the identity)."""
        rotation, translation = Rotation.identity(), np.zeros(3)
        chain = {frame: (rotation, translation)}
        while frame in self._parents:
            frame, r, t = self._parents[frame]
            rotation, translation = r * rotation, r.apply(translation) + t
            chain[frame] = (rotation, translation)
        return chain
