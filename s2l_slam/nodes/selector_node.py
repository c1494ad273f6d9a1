"""`selector`: the scan-source selector (s2l_slam.selection) on ROS topics.

Subscribes /lidar/scan and /s2l/scan (sensor-data QoS), /smoke_detected (std_msgs/Bool) and the
mountings on /tf_static (the chains base_link -> ... -> each scan's frame, either sensor upright
or upside down: s2l_slam.frames; parameters until they arrive). Publishes /scan (always in the
LiDAR's frame on the LiDAR's angle grid), /selector/state (s2l_interfaces/SelectorState) after
every decision, and /diagnostics. Parameters: config/selector.yaml (SelectorConfig). Timeouts
run on message stamps and the node's clock (sim time under /clock), so a lock-step run is
deterministic; malformed messages are logged and dropped.
"""

from __future__ import annotations

import math

from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Bool
from tf2_msgs.msg import TFMessage

from s2l_interfaces.msg import SelectorState
from s2l_slam import conventions
from s2l_slam.nodes.base import CLOCK_QOS, RELIABLE_QOS, SENSOR_QOS, STATIC_TF_QOS, LatencyMeter, S2LNode, run_node
from s2l_slam.frames import StaticTransforms
from s2l_slam.nodes.messages import add_static_transforms, make_scan, ns_to_stamp, scan_from_message, stamp_to_ns
from s2l_slam.selection.selector import GRID_CHANGE_SCANS, Decision, Selector, SelectorConfig

DIAGNOSTICS_EVERY = 50  # decisions between two /diagnostics reports
CLOCK_MISMATCH_S = 10.0  # a scan stamped this far from the node's clock: the two clocks differ
NO_CLOCK_S = 2.0  # s of scan stamps under use_sim_time without a /clock: say that none comes
# LiDAR scans in a row stamped over RESTART_BACK_S before the last one taken: the driver,
# simulator or bag started again, and so does the selector (as tf2 clears its buffer)
RESTART_SCANS = 3
RESTART_BACK_S = 1.0


