"""Small deterministic nodes for testing the harness, bags and processes."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Quaternion
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from rclpy.time import Time
from tf2_msgs.msg import TFMessage

from s2l_interfaces.msg import Energyscape
from s2l_slam import conventions
from s2l_slam.nodes.base import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS, S2LNode
from s2l_slam.nodes.messages import make_scan, pose_to_odometry, pose_to_transform, seconds_to_stamp
from s2l_slam.sim.geometry import ray_cast
from std_msgs.msg import String


@dataclass
class TickerConfig:
    seed: int = 0
    ticks: int = 20
    period_s: float = 0.1


# a 12 m x 4 m room with a short wall into it at x = 6 m
CORRIDOR = np.array([[0, 0, 12, 0], [12, 0, 12, 4], [12, 4, 0, 4], [0, 4, 0, 0], [6, 0, 6, 1.2]], float)


def corridor_scan(ranges, stamp, **kwargs) -> LaserScan:
    """A scan of the corridor drivers' 10 m LiDAR."""
    return make_scan(ranges, stamp, conventions.FRAME_LIDAR, range_min=0.05, range_max=10.0, **kwargs)


class CorridorDriver(S2LNode):
    """Drives along CORRIDOR (y = 2 m) at 0.5 m/s, one tick of 0.1 s per step, with odometry 5 %
    short and a 181-beam LiDAR `mount` ahead of base_link (on /tf_static).
    Subclasses add messages with `before_odometry` / `before_scan` / `after_scan`, or change the scan or the
    static transforms, or publish no odometry."""

    ticks = 80
    mount = (0.0, 0.0, 0.0)
    odometry = True
    start_x, start_time = 1.0, 0.0  # where and when the drive (and its odometry, from zero) begins

    def __init__(self, **kwargs):
        super().__init__("corridor_driver", **kwargs)
        self.k = 0
        self.clock = self.create_publisher(Clock, conventions.TOPIC_CLOCK, RELIABLE_QOS)
        self.tf_static = self.create_publisher(TFMessage, conventions.TOPIC_TF_STATIC, LATCHED_QOS)
        self.odom = self.create_publisher(Odometry, conventions.TOPIC_ODOM, SENSOR_QOS)
        self.scan = self.create_publisher(LaserScan, conventions.TOPIC_SCAN, SENSOR_QOS)

    def step(self):
        if self.k >= self.ticks:
            return False
        k = self.k
        stamp = seconds_to_stamp(self.start_time + 0.1 * (k + 1))
        x = self.start_x + 0.05 * k
        self.clock.publish(Clock(clock=stamp))
        if k == 0 and (transforms := self.static_transforms(stamp)):
            self.tf_static.publish(TFMessage(transforms=transforms))
        self.before_odometry(k, stamp)
        if self.odometry:
            self.odom.publish(pose_to_odometry((0.95 * (x - self.start_x), 0.0, 0.0), stamp, conventions.FRAME_ODOM, conventions.FRAME_BASE))
        self.before_scan(k, stamp)
        ranges, _ = ray_cast(CORRIDOR, np.array([x + self.mount[0], 2.0]), conventions.azimuths(), 10.0)
        self.scan.publish(self.scan_message(k, ranges, stamp))
        self.after_scan(k, stamp)
        self.k += 1
        return True

    def static_transforms(self, stamp) -> list:
        """The LiDAR's mounting."""
        return [pose_to_transform(self.mount, stamp, conventions.FRAME_BASE, conventions.FRAME_LIDAR)]

    def before_odometry(self, k: int, stamp) -> None:
        pass

    def before_scan(self, k: int, stamp) -> None:
        pass

    def after_scan(self, k: int, stamp) -> None:
        pass

    def scan_message(self, k: int, ranges: np.ndarray, stamp) -> LaserScan:
        return corridor_scan(ranges, stamp)


class UpsideDownCorridor(CorridorDriver):
    """The corridor drive with the LiDAR 0.3 m ahead of base_link through two static transforms
    (base_link -> lidar_mount -> lidar_link), upside down: its beam at angle a looks along -a."""

    mount = (0.3, 0.0, 0.0)

    def static_transforms(self, stamp):
        laser = pose_to_transform((0.1, 0.0, 0.0), stamp, "lidar_mount", conventions.FRAME_LIDAR)
        laser.transform.rotation = Quaternion(x=1.0, y=0.0, z=0.0, w=0.0)  # rolled over
        return [pose_to_transform((0.2, 0.0, 0.0), stamp, conventions.FRAME_BASE, "lidar_mount"), laser]

    def scan_message(self, k, ranges, stamp):
        return corridor_scan(ranges[::-1], stamp)  # the beams' directions are symmetric about 0


