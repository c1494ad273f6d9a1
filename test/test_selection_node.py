"""The selector node in the lock-step harness, fed by a small driver: clean air, smoke, the
predictor falling silent, then both sources; malformed messages on every input; mountings from
a /tf_static tree."""

import math

import numpy as np
import pytest
from rclpy.qos import QoSCompatibility, QoSProfile, ReliabilityPolicy, qos_check_compatible
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Bool
from tf2_msgs.msg import TFMessage

from s2l_interfaces.msg import SelectorState
from s2l_slam import conventions
from s2l_slam.harness import Harness
from s2l_slam.nodes.base import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS, S2LNode
from s2l_slam.nodes.messages import make_scan, ns_to_stamp, pose_to_transform, scan_from_message, seconds_to_stamp, stamp_to_seconds
from s2l_slam.nodes.selector_node import SelectorNode
from s2l_slam.sim.geometry import compose, ray_cast

ROOM = np.array([[0, 0, 12, 0], [12, 0, 12, 4], [12, 4, 0, 4], [0, 4, 0, 0]], float)
LIDAR_MOUNT = (0.1, 0.0, 0.0)
SONAR_MOUNT = (0.1, -0.08, 0.0)
SMOKE = range(15, 25)  # ticks in smoke
PREDICTOR_STOPS, LIDAR_STOPS, TICKS = 45, 50, 60


class SmokeRoomDriver(S2LNode):
    """Drives along the room at 0.5 m/s; in SMOKE the LiDAR sees a backscatter ring and the
    detector trips; the predictor (ideal ranges from the sonar) stops at PREDICTOR_STOPS and
    the LiDAR at LIDAR_STOPS; malformed messages on each scan input and /tf_static."""

    def __init__(self, **kwargs):
        super().__init__("smoke_room_driver", **kwargs)
        self.k = 0
        self.clock = self.create_publisher(Clock, conventions.TOPIC_CLOCK, RELIABLE_QOS)
        self.tf_static = self.create_publisher(TFMessage, conventions.TOPIC_TF_STATIC, LATCHED_QOS)
        self.smoke = self.create_publisher(Bool, conventions.TOPIC_SMOKE, RELIABLE_QOS)
        self.lidar = self.create_publisher(LaserScan, conventions.TOPIC_LIDAR_SCAN, SENSOR_QOS)
        self.predicted = self.create_publisher(LaserScan, conventions.TOPIC_PREDICTED_SCAN, SENSOR_QOS)

    def step(self):
        if self.k >= TICKS:
            return False
        stamp = seconds_to_stamp(0.1 * (self.k + 1))
        pose = (1.0 + 0.05 * self.k, 2.0, 0.0)
        self.clock.publish(Clock(clock=stamp))
        if self.k == 0:
            self.tf_static.publish(
                TFMessage(
                    transforms=[
                        pose_to_transform(LIDAR_MOUNT, stamp, conventions.FRAME_BASE, conventions.FRAME_LIDAR),
                        pose_to_transform(SONAR_MOUNT, stamp, conventions.FRAME_BASE, conventions.FRAME_SONAR),
                    ]
                )
            )
        if self.k == 1:  # a broken mounting: ignored, the first one stays
            nan_mount = (math.nan, 0.0, 0.0)
            self.tf_static.publish(TFMessage(transforms=[pose_to_transform(nan_mount, stamp, conventions.FRAME_BASE, conventions.FRAME_SONAR)]))
        self.smoke.publish(Bool(data=self.k in SMOKE))
        if self.k < LIDAR_STOPS:
            ranges = ideal(pose, LIDAR_MOUNT, 10.0)
            if self.k in SMOKE:
                ranges = np.where(np.arange(len(ranges)) % 5 == 0, ranges, 0.4)
            self.lidar.publish(make_scan(ranges, stamp, conventions.FRAME_LIDAR, range_min=0.05, range_max=10.0))
        if self.k < PREDICTOR_STOPS:
            self.predicted.publish(
                make_scan(ideal(pose, SONAR_MOUNT, 5.0), stamp, conventions.FRAME_SONAR, range_min=0.0, range_max=5.0)
            )
        if self.k == 5:
            self.lidar.publish(make_scan(np.ones(181), stamp, conventions.FRAME_LIDAR, range_min=0.05, range_max=10.0, angle_increment=0.0))
        if self.k == 6:
            self.predicted.publish(make_scan(np.ones(90), stamp, conventions.FRAME_SONAR, range_min=0.0, range_max=5.0, angle_increment=0.0175 * 2.01))
        if self.k == 7:
            bad = make_scan(np.full(181, np.nan), stamp, conventions.FRAME_SONAR, range_min=0.0, range_max=5.0)
            self.predicted.publish(bad)
        self.k += 1
        return True


