"""Messages <-> arrays, in one place for every node: LaserScan, Energyscape, planar poses as
Odometry / TransformStamped / PoseStamped, static transforms, and stamps."""

from __future__ import annotations

import array
import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import Pose, PoseStamped, Quaternion, TransformStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from s2l_interfaces.msg import Energyscape
from s2l_slam import conventions
from s2l_slam.conventions import EnergyscapeAxes
from s2l_slam.frames import StaticTransforms
from s2l_slam.selection.reprojection import AngleGrid
from s2l_slam.selection.selector import Scan
from s2l_slam.slam.scan import at_range_max


# --- time ----------------------------------------------------------------------------------------
def stamp_to_ns(stamp: TimeMsg) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> TimeMsg:
    return TimeMsg(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def seconds_to_stamp(t: float) -> TimeMsg:
    return ns_to_stamp(int(round(t * 1e9)))


def stamp_to_seconds(stamp: TimeMsg) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


# --- planar poses (x, y, yaw) --------------------------------------------------------------------
def yaw_to_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def quaternion_to_yaw(q: Quaternion) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


PLANAR = [0, 1, 5]  # x, y and yaw among a ROS covariance's (x, y, z, roll, pitch, yaw)


def planar_covariance(covariance) -> array.array:
    """A ROS 6 x 6 row-major covariance holding an (x, y, yaw) one; z, roll and pitch, which a
    planar robot does not move in, 0 as in slam_toolbox."""
    full = np.zeros((6, 6))
    full[np.ix_(PLANAR, PLANAR)] = covariance
    return array.array("d", full.ravel())


def quaternion_tilt(q: Quaternion) -> float:
    """How far (rad) the rotation q tips its frame's z axis off its parent's."""
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (q.x * q.x + q.y * q.y))))


def pose_to_odometry(pose, stamp: TimeMsg, frame_id: str, child_frame_id: str, twist=(0.0, 0.0),
                     pose_covariance=None, twist_variance=(0.0, 0.0)) -> Odometry:
    """twist: (v, omega); pose_covariance: (x, y, yaw) 3 x 3 (None: 0); twist_variance: of v and
    omega (a unicycle's sideways speed is exactly 0)."""
    x, y, yaw = (float(v) for v in pose)
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, frame_id, child_frame_id
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation = yaw_to_quaternion(yaw)
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = float(twist[0]), float(twist[1])
    if pose_covariance is not None:
        msg.pose.covariance = planar_covariance(pose_covariance)
    msg.twist.covariance = planar_covariance(np.diag([twist_variance[0], 0.0, twist_variance[1]]))
    return msg


def odometry_to_pose(msg: Odometry) -> np.ndarray:
    p = msg.pose.pose
    return np.array([p.position.x, p.position.y, quaternion_to_yaw(p.orientation)])


def pose_to_transform(pose, stamp: TimeMsg, frame_id: str, child_frame_id: str) -> TransformStamped:
    x, y, yaw = (float(v) for v in pose)
    msg = TransformStamped()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, frame_id, child_frame_id
    msg.transform.translation.x, msg.transform.translation.y = x, y
    msg.transform.rotation = yaw_to_quaternion(yaw)
    return msg


def transform_to_pose(msg: TransformStamped) -> np.ndarray:
    t = msg.transform
    return np.array([t.translation.x, t.translation.y, quaternion_to_yaw(t.rotation)])


def add_static_transforms(tree: StaticTransforms, msg: TFMessage) -> list[str]:
    """Adds each of the message's transforms to the tree; returns why each refused one was."""
    refused = []
    for t in msg.transforms:
        shift, q = t.transform.translation, t.transform.rotation
        try:
            tree.add(t.header.frame_id, t.child_frame_id, (shift.x, shift.y, shift.z), (q.x, q.y, q.z, q.w))
        except ValueError as err:
            refused.append(str(err))
    return refused


def pose_to_pose_stamped(pose, stamp: TimeMsg, frame_id: str) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    set_pose(msg.pose, pose)
    return msg


def set_pose(msg: Pose, pose) -> None:
    """Write the planar pose (x, y, yaw) into a geometry_msgs/Pose."""
    x, y, yaw = (float(v) for v in pose)
    msg.position.x, msg.position.y = x, y
    msg.orientation = yaw_to_quaternion(yaw)


# --- LaserScan -----------------------------------------------------------------------------------
def make_scan(
    ranges: np.ndarray,
    stamp: TimeMsg,
    frame_id: str,
    *,
    range_min: float,
    range_max: float,
    intensities: np.ndarray | None = None,
    angle_min: float = conventions.AZIMUTH_MIN,
    angle_increment: float = conventions.AZIMUTH_INCREMENT,
    scan_time: float = 0.0,
    time_increment: float = 0.0,
) -> LaserScan:
    """A LaserScan on the shared grid by default; +inf = no return (REP-117)."""
    msg = LaserScan()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.angle_min, msg.angle_increment = float(angle_min), float(angle_increment)
    msg.angle_max = float(angle_min + (len(ranges) - 1) * angle_increment)
    msg.range_min, msg.range_max = float(range_min), float(range_max)
    msg.scan_time, msg.time_increment = float(scan_time), float(time_increment)
    msg.ranges = np.asarray(ranges, dtype=np.float32)
    if intensities is not None:
        msg.intensities = np.asarray(intensities, dtype=np.float32)
    return msg


@dataclass(frozen=True)
class ScanArrays:
    stamp_ns: int
    frame_id: str
    ranges: np.ndarray  # float64, as published (inf = no return, NaN = invalid)
    angles: np.ndarray
    range_min: float
    range_max: float
    intensities: np.ndarray | None
    time_increment: float = 0.0
    """s between beams (the sweep of a spinning LiDAR, for slam_node's deskewing); 0 where
    unknown, also for a non-finite value (the scan is still readable without it)."""
    scan_time: float = 0.0
    """s between scans; 0 where unknown or not finite, as time_increment."""


