"""slam_node in the harness: scans and odometry in; /map (transient_local), /path, /pose and
map->odom out; malformed scans dropped; without odometry, scans alone; a LiDAR mounted upside
down through a chain of static transforms; a sweeping LiDAR deskewed."""

import math
import threading

import numpy as np
import pytest
from graph_nodes import CORRIDOR, CorridorDriver, UpsideDownCorridor, corridor_scan
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped, Quaternion
from nav_msgs.msg import OccupancyGrid, Path
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage

from s2l_slam import conventions
from s2l_slam.harness import Harness
from s2l_slam.nodes.base import RELIABLE_QOS
from s2l_slam.nodes.messages import (odometry_to_pose, pose_to_odometry, pose_to_transform, quaternion_to_yaw, seconds_to_stamp,
                                     stamp_to_seconds, transform_to_pose)
from s2l_slam.nodes.recorder_node import RecorderNode
from s2l_slam.nodes.slam_node import OdometryBuffer, SlamNode
from s2l_slam.slam.pose import compose, inverse
from s2l_slam.sim.geometry import ray_cast


class CorridorWithBadScans(CorridorDriver):
    """The corridor drive; every 7th scan malformed (zero angle increment)."""

    def scan_message(self, k, ranges, stamp):
        return corridor_scan(ranges, stamp, angle_increment=0.0 if k % 7 == 3 else conventions.AZIMUTH_INCREMENT)


class ReplayedCorridor(CorridorDriver):
    """The corridor drive whose scans from the 30th on are stamped 3 s earlier, as when a bag is
    played again into a running slam_node."""

    def scan_message(self, k, ranges, stamp):
        return corridor_scan(ranges, seconds_to_stamp(stamp_to_seconds(stamp) - (3.0 if k >= 30 else 0.0)))


def drive(driver, *topics, **parameters):
    """slam_node (with `parameters`) fed by `driver` to its end, lock-step: (the node, the
    messages on each of `topics`, (name, type) pairs)."""
    with Harness() as h:
        h.add(driver)
        slam = h.add(SlamNode, **parameters)
        collected = [h.collect(name, msg_type) for name, msg_type in topics]
        h.start()
        h.run()
        h.settle()
    return slam, *collected


def test_slam_node_maps_and_tracks_in_the_harness():
    with Harness() as h:
        h.add(CorridorWithBadScans)
        slam = h.add(SlamNode, map_update_interval=1.0)
        paths = h.collect(conventions.TOPIC_PATH, Path)
        tfs = h.collect(conventions.TOPIC_TF, TFMessage)
        h.start()
        h.run()
        # a late joiner still gets the map: it is transient_local
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        late = h.collect(conventions.TOPIC_MAP, OccupancyGrid, qos=latched)
        h.spin_for(1.0)
        h.settle()
    assert slam.rejected == len(range(3, 80, 7))  # the malformed scans, dropped without a crash
    assert late and late[-1].info.resolution == np.float32(0.05)
    grid = np.asarray(late[-1].data).reshape(late[-1].info.height, late[-1].info.width)
    assert (grid >= 65).sum() > 200 and (grid == 0).sum() > 1000  # walls and free space
    final = paths[-1].poses[-1].pose.position
    # truth: x = 1 + 0.05 * 79 in the start frame; odometry alone says 95 % of it
    assert abs((final.x + 1.0) - (1.0 + 0.05 * 79)) < 0.1
    assert tfs and tfs[-1].transforms[0].header.frame_id == "map"
    # /path is the whole optimised path as of its last keyframe (the message is updated in place,
    # not rebuilt; scans tracked after that keyframe have not moved the graph)
    last = paths[-1].poses
    stamps, poses = (a[: len(last)] for a in slam.slam.path())
    assert [len(p.poses) for p in paths] == sorted(len(p.poses) for p in paths) and len(last) > 60
    np.testing.assert_allclose([stamp_to_seconds(p.header.stamp) for p in last], stamps)
    published = np.array([(p.pose.position.x, p.pose.position.y, quaternion_to_yaw(p.pose.orientation)) for p in last])
    np.testing.assert_allclose(published[:, :2], poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (published[:, 2] - poses[:, 2]))), 0.0, atol=1e-9)


