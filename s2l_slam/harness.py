"""A launch-free harness: runs a graph of S2L-SLAM nodes in one process, over real DDS, with a
private rclpy Context and its own domain id. Tests and the CLI use it.

Lock-step mode (the default) is deterministic. A *driver* node (one with a `step()` method, such
as the simulator or the bag player) publishes one tick; the harness then runs *waves*: it spins
until every message published so far has arrived at every subscription in the graph, and only
then runs the waiting callbacks in a fixed order (/clock first, then in the order the messages
were published, then by node name).
Whatever those callbacks publish forms the next wave, until the graph is quiet. So everything a
step publishes is processed downstream before the next step, and two runs with the same seed give
identical messages.

    with Harness(domain_id=42) as h:
        sim = h.add(SimNode, seed=3)
        scans = h.collect("/lidar/scan", LaserScan)
        h.start()
        h.run(steps=100)
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass

from s2l_slam.nodes.base import CountingPublisher, S2LNode  # sets loopback-only DDS first

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from s2l_slam import conventions


# How often (s, wall clock) a run looks for publishers outside it on its nodes' topics
GRAPH_CHECK_PERIOD_S = 1.0
# Topics every ROS node publishes on
TOPICS_ON_EVERY_NODE = {"/rosout", "/parameter_events"}


class HarnessError(RuntimeError):
    pass


class SharedDomainError(HarnessError):
    """Something outside the run publishes on its nodes' topics in its ROS domain."""


def default_domain_id() -> int:
    """ROS_DOMAIN_ID if set, else one derived from the process id (1..100, clear of the default
    0), so that parallel runs on one machine are unlikely to share a domain; runs that must never
    meet pass their own domain_id."""
    env = os.environ.get("ROS_DOMAIN_ID")
    return int(env) if env else 1 + os.getpid() % 100


@dataclass
class _Pending:
    priority: tuple
    node: S2LNode
    callback: Callable
    msg: object


class _Collector(S2LNode):
    """The harness's own node: holds the subscriptions of `Harness.collect`."""

    def __init__(self, **kwargs) -> None:
        super().__init__("harness_collector", **kwargs)