def scan_arrays(msg: LaserScan) -> ScanArrays:
    """The scan as arrays; raises ValueError for a scan no consumer can interpret."""
    n = len(msg.ranges)
    if n == 0:
        raise ValueError("LaserScan has no ranges")
    if not math.isfinite(msg.angle_increment) or msg.angle_increment == 0.0:
        raise ValueError(f"LaserScan angle_increment is {msg.angle_increment}")
    if not math.isfinite(msg.angle_min):
        raise ValueError(f"LaserScan angle_min is {msg.angle_min}")
    # angle_max must agree with the count: else the ranges or the increment are wrong, and
    # which one cannot be told. It is the last beam's angle, or one increment past it as many
    # 360-degree drivers give it (angle_max = 2 pi for 360 beams from 0: the end excluded).
    last = msg.angle_min + (n - 1) * msg.angle_increment
    if not min(abs(last - msg.angle_max), abs(last + msg.angle_increment - msg.angle_max)) <= 0.5 * abs(msg.angle_increment):
        raise ValueError(
            f"LaserScan has {n} ranges, but its angles say "
            f"{_beams_between(msg.angle_min, msg.angle_max, msg.angle_increment)}"
        )
    # a driver that leaves range_max at 0 would have every reading dropped as beyond it
    if not msg.range_max > max(msg.range_min, 0.0):
        raise ValueError(f"LaserScan range_max {msg.range_max} is not above range_min {msg.range_min}")
    if len(msg.intensities) not in (0, n):
        raise ValueError(f"LaserScan has {n} ranges but {len(msg.intensities)} intensities")
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    # no return, as the SLAM core's make_scan takes it: +inf here, for the selector too
    ranges[at_range_max(ranges, msg.range_max)] = np.inf
    return ScanArrays(
        stamp_ns=stamp_to_ns(msg.header.stamp),
        frame_id=msg.header.frame_id,
        ranges=ranges,
        angles=msg.angle_min + msg.angle_increment * np.arange(n),
        range_min=float(msg.range_min),
        range_max=float(msg.range_max),
        intensities=np.asarray(msg.intensities, dtype=np.float64) if len(msg.intensities) else None,
        time_increment=float(msg.time_increment) if math.isfinite(msg.time_increment) else 0.0,
        scan_time=float(msg.scan_time) if math.isfinite(msg.scan_time) else 0.0,
    )


def _beams_between(angle_min: float, angle_max: float, angle_increment: float) -> str:
    count = (angle_max - angle_min) / angle_increment
    return str(1 + round(count)) if math.isfinite(count) else f"angle_max {angle_max}"


def scan_from_message(msg: LaserScan) -> Scan:
    """The selector's view of a LaserScan; ValueError if its fields do not fit together."""
    arrays = scan_arrays(msg)
    grid = AngleGrid(float(msg.angle_min), float(msg.angle_increment), len(arrays.ranges))
    return Scan(arrays.stamp_ns, arrays.frame_id, arrays.ranges, grid, arrays.range_min, arrays.range_max,
                arrays.intensities, arrays.time_increment, arrays.scan_time)


# --- Energyscape ---------------------------------------------------------------------------------
def make_energyscape(
    image: np.ndarray,
    axes: EnergyscapeAxes,
    stamp: TimeMsg,
    *,
    frame_id: str = conventions.FRAME_SONAR,
    speed_of_sound: float,
    frequency_min: float,
    frequency_max: float,
) -> Energyscape:
    image = np.asarray(image, dtype=np.float32)
    if image.shape != (axes.azimuth_count, axes.range_count):
        raise ValueError(f"energyscape image has shape {image.shape}, axes say {(axes.azimuth_count, axes.range_count)}")
    msg = Energyscape()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    for field in dataclasses.fields(axes):  # the message's fields carry the same names
        setattr(msg, field.name, getattr(axes, field.name))
    msg.speed_of_sound, msg.frequency_min, msg.frequency_max = speed_of_sound, frequency_min, frequency_max
    # [azimuth][range], row-major; as an array.array, which the message takes as it is (a numpy
    # array would be checked value by value in Python: 7 ms per energyscape)
    msg.image = array.array("f", image.tobytes())
    return msg


SCALE_FLOOR_TOLERANCE = 0.01  # dB: the floor in float32 against the image in float32


def energyscape_arrays(msg: Energyscape) -> tuple[np.ndarray, EnergyscapeAxes]:
    """(image [azimuth][range], axes); raises ValueError if the image does not fit its axes or
    holds a NaN or infinite value, or one under its own scale_floor."""
    axes = EnergyscapeAxes(**{f.name: getattr(msg, f.name) for f in dataclasses.fields(EnergyscapeAxes)})
    image = np.asarray(msg.image, dtype=np.float32)
    if image.size != axes.azimuth_count * axes.range_count or image.size == 0:
        raise ValueError(
            f"energyscape holds {image.size} values, axes say {axes.azimuth_count} x {axes.range_count}"
        )
    if not np.isfinite(image).all():
        # S2L-Net would turn them into "no return anywhere": a scan that clears the map.
        raise ValueError("energyscape holds non-finite values (NaN or inf)")
    if image.min() < axes.scale_floor - SCALE_FLOOR_TOLERANCE:
        # a blanked frame written far below the floor it declares reads as "no echo anywhere" too
        raise ValueError(f"energyscape holds values under its scale_floor ({image.min():g} < {axes.scale_floor:g})")
    return image.reshape(axes.azimuth_count, axes.range_count), axes