class CorridorWithoutOdometry(CorridorDriver):
    odometry = False


def test_slam_node_without_odometry_tracks_by_the_scans_alone():
    slam, paths = drive(CorridorWithoutOdometry, (conventions.TOPIC_PATH, Path), map_update_interval=1.0)
    assert slam.rejected == 0 and paths
    final = paths[-1].poses[-1].pose.position
    assert abs((final.x + 1.0) - (1.0 + 0.05 * 79)) < 0.1  # the truth, in the start frame
    # odom_frame = base_frame (as hector_mapping has it): map -> base_link on /tf is the SLAM's pose
    slam, poses, tfs = drive(CorridorWithoutOdometry, (conventions.TOPIC_POSE, PoseWithCovarianceStamped),
                             (conventions.TOPIC_TF, TFMessage), odom_frame=conventions.FRAME_BASE)
    placed = [t for m in tfs for t in m.transforms if t.child_frame_id == conventions.FRAME_BASE]
    assert len(placed) == len(poses) > 0 and all(t.header.frame_id == conventions.FRAME_MAP for t in placed)
    np.testing.assert_allclose([transform_to_pose(t) for t in placed], [odometry_to_pose(p) for p in poses], atol=1e-6)
    assert "no odometry" not in slam._notes


def occupied_at(grid_msg: OccupancyGrid, x: float, y: float) -> bool:
    info = grid_msg.info
    grid = np.asarray(grid_msg.data).reshape(info.height, info.width)
    row, col = (int((v - o) / info.resolution) for v, o in ((y, info.origin.position.y), (x, info.origin.position.x)))
    return bool((grid[row - 2: row + 3, col - 2: col + 3] >= 65).any())


def test_slam_node_mirrors_an_upside_down_lidar_mounted_through_a_chain():
    slam, paths, maps = drive(UpsideDownCorridor, (conventions.TOPIC_PATH, Path), (conventions.TOPIC_MAP, OccupancyGrid),
                              map_update_interval=1.0)
    assert slam.rejected == 0 and paths and maps
    final = paths[-1].poses[-1].pose.position
    assert abs((final.x + 1.0) - (1.0 + 0.05 * 79)) < 0.1  # the truth, in the start frame
    # the short wall stands on the robot's right (world x = 6 m, y 0 to 1.2 m; the map's origin
    # is base_link's start at (1, 2)), not mirrored onto its left
    assert occupied_at(maps[-1], 5.0, -1.4) and not occupied_at(maps[-1], 5.0, 1.4)


class LateTfStaticCorridor(CorridorDriver):
    """The LiDAR 0.3 m ahead of base_link, on /tf_static only from tick `arrives`."""

    mount = (0.3, 0.0, 0.0)
    arrives = 30

    def before_scan(self, k, stamp):
        if k == self.arrives:
            self.tf_static.publish(TFMessage(transforms=CorridorDriver.static_transforms(self, stamp)))

    def static_transforms(self, stamp):
        return []


class SlightlyLateTfStaticCorridor(LateTfStaticCorridor):
    arrives = 5  # 0.5 s of scans: another process starting a moment later


def test_scans_wait_a_moment_for_their_mounting_and_one_that_comes_after_the_fallback_is_said_and_used():
    slam, paths = drive(SlightlyLateTfStaticCorridor, (conventions.TOPIC_PATH, Path))
    assert not [note for note in slam._notes if "tf_static" in note] and slam.scans_received == 80
    first = paths[-1].poses[0].pose.position
    assert abs(first.x) < 0.01  # base_link's start, not the LiDAR's 0.3 m ahead of it
    (slam,) = drive(LateTfStaticCorridor)
    assert "no /tf_static chain from base_link to 'lidar_link' after a wait of up to 1 s (10 scans): using sensor_x/y/yaw (0.0, 0.0, 0.0)" in slam._notes
    assert any(note.startswith("/tf_static now has the chain from base_link to 'lidar_link': using (0.3, 0.0, 0.0) "
                               "instead of sensor_x/y/yaw; the map drawn before stays") for note in slam._notes)


