"""`sim_node`: the simulator core (s2l_slam.sim) on ROS topics.

Publishes /clock, /lidar/scan, /sonar/energyscape (and /sonar/energyscape_image for viewers),
/smoke_detected, /odom with odom->base_link on /tf (its covariances from the odometry's random
errors), /ground_truth/odom (for evaluation only) and the sensors' mountings on /tf_static.
For fault tests, the LiDAR or the sonar can fall silent at a given sim time (lidar_until,
sonar_until); the robot, odometry and /clock go on. Under the lock-step harness every step() is
one LiDAR tick; as its own process it runs at `realtime_factor` times real time and says in
/diagnostics when it falls behind. Parameters: config/sim.yaml (SimConfig's sections and
SimNodeConfig).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Image, LaserScan
from std_msgs.msg import Bool
from tf2_msgs.msg import TFMessage

from s2l_interfaces.msg import Energyscape
from s2l_slam import conventions
from s2l_slam.nodes.base import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS, S2LNode, run_node, subscribed_or_waited
from s2l_slam.nodes.messages import (
    make_energyscape,
    make_scan,
    pose_to_odometry,
    pose_to_transform,
    seconds_to_stamp,
)
from s2l_slam.sim.scenario import Scenario, SimConfig, SimFrame
from s2l_slam.sim.sonar_worker import SonarWorker
from s2l_slam.sim.world import load_world, default_world_path
from s2l_slam.slam.pose import compose


DB_STEPS = 8  # energyscape values per dB as published


@dataclass
class SimNodeConfig:
    seed: int = 0
    """Seed of every random stream (odometry noise, LiDAR noise and smoke, sonar noise)."""
    simulate_smoke: bool = True
    """Simulate the world's smoke; false gives the clean-air control run."""
    realtime_factor: float = 1.0
    """As its own process: simulated seconds per wall-clock second."""
    start_delay_s: float = 5.0
    """As its own process: wall-clock wait before the first tick, so that the nodes started
    beside it subscribe before the route begins (scans they miss would start the map later);
    cut short once the LiDAR, odometry and (when simulated) sonar topics each have a subscriber."""
    publish_ground_truth: bool = True
    """Publish /ground_truth/odom (read by evaluation only, never by a processing node)."""
    simulate_sonar: bool = True
    """Simulate the sonar (one energyscape per LiDAR tick); false saves its time in LiDAR-only runs."""
    sonar_process: bool = True
    """Simulate the sonar in a process of its own, a LiDAR tick ahead, so that it runs on
    another core beside the rest of the graph (the same energyscapes to the bit); false: in
    this node's thread."""
    sonar_mount: tuple[float, float, float] = (0.1, -0.08, 0.0)
    """Pose (x, y, yaw) of sonar_link in base_link (m, m, rad): beside the LiDAR, facing forward."""
    lidar_until: float = -1.0
    """Fault injection: the LiDAR stops publishing after this sim time (s); negative: never."""
    sonar_until: float = -1.0
    """Fault injection: the sonar stops publishing after this sim time (s); negative: never."""