def ideal(pose, mount, max_range):
    x, y, heading = compose(pose, mount)
    ranges, _ = ray_cast(ROOM, (x, y), heading + conventions.azimuths(), max_range)
    return ranges


def test_selector_node_in_the_harness():
    with Harness() as h:
        h.add(SmokeRoomDriver)
        node = h.add(SelectorNode)
        scans = h.collect(conventions.TOPIC_SCAN, LaserScan)
        states = h.collect(conventions.TOPIC_SELECTOR_STATE, SelectorState)
        h.start()
        h.run()
    assert node.rejected == {"lidar": 1, "predicted": 2}  # dropped, and the node kept going
    assert all(s.header.frame_id == conventions.FRAME_LIDAR and len(s.ranges) == 181 for s in scans)
    assert all(math.isclose(s.angle_min, conventions.AZIMUTH_MIN, abs_tol=1e-6) for s in scans)
    by_tick = {round(stamp_to_seconds(s.header.stamp) * 10) - 1: s for s in scans}
    source = {round(stamp_to_seconds(m.stamp) * 10) - 1: m.source for m in states}
    assert [source[k] for k in range(0, 15)] == ["lidar"] * 15
    assert [source[k] for k in SMOKE] == ["predicted"] * len(SMOKE)
    # back on the LiDAR after a clean dwell of 1 s
    assert source[34] == "predicted" and source[35] == "lidar"
    # a predicted scan is the sonar's (8 cm to the right, 2.08 m from the wall on its left) as
    # the LiDAR would see it: 2 m to its left
    assert math.isclose(by_tick[20].ranges[180], 2.0, abs_tol=1e-4)
    assert by_tick[20].range_max < 5.0
    # the predictor stops: the LiDAR goes on alone; then both stop: nothing, and the state says why
    assert all(source[k] == "lidar" for k in range(PREDICTOR_STOPS, LIDAR_STOPS))
    assert max(by_tick) == LIDAR_STOPS - 1
    last = states[-1]
    assert last.source == "none" and not last.lidar_alive and not last.predicted_alive
    assert last.reason.startswith("lidar and predictor silent")
    assert states[-1].switches == 3 and 0.0 <= states[0].last_switch_delay


def test_without_sim_time_silence_is_judged_on_a_timer_of_the_node_clock():
    with Harness(use_sim_time=False, lockstep=False) as h:
        node = h.add(SelectorNode, source_timeout_s=0.2, mode="fusion")
        assert [t.timer_period_ns for t in node.timers] == [40_000_000]
        now = node.get_clock().now().nanoseconds
        node.selector.lidar(scan_from_message(make_scan(np.full(181, 3.0), ns_to_stamp(now - 300_000_000), "lidar_link", range_min=0.05, range_max=10.0)))
        node.on_timer()
    assert node.selector.source == "none" and node.selector.reason.startswith("lidar and predictor silent")


def test_the_selector_hears_a_best_effort_clock_as_ros2_bag_play_publishes_it():
    clock_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)  # rclcpp's ClockQoS
    with Harness() as h:
        node = h.add(SelectorNode)
        clocks = [s for s in node.subscriptions if s.topic_name == conventions.TOPIC_CLOCK]
        assert len(clocks) == 2  # the selector's and its time source's
        assert all(qos_check_compatible(clock_qos, s.qos_profile)[0] != QoSCompatibility.ERROR for s in clocks)