class SweepingCorridor(CorridorDriver):
    """The corridor drive with a LiDAR that sweeps its 181 beams over one 0.1 s tick (stamped
    with its first beam, as LaserScan says): each beam ray-cast from where the robot was then.
    Odometry runs ahead to the end of the sweep, as a faster odometry stream would have."""

    sweep_s = 0.1

    def before_scan(self, k, stamp):
        x = 0.05 * (k + 1)  # the next tick's odometry, 0.1 s on
        self.odom.publish(pose_to_odometry((0.95 * x, 0.0, 0.0), seconds_to_stamp(0.1 * (k + 2)),
                                           conventions.FRAME_ODOM, conventions.FRAME_BASE))

    def scan_message(self, k, ranges, stamp):
        angles = conventions.azimuths()
        beam_x = 1.0 + 0.05 * k + 0.5 * self.sweep_s * np.linspace(0.0, 1.0, len(angles))
        swept = np.array([ray_cast(CORRIDOR, np.array([x, 2.0]), np.array([a]), 10.0)[0][0]
                          for x, a in zip(beam_x, angles)])
        msg = corridor_scan(swept, stamp)
        msg.time_increment = self.sweep_s / (len(angles) - 1)
        return msg


class LaggingOdometryCorridor(SweepingCorridor):
    """The sweeping LiDAR with odometry that lags: its newest pose is 50 ms older than each
    scan's stamp."""

    odometry = False

    def before_scan(self, k, stamp):
        self.odom.publish(pose_to_odometry((0.95 * (0.05 * k - 0.025), 0.0, 0.0), seconds_to_stamp(0.1 * (k + 1) - 0.05),
                                           conventions.FRAME_ODOM, conventions.FRAME_BASE))


def sweeping_corridor_error(driver, deskew: bool) -> float:
    (slam,) = drive(driver, map_update_interval=1.0, deskew=deskew)
    stamps, poses = slam.slam.path()
    truth = 0.05 * (np.round(stamps / 0.1) - 1)  # x in the start frame at each scan's stamp
    return float(np.abs((poses[:, 0] - poses[0, 0]) - truth).mean())  # the drive since the first scan


def test_slam_node_deskews_a_sweeping_lidar():
    # each scan stretched by the 5 cm driven during its sweep: the estimate lags along the
    # corridor (measured: 2.0 mm on the mean, from the first scan on), and deskewed it does not (0.8 mm)
    deskewed, as_swept = (sweeping_corridor_error(SweepingCorridor, deskew) for deskew in (True, False))
    assert deskewed < 0.001 and as_swept > 0.0015
    # odometry 50 ms behind the scans: each scan waits for the odometry past its stamp and is
    # deskewed as far as that reaches (no beam moved past the odometry's newest pose)
    lagging = [sweeping_corridor_error(LaggingOdometryCorridor, deskew) for deskew in (True, False)]
    assert lagging[0] < 0.001 and lagging[1] > 0.0015


LIDAR_AT_BASE = TFMessage(transforms=[pose_to_transform((0.0, 0.0, 0.0), seconds_to_stamp(0.0), conventions.FRAME_BASE,
                                                         conventions.FRAME_LIDAR)])