class SimNode(S2LNode):
    def __init__(self, **kwargs) -> None:
        super().__init__("sim_node", **kwargs)
        self.sim_config: SimConfig = self.declare_config(SimConfig)
        self.config: SimNodeConfig = self.declare_config(SimNodeConfig)
        if not self.config.realtime_factor > 0:
            raise ValueError(f"sim_node: realtime_factor must be > 0, got {self.config.realtime_factor}")
        world = load_world(self.sim_config.world.path or default_world_path())
        if not self.config.simulate_smoke:
            world = dataclasses.replace(world, smoke=[])
        self.scenario = Scenario(self.sim_config, world=world, seed=self.config.seed)
        self.lidar_mount = np.asarray(self.sim_config.lidar.mount, dtype=float)
        self.sonar_mount = np.asarray(self.config.sonar_mount, dtype=float)
        # The sonar's noise has a stream of its own, so that switching it off changes nothing else.
        self.sonar = (SonarWorker(self.sim_config.sonar, world.segments, [self.config.seed, 0x5011A2],
                                  separate_process=self.config.sonar_process)
                      if self.config.simulate_sonar else None)
        self.scans = 0
        self._published_stamp = None  # of the last frame published
        self._static_sent = False

        self.clock_pub = self.create_publisher(ClockMsg, conventions.TOPIC_CLOCK, RELIABLE_QOS)
        self.tf_static_pub = self.create_publisher(TFMessage, conventions.TOPIC_TF_STATIC, LATCHED_QOS)
        self.tf_pub = self.create_publisher(TFMessage, conventions.TOPIC_TF, RELIABLE_QOS)
        self.odom_pub = self.create_publisher(Odometry, conventions.TOPIC_ODOM, RELIABLE_QOS)
        self.truth_pub = (
            self.create_publisher(Odometry, conventions.TOPIC_GROUND_TRUTH, RELIABLE_QOS)
            if self.config.publish_ground_truth
            else None
        )
        self.smoke_pub = self.create_publisher(Bool, conventions.TOPIC_SMOKE, RELIABLE_QOS)
        self.scan_pub = self.create_publisher(LaserScan, conventions.TOPIC_LIDAR_SCAN, SENSOR_QOS)
        self.es_pub = self.create_publisher(Energyscape, conventions.TOPIC_ENERGYSCAPE, SENSOR_QOS)
        self.es_image_pub = self.create_publisher(Image, conventions.TOPIC_ENERGYSCAPE_IMAGE, SENSOR_QOS)

        period = 1.0 / (self.sim_config.lidar.rate_hz * self.config.realtime_factor)
        self._period = period
        self._behind = 0
        self._created = time.monotonic()
        self._started = False
        self._timer = self.create_timer(period, self._tick_free_running, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._ahead = self._next_scan()

    # --- driving ---------------------------------------------------------------------------------
    def step(self) -> bool:
        """One LiDAR tick: publish the robot's next scan and everything with it."""
        if self._ahead is None:
            return False
        (frame, energyscape), self._ahead = self._ahead, self._next_scan()
        self._publish(frame, energyscape)
        return True

    def _next_scan(self) -> tuple[SimFrame, bool] | None:
        """The robot advanced to its next LiDAR tick, and whether the energyscape to publish
        there is under way; None once the route is done."""
        while not self.scenario.done:
            frame = self.scenario.step()
            if frame.scan is not None:
                sonar_on = self.sonar is not None and _running(self.config.sonar_until, frame.time)
                if sonar_on:
                    self.sonar.request(compose(frame.true_pose, self.sonar_mount))
                return frame, sonar_on
        return None

    def close(self) -> None:
        if self.sonar is not None:
            self.sonar.close()

    def _tick_free_running(self) -> None:
        if self._lockstep is not None or not (self._started or self._subscribers_ready()):
            return
        self._started = True
        t0 = time.perf_counter()
        if not self.step():
            self._timer.cancel()
            self.get_logger().info(f"route finished after {self.scans} scans")
            return
        busy = time.perf_counter() - t0
        if busy > self._period:
            self._behind += 1
        if self.scans % 10 == 0:
            self.publish_diagnostics(
                {"scans": self.scans, "step_ms": busy * 1e3, "ticks_behind_real_time": self._behind},
                level=1 if busy > self._period else 0,
                message="falling behind real time" if busy > self._period else "ok",
                stamp=self._published_stamp,  # the simulated clock it publishes, as the other nodes use
            )

    def _subscribers_ready(self) -> bool:
        sensors = [self.scan_pub, self.odom_pub] + ([self.es_pub] if self.config.simulate_sonar else [])
        return subscribed_or_waited(sensors, self._created, self.config.start_delay_s)

    # --- publishing -----------------------------------------------------------------------------
    def _publish(self, frame: SimFrame, energyscape: bool) -> None:
        stamp = self._published_stamp = seconds_to_stamp(frame.time)
        self.clock_pub.publish(ClockMsg(clock=stamp))
        if not self._static_sent:
            self._static_sent = True
            self.tf_static_pub.publish(
                TFMessage(
                    transforms=[
                        pose_to_transform(self.lidar_mount, stamp, conventions.FRAME_BASE, conventions.FRAME_LIDAR),
                        pose_to_transform(self.sonar_mount, stamp, conventions.FRAME_BASE, conventions.FRAME_SONAR),
                    ]
                )
            )
        self.tf_pub.publish(
            TFMessage(transforms=[pose_to_transform(frame.odom_pose, stamp, conventions.FRAME_ODOM, conventions.FRAME_BASE)])
        )
        self.odom_pub.publish(
            pose_to_odometry(frame.odom_pose, stamp, conventions.FRAME_ODOM, conventions.FRAME_BASE, frame.odom_velocity,
                             frame.odom_covariance, frame.odom_velocity_variance)
        )
        if self.truth_pub is not None:
            self.truth_pub.publish(
                pose_to_odometry(frame.true_pose, stamp, conventions.FRAME_WORLD, conventions.FRAME_BASE, frame.true_velocity)
            )
        self.smoke_pub.publish(Bool(data=bool(frame.smoke_detected)))
        lidar = self.sim_config.lidar
        if _running(self.config.lidar_until, frame.time):
            self.scan_pub.publish(
                make_scan(
                    frame.scan.ranges,
                    stamp,
                    conventions.FRAME_LIDAR,
                    range_min=lidar.min_range,
                    range_max=lidar.max_range,
                    intensities=frame.scan.intensities,
                    scan_time=1.0 / lidar.rate_hz,
                )
            )
        self.scans += 1
        if energyscape:
            self._publish_energyscape(self.sonar.receive(), stamp)

    def _publish_energyscape(self, image: np.ndarray, stamp) -> None:
        # Published in steps of 1/8 dB, far below the noise: the float32 image then compresses to
        # about 30 % in a bag instead of 80 %.
        image = np.round(image * DB_STEPS) / DB_STEPS
        meta = self.sonar.metadata
        self.es_pub.publish(
            make_energyscape(
                image,
                meta.axes,
                stamp,
                speed_of_sound=meta.speed_of_sound,
                frequency_min=meta.frequency_min,
                frequency_max=meta.frequency_max,
            )
        )
        # For viewers: 8-bit grey, floor -> 0, strongest possible (0 dB) -> 255.
        grey = np.clip(255.0 * (1.0 - image / meta.axes.scale_floor), 0, 255).astype(np.uint8)
        view = Image(height=grey.shape[0], width=grey.shape[1], encoding="mono8", step=grey.shape[1])
        view.header.stamp, view.header.frame_id = stamp, conventions.FRAME_SONAR
        view.data = grey.tobytes()
        self.es_image_pub.publish(view)


def _running(until: float, time: float) -> bool:
    """A sensor with a fault-injection stop time `until` (negative: never) still publishes."""
    return until < 0.0 or time <= until + 1e-9


def main(args=None) -> None:
    run_node(SimNode, args)