class Harness:
    def __init__(
        self,
        domain_id: int | None = None,
        *,
        namespace: str | None = None,
        use_sim_time: bool = True,
        lockstep: bool = True,
        timeout_s: float = 10.0,
    ) -> None:
        self.domain_id = default_domain_id() if domain_id is None else domain_id
        self.namespace = namespace
        self.use_sim_time = use_sim_time
        self.lockstep = lockstep
        self.timeout_s = timeout_s
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: list[S2LNode] = []
        self._published: dict[str, list[int]] = defaultdict(list)  # topic -> global publish seqs
        self._seq = 0
        self._received: dict[int, int] = defaultdict(int)
        # subscription id -> (topic, messages on it published before it took part); cached:
        # rclpy asks the middleware for a topic name each time
        self._tracked: dict[int, tuple[str, int]] = {}
        self._pending: list[_Pending] = []
        self._started = False
        self._next_graph_check = 0.0
        self._collector = self.add(_Collector)

    # --- building the graph ------------------------------------------------------------------
    def add(self, node_cls: type[S2LNode], **parameters) -> S2LNode:
        """Create a node in the harness's context with parameter overrides (and sim time)."""
        overrides = {"use_sim_time": self.use_sim_time, **parameters}
        node = node_cls(context=self.context, namespace=self.namespace, parameter_overrides=overrides)
        undeclared = node.undeclared_parameters()
        if undeclared:
            node.close()  # what its constructor opened (a recorder's bag, the simulator's sonar worker)
            node.destroy_node()
            raise ValueError(f"{node_cls.__name__} has no parameter(s) {', '.join(undeclared)}")
        if self.lockstep:
            node.attach_lockstep(self)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def collect(self, topic: str, msg_type, *, raw: bool = False, qos: QoSProfile | None = None) -> list:
        """Collect every message on `topic` into the returned list (CDR bytes if raw)."""
        received: list = []
        if qos is None:
            qos = self._qos_for(topic)
        self._collector.create_subscription(msg_type, topic, received.append, qos, raw=raw)
        return received

    def _qos_for(self, topic: str) -> QoSProfile:
        """Reliable if every publisher in the graph is, else best effort (matches either)."""
        name = self._resolve(topic)
        pubs = [p for p in self._publishers() if p.topic_name == name]
        reliable = pubs and all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
        return QoSProfile(
            depth=1000,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        )

    def _resolve(self, topic: str) -> str:
        return self._collector.resolve_topic_name(topic)

    def _publishers(self):
        return [p for n in self.nodes for p in n.publishers if isinstance(p, CountingPublisher)]

    def _publishers_per_topic(self) -> dict[str, int]:
        counts: dict[str, int] = defaultdict(int)
        for pub in self._publishers():
            counts[pub.topic_name] += 1
        return counts

    def _subscriptions(self):
        return [(n, s) for n in self.nodes for s in n.subscriptions]

    def _tracked_of(self, subscription) -> tuple[str, int]:
        tracked = self._tracked.get(id(subscription))
        if tracked is None:
            topic = subscription.topic_name
            tracked = self._tracked[id(subscription)] = (topic, len(self._published[topic]))
        return tracked

    def node(self, cls: type[S2LNode]) -> S2LNode:
        return next(n for n in self.nodes if isinstance(n, cls))

    # --- starting: discovery and matching ----------------------------------------------------
    def start(self) -> None:
        """Wait until the graph is discovered and every publisher is matched with every
        subscription on its topic, then let nodes that subscribe from the graph (the recorder)
        do so, and wait again."""
        self._wait_for_graph()
        for node in self.nodes:
            if hasattr(node, "on_graph_ready"):
                node.on_graph_ready()
        self._wait_for_matching()
        for _, sub in self._subscriptions():
            self._tracked_of(sub)
        self._started = True
        self._check_alone()

    def _wait_for_graph(self) -> None:
        local = self._publishers_per_topic()
        self._spin_until(
            lambda: all(self._collector.count_publishers(t) >= n for t, n in local.items()),
            "discovering the graph's publishers",
        )

    def _wait_for_matching(self) -> None:
        subs_per_topic: dict[str, int] = defaultdict(int)
        for _, sub in self._subscriptions():
            subs_per_topic[sub.topic_name] += 1
        pubs = self._publishers()

        def unmatched():
            return [p for p in pubs if p.get_subscription_count() < subs_per_topic.get(p.topic_name, 0)]

        self._spin_until(
            lambda: not unmatched(),
            lambda: "matching publishers with subscriptions (QoS incompatible?) on "
            + ", ".join(sorted({p.topic_name for p in unmatched()})),
        )

    def _check_alone(self) -> None:
        """Refuse to go on (once a second at most) where something outside the harness publishes
        on a topic its nodes listen to: another run on this machine in the same ROS domain would
        silently feed them its messages. Each of the two runs stops at its next look."""
        if time.monotonic() < self._next_graph_check:
            return
        self._next_graph_check = time.monotonic() + GRAPH_CHECK_PERIOD_S
        own = self._publishers_per_topic()
        for topic in sorted({sub.topic_name for _, sub in self._subscriptions()} - TOPICS_ON_EVERY_NODE):
            foreign = self._collector.count_publishers(topic) - own[topic]
            if foreign > 0:
                chosen = ("ROS_DOMAIN_ID is set to it" if os.environ.get("ROS_DOMAIN_ID")
                          else "it was taken from this process's id, and another process's gave the same")
                raise SharedDomainError(
                    f"{topic} has {foreign} publisher(s) outside this run in ROS domain {self.domain_id} ({chosen}): "
                    "another run on this machine in the same domain? Give each run its own ROS_DOMAIN_ID")

    def _spin_until(self, done: Callable[[], bool], what) -> None:
        deadline = time.monotonic() + self.timeout_s
        while not done():
            if time.monotonic() > deadline:
                raise HarnessError(f"timed out after {self.timeout_s:.0f} s {what() if callable(what) else what}")
            self.executor.spin_once(timeout_sec=0.002)

    # --- lock-step hook (called by the nodes) -------------------------------------------------
    def published(self, topic: str) -> None:
        self._seq += 1
        self._published[topic].append(self._seq)

    def deliver(self, node: S2LNode, subscription, callback: Callable, msg) -> None:
        topic, base = self._tracked_of(subscription)
        index = base + self._received[id(subscription)]
        self._received[id(subscription)] += 1
        log = self._published[topic]
        # DDS keeps each publisher's order, so the k-th arrival is the k-th publication.
        seq = log[index] if index < len(log) else self._seq
        first = 0 if topic == conventions.TOPIC_CLOCK else 1  # nodes see the new time first
        self._pending.append(_Pending((first, seq, node.get_fully_qualified_name()), node, callback, msg))

    def _lagging_subscriptions(self):
        for node, sub in self._subscriptions():
            topic, base = self._tracked_of(sub)
            if self._received[id(sub)] < len(self._published[topic]) - base:
                yield node, sub, topic

    def _lagging(self) -> list[str]:
        return [f"{topic} -> {node.get_name()}" for node, _, topic in self._lagging_subscriptions()]

    # --- running --------------------------------------------------------------------------------
    def settle(self) -> None:
        """Run waves until everything published has been delivered and processed."""
        if not self.lockstep:
            raise HarnessError("settle() needs lock-step mode")
        while True:
            self._spin_until(
                lambda: next(self._lagging_subscriptions(), None) is None,
                lambda: "waiting for messages (lost? queue too short?): " + ", ".join(self._lagging()),
            )
            if not self._pending:
                return
            wave = sorted(self._pending, key=lambda p: p.priority)
            self._pending = []
            for item in wave:
                item.callback(item.msg)

    def drivers(self) -> list[S2LNode]:
        return [n for n in self.nodes if callable(getattr(n, "step", None))]

    def step(self) -> bool:
        """One tick of every driver, then settle. False once every driver is finished."""
        if not self._started:
            self.start()
        alive = [d.step() for d in self.drivers()]
        self.settle()
        self._check_alone()
        return any(alive)

    def run(self, steps: int | None = None, progress: Callable[[int], None] | None = None) -> int:
        """Step until the drivers finish (or `steps` ticks); returns the ticks run."""
        n = 0
        while (steps is None or n < steps) and self.step():
            n += 1
            if progress:
                progress(n)
        return n

    def spin_for(self, seconds: float) -> None:
        """Free-running mode: spin the executor (nodes' own timers drive the graph)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)
            self._check_alone()

    # --- teardown --------------------------------------------------------------------------------
    def close(self) -> None:
        for node in reversed(self.nodes):
            node.close()
            self.executor.remove_node(node)
            node.destroy_node()
        self.nodes.clear()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> Harness:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