def test_outside_the_lock_step_the_map_is_drawn_in_a_worker_that_skips_to_the_newest_request():
    # a redraw after a loop closure takes seconds on a large map: scans (and so map->odom and
    # /pose) must not wait for it; here the worker is held inside its first drawing
    with Harness(use_sim_time=False, lockstep=False) as h:
        node = h.add(SlamNode, map_update_interval=0.0, odom_frame=conventions.FRAME_BASE)  # no odometry to wait for
        node.on_tf_static(LIDAR_AT_BASE)
        draw, release, drawn = node.slam.occupancy_grid, threading.Event(), []

        def held_drawing(map_scans=None):
            release.wait(timeout=60.0)
            drawn.append(len(map_scans[0]))
            return draw(map_scans)

        node.slam.occupancy_grid = held_drawing
        for k in range(10):
            ranges, _ = ray_cast(CORRIDOR, np.array([1.0 + 0.05 * k, 2.0]), conventions.azimuths(), 10.0)
            node.on_scan(corridor_scan(ranges, seconds_to_stamp(0.1 * (k + 1))))
        assert not drawn and node.scans_received == 10 and len(node.slam.path()[0]) == 10  # none waited
        release.set()
        node.close()  # the worker finishes what was asked
    assert drawn == [1, len(node.slam.map_scans()[0])]  # the first request, then the newest: none between


def test_a_map_request_older_than_the_grid_drawn_is_skipped(tmp_path):
    # the worker may wait for the grid while a save service draws a newer snapshot: drawing the
    # older one after it would take the grid back (or fail: the grid only ever grows)
    with Harness(use_sim_time=False, lockstep=False) as h:
        node = h.add(SlamNode, map_update_interval=1e9, output_directory=str(tmp_path))
        node.on_tf_static(LIDAR_AT_BASE)
        for k in range(10):
            if k == 5:
                older = node._map_snapshot()
            ranges, _ = ray_cast(CORRIDOR, np.array([1.0 + 0.05 * k, 2.0]), conventions.azimuths(), 10.0)
            node.on_scan(corridor_scan(ranges, seconds_to_stamp(0.1 * (k + 1))))
        node.close()
        assert node.save_map().exists()
        draw, drawn = node.slam.occupancy_grid, []
        node.slam.occupancy_grid = lambda map_scans=None: drawn.append(map_scans) or draw(map_scans)
        node._publish_map(older, seconds_to_stamp(0.6))
    assert not drawn


class ShortCorridor(CorridorDriver):
    ticks = 10


def test_map_to_odom_is_stamped_ahead_by_the_transform_timeout():
    _, tfs, poses = drive(ShortCorridor, (conventions.TOPIC_TF, TFMessage),
                          (conventions.TOPIC_POSE, PoseWithCovarianceStamped), transform_timeout=0.2)
    stamps = [stamp_to_seconds(t.header.stamp) for m in tfs for t in m.transforms]
    np.testing.assert_allclose(stamps, [stamp_to_seconds(p.header.stamp) + 0.2 for p in poses])
    assert len(stamps) == ShortCorridor.ticks
    # /pose carries the SLAM's covariance in the ROS layout: x, y and yaw of (x, y, z, roll, pitch, yaw)
    planar = np.zeros((6, 6), dtype=bool)
    planar[np.ix_([0, 1, 5], [0, 1, 5])] = True
    for p in poses:
        covariance = np.array(p.pose.covariance).reshape(6, 6)
        assert not covariance[~planar].any() and (np.diag(covariance)[[0, 1, 5]] > 0).all()


def test_map_to_odom_can_be_left_to_another_node_and_a_mismatched_odom_frame_is_said():
    slam, tfs, poses = drive(ShortCorridor, (conventions.TOPIC_TF, TFMessage),
                             (conventions.TOPIC_POSE, PoseWithCovarianceStamped), publish_tf=False, odom_frame="wheel_odom")
    assert not [t for m in tfs for t in m.transforms if t.header.frame_id == conventions.FRAME_MAP]
    assert len(poses) == ShortCorridor.ticks  # /pose still goes out
    assert "odometry frame" in slam._notes  # /odom says "odom"


