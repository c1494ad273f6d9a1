"""`recorder`: records topics as serialized CDR into a rosbag2 bag with MCAP storage.

Parameters mirror RecorderConfig (config/recorder.yaml). Every topic's offered QoS is stored, so
/map and /tf_static replay as transient_local. Stop it with SIGINT/SIGTERM to close the bag; a
recorder killed outright leaves a bag that `s2l bag recover` rebuilds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from s2l_slam.nodes.base import S2LNode, run_node

from rclpy.clock import Clock, ClockType

from s2l_slam.bag.io import BagWriter
from s2l_slam.bag.types import import_message_class
from s2l_slam.nodes.qos import qos_for_subscribing, to_bag_qos


@dataclass
class RecorderConfig:
    output: str = ""
    """Bag folder to create; empty: bags/s2l_<date>_<time>."""
    topics: tuple[str, ...] = ()
    """Topics to record; empty: every topic in the graph (as it appears)."""
    exclude: tuple[str, ...] = ("/rosout", "/parameter_events")
    """Topics never recorded (the default ones carry wall-clock data of no use for replay)."""
    compress: bool = True
    """zstd chunk compression."""
    discovery_period_s: float = 0.5
    """How often (wall clock) to look for new topics."""


class RecorderNode(S2LNode):
    def __init__(self, **kwargs) -> None:
        super().__init__("recorder", **kwargs)
        self.config: RecorderConfig = self.declare_config(RecorderConfig)
        output = self.config.output or time.strftime("bags/s2l_%Y%m%d_%H%M%S")
        if Path(output).exists():
            raise ValueError(f"recorder: output {output} is there already: choose another, or move it")
        self.writer = BagWriter(output, compress=self.config.compress)
        self.counts: dict[str, int] = {}
        self._skipped: set[str] = set()
        # on sim time, what comes before the first /clock (a latched /tf_static, say) waits for it:
        # logged at 0 s, it would open the bag with a gap as long as the clock's start
        self._before_clock: list[tuple[str, bytes]] | None = [] if self.get_parameter("use_sim_time").value else None
        self.get_logger().info(f"recording to {self.writer.path}")
        # Free-running, topics appear as nodes start; under the lock-step harness the graph is
        # complete once on_graph_ready() is called, and late subscriptions would miss messages.
        self._timer = self.create_timer(
            self.config.discovery_period_s,
            self._discover_if_free_running,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )

    def on_graph_ready(self) -> None:
        self.discover()

    def _discover_if_free_running(self) -> None:
        if self._lockstep is None:
            self.discover()

    def discover(self) -> None:
        wanted = {self.resolve_topic_name(t) for t in self.config.topics}
        excluded = {self.resolve_topic_name(t) for t in self.config.exclude}
        for topic, types in self.get_topic_names_and_types():
            if topic in self.counts or topic in self._skipped or topic in excluded:
                continue
            if wanted and topic not in wanted:
                continue
            # Not before a publisher is there: its offered QoS is what the subscription must match
            # (a latched /tf_static subscribed volatile, before the simulator started, was lost).
            if self.count_publishers(topic):
                self._subscribe(topic, types[0])

    def _subscribe(self, topic: str, msgtype: str) -> None:
        msg_class = import_message_class(msgtype)
        offered = [info.qos_profile for info in self.get_publishers_info_by_topic(topic)]
        if msg_class is None or not self.writer.add_topic(topic, msgtype, [to_bag_qos(q) for q in offered]):
            self.get_logger().warning(f"not recording {topic}: message type {msgtype} is unknown here")
            self._skipped.add(topic)
            return
        self.counts[topic] = 0
        self.create_subscription(
            msg_class, topic, lambda data, t=topic: self._write(t, data), qos_for_subscribing(offered), raw=True
        )

    def _write(self, topic: str, data: bytes) -> None:
        now = self.get_clock().now().nanoseconds
        self.counts[topic] += 1
        if self._before_clock is not None:
            if now == 0:
                self._before_clock.append((topic, data))
                return
            self._flush_before_clock(now)
        self.writer.write(topic, now, data)

    def _flush_before_clock(self, now: int) -> None:
        held, self._before_clock = self._before_clock, None
        if held:
            self.get_logger().info(f"{len(held)} message(s) heard before the first /clock logged at its first "
                                   f"time, {now * 1e-9:.3f} s")
        for topic, data in held:
            self.writer.write(topic, now, data)

    def close(self) -> None:
        if self.writer is not None:
            if self._before_clock:  # no /clock ever came
                self._flush_before_clock(0)
            self.writer.close()
            self.get_logger().info(f"bag closed: {self.writer.path} ({sum(self.counts.values())} messages)")
            self.writer = None


def main(args=None) -> None:
    run_node(RecorderNode, args)
