"""`player`: publishes a recorded bag, with the original timing times a rate factor or as fast
as possible, and its time on /clock.

Parameters mirror PlayerConfig (config/player.yaml). `topics` / `exclude` choose what is
published: replaying sensors into a live graph must not also replay the old /clock, /map,
/path or map->odom transform. A truncated or corrupt bag is reported (naming the file) and its
readable part is played; topics of unknown types are skipped with a warning.

Under the lock-step harness, each step() publishes every message of the next timestamp.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.qos import ReliabilityPolicy
from rclpy.time import Time
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from tf2_msgs.msg import TFMessage

from s2l_slam import conventions
from s2l_slam.bag.io import BagContents, BagMessage, bag_topics, read_bag, read_topic
from s2l_slam.bag.types import import_message_class
from s2l_slam.nodes.base import RELIABLE_QOS, STATIC_TF_QOS, S2LNode, run_node, subscribed_or_waited
from s2l_slam.nodes.qos import from_bag_qos


@dataclass
class PlayerConfig:
    bag: str = ""
    """The bag folder (or .mcap file) to play. Required."""
    rate: float = 1.0
    """Playback speed factor on the recorded timing (2.0 = twice as fast)."""
    fast: bool = False
    """Publish as fast as possible, ignoring the recorded timing: in batches of 64, each waiting
    (up to 1 s) until every reliable subscriber has it. A subscriber whose history holds a batch
    and that takes messages as fast as they come loses none (all of 2,000 1440-beam scans, where
    1,574-1,852 did before); one with a shallow history (rclpy's default depth of 10), or slower
    (a recorder compressing them), loses the oldest: play at a `rate` for it."""
    topics: tuple[str, ...] = ()
    """Publish only these topics; empty: every topic in the bag."""
    exclude: tuple[str, ...] = ()
    """Never publish these topics."""
    publish_clock: bool = True
    """Publish the bag's time on /clock (the recorded /clock itself is then never replayed)."""
    exclude_transforms_from: tuple[str, ...] = ()
    """Drop /tf transforms whose parent frame is one of these (e.g. map: the old SLAM's
    map->odom), keeping the rest (odom->base_link)."""
    start_delay_s: float = 5.0
    """Wall-clock wait before the first message, so that subscribers can match (a recorder
    looks for new topics every 0.5 s; on a loaded machine DDS discovery took over 2 s, and a
    --fast play began into nobody); cut short once every topic has a subscriber."""
    static_first: bool = False
    """Publish every /tf_static message of the bag before anything else (a static transform
    holds for the whole recording; a bag converted from ROS 1 may hold it after the first
    scans of its stamp)."""


FAST_BATCH = 64  # messages published per timer tick with `fast`
FAST_ACK_TIMEOUT_S = 1.0  # how long a batch waits for a subscriber that does not acknowledge


class PlayerNode(S2LNode):
    def __init__(self, **kwargs) -> None:
        super().__init__("player", **kwargs)
        self.config: PlayerConfig = self.declare_config(PlayerConfig)
        if not self.config.bag:
            raise ValueError("player: parameter 'bag' is required")
        if self.config.rate <= 0:
            raise ValueError(f"player: rate must be > 0, got {self.config.rate}")
        self._only = {self.resolve_topic_name(t) for t in self.config.topics}
        self._excluded = {self.resolve_topic_name(t) for t in self.config.exclude}
        self.contents = BagContents(files=[], topics=bag_topics(self.config.bag))
        self._messages = read_bag(self.config.bag, self.contents)
        self._topic_publishers: dict[str, object] = {}
        self._skipped: set[str] = set()
        self._clock_pub = (
            self.create_publisher(ClockMsg, conventions.TOPIC_CLOCK, RELIABLE_QOS) if self.config.publish_clock else None
        )
        self.published = 0
        self.finished = False
        self._next: BagMessage | None = None
        self._first_stamp: int | None = None
        self._wall_start: float | None = None
        self._last_clock: int | None = None
        # static_first: the bag's /tf_static messages, until they are sent
        self._statics = read_topic(self.config.bag, conventions.TOPIC_TF_STATIC) if self.config.static_first else None
        self._peek()
        # Create every publisher now, so that subscribers can match before playback starts.
        for topic in list(self.contents.topics):
            self._publisher_for(topic)
        self._timer = self.create_timer(0.001, self._play_due, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._created = time.monotonic()

    def _wanted(self, topic: str) -> bool:
        if topic in self._excluded or (self._only and topic not in self._only):
            return False
        return not (self.config.publish_clock and topic == conventions.TOPIC_CLOCK)

    def _publisher_for(self, topic: str):
        if topic in self._topic_publishers or topic in self._skipped:
            return self._topic_publishers.get(topic)
        if not self._wanted(topic):
            self._skipped.add(topic)
            return None
        info = self.contents.topics[topic]
        msg_class = import_message_class(info.msgtype)
        if msg_class is None:
            self.get_logger().warning(f"skipping {topic}: message type {info.msgtype!r} is unknown here")
            self._skipped.add(topic)
            return None
        # /tf_static is latched by convention, whatever the bag recorded (rosbags' writer records no QoS)
        # fast: deep enough for a whole batch before the subscribers have acknowledged it
        qos = STATIC_TF_QOS if topic == conventions.TOPIC_TF_STATIC else from_bag_qos(
            info.qos, FAST_BATCH if self.config.fast else 10)
        self._topic_publishers[topic] = self.create_publisher(msg_class, topic, qos)
        return self._topic_publishers[topic]

    def _peek(self) -> None:
        self._next = next(self._messages, None)
        if self._next is None and not self.finished:
            self.finished = True
            for problem in self.contents.problems:
                self.get_logger().error(f"{problem}; played the {self.published} messages before it")
            self.get_logger().info(f"finished: {self.published} messages published")

    def _publish(self, msg: BagMessage) -> None:
        if self._statics is not None:
            statics, self._statics = self._statics, None
            for static in statics:
                self._send(static)
        if not (self.config.static_first and msg.topic == conventions.TOPIC_TF_STATIC):
            self._send(msg)

    def _send(self, msg: BagMessage) -> None:
        pub = self._publisher_for(msg.topic)
        if pub is None:
            return
        data = msg.data
        if msg.topic == conventions.TOPIC_TF and self.config.exclude_transforms_from:
            tf = deserialize_message(data, TFMessage)
            kept = [t for t in tf.transforms if t.header.frame_id not in self.config.exclude_transforms_from]
            if not kept:
                return
            data = serialize_message(TFMessage(transforms=kept))
        pub.publish(data)
        self.published += 1

    def _publish_clock(self, stamp_ns: int) -> None:
        if self._clock_pub is not None:
            self._clock_pub.publish(ClockMsg(clock=Time(nanoseconds=stamp_ns).to_msg()))

    def step(self) -> bool:
        """Lock-step: publish every message of the next timestamp (after /clock)."""
        if self._next is None:
            return False
        stamp = self._next.timestamp_ns
        self._publish_clock(stamp)
        while self._next is not None and self._next.timestamp_ns == stamp:
            self._publish(self._next)
            self._peek()
        return True

    def _play_due(self) -> None:
        """Free-running: publish what the recorded timing (times the rate) says is due."""
        if self._lockstep is not None or self._next is None:
            return
        if self._first_stamp is None and not self._subscribers_ready():
            return
        now = time.monotonic()
        if self._first_stamp is None:
            self._first_stamp, self._wall_start = self._next.timestamp_ns, now
        elapsed_ns = (now - self._wall_start) * self.config.rate * 1e9
        batch = itertools.count() if not self.config.fast else range(FAST_BATCH)
        for _ in batch:
            if self._next is None:
                break
            if not self.config.fast and self._next.timestamp_ns - self._first_stamp > elapsed_ns:
                break
            if self._next.timestamp_ns != self._last_clock:
                self._publish_clock(self._next.timestamp_ns)
                self._last_clock = self._next.timestamp_ns
            self._publish(self._next)
            self._peek()
        if self.config.fast:  # as fast as the reliable subscribers have the batch
            deadline = time.monotonic() + FAST_ACK_TIMEOUT_S
            for topic, pub in self._topic_publishers.items():
                if pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                    continue
                left = deadline - time.monotonic()
                if left <= 0 or not pub.wait_for_all_acked(Duration(seconds=left)):
                    self._note(f"a subscriber of {topic} has not acknowledged a batch within {FAST_ACK_TIMEOUT_S:g} s: "
                               "playing on without waiting for it", kind="unacknowledged", warn=True)

    def _subscribers_ready(self) -> bool:
        return subscribed_or_waited(self._topic_publishers.values(), self._created, self.config.start_delay_s)


def main(args=None) -> None:
    run_node(PlayerNode, args, until=lambda node: node.finished)  # as `ros2 bag play` ends with its bag