class FootprintCorridor(CorridorDriver):
    """The corridor drive with its odometry on /tf only, for base_footprint, which sits behind
    and beside base_link, turned (/tf_static base_footprint -> base_link)."""

    offset = (0.1, 0.05, 0.3)  # base_link in base_footprint

    odometry = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.tf = self.create_publisher(TFMessage, conventions.TOPIC_TF, RELIABLE_QOS)

    def static_transforms(self, stamp):
        return [pose_to_transform(self.offset, stamp, "base_footprint", conventions.FRAME_BASE)]

    def before_scan(self, k, stamp):
        footprint = compose((0.95 * 0.05 * k, 0.0, 0.0), inverse(self.offset))
        self.tf.publish(TFMessage(transforms=[pose_to_transform(footprint, stamp, conventions.FRAME_ODOM, "base_footprint")]))


def test_odometry_of_a_frame_below_base_link_is_carried_up_the_static_tree():
    (slam,) = drive(FootprintCorridor)
    assert len(slam.odometry.stamps) == FootprintCorridor.ticks
    truth = np.column_stack([0.95 * 0.05 * np.arange(FootprintCorridor.ticks), np.zeros((FootprintCorridor.ticks, 2))])
    np.testing.assert_allclose(np.array(slam.odometry.poses), truth, atol=1e-12)
    (slam,) = drive(FootprintCorridor, odom_frame="odom_combined")  # set for another robot: said, with the fix
    assert slam.odometry_messages == 0 and "odometry in odom" in slam._notes


class TwoOdometryChildrenCorridor(FootprintCorridor):
    """The footprint drive with a second, wrong track on /tf: odom -> imu_link, which /tf_static
    also connects to base_link (a filter's output, say), left behind at the start."""

    def static_transforms(self, stamp):
        return [*super().static_transforms(stamp), pose_to_transform((0.0, 0.0, 0.0), stamp, conventions.FRAME_BASE, "imu_link")]

    def before_scan(self, k, stamp):
        super().before_scan(k, stamp)
        self.tf.publish(TFMessage(transforms=[pose_to_transform((0.0, 0.0, 0.0), stamp, conventions.FRAME_ODOM, "imu_link")]))


def test_a_second_odometry_child_on_tf_is_said_once_and_ignored():
    (slam,) = drive(TwoOdometryChildrenCorridor)
    assert "second odometry child imu_link" in slam._notes
    truth = np.column_stack([0.95 * 0.05 * np.arange(FootprintCorridor.ticks), np.zeros((FootprintCorridor.ticks, 2))])
    np.testing.assert_allclose(np.array(slam.odometry.poses), truth, atol=1e-12)


class PitchedOdometryCorridor(CorridorDriver):
    """The corridor drive up a 15 deg ramp, as a 3-D odometry source would report it."""

    odometry = False

    def before_scan(self, k, stamp):
        msg = pose_to_odometry((0.95 * 0.05 * k, 0.0, 0.0), stamp, conventions.FRAME_ODOM, conventions.FRAME_BASE)
        half = math.radians(15.0) / 2
        msg.pose.pose.orientation = Quaternion(x=0.0, y=-math.sin(half), z=0.0, w=math.cos(half))
        self.odom.publish(msg)


def test_odometry_that_tips_the_base_is_said_once_and_used_in_the_plane():
    (slam,) = drive(PitchedOdometryCorridor)
    assert "tilted odometry of base_link" in slam._notes
    assert slam.odometry_messages == PitchedOdometryCorridor.ticks
    np.testing.assert_allclose(np.array(slam.odometry.poses)[:, 1:], 0.0, atol=1e-12)


class NoOdometryCorridor(CorridorDriver):
    odometry = False


class ShortNoOdometryCorridor(NoOdometryCorridor):
    ticks = 10


def test_scans_back_in_time_are_said_once_and_the_core_s_warning_reaches_the_ros_log(capfd):
    (slam,) = drive(ReplayedCorridor)
    assert slam.rejected > 0 and "time jumped back" in slam._notes
    err = capfd.readouterr().err
    assert err.count("went 2.9 s back in time") == 1 and "restart slam_node" in err
    assert err.count("rejected: not after the previous scan") == 1  # through the node's logger, throttled


