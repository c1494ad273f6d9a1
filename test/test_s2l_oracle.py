"""The S2L path (predicted scans -> selector reprojection -> the unmodified SLAM) with a perfect
predictor: it must carry the SLAM through the smoke better than dead reckoning. This checks the
plumbing and frames independently of how well the shipped network is trained."""

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import LaserScan

from s2l_interfaces.msg import Energyscape
from s2l_slam import conventions, pipeline
from s2l_slam.nodes.base import RELIABLE_QOS, SENSOR_QOS, S2LNode
from s2l_slam.nodes.messages import make_scan, odometry_to_pose, stamp_to_ns
from s2l_slam.nodes.sim_node import SimNodeConfig
from s2l_slam.sim.geometry import ray_cast
from s2l_slam.sim.world import default_world_path, load_world
from s2l_slam.slam.pose import compose

STEPS = 300  # the first pass through the smoke room and out again


class OraclePredictor(S2LNode):
    """Stands in for s2l_predictor: the ideal 5 m scan from the sonar, at each energyscape's
    stamp. (A test double: only it reads ground truth.)"""

    def __init__(self, **kwargs):
        kwargs.get("parameter_overrides", {}).pop("model", None)
        super().__init__("s2l_predictor", **kwargs)
        self.world = load_world(default_world_path())
        self.sonar_mount = np.asarray(SimNodeConfig().sonar_mount)
        self.truth = {}
        self.pub = self.create_publisher(LaserScan, conventions.TOPIC_PREDICTED_SCAN, SENSOR_QOS)
        self.create_subscription(Odometry, conventions.TOPIC_GROUND_TRUTH, self.on_truth, RELIABLE_QOS)
        self.create_subscription(Energyscape, conventions.TOPIC_ENERGYSCAPE, self.on_energyscape, SENSOR_QOS)

    def on_truth(self, msg):
        self.truth[stamp_to_ns(msg.header.stamp)] = odometry_to_pose(msg)

    def on_energyscape(self, msg):
        sonar = compose(self.truth[stamp_to_ns(msg.header.stamp)], self.sonar_mount)
        ranges, _ = ray_cast(self.world.segments, sonar[:2], sonar[2] + conventions.azimuths(), conventions.RANGE_CLASS_MAX)
        self.pub.publish(make_scan(ranges, msg.header.stamp, conventions.FRAME_SONAR, range_min=0.0,
                                   range_max=conventions.RANGE_CLASS_MAX, intensities=np.ones_like(ranges)))


def test_a_perfect_predictor_carries_the_slam_through_the_smoke(monkeypatch):
    monkeypatch.setattr(pipeline, "PredictorNode", OraclePredictor)
    s2l = pipeline.run("s2l_smoke", seed=0, max_steps=STEPS, progress=False).metrics
    odom = pipeline.run("odom_smoke", seed=0, max_steps=STEPS, progress=False).metrics
    assert s2l["scans_predicted"] > 100 and s2l["switches"] >= 2  # in and out of the smoke
    assert s2l["max_error_in_smoke_m"] < 0.1
    assert s2l["max_error_in_smoke_m"] < odom["max_error_in_smoke_m"]
    assert s2l["map_f1"] > odom["map_f1"]  # it maps the smoke room, dead reckoning cannot