def test_a_scan_message_s_timing_reaches_the_selector():
    msg = make_scan(np.full(181, 3.0), ns_to_stamp(1), "lidar_link", range_min=0.05, range_max=10.0, scan_time=0.1, time_increment=1e-4)
    scan = scan_from_message(msg)
    np.testing.assert_allclose([scan.scan_time, scan.time_increment], [0.1, 1e-4], rtol=1e-6)  # float32 in the message


def test_scans_stamped_on_another_clock_are_warned_about_once(capfd):
    with Harness(use_sim_time=False, lockstep=False) as h:
        node = h.add(SelectorNode)
        for stamp in (5.0, 5.1):  # sim-time stamps, the node on the wall clock
            node.on_lidar(make_scan(np.full(181, 3.0), seconds_to_stamp(stamp), "lidar_link", range_min=0.05, range_max=10.0))
    err = capfd.readouterr().err
    assert err.count("the lidar scans are stamped") == 1
    assert "behind this node's clock (wall clock)" in err and "use_sim_time true" in err


def test_sim_time_without_a_clock_is_warned_about(capfd):
    with Harness(use_sim_time=True, lockstep=False) as h:  # nothing publishes /clock
        node = h.add(SelectorNode)
        for k in range(25):
            node.on_lidar(make_scan(np.full(181, 3.0), seconds_to_stamp(1000.0 + 0.1 * k), "lidar_link", range_min=0.05, range_max=10.0))
    err = capfd.readouterr().err
    assert err.count("no /clock has come in 2 s of scans") == 1


def test_stamps_that_go_back_start_the_selector_over(capfd):
    def scan(stamp):
        return make_scan(np.full(181, 3.0), seconds_to_stamp(stamp), "lidar_link", range_min=0.05, range_max=10.0)

    with Harness(use_sim_time=False, lockstep=False) as h:
        node = h.add(SelectorNode)
        now = node.get_clock().now().nanoseconds * 1e-9
        for k in range(5):
            node.on_lidar(scan(now + 0.1 * k))
        node.on_lidar(scan(now + 0.15))  # one stray stamp is refused, nothing more
        first = node.selector
        for k in range(3):  # the driver restarted with another clock
            node.on_lidar(scan(now - 600.0 + 0.1 * k))
    assert node.selector is not first and node.selector.last_lidar_ns * 1e-9 == pytest.approx(now - 599.8, abs=1e-6)
    assert node.rejected["lidar"] == 3
    assert capfd.readouterr().err.count("stamps went back by 600.2 s for 3 scans in a row") == 1


class MountedRobot(S2LNode):
    """Publishes, once, a robot's /tf_static tree: the LiDAR 0.3 m ahead of base_link through
    a mount, the sonar 0.2 m ahead and upside down."""

    def __init__(self, **kwargs):
        super().__init__("mounted_robot", **kwargs)
        self.tf_static = self.create_publisher(TFMessage, conventions.TOPIC_TF_STATIC, LATCHED_QOS)
        self.sent = False

    def step(self):
        if self.sent:
            return False
        stamp = seconds_to_stamp(0.1)
        sonar = pose_to_transform((0.2, 0.0, 0.0), stamp, conventions.FRAME_BASE, conventions.FRAME_SONAR)
        sonar.transform.rotation.x, sonar.transform.rotation.w = 1.0, 0.0  # rolled over
        self.tf_static.publish(TFMessage(transforms=[
            pose_to_transform((0.2, 0.0, 0.0), stamp, conventions.FRAME_BASE, "lidar_mount"),
            pose_to_transform((0.1, 0.0, 0.0), stamp, "lidar_mount", conventions.FRAME_LIDAR), sonar]))
        self.sent = True
        return True


def test_the_selector_takes_mountings_from_the_static_tree_before_any_scan():
    with Harness() as h:
        h.add(MountedRobot)
        node = h.add(SelectorNode)
        h.run()
    lidar = node.selector.mounts[conventions.FRAME_LIDAR]  # needed even while the LiDAR is silent
    np.testing.assert_allclose(lidar.pose, (0.3, 0.0, 0.0), atol=1e-12)
    assert not lidar.upside_down
    # the sonar's is looked up as its predictions come
    assert node.static_transforms.mounting(conventions.FRAME_BASE, conventions.FRAME_SONAR).upside_down