def test_scans_without_any_odometry_are_said_once_to_have_none():
    (slam,) = drive(NoOdometryCorridor)
    assert "no odometry" in slam._notes and slam.odometry_messages == 0
    (slam,) = drive(CorridorDriver, scan_topic="/scan_misspelt")  # 6 s of odometry, nothing on that topic
    assert "no scan" in slam._notes and slam.scans_received == 0
    (slam,) = drive(CorridorDriver)
    assert "no scan" not in slam._notes
    (slam,) = drive(ShortNoOdometryCorridor)  # 1 s of scans: it may yet come
    assert "no odometry" not in slam._notes
    (slam,) = drive(ShortCorridor)
    assert slam.odometry_messages == ShortCorridor.ticks


class LateOdometryCorridor(CorridorDriver):
    """The corridor drive with each odometry pose published just after the scan of its stamp
    (as a bag on one clock may order them), every `every` scans only."""

    odometry = False
    every = 1

    def after_scan(self, k, stamp):
        if k % self.every == 0:
            self.odom.publish(pose_to_odometry((0.95 * 0.05 * k, 0.0, 0.0), stamp, conventions.FRAME_ODOM, conventions.FRAME_BASE))


class SparseLateOdometryCorridor(LateOdometryCorridor):
    every = 3


class OdometryStopsCorridor(LateOdometryCorridor):
    def after_scan(self, k, stamp):
        if k < 10:
            super().after_scan(k, stamp)


def test_scans_stop_waiting_once_the_odometry_has_stopped():
    with Harness() as h:
        h.add(OdometryStopsCorridor)
        slam = h.add(SlamNode)
        h.start()
        waiting = []
        while h.step():
            waiting.append(len(slam._waiting))
    assert max(waiting[:10]) <= 1 and max(waiting[20:]) == 0  # at most the first scan after it waits
    assert "scan without odometry" in slam._notes


def test_a_scan_waits_for_the_odometry_of_its_stamp_that_comes_after_it():
    (on_time,) = drive(CorridorDriver)
    for driver in (LateOdometryCorridor, SparseLateOdometryCorridor):
        (late,) = drive(driver)
        assert "scan without odometry" not in late._notes and "no odometry" not in late._notes
        stamps, poses = late.slam.path()
        assert len(stamps) == CorridorDriver.ticks  # the last, which no odometry followed, too
        np.testing.assert_allclose(poses, on_time.slam.path()[1], atol=0.01)


class OverRangeCorridor(CorridorDriver):
    """The corridor drive with every other beam reading 81 m, past range_max: 'no return' as an
    old SICK driver writes it."""

    def scan_message(self, k, ranges, stamp):
        ranges = ranges.copy()
        ranges[::2] = 81.0
        return corridor_scan(ranges, stamp)


def test_readings_beyond_range_max_are_said_once_to_clear_no_free_space():
    (slam,) = drive(OverRangeCorridor)
    assert "beyond range_max" in slam._notes
    (slam,) = drive(CorridorDriver)  # +inf: no return, as REP-117 has it
    assert "beyond range_max" not in slam._notes


def test_the_odometry_buffer_interpolates_and_holds_its_ends():
    buffer = OdometryBuffer()
    buffer.add(1.0, np.array([0.0, 0.0, 0.0]))
    np.testing.assert_allclose(buffer.poses_at(np.array([0.5, 1.0, 3.0])), np.zeros((3, 3)))  # one sample
    buffer.add(2.0, np.array([1.0, 0.0, 0.5]))
    got = buffer.poses_at(np.array([0.0, 1.5, 2.0, 9.0]))
    np.testing.assert_allclose(got[[0, 2, 3]], [[0, 0, 0], [1.0, 0.0, 0.5], [1.0, 0.0, 0.5]])
    np.testing.assert_allclose(got[1], buffer.at(1.5, max_age=0.0))  # as the single lookup
    buffer.add(30.0, np.array([29.0, 0.0, 0.5]))  # a long gap: the pose before it stays to interpolate
    np.testing.assert_allclose(buffer.at(16.0, max_age=0.0), [15.0, 0.0, 0.5])