class SelectorNode(S2LNode):
    def __init__(self, **kwargs) -> None:
        super().__init__("selector", **kwargs)
        self.config: SelectorConfig = self.declare_config(SelectorConfig)
        self.selector = Selector(self.config)
        self.static_transforms = StaticTransforms()
        self.latency = LatencyMeter()
        self.rejected = {"lidar": 0, "predicted": 0}
        self.decisions = 0
        self.clock_checked = False
        self.first_stamp_ns: int | None = None
        self.stamped_back = 0  # LiDAR scans in a row from before the last one taken
        self.grid_changes_noted = 0
        self.scan_pub = self.create_publisher(LaserScan, conventions.TOPIC_SCAN, SENSOR_QOS)
        self.state_pub = self.create_publisher(SelectorState, conventions.TOPIC_SELECTOR_STATE, RELIABLE_QOS)
        self.create_subscription(LaserScan, conventions.TOPIC_LIDAR_SCAN, self.on_lidar, SENSOR_QOS)
        self.create_subscription(LaserScan, conventions.TOPIC_PREDICTED_SCAN, self.on_predicted, SENSOR_QOS)
        self.create_subscription(Bool, conventions.TOPIC_SMOKE, self.on_smoke, RELIABLE_QOS)
        self.create_subscription(TFMessage, conventions.TOPIC_TF_STATIC, self.on_tf_static, STATIC_TF_QOS)
        # Silence is noticed on the clock: on every /clock message in simulation (deterministic
        # in lock-step), else on a timer of the node's clock.
        if self.get_parameter("use_sim_time").value:
            self.create_subscription(ClockMsg, conventions.TOPIC_CLOCK, self.on_clock, CLOCK_QOS)
        else:
            self.create_timer(self.config.source_timeout_s / 5.0, self.on_timer)

    # --- inputs ----------------------------------------------------------------------------------
    def on_lidar(self, msg: LaserScan) -> None:
        self._restart_if_stamped_back(stamp_to_ns(msg.header.stamp))
        self._feed(msg, "lidar", self.selector.lidar)

    def _restart_if_stamped_back(self, stamp_ns: int) -> None:
        last = self.selector.last_lidar_ns
        if last is None or last - stamp_ns <= RESTART_BACK_S * 1e9:
            self.stamped_back = 0
            return
        self.stamped_back += 1
        if self.stamped_back < RESTART_SCANS:
            return
        mounts = self.selector.mounts
        self.selector, self.stamped_back = Selector(self.config), 0
        self.selector.mounts.update(mounts)
        self.grid_changes_noted, self.clock_checked, self.first_stamp_ns = 0, False, None  # a new clock, perhaps
        self.get_logger().warning(
            f"the LiDAR's stamps went back by {(last - stamp_ns) * 1e-9:.1f} s for {RESTART_SCANS} scans in a row "
            "(a driver or simulator restarted, or a bag played again): the selector starts over")

    def on_predicted(self, msg: LaserScan) -> None:
        self._feed(msg, "predicted", self.selector.predicted)

    def on_smoke(self, msg: Bool) -> None:
        self.selector.smoke(self.get_clock().now().nanoseconds, bool(msg.data))

    def on_tf_static(self, msg: TFMessage) -> None:
        for refused in add_static_transforms(self.static_transforms, msg):
            self.get_logger().warning(f"ignored a static transform: {refused}")
        # the LiDAR's mounting is needed before its first scan: a silent LiDAR's frame still
        # takes the predictions
        for frame_id in {self.config.lidar_frame, *self.selector.mounts}:
            self._update_mount(frame_id)

    def _update_mount(self, frame_id: str) -> None:
        mounting = self.static_transforms.mounting(self.config.base_frame, frame_id)
        if mounting is not None:
            self.selector.set_mount(frame_id, mounting)

    def on_clock(self, msg: ClockMsg) -> None:
        self._publish(self.selector.clock(stamp_to_ns(msg.clock)))

    def on_timer(self) -> None:
        self._publish(self.selector.clock(self.get_clock().now().nanoseconds))

    def _feed(self, msg: LaserScan, source: str, handler) -> None:
        self._update_mount(msg.header.frame_id)
        self._check_clock(msg, source)
        try:
            with self.latency:
                decisions = handler(scan_from_message(msg))
        except ValueError as err:
            self.rejected[source] += 1
            self.get_logger().warning(f"dropped a {source} scan: {err}", throttle_duration_sec=5.0)
            return
        self._publish(decisions)
        if source == "lidar":
            self._say_once_how_lidar_scans_were_taken()

    def _say_once_how_lidar_scans_were_taken(self) -> None:
        if self.selector.resampled_lidar_scans:
            self._note("the LiDAR's beam count or angles vary from scan to scan: its scans are resampled onto the "
                       "first one's grid (nearest beam), so that /scan keeps one grid", kind="resampled")
        if self.selector.grid_changes > self.grid_changes_noted:
            self.grid_changes_noted = self.selector.grid_changes
            grid = self.selector.lidar_grid
            self.get_logger().warning(
                f"the LiDAR's scans come on another grid ({grid.count} beams from {grid.angle_min:.4f} rad, "
                f"{grid.angle_increment:.6f} rad apart) for {GRID_CHANGE_SCANS} scans in a row: /scan follows it")
        if self.selector.strong_clutter_scans:
            self._note("fusion kept a degraded LiDAR scan's clutter ring as strong echoes: its intensities are not the "
                       "received power over its detection threshold that quality.weak_echo_level is set for, so smoke "
                       "goes out on /scan; set quality.weak_echo_level 0 for this LiDAR", kind="strong clutter", warn=True)
        if self.selector.flat_intensities:
            self._note("the LiDAR's intensities are all alike (a driver without them?): taken as none, so its "
                       "echoes are not judged weak or strong (quality.weak_echo_level)", kind="flat intensities")

    def _check_clock(self, msg: LaserScan, source: str) -> None:
        """Warn once if the scans are stamped on another clock than the node's: the timeouts
        and the smoke flag's freshness compare the two, and would misjudge every scan."""
        now_ns = self.get_clock().now().nanoseconds
        if self.clock_checked:
            return
        if now_ns == 0:  # sim time before the first /clock: nothing to compare, unless none comes
            stamp_ns = stamp_to_ns(msg.header.stamp)
            self.first_stamp_ns = stamp_ns if self.first_stamp_ns is None else self.first_stamp_ns
            if stamp_ns - self.first_stamp_ns >= NO_CLOCK_S * 1e9:
                self.clock_checked = True
                self.get_logger().warning(
                    f"use_sim_time is true, but no /clock has come in {NO_CLOCK_S:g} s of scans: this node's clock "
                    "stands at 0, so the smoke flag is never fresh and a silent source is never noticed; run it with "
                    "use_sim_time false, or publish /clock")
            return
        self.clock_checked = True
        behind = (now_ns - stamp_to_ns(msg.header.stamp)) * 1e-9
        if abs(behind) > CLOCK_MISMATCH_S:
            sim = self.get_parameter("use_sim_time").value
            self.get_logger().warning(
                f"the {source} scans are stamped {abs(behind):.0f} s {'behind' if behind > 0 else 'ahead of'} this "
                f"node's clock ({'sim time' if sim else 'wall clock'}): source timeouts and the smoke flag will be "
                f"misjudged; run it with use_sim_time {'false' if sim else 'true'} if the scans' publisher "
                f"{'runs on the wall clock' if sim else 'publishes /clock'}")

    # --- outputs ---------------------------------------------------------------------------------
    def _publish(self, decisions: list[Decision]) -> None:
        for decision in decisions:
            if decision.scan is not None:
                s = decision.scan
                self.scan_pub.publish(
                    make_scan(
                        s.ranges,
                        ns_to_stamp(s.stamp_ns),
                        s.frame_id,
                        range_min=s.range_min,
                        range_max=s.range_max,
                        intensities=s.intensities,
                        angle_min=s.grid.angle_min,
                        angle_increment=s.grid.angle_increment,
                        time_increment=s.time_increment,
                        scan_time=s.scan_time,
                    )
                )
            self.state_pub.publish(state_message(decision))
            self.decisions += 1
            if self.decisions % DIAGNOSTICS_EVERY == 1:
                self._diagnose(decision)

    def _diagnose(self, decision: Decision) -> None:
        state = decision.state
        quality = state.quality
        self.publish_diagnostics(
            {
                **self.latency.summary(),
                "mode": self.config.mode,
                "source": state.source,
                "switches": state.switches,
                "lidar_weak_fraction": math.nan if quality is None else quality.weak_fraction,
                "lidar_contradicted_fraction": math.nan if quality is None else quality.contradicted_fraction,
                "degraded_lidar_scans_published": state.degraded_lidar_scans_published,
                "rejected_lidar_scans": self.rejected["lidar"],
                "rejected_predicted_scans": self.rejected["predicted"],
            },
            level=0 if state.source != "none" else 1,
            message=state.reason or "ok",
        )


def state_message(decision: Decision) -> SelectorState:
    state = decision.state
    quality = state.quality
    msg = SelectorState()
    msg.stamp = ns_to_stamp(state.stamp_ns)
    msg.source = state.source
    msg.lidar_valid_fraction = math.nan if quality is None else quality.valid_fraction
    msg.lidar_clutter_fraction = math.nan if quality is None else quality.clutter_fraction
    msg.lidar_weak_fraction = math.nan if quality is None else quality.weak_fraction
    msg.lidar_contradicted_fraction = math.nan if quality is None else quality.contradicted_fraction
    msg.lidar_disagreement = math.nan if quality is None else quality.disagreement
    msg.lidar_quality = math.nan if quality is None else quality.quality
    msg.lidar_degraded = state.lidar_degraded
    msg.smoke_detected = state.smoke_detected
    msg.lidar_alive = state.lidar_alive
    msg.predicted_alive = state.predicted_alive
    msg.reason = state.reason
    msg.switches = state.switches
    msg.last_switch_delay = state.last_switch_delay
    msg.degraded_lidar_scans_published = state.degraded_lidar_scans_published
    return msg


def main(args=None) -> None:
    run_node(SelectorNode, args)
