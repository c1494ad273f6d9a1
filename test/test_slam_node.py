"""slam_node in the harness: scans and odometry in; /map (transient_local), /path, /pose and
map->odom out; malformed scans dropped."""

import numpy as np
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from s2l_slam import conventions
from s2l_slam.harness import Harness
from s2l_slam.nodes.base import RELIABLE_QOS, SENSOR_QOS, S2LNode
from s2l_slam.nodes.messages import make_scan, pose_to_odometry, seconds_to_stamp
from s2l_slam.nodes.slam_node import SlamNode
from s2l_slam.sim.geometry import ray_cast

# a 12 m x 4 m room
ROOM = np.array([[0, 0, 12, 0], [12, 0, 12, 4], [12, 4, 0, 4], [0, 4, 0, 0], [6, 0, 6, 1.2]], float)


class CorridorDriver(S2LNode):
    """Drives along the room at 0.5 m/s; odometry 5% short; every 7th scan malformed."""

    def __init__(self, **kwargs):
        super().__init__("corridor_driver", **kwargs)
        self.k = 0
        self.clock = self.create_publisher(Clock, conventions.TOPIC_CLOCK, RELIABLE_QOS)
        self.odom = self.create_publisher(Odometry, conventions.TOPIC_ODOM, SENSOR_QOS)
        self.scan = self.create_publisher(LaserScan, conventions.TOPIC_SCAN, SENSOR_QOS)

    def step(self):
        if self.k >= 80:
            return False
        t = 0.1 * (self.k + 1)
        stamp = seconds_to_stamp(t)
        x = 1.0 + 0.05 * self.k
        self.clock.publish(Clock(clock=stamp))
        self.odom.publish(pose_to_odometry((0.95 * (x - 1.0), 0.0, 0.0), stamp, "odom", "base_link"))
        ranges, _ = ray_cast(ROOM, np.array([x, 2.0]), np.deg2rad(np.arange(-90, 91)), 10.0)
        if self.k % 7 == 3:
            msg = make_scan(ranges, stamp, "lidar_link", range_min=0.05, range_max=10.0, angle_increment=0.0)
        else:
            msg = make_scan(ranges, stamp, "lidar_link", range_min=0.05, range_max=10.0)
        self.scan.publish(msg)
        self.k += 1
        return True


def test_slam_node_maps_and_tracks_in_the_harness():
    with Harness() as h:
        h.add(CorridorDriver)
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