class SkewedClockCorridor(CorridorDriver):
    """The corridor drive with its odometry stamped on another clock, 100 s ahead."""

    odometry = False

    def before_scan(self, k, stamp):
        self.odom.publish(pose_to_odometry((0.95 * 0.05 * k, 0.0, 0.0), seconds_to_stamp(100.0 + 0.1 * (k + 1)),
                                           conventions.FRAME_ODOM, conventions.FRAME_BASE))


def test_odometry_on_another_clock_is_said_once_and_the_scans_carry_on_alone():
    slam, paths = drive(SkewedClockCorridor, (conventions.TOPIC_PATH, Path))
    assert "scan without odometry" in slam._notes
    final = paths[-1].poses[-1].pose.position
    assert abs((final.x + 1.0) - (1.0 + 0.05 * 79)) < 0.1  # the truth, in the start frame


def test_parameters_take_an_integer_for_a_double_and_refuse_changes_they_would_not_follow():
    import rclpy

    with Harness() as h:
        slam = h.add(SlamNode, resolution=1, max_laser_range=12)  # as `-p resolution:=1` gives them
        assert slam.slam.config.resolution == 1.0 and isinstance(slam.slam.config.resolution, float)
        refused = slam.set_parameters([rclpy.Parameter("resolution", value=0.2)])[0]
        assert not refused.successful and "read at start-up only" in refused.reason
        assert slam.get_parameter("resolution").value == 1.0 and slam.slam.config.resolution == 1.0
        assert slam.set_parameters([rclpy.Parameter("use_sim_time", value=True)])[0].successful  # rclpy's own


def test_diagnostics_warn_where_most_scans_are_rejected_or_none_makes_a_keyframe():
    from s2l_slam.nodes.slam_node import DIAGNOSTIC_OK, DIAGNOSTIC_WARN, health

    assert health(10, 1, 5) == (DIAGNOSTIC_OK, "ok")
    assert health(0, 0, 0) == (DIAGNOSTIC_OK, "ok")  # nothing came: nothing to judge
    assert health(121, 120, 5) == (DIAGNOSTIC_WARN, "120 of the last 121 scans rejected")
    assert health(131, 0, 0)[0] == DIAGNOSTIC_WARN


def test_a_resumed_map_says_which_parameters_its_own_settings_overrule(tmp_path):
    slam, = drive(ShortCorridor, output_directory=str(tmp_path))
    state = slam.save_state()
    with Harness() as h:
        resumed = h.add(SlamNode, resume_state=str(state), resolution=0.1, map_update_interval=2.0)
    assert len(resumed.slam.path()[0]) == len(slam.slam.path()[0])
    assert f"{state} goes on with its own settings: resolution 0.05 (the parameter says 0.1)" in resumed._notes


def test_map_start_pose_places_the_robot_on_the_map_and_is_checked(tmp_path):
    # The corridor's robot starts at (1, 2) facing along it; its odometry says (0, 0, 0).
    slam, poses = drive(ShortCorridor, (conventions.TOPIC_POSE, PoseWithCovarianceStamped), map_start_pose=[1.0, 2.0, 0.0])
    xy = np.array([(p.pose.pose.position.x, p.pose.pose.position.y) for p in poses])
    np.testing.assert_allclose(xy, np.column_stack([1.0 + 0.05 * np.arange(ShortCorridor.ticks), np.full(ShortCorridor.ticks, 2.0)]), atol=0.02)
    state = slam.save_state()
    with Harness() as h:
        resumed = h.add(SlamNode, resume_state=str(state), map_start_pose=[1.5, 2.0, 0.0])
    assert any("starts over at map_start_pose [1.5, 2.0, 0.0]" in n for n in resumed._notes)
    with Harness() as h, pytest.raises(ValueError, match=r"map_start_pose must be \[x, y, yaw\]"):
        h.add(SlamNode, map_start_pose=[1.0, 2.0])
    with Harness() as h:  # an empty list, as s2l slam-bag passes config/slam.yaml's (rclpy takes it for bytes)
        assert h.add(SlamNode, map_start_pose=[]).config.map_start_pose == ()
        recorder = h.add(RecorderNode, output=str(tmp_path / "bag"), exclude=[])  # [] where the default is not empty
        assert recorder.config.exclude == () and recorder.get_parameter("exclude").value == []


