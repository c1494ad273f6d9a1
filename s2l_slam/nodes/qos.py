"""rclpy QoS profiles <-> the rosbag2 offered-QoS records that rosbags reads and writes."""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

_INFINITE = QosTime(2147483647, 4294967295)  # rosbag2's "infinite" duration


def _time(duration: Duration) -> QosTime:
    ns = duration.nanoseconds
    if ns <= 0 or ns >= 2**63 - 1:
        return _INFINITE if ns else QosTime(0, 0)
    return QosTime(ns // 10**9, ns % 10**9)


def _duration(t: QosTime) -> Duration:
    if t == _INFINITE or (t.sec == 0 and t.nsec == 0):
        return Duration()
    return Duration(seconds=t.sec, nanoseconds=t.nsec)


def to_bag_qos(profile: QoSProfile) -> Qos:
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_time(profile.deadline),
        lifespan=_time(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def from_bag_qos(offered: list[Qos], default_depth: int = 10) -> QoSProfile:
    """The profile to replay with: like `ros2 bag play`, reliable/transient-local only if every
    recorded publisher offered it (so that every original subscriber still matches)."""
    if not offered:
        return QoSProfile(depth=default_depth)
    reliable = all(q.reliability == QosReliability.RELIABLE for q in offered)
    latched = all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(default_depth, max(q.depth for q in offered)),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        liveliness=LivelinessPolicy.AUTOMATIC,
    )


def qos_for_subscribing(offered: list[QoSProfile]) -> QoSProfile:
    """A recording subscription that matches every offered profile and misses nothing a
    latched publisher holds: best effort unless all are reliable, transient-local if all are."""
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1000,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )
