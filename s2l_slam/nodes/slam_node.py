"""`slam_node`: the SLAM core (s2l_slam.slam) on ROS topics.

Subscribes /scan (sensor-data QoS) and odometry (/odom, or TF odom->base_link when no /odom
arrives; odometry of another frame, base_footprint say, is carried to base_link along
/tf_static); the LiDAR's mounting comes from /tf_static (the chain base_link -> ... -> the scan's
frame; an upside-down LiDAR's scans are mirrored back, s2l_slam.frames) or parameters.
Publishes /map and /map_metadata (reliable, transient_local), /path, /pose, map->odom on /tf
and /diagnostics; /pose carries the pose's covariance (x, y, yaw): the pose graph's marginal at
a keyframe, grown by the match or odometry since (Slam's ScanResult.covariance). While no scan
comes (a silent LiDAR, a selector with nothing to send), the pose rides on odometry, corrected
as the SLAM corrects it (its estimate of the odometry's systematic errors): each odometry
message republishes map->odom and the /pose it gives (map->odom is held if the last scan had no
odometry). /path and /map grow with scans only: /path on each keyframe
and on each scan too sparse to match, whose pose comes from odometry. Parameters:
config/slam.yaml (the SlamConfig fields, slam_toolbox-like names, plus SlamNodeConfig).
Services (std_srvs/Trigger) ~/save_map, ~/save_trajectory and ~/save_state write into
`output_directory`. Malformed inputs (a scan whose fields do not fit together, a non-finite
odometry pose or static transform) are logged and dropped, the scans and odometry counted; NaN
ranges are invalid beams (REP-117), and only those beams are left out.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import MapMetaData, OccupancyGrid, Odometry, Path as PathMsg
from sensor_msgs.msg import LaserScan
from std_srvs.srv import Trigger
from tf2_msgs.msg import TFMessage

from s2l_slam import conventions
from s2l_slam.frames import Mounting, StaticTransforms
from s2l_slam.nodes.base import LATCHED_QOS, ODOMETRY_QOS, RELIABLE_QOS, SENSOR_QOS, STATIC_TF_QOS, LatencyMeter, S2LNode, run_node
from s2l_slam.nodes.messages import (
    add_static_transforms,
    ns_to_stamp,
    odometry_to_pose,
    planar_covariance,
    quaternion_tilt,
    pose_to_pose_stamped,
    pose_to_transform,
    scan_arrays,
    seconds_to_stamp,
    set_pose,
    stamp_to_ns,
    stamp_to_seconds,
    transform_to_pose,
)
from s2l_slam.slam.config import SlamConfig
from s2l_slam.slam.io import write_map_server, write_tum
from s2l_slam.slam.pose import between, compose, inverse
from s2l_slam.slam.scan import beam_angles, deskewed
from s2l_slam.slam.slam import Slam

# A LiDAR tilted further than this off the base plane is reported: its scans, used as if level,
# read distances in the plane up to 1 - cos(10 deg) = 1.5 % long and may see the floor; so is
# odometry that tips the base as far (only its yaw and planar position are used).
MAX_TILT = math.radians(10.0)
# Scans stamped this much before the last one mean that time went back (a bag replayed, looped);
# one stamped this much (and PAUSE_PERIODS periods) after it, and ahead of the odometry, waits
# for the next scan or the odometry to reach it: a scan stamped before it again makes it a
# glitch (a driver's bad stamp), which would otherwise have every scan after it rejected as
# older than the last.
TIME_JUMP_BACK_S = TIME_JUMP_AHEAD_S = 1.0
# A scan whose time_increment says its sweep took longer than this is no 2-D LiDAR's (the
# slowest spin at 5 Hz or so): the field is wrong, and deskewing by it would smear the scan.
MAX_SWEEP_S = 1.0
# Scans this long without any odometry are said to have none (a wrong topic, say), not merely
# to have come before it.
NO_ODOMETRY_NOTE_S = 2.0
# ... and of odometry without a scan (a misspelt scan_topic)
NO_SCAN_WARNING_S = 5.0
# ... and this many scans without odometry near them while odometry comes (another clock?)
SCANS_WITHOUT_ODOMETRY_WARNING = 10
# Scans held at most while they wait for odometry at their stamps (a LiDAR far faster than its
# odometry goes on with the newest odometry rather than fall behind).
MAX_SCANS_WAITING = 10
# ... and while /tf_static has not yet given the scan frame's mounting: the LiDAR driver's
# static transform may come a moment after its first scans (processes starting together)
MOUNTING_WAIT_S = 1.0
STAMP_TOLERANCE_S = 1e-6
# A gap in the scans of this many periods (and scan_timeout_s) or more is a source that paused,
# not scans lost on the way
PAUSE_PERIODS = 5


@dataclass
class SlamNodeConfig:
    map_frame: str = conventions.FRAME_MAP
    odom_frame: str = conventions.FRAME_ODOM
    """The odometry's frame, whose parent the node makes map (map->odom on /tf); set it to
    base_frame on a robot without odometry: the node then publishes map->base_frame."""
    base_frame: str = conventions.FRAME_BASE
    scan_topic: str = conventions.TOPIC_SCAN
    odom_topic: str = conventions.TOPIC_ODOM
    sensor_x: float = 0.0
    """LiDAR mounting in base_frame (m, rad), used while /tf_static has no chain to the scan's
    frame (a scan in base_frame itself needs none)."""
    sensor_y: float = 0.0
    sensor_yaw: float = 0.0
    deskew: bool = True
    """Undo the motion during a scan's sweep (a LaserScan with a time_increment): each beam
    moved, by odometry, to where the LiDAR was at the scan's stamp (its first beam's time)."""
    publish_tf: bool = True
    """Publish map->odom on /tf; off where another node owns that transform (robot_localization
    in the map frame, fusing /pose and its covariance)."""
    transform_timeout: float = 0.0
    """s added to the stamp of the map->odom transform (slam_toolbox's transform_timeout, AMCL's
    transform_tolerance): tf2 then finds base_link in map up to this long after the last scan,
    as navigation stacks ask (slam_toolbox's default is 0.2); 0: stamped as its scan, as the
    evaluation reads it."""
    odom_max_age_s: float = 0.5
    """Odometry older than this (relative to a scan) is not used for it."""
    scan_timeout_s: float = 0.5
    """With no scan for this long (s, of odometry stamps), each odometry message republishes
    map->odom and /pose: the last scan's pose carried on by the odometry since, corrected as the
    SLAM corrects it (held if that scan had no odometry), so that the map->base_link chain stays
    current; 0: off."""
    output_directory: str = "out/slam"
    """Where the save services write map.pgm/.yaml, trajectory.tum and state.npz."""
    resume_state: str = ""
    """A state file from ~/save_state to resume mapping from."""
    map_start_pose: tuple[float, ...] = ()
    """x, y, yaw (m, rad) of the robot in map_frame at its first scan (slam_toolbox's
    map_start_pose): a resumed map whose robot restarted, odometry and all, is searched for
    around it (within loop_search_linear_window / loop_search_angular_window) and goes on from
    there; a new map starts there. Empty: a new map starts at the odometry's pose, and a resumed
    one goes on in the odometry frame it was saved in."""

    def __post_init__(self) -> None:
        for name in ("transform_timeout", "odom_max_age_s", "scan_timeout_s"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise ValueError(f"slam_node: {name} must be >= 0 s, got {getattr(self, name)}")
        if len(self.map_start_pose) not in (0, 3) or not all(map(math.isfinite, self.map_start_pose)):
            raise ValueError(f"slam_node: map_start_pose must be [x, y, yaw] or [], got {list(self.map_start_pose)}")
        frames = {"map_frame": self.map_frame, "odom_frame": self.odom_frame, "base_frame": self.base_frame}
        if self.map_frame.lstrip("/") in (self.odom_frame.lstrip("/"), self.base_frame.lstrip("/")):
            raise ValueError(f"slam_node: map_frame must differ from odom_frame and base_frame, got {frames}")


DIAGNOSTIC_OK, DIAGNOSTIC_WARN = 0, 1  # diagnostic_msgs/DiagnosticStatus levels


def health(scans: int, rejected: int, keyframes: int) -> tuple[int, str]:
    """/diagnostics level and message from the scans since the last report: WARN where most were
    rejected (stamps not after the last one, malformed), or where none has made a keyframe."""
    if scans and 2 * rejected > scans:
        return DIAGNOSTIC_WARN, f"{rejected} of the last {scans} scans rejected"
    if scans and not keyframes:
        return DIAGNOSTIC_WARN, "no keyframe yet: no scan has had enough valid points to match"
    return DIAGNOSTIC_OK, "ok"


class OdometryBuffer:
    """Recent odometry poses by stamp; poses in between are interpolated."""

    def __init__(self, horizon_s: float = 10.0) -> None:
        self.horizon_s = horizon_s
        self.stamps: list[float] = []
        self.poses: list[np.ndarray] = []

    def add(self, stamp: float, pose: np.ndarray) -> None:
        if self.stamps and stamp <= self.stamps[-1]:
            return
        self.stamps.append(stamp)
        self.poses.append(pose)
        # one pose older than the horizon stays: a scan between it and the next (odometry that
        # comes only with the scans, seconds apart) is interpolated across the gap
        while len(self.stamps) > 2 and self.stamps[-1] - self.stamps[1] > self.horizon_s:
            self.stamps.pop(0)
            self.poses.pop(0)

    def at(self, stamp: float, max_age: float) -> np.ndarray | None:
        if not self.stamps:
            return None
        i = bisect.bisect_left(self.stamps, stamp)
        if i < len(self.stamps) and self.stamps[i] == stamp:
            return self.poses[i]
        if 0 < i < len(self.stamps):
            t0, t1 = self.stamps[i - 1], self.stamps[i]
            step = between(self.poses[i - 1], self.poses[i])
            return compose(self.poses[i - 1], step * ((stamp - t0) / (t1 - t0)))
        nearest = 0 if i == 0 else len(self.stamps) - 1
        return self.poses[nearest] if abs(self.stamps[nearest] - stamp) <= max_age else None

    def poses_at(self, times: np.ndarray) -> np.ndarray:
        """Poses (N, 3) at each of `times` (a non-empty buffer), interpolated as `at` does, for
        a scan's beams at once; outside the buffer's stamps, its first or last pose (as `at`
        holds the last one for a scan past it, so a beam past the odometry is not moved)."""
        stamps, poses = np.asarray(self.stamps), np.asarray(self.poses)
        if len(stamps) == 1:
            return np.repeat(poses, len(times), axis=0)
        t = np.clip(times, stamps[0], stamps[-1])
        end = np.clip(np.searchsorted(stamps, t, side="right"), 1, len(stamps) - 1)
        fraction = (t - stamps[end - 1]) / (stamps[end] - stamps[end - 1])
        return compose(poses[end - 1], between(poses[end - 1], poses[end]) * fraction[:, None])


class SlamNode(S2LNode):
    def __init__(self, **kwargs) -> None:
        super().__init__("slam_node", **kwargs)
        self.slam_config: SlamConfig = self.declare_config(SlamConfig)
        self.config: SlamNodeConfig = self.declare_config(SlamNodeConfig)
        cfg = self.config
        self.slam = Slam.load_state(cfg.resume_state) if cfg.resume_state else Slam(self.slam_config)
        self.resumed_poses = len(self.slam.path()[0])  # the resumed state's, before any scan of this run
        if cfg.resume_state:
            self._note_resumed_settings()
        if cfg.map_start_pose:
            self.slam.restart_at(cfg.map_start_pose)
        self.odometry = OdometryBuffer()
        self._odom_from_topic = False
        self._odom_child: str | None = None  # the frame odom -> X on /tf tracks, once one connected
        self.default_mounting = Mounting((cfg.sensor_x, cfg.sensor_y, cfg.sensor_yaw))
        self.static_transforms = StaticTransforms()
        self._fallback_frames: set[str] = set()  # scan frames mounted by the parameters, for want of /tf_static
        self.map_to_odom = np.zeros(3)
        # since the last scan: (the pose ridden to, the odometry's pose there)
        self._dead_reckoning: tuple[np.ndarray, np.ndarray] | None = None
        self.latency = LatencyMeter()
        self.rejected = 0
        self.scans_received = 0
        self.missed_scans = 0  # by the gaps in the scans' stamps
        self.loop_closures = 0
        self._scan_periods: deque[float] = deque(maxlen=50)
        self._previous_scan_stamp: float | None = None
        self._jumped: tuple | None = None  # (msg, scan) stamped far ahead, until the next scan shows why
        self._reported = (0, 0)  # (scans_received, rejected) at the last /diagnostics
        self.rejected_odometry = 0
        self.odometry_messages = 0  # odometry poses taken (messages or transforms)
        self.scans_without_odometry = 0  # scans taken while odometry came, none of it near their stamps
        self._first_scan_stamp: float | None = None
        self.odometry_poses = 0  # /pose messages from odometry alone, while no scan came
        self._last_scan_stamp: float | None = None
        self._last_map_stamp = -math.inf
        self._rebuilds_published = self.slam.map_rebuilds
        self._grid_lock = threading.Lock()  # the grid: drawn by the map worker, saved by the services
        self._map_worker: ThreadPoolExecutor | None = None
        self._snapshots = 0  # map snapshots taken, the newest being the one to draw
        self._waiting: deque = deque()  # scans received, waiting for odometry at their stamps

        self.map_pub = self.create_publisher(OccupancyGrid, conventions.TOPIC_MAP, LATCHED_QOS)
        self.map_meta_pub = self.create_publisher(MapMetaData, conventions.TOPIC_MAP_METADATA, LATCHED_QOS)
        self.path_pub = self.create_publisher(PathMsg, conventions.TOPIC_PATH, RELIABLE_QOS)
        self._path_msg = PathMsg()
        self._path_msg.header.frame_id = self.config.map_frame
        self._path_poses = np.zeros((0, 3))  # the poses _path_msg holds
        self.pose_pub = self.create_publisher(PoseWithCovarianceStamped, conventions.TOPIC_POSE, RELIABLE_QOS)
        self.tf_pub = self.create_publisher(TFMessage, conventions.TOPIC_TF, RELIABLE_QOS)
        scans = self.create_subscription(LaserScan, cfg.scan_topic, self.on_scan, SENSOR_QOS)
        # odom_frame = base_frame: a robot without odometry (as hector_mapping has it), whose
        # base_frame the node places in the map itself
        self.without_odometry = cfg.odom_frame.lstrip("/") == cfg.base_frame.lstrip("/")
        odometry_from = f"no odometry ({cfg.base_frame} placed in {cfg.map_frame} by the scans alone)"
        if not self.without_odometry:
            odometry = self.create_subscription(Odometry, cfg.odom_topic, self.on_odom, ODOMETRY_QOS)
            odometry_from = f"odometry from {odometry.topic_name} or /tf {cfg.odom_frame} -> {cfg.base_frame}"
            self.create_subscription(TFMessage, conventions.TOPIC_TF, self.on_tf, ODOMETRY_QOS)
        self.get_logger().info(f"mapping the scans on {scans.topic_name} into {cfg.map_frame} "
                               f"({self.slam.config.resolution:g} m cells), {odometry_from}")
        self.create_subscription(TFMessage, conventions.TOPIC_TF_STATIC, self.on_tf_static, STATIC_TF_QOS)
        self.forward_core_log("s2l_slam.slam")
        self.create_service(Trigger, "~/save_map", self._service(self.save_map))
        self.create_service(Trigger, "~/save_trajectory", self._service(self.save_trajectory))
        self.create_service(Trigger, "~/save_state", self._service(self.save_state))

    # --- inputs ----------------------------------------------------------------------------------
    def _note_resumed_settings(self) -> None:
        """A resumed map goes on with the settings it was made with (its grid, its graph): the
        parameters that differ from them are said, not silently ignored; map_update_interval,
        which only paces the publishing, is the parameter's."""
        state = dataclasses.asdict(self.slam.config)
        differ = [f"{name} {value} (the parameter says {getattr(self.slam_config, name)})" for name, value in state.items()
                  if name != "map_update_interval" and getattr(self.slam_config, name) != value]
        start = self.config.map_start_pose
        self._note(f"resumed from {self.config.resume_state}: {self.resumed_poses} poses; " + (
            f"the robot starts over at map_start_pose {list(start)}, searched for on the map" if start else
            "the robot must go on in the odometry frame it was saved in (its odometry not restarted; "
            "else give map_start_pose)"))
        if differ:
            self._note(f"{self.config.resume_state} goes on with its own settings: {', '.join(differ)}", warn=True)

    def on_odom(self, msg: Odometry) -> None:
        pose = odometry_to_pose(msg)
        child = msg.child_frame_id or self.config.base_frame
        parent = msg.header.frame_id.lstrip("/")
        if parent and parent != self.config.odom_frame.lstrip("/"):
            self._note(f"{self.resolve_topic_name(self.config.odom_topic)} is odometry in {parent!r}, not in odom_frame "
                       f"{self.config.odom_frame!r}: map->odom is published to {self.config.odom_frame!r}, which "
                       f"may not be the frame of the odometry's transforms; set odom_frame to {parent!r}",
                       kind="odometry frame", warn=True)
        self._check_level(msg.pose.pose.orientation, child)
        in_base = self._base_pose(child, pose)
        if in_base is None:
            self._note(f"odometry of {child!r} has no /tf_static chain to {self.config.base_frame} (yet): "
                       f"used as {self.config.base_frame}'s", kind=f"odometry of {child}")
        self._add_odometry(msg.header.stamp, pose if in_base is None else in_base, "odometry message")
        self._odom_from_topic = True

    def on_tf(self, msg: TFMessage) -> None:
        if self._odom_from_topic:
            return
        for t in msg.transforms:
            if t.header.frame_id.lstrip("/") != self.config.odom_frame.lstrip("/"):
                self._check_odometry_elsewhere(t)
                continue
            child = t.child_frame_id.lstrip("/")
            if self._odom_child not in (None, child):
                # two children that both connect to base_frame would interleave two tracks
                self._note(f"ignored /tf {self.config.odom_frame} -> {child}: odometry is taken from "
                           f"{self.config.odom_frame} -> {self._odom_child}", kind=f"second odometry child {child}")
                continue
            pose = self._base_pose(child, transform_to_pose(t))
            if pose is not None:
                self._check_level(t.transform.rotation, child)
                self._odom_child = child
                self._add_odometry(t.header.stamp, pose, "odometry transform")

    def _check_odometry_elsewhere(self, t) -> None:
        """Says once if /tf tracks base_frame from a frame other than odom_frame (odometry in
        odom_combined, say) while no odometry has come: it is not used as it is set."""
        parent, child = t.header.frame_id.lstrip("/"), t.child_frame_id.lstrip("/")
        if self.odometry.stamps or parent in (self.config.map_frame.lstrip("/"), self.config.base_frame.lstrip("/")):
            return
        if child == self.config.base_frame.lstrip("/") or self.static_transforms.mounting(self.config.base_frame, child) is not None:
            self._note(f"/tf has {parent} -> {child}, odometry of the robot, but odom_frame is {self.config.odom_frame!r}: "
                       f"it is not used; set odom_frame to {parent!r}", kind=f"odometry in {parent}", warn=True)

    def _check_level(self, orientation, child: str) -> None:
        """Says once if odometry tips `child` off the odom plane (a ramp, a 3-D odometry source)."""
        tilt = quaternion_tilt(orientation)
        if tilt > MAX_TILT:
            self._note(f"odometry tips {child} {math.degrees(tilt):.0f} deg off the {self.config.odom_frame} plane: "
                       "only its yaw and its position in the plane are used", kind=f"tilted odometry of {child}")

    def _base_pose(self, frame_id: str, pose: np.ndarray) -> np.ndarray | None:
        """base_frame's pose from the pose of `frame_id`, the frame odometry tracks
        (base_footprint, say, with base_link above it on /tf_static); None where /tf_static does
        not connect the two."""
        if frame_id.lstrip("/") == self.config.base_frame.lstrip("/"):
            return pose
        mounting = self.static_transforms.mounting(frame_id, self.config.base_frame)
        return None if mounting is None else compose(pose, mounting.pose)

    def _add_odometry(self, stamp_msg, pose: np.ndarray, what: str) -> None:
        stamp = stamp_to_seconds(stamp_msg)
        # One NaN pose would poison every later prediction and the pose graph's odometry factors.
        if not np.isfinite(pose).all():
            self.rejected_odometry += 1
            self.get_logger().warning(f"dropped an {what} at {stamp:.3f} s: non-finite pose {pose}", throttle_duration_sec=5.0)
            return
        self.odometry.add(stamp, pose)
        self.odometry_messages += 1
        if self._jumped is not None and self.odometry.stamps[-1] >= self._jumped[1].stamp_ns * 1e-9:
            self._release_held()  # the odometry has reached it: time did move on
        self._take_waiting_scans()
        if not self.scans_received and stamp - self.odometry.stamps[0] >= NO_SCAN_WARNING_S:
            self._note(f"{NO_SCAN_WARNING_S:g} s of odometry and no scan on {self.resolve_topic_name(self.config.scan_topic)}: "
                       "is scan_topic right, and the LiDAR's QoS (best effort is heard, so is reliable)?",
                       kind="no scan", warn=True)
        if self._last_scan_stamp is None or stamp <= self._last_scan_stamp:
            return
        if self._dead_reckoning is not None:
            ridden, odometry_pose = self._dead_reckoning
            self._dead_reckoning = compose(ridden, self.slam.odometry_step(between(odometry_pose, pose))), pose
        timeout = self.config.scan_timeout_s
        if timeout > 0 and stamp - self._last_scan_stamp >= timeout - 1e-9:
            if self._dead_reckoning is not None:  # else (no odometry at the last scan) map->odom is held
                self.map_to_odom = compose(self._dead_reckoning[0], inverse(pose))
            self.odometry_poses += 1
            ridden = compose(self.map_to_odom, pose)
            self._publish_pose(ridden, self.slam.covariance_by_odometry(ridden), stamp_msg)

    def on_tf_static(self, msg: TFMessage) -> None:
        for refused in add_static_transforms(self.static_transforms, msg):
            self.get_logger().warning(f"ignored a static transform: {refused}")
        self._take_waiting_scans()  # those that waited for their mounting

    def _mounting(self, frame_id: str) -> Mounting:
        """The scan frame's mounting in base_frame (the parameters' while /tf_static has none);
        reports, once per frame, a fallback, an upside-down LiDAR or a tilted one."""
        mounting = self.static_transforms.mounting(self.config.base_frame, frame_id)
        note, warn = None, True
        if mounting is None:
            mounting = self.default_mounting
            note = (f"no /tf_static chain from {self.config.base_frame} to {frame_id!r} after a wait of up to "
                    f"{MOUNTING_WAIT_S:g} s ({MAX_SCANS_WAITING} scans): using sensor_x/y/yaw {mounting.pose}")
            self._fallback_frames.add(frame_id)
        elif frame_id in self._fallback_frames:  # a late /tf_static: say that the mounting changed
            self._fallback_frames.discard(frame_id)
            note = (f"/tf_static now has the chain from {self.config.base_frame} to {frame_id!r}: "
                    f"using {tuple(round(float(v), 4) for v in mounting.pose)} instead of sensor_x/y/yaw; the "
                    "map drawn before stays where those put it (restart slam_node for one drawn with it)")
        elif mounting.tilt > MAX_TILT:
            note, warn = (f"{frame_id} is tilted {math.degrees(mounting.tilt):.0f} deg off the "
                          f"{self.config.base_frame} plane: its scans are used as if level"), False
        elif mounting.upside_down:
            note, warn = f"{frame_id} is mounted upside down: its scans are mirrored back", False
        if note is not None:
            self._note(note, warn=warn)
        return mounting

    def _sweep_plausible(self, scan) -> bool:
        """Whether the scan's time_increment describes a LiDAR's sweep (says once if not)."""
        sweep = abs(scan.time_increment) * (len(scan.ranges) - 1)
        if sweep <= MAX_SWEEP_S:
            return True
        self._note(f"{scan.frame_id}: a time_increment of {scan.time_increment} s over {len(scan.ranges)} "
                   f"beams is a {sweep:.1f} s sweep: its scans are not deskewed")
        return False

    def on_scan(self, msg: LaserScan) -> None:
        self.scans_received += 1
        try:
            scan = scan_arrays(msg)
            beam_angles(len(scan.ranges), scan.angles)  # beams the SLAM core refuses (over more than a turn)
        except ValueError as err:
            self.rejected += 1
            self.get_logger().warning(f"dropped a scan: {err}", throttle_duration_sec=5.0)
            return
        stamp = scan.stamp_ns * 1e-9
        if self._jumped is not None:
            self._release_held(stamp)
        if self._jumps_ahead(stamp):
            self._jumped = (msg, scan)
            return
        self._admit(msg, scan)

    def _jumps_ahead(self, stamp: float) -> bool:
        """A scan stamped far after the one before, and after the odometry so far (odometry that
        went on through the gap, as while the selector gave no scan, vouches for it)."""
        previous = self._previous_scan_stamp
        if previous is None or stamp - previous <= max(TIME_JUMP_AHEAD_S, PAUSE_PERIODS * self._scan_period()):
            return False
        return not self.odometry.stamps or stamp > self.odometry.stamps[-1] + TIME_JUMP_AHEAD_S

    def _release_held(self, next_stamp: float | None = None) -> None:
        """The scan held for jumping ahead: taken where time did move on (the next scan, stamped
        next_stamp, comes after it; None: the odometry has reached it, or no scan is to come),
        else left out as a bad stamp."""
        (msg, scan), self._jumped = self._jumped, None
        held_stamp = scan.stamp_ns * 1e-9
        if next_stamp is None or next_stamp > held_stamp:
            self._admit(msg, scan)
            return
        self.rejected += 1
        self._note(f"a scan stamped {held_stamp:.3f} s, {held_stamp - next_stamp:.1f} s ahead of the scan after it, "
                   "was left out: a bad stamp (the scans after it would all have been older than the last)",
                   kind="scan ahead", warn=True)

    def _admit(self, msg: LaserScan, scan) -> None:
        if self._first_scan_stamp is None:
            self._first_scan_stamp = scan.stamp_ns * 1e-9
        self._count_missed(scan.stamp_ns * 1e-9)
        self._waiting.append((msg, scan))
        self._take_waiting_scans()

    def _scan_period(self) -> float:
        """The scans' usual period (s; their gaps' median), 0 until ten gaps are in."""
        return float(np.median(self._scan_periods)) if len(self._scan_periods) >= 10 else 0.0

    def _count_missed(self, stamp: float) -> None:
        """Scans missing from the stream, by gaps of 1.5 periods and more between stamps (but
        shorter than scan_timeout_s and PAUSE_PERIODS periods: a longer silence is a source that
        paused, as the selector does while it trusts neither): a LiDAR or player falling behind,
        or this node's queue overflowing, which otherwise only shows as a worse map."""
        previous = self._previous_scan_stamp
        if previous is not None and stamp <= previous:  # (a stamp gone back does not move it back)
            return
        self._previous_scan_stamp = stamp
        if previous is None:
            return
        gap = stamp - previous
        period = self._scan_period()
        pause = max(self.config.scan_timeout_s, PAUSE_PERIODS * period)
        if self.config.scan_timeout_s and gap >= pause - STAMP_TOLERANCE_S:
            return
        if period and gap >= 1.5 * period:
            self.missed_scans += round(gap / period) - 1
            self._note(f"no scan for {gap:.2f} s before the one at {stamp:.3f} s (scans come every {period:.3f} s): "
                       "the LiDAR, its player or the selector falling behind, or this node's queue overflowing? "
                       "/diagnostics counts the scans missed (missed_scans)", kind="missed scans")
        self._scan_periods.append(gap)  # (every gap: a LiDAR set to a lower rate is soon its median)

    def _take_waiting_scans(self, flush: bool = False) -> None:
        """The scans received, in order, each once odometry has reached its stamp (it may come
        just after the scan: a bag recorded on one clock, Gazebo's; tf2's message filter waits
        the same way), unless it cannot be on its way: it has not kept up with the scans taken
        (it stopped, or runs on a clock behind), or a scan odom_max_age_s newer has come, or
        MAX_SCANS_WAITING wait (a LiDAR much faster than its odometry), or `flush`. Before any
        odometry, scans wait likewise for their first NO_ODOMETRY_NOTE_S; and for a scan frame
        /tf_static does not place yet, up to MOUNTING_WAIT_S of scans (a map begun with the
        fallback mounting would stay shifted by it)."""
        while self._waiting:
            scan = self._waiting[0][1]
            stamp = scan.stamp_ns * 1e-9
            waited = self._waiting[-1][1].stamp_ns * 1e-9 - stamp  # the newer scans' span
            room = len(self._waiting) <= MAX_SCANS_WAITING
            unmounted = (scan.frame_id not in self._fallback_frames
                         and self.static_transforms.mounting(self.config.base_frame, scan.frame_id) is None)
            mounting_may_come = room and unmounted and waited <= MOUNTING_WAIT_S
            if self.odometry.stamps:  # (a stamp read from sec + nanosec may round an ulp below the scan's)
                newest = self.odometry.stamps[-1]
                kept_up = self._last_scan_stamp is None or newest >= self._last_scan_stamp - STAMP_TOLERANCE_S
                behind = kept_up and newest < stamp - STAMP_TOLERANCE_S
            else:
                behind = stamp - self._first_scan_stamp < NO_ODOMETRY_NOTE_S
            may_come = room and not self.without_odometry and behind and waited <= self.config.odom_max_age_s
            if (may_come or mounting_may_come) and not flush:
                return
            self._take_scan(*self._waiting.popleft())

    def _take_scan(self, msg: LaserScan, scan) -> None:
        stamp = scan.stamp_ns * 1e-9
        odom = self.odometry.at(stamp, self.config.odom_max_age_s)
        if not self.without_odometry and not self.odometry.stamps and stamp - self._first_scan_stamp >= NO_ODOMETRY_NOTE_S:
            self._note(f"no odometry in {NO_ODOMETRY_NOTE_S:g} s of scans, on {self.config.odom_topic} or /tf "
                       f"{self.config.odom_frame} -> {self.config.base_frame}: the scans are matched without it, "
                       f"and nothing places {self.config.base_frame} under {self.config.odom_frame} (on a robot "
                       f"without odometry, set odom_frame to {self.config.base_frame})",
                       kind="no odometry")
        if odom is None and self.odometry.stamps:
            self.scans_without_odometry += 1
            self._note(f"a scan at {stamp:.3f} s has no odometry within odom_max_age_s of it (odometry "
                       f"{self.odometry.stamps[0]:.3f} to {self.odometry.stamps[-1]:.3f} s): has the odometry "
                       "stopped, or is it on another clock? Such scans are matched without odometry "
                       "(/diagnostics counts them: scans_without_odometry)", kind="scan without odometry")
            if self.scans_without_odometry == SCANS_WITHOUT_ODOMETRY_WARNING:
                self._note(f"{SCANS_WITHOUT_ODOMETRY_WARNING} scans have had no odometry near their stamps while odometry came "
                           f"(stamped {self.odometry.stamps[0]:.3f} to {self.odometry.stamps[-1]:.3f} s, this scan "
                           f"{stamp:.3f} s): are the LiDAR and the odometry on different clocks? They are mapped by "
                           "scan matching alone", kind="scans without odometry", warn=True)
        with np.errstate(invalid="ignore"):
            beyond = int(np.count_nonzero(scan.ranges > scan.range_max))
        if beyond > len(scan.ranges) // 4:
            self._note(f"{scan.frame_id}: {beyond} of {len(scan.ranges)} readings lie beyond range_max "
                       f"{scan.range_max:g} m: invalid by REP-117, they are dropped and clear no free space (a "
                       "driver that means 'no return' by them should publish +inf)", kind="beyond range_max")
        mounting = self._mounting(scan.frame_id)
        ranges, angles = mounting.upright(scan.ranges, scan.angles)
        with self.latency:
            if self.config.deskew and scan.time_increment and odom is not None and self._sweep_plausible(scan):
                beams = np.arange(len(ranges))
                times = stamp + scan.time_increment * (beams[::-1] if mounting.upside_down else beams)
                motion = between(odom, self.odometry.poses_at(times))
                ranges, angles = deskewed(ranges, angles, mounting.pose, motion, scan.range_min, scan.range_max)
                try:
                    beam_angles(len(ranges), angles)  # a sweep turned past what the core takes
                except ValueError as err:
                    self.rejected += 1
                    self.get_logger().warning(f"dropped a deskewed scan: {err}", throttle_duration_sec=5.0)
                    return
            result = self.slam.add_scan(
                stamp,
                ranges,
                angles,
                odom_pose=odom,
                range_min=scan.range_min,
                range_max=scan.range_max,
                sensor_pose=mounting.pose,
            )
        if result.pose is None:
            self.rejected += 1
            if self._last_scan_stamp is not None and stamp < self._last_scan_stamp - TIME_JUMP_BACK_S:
                self._note(f"the scans went {self._last_scan_stamp - stamp:.1f} s back in time (a bag played again?): "
                           "every scan older than the last is rejected; restart slam_node for a new map",
                           kind="time jumped back")
            return
        self._last_scan_stamp = stamp
        for closure in result.loop_closures:
            self.loop_closures += 1
            self._note(f"first loop closure, at {stamp:.3f} s: keyframe {closure.keyframe} to the submap of keyframe "
                       f"{closure.anchor}, a correction of {closure.correction_m:.3f} m (/diagnostics counts them: "
                       "loop_closures)", kind="loop closure")
        if odom is not None:
            self.map_to_odom = compose(result.pose, inverse(odom))
        elif self.without_odometry:
            self.map_to_odom = result.pose  # map -> base_frame
        self._dead_reckoning = None if odom is None else (result.pose, odom)
        self._publish_pose(result.pose, result.covariance, msg.header.stamp)
        rebuilt = self.slam.map_rebuilds != self._rebuilds_published
        if result.accepted or result.status == "too_few_points":
            # a keyframe moves the path; so does a run of scans too sparse to match, which
            # would otherwise leave /path behind while the pose rides on odometry
            self._publish_path()
        if rebuilt or stamp - self._last_map_stamp >= self.slam_config.map_update_interval:
            self._last_map_stamp = stamp
            self._rebuilds_published = self.slam.map_rebuilds
            self._request_map(msg.header.stamp)

    # --- outputs ---------------------------------------------------------------------------------
    def _publish_pose(self, pose: np.ndarray, covariance: np.ndarray, stamp) -> None:
        if self.config.publish_tf:
            valid_until = ns_to_stamp(stamp_to_ns(stamp) + round(self.config.transform_timeout * 1e9))
            self.tf_pub.publish(TFMessage(transforms=[
                pose_to_transform(self.map_to_odom, valid_until, self.config.map_frame, self.config.odom_frame)]))
        msg = PoseWithCovarianceStamped()
        msg.header.stamp, msg.header.frame_id = stamp, self.config.map_frame
        set_pose(msg.pose.pose, pose)
        msg.pose.covariance = planar_covariance(covariance)
        self.pose_pub.publish(msg)

    def _publish_path(self) -> None:
        # The path only grows, and an optimisation moves only some of its poses: the message's
        # poses are kept and only the moved and the new ones rewritten (building all of them
        # each time cost 20 ms at 1,500 poses).
        stamps, poses = self.slam.path()
        known = len(self._path_poses)
        for k in np.flatnonzero((poses[:known] != self._path_poses).any(axis=1)):
            set_pose(self._path_msg.poses[k].pose, poses[k])
        self._path_msg.poses += [pose_to_pose_stamped(p, seconds_to_stamp(float(t)), self.config.map_frame)
                                 for t, p in zip(stamps[known:], poses[known:])]
        self._path_poses = poses
        self._path_msg.header.stamp = seconds_to_stamp(float(stamps[-1]))
        self.path_pub.publish(self._path_msg)

    def _request_map(self, stamp) -> None:
        """Draw and publish the map as of now. Running on its own, in a worker thread: a redraw
        after a loop closure takes a second or more on a large map, which would hold up map->odom
        and /pose, and every scan and odometry message behind it. The worker skips a request a
        newer one has overtaken while it drew. Under the lock-step harness, here and now, so that
        a run is reproducible."""
        snapshot = self._map_snapshot()
        if self._lockstep is not None:
            self._publish_map(snapshot, stamp)
            return
        if self._map_worker is None:
            self._map_worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="slam_map")
        self._map_worker.submit(self._publish_map_logged, snapshot, stamp)

    def _publish_map_logged(self, snapshot, stamp) -> None:
        try:
            self._publish_map(snapshot, stamp)
        except Exception as err:  # a worker's exception would vanish into its future
            self.get_logger().error(f"drawing the map failed: {err!r}")

    def _map_snapshot(self) -> tuple[int, tuple]:
        """What the map is drawn from now (Slam.map_scans()), numbered: taken on the executor's
        thread, in order."""
        self._snapshots += 1
        return self._snapshots, self.slam.map_scans()

    def _grid_of(self, snapshot: tuple[int, tuple]):
        """The grid of a snapshot, under _grid_lock; None where a newer one has been taken (to be
        drawn by the next request, or drawn already by a save service while the worker waited):
        the grid only ever moves forward."""
        number, map_scans = snapshot
        return self.slam.occupancy_grid(map_scans) if number == self._snapshots else None

    def _publish_map(self, snapshot, stamp) -> None:
        with self._grid_lock:
            grid = self._grid_of(snapshot)
            if grid is None:
                return
            data = grid.occupancy_values().ravel()
        msg = OccupancyGrid()
        msg.header.stamp, msg.header.frame_id = stamp, self.config.map_frame
        info = msg.info
        info.map_load_time = stamp
        info.resolution = float(grid.resolution)
        info.height, info.width = (int(n) for n in grid.log_odds.shape)
        info.origin.position.x, info.origin.position.y = float(grid.origin[0]), float(grid.origin[1])
        info.origin.orientation.w = 1.0
        msg.data = data
        self.map_pub.publish(msg)
        self.map_meta_pub.publish(info)
        level, message = health(self.scans_received - self._reported[0], self.rejected - self._reported[1],
                                len(self.slam.keyframes))
        self._reported = (self.scans_received, self.rejected)
        self.publish_diagnostics(
            {
                **self.latency.summary(),
                "keyframes": len(self.slam.keyframes),
                "map_rebuilds": self.slam.map_rebuilds,
                "rejected_scans": self.rejected,
                "missed_scans": self.missed_scans,
                "scans_without_odometry": self.scans_without_odometry,
                "loop_closures": self.loop_closures,
                "rejected_odometry": self.rejected_odometry,
                "odometry_only_poses": self.odometry_poses,
            },
            level,
            message,
        )

    # --- saving ----------------------------------------------------------------------------------
    def _service(self, action):
        def handle(request, response):
            try:
                response.message = str(action())
                response.success = True
            except (OSError, ValueError, RuntimeError) as err:
                response.success, response.message = False, str(err)
            return response

        return handle

    def _output(self, name: str) -> Path:
        out = Path(self.config.output_directory)
        out.mkdir(parents=True, exist_ok=True)
        return out / name

    def save_map(self) -> Path:
        snapshot = self._map_snapshot()  # the newest: every worker's request was taken before it
        with self._grid_lock:
            _, meta = write_map_server(self._grid_of(snapshot), self._output("map"))
        return meta

    def save_trajectory(self) -> Path:
        stamps, poses = self.slam.path()
        return write_tum(self._output("trajectory.tum"), stamps, poses)

    def save_state(self) -> Path:
        path = self._output("state.npz")
        with self._grid_lock:
            self.slam.save_state(path)
        return path

    def close(self) -> None:
        if self.context.ok():  # (shut down from elsewhere, it is gone, and nothing could be published)
            if self._jumped is not None:  # the last scan came after a pause: nothing says it is wrong
                self._release_held()
            self._take_waiting_scans(flush=True)  # the last scans of a bag whose odometry ended before them
        if self._map_worker is not None:
            self._map_worker.shutdown(wait=True)  # the last map requested is drawn and published


def main(args=None) -> None:
    run_node(SlamNode, args)