class GlitchedCorridor(CorridorDriver):
    """Scan 40 stamped an hour ahead (a driver's bad stamp), and the last one 5 s late (after a
    pause, with nothing after it to tell)."""

    def scan_message(self, k, ranges, stamp):
        late = {40: 3600.0, self.ticks - 1: 5.0}.get(k, 0.0)
        return corridor_scan(ranges, seconds_to_stamp(0.1 * (k + 1) + late))


def test_a_scan_stamped_far_ahead_of_the_ones_after_it_is_left_out():
    slam, = drive(GlitchedCorridor)
    stamps, _ = slam.slam.path()
    assert slam.rejected == 1 and len(stamps) == GlitchedCorridor.ticks - 1  # the glitch alone, not the 39 after it
    assert "scan ahead" in slam._notes and np.isclose(stamps[-1], 0.1 * GlitchedCorridor.ticks + 5.0)


class SilentLidarCorridor(CorridorDriver):
    """No scan for 2 s (ticks 40-59) while the odometry goes on, as while the selector gives none."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        publisher = self.scan

        class Silent:
            def publish(_, msg):
                if not 40 <= self.k < 60:
                    publisher.publish(msg)

        self.scan = Silent()


def test_a_scan_after_a_gap_the_odometry_went_on_through_is_taken_at_once():
    slam, tfs = drive(SilentLidarCorridor, (conventions.TOPIC_TF, TFMessage))
    stamps = [stamp_to_seconds(t.header.stamp) for m in tfs for t in m.transforms if t.child_frame_id == conventions.FRAME_ODOM]
    assert slam.rejected == 0 and len(slam.slam.path()[0]) == SilentLidarCorridor.ticks - 20
    assert stamps == sorted(stamps)  # map->odom: the gap's dead reckoning, then the scan after it, in order


class SkewedClockCorridor(CorridorDriver):
    """The LiDAR's stamps on a clock 100 s ahead of the odometry's."""

    def scan_message(self, k, ranges, stamp):
        return corridor_scan(ranges, seconds_to_stamp(100.0 + 0.1 * (k + 1)))


def test_scans_on_another_clock_than_the_odometry_are_counted_and_warned_of():
    slam, = drive(SkewedClockCorridor)
    assert slam.scans_without_odometry == SkewedClockCorridor.ticks and "scans without odometry" in slam._notes


class GappyCorridor(CorridorDriver):
    """Three scans lost on the way (ticks 40-42), as from a player or a LiDAR that fell behind,
    and a pause of six (ticks 60-65), as the selector makes while it trusts neither source."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        publisher = self.scan

        class Lossy:
            def publish(_, msg):
                if not (40 <= self.k < 43 or 60 <= self.k < 66):
                    publisher.publish(msg)

        self.scan = Lossy()


def test_scans_missing_from_the_stream_are_counted_and_said():
    slam, diagnostics = drive(GappyCorridor, (conventions.TOPIC_DIAGNOSTICS, DiagnosticArray), map_update_interval=1.0)
    assert slam.missed_scans == 3 and slam.scans_received == 71
    assert "missed scans" in slam._notes
    values = {v.key: v.value for v in diagnostics[-1].status[0].values}
    assert values["missed_scans"] == "3"