class TickerNode(S2LNode):
    """A driver: each step publishes /clock, a LaserScan, an Energyscape and, once, a latched
    String; random content from the seed."""

    def __init__(self, **kwargs) -> None:
        super().__init__("ticker", **kwargs)
        self.config = self.declare_config(TickerConfig)
        self.rng = np.random.default_rng(self.config.seed)
        self.tick = 0
        self.clock_pub = self.create_publisher(Clock, conventions.TOPIC_CLOCK, RELIABLE_QOS)
        self.scan_pub = self.create_publisher(LaserScan, conventions.TOPIC_LIDAR_SCAN, SENSOR_QOS)
        self.es_pub = self.create_publisher(Energyscape, conventions.TOPIC_ENERGYSCAPE, SENSOR_QOS)
        self.latched_pub = self.create_publisher(String, "latched", LATCHED_QOS)
        self.timer = None

    def start_timer(self) -> None:
        """Free-running (separate process): tick on a wall timer."""
        self.timer = self.create_timer(self.config.period_s, self.step)

    def step(self) -> bool:
        if self.tick >= self.config.ticks:
            return False
        self.tick += 1
        stamp = Time(nanoseconds=int(self.tick * self.config.period_s * 1e9)).to_msg()
        self.clock_pub.publish(Clock(clock=stamp))
        scan = LaserScan()
        scan.header.stamp, scan.header.frame_id = stamp, conventions.FRAME_LIDAR
        scan.angle_min, scan.angle_increment = conventions.AZIMUTH_MIN, conventions.AZIMUTH_INCREMENT
        scan.angle_max = conventions.AZIMUTH_MAX
        scan.range_min, scan.range_max = 0.05, 10.0
        scan.ranges = self.rng.uniform(0.1, 10.0, conventions.AZIMUTH_COUNT).astype(np.float32)
        self.scan_pub.publish(scan)
        self.es_pub.publish(make_energyscape(self.rng, stamp))
        if self.tick == 1:
            self.latched_pub.publish(String(data="hello"))
        return True


def make_energyscape(rng, stamp) -> Energyscape:
    es = Energyscape()
    es.header.stamp, es.header.frame_id = stamp, conventions.FRAME_SONAR
    es.azimuth_min, es.azimuth_max = conventions.AZIMUTH_MIN, conventions.AZIMUTH_MAX
    es.azimuth_count = conventions.AZIMUTH_COUNT
    es.range_min, es.range_max = conventions.ENERGYSCAPE_RANGE_MIN, conventions.ENERGYSCAPE_RANGE_MAX
    es.range_count = conventions.ENERGYSCAPE_RANGE_BINS
    es.speed_of_sound, es.frequency_min, es.frequency_max = 343.0, 20e3, 80e3
    es.energy_scale, es.scale_reference, es.scale_floor = Energyscape.SCALE_DB, 1.0, -60.0
    es.image = rng.uniform(-60, 0, es.azimuth_count * es.range_count).astype(np.float32)
    return es


class EchoNode(S2LNode):
    """Downstream processing: republishes every scan's closest range as a String."""

    def __init__(self, **kwargs) -> None:
        super().__init__("echo", **kwargs)
        self.pub = self.create_publisher(String, "echo", RELIABLE_QOS)
        self.create_subscription(LaserScan, conventions.TOPIC_LIDAR_SCAN, self.on_scan, SENSOR_QOS)

    def on_scan(self, scan: LaserScan) -> None:
        now = self.get_clock().now().nanoseconds
        self.pub.publish(String(data=f"{now} {min(scan.ranges):.6f}"))


def ticker_main() -> None:
    """Run the ticker as its own process, free-running."""
    import rclpy

    rclpy.init()
    node = TickerNode()
    deadline = time.monotonic() + 20
    while node.scan_pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)  # wait for a listener, so that nothing is lost
    node.start_timer()
    while rclpy.ok() and node.tick < node.config.ticks:
        rclpy.spin_once(node, timeout_sec=0.1)
    rclpy.spin_once(node, timeout_sec=0.5)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    ticker_main()
