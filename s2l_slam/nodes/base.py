"""What every S2L-SLAM node shares: loopback-only DDS, typed configs as ROS parameters,
diagnostics, and the hooks that let the in-process harness run a graph in lock-step."""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import signal
import sys
import time
import typing
from collections import deque
from collections.abc import Callable

# DDS stays on loopback, whatever ROS_AUTOMATIC_DISCOVERY_RANGE says. rmw reads it at
# rclpy.init(), which always comes after this module is imported (every node and the harness
# import it). Only a node run as its own process (run_node) may leave it, on purpose.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def own_process_discovery_range() -> str:
    """The discovery range of a node run as its own process: LOCALHOST, unless
    S2L_DISCOVERY_RANGE asks for another on purpose (SUBNET: a robot whose RViz or Nav2 runs on
    another machine)."""
    return os.environ.get("S2L_DISCOVERY_RANGE") or "LOCALHOST"

import numpy as np
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.logging import LoggingSeverity
from rclpy.signals import SignalHandlerOptions
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from s2l_slam import conventions

# QoS profiles, as slam_toolbox and the sensor drivers users know use them.
SENSOR_QOS = qos_profile_sensor_data  # best effort, keep last 5
RELIABLE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Listening to odometry and /tf: best effort (hears reliable and best-effort publishers alike),
# with tf2's depth of 100, so that a 50 Hz stream queued while the node is busy (a map redraw
# after a loop closure) is not cut to its last five.
ODOMETRY_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
# Listening to /clock best effort, as rclcpp's ClockQoS and rclpy's time source do: a reliable
# subscription never hears `ros2 bag play`'s best-effort /clock (depth 10: lock-step runs lose none).
CLOCK_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
LATCHED_QOS = QoSProfile(  # /map, /map_metadata, /tf_static: late joiners still get them
    depth=1,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# Listening to /tf_static, and replaying it, as tf2_ros does (StaticListenerQoS): every static
# broadcaster latches a message of its own, and a bag may hold several.
STATIC_TF_QOS = QoSProfile(
    depth=100,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


class CountingPublisher(Publisher):
    """A Publisher that tells the lock-step harness about every message it sends."""

    on_publish: Callable[[str], None] | None = None

    def publish(self, msg) -> None:
        super().publish(msg)
        if self.on_publish is not None:
            self.on_publish(self.topic_name)


class LockStepHook(typing.Protocol):
    def published(self, topic: str) -> None: ...
    def deliver(self, node: Node, subscription, callback: Callable, msg) -> None: ...


# The level of each forwarded logger before the first node forwarded it, restored after the last.
_LEVELS_BEFORE_FORWARDING: dict[str, int] = {}


class RosLogHandler(logging.Handler):
    """Passes `logging` records to a ROS logger: warnings and errors as such, each line of code
    at most once per `throttle_s` (a per-scan warning would flood the console); the core's
    per-scan detail (INFO, DEBUG) as DEBUG, shown with `--ros-args --log-level <node>:=debug`."""

    def __init__(self, ros_logger, throttle_s: float = 5.0) -> None:
        super().__init__()
        self.ros_logger = ros_logger
        self.throttle_s = throttle_s
        self._last: dict[tuple[str, int], float] = {}

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._pass(record)
        except Exception:  # a log line must never break the code that logs it
            self.handleError(record)

    def _pass(self, record: logging.LogRecord) -> None:
        if record.levelno < logging.WARNING:
            self.ros_logger.debug(record.getMessage())
            return
        now, site = time.monotonic(), (record.pathname, record.lineno)
        if now - self._last.get(site, -math.inf) < self.throttle_s:
            return
        self._last[site] = now
        if record.levelno >= logging.ERROR:  # (rclpy ties a severity to each line that logs)
            self.ros_logger.error(record.getMessage())
        else:
            self.ros_logger.warning(record.getMessage())


class S2LNode(Node):
    """Base class of every node in the graph.

    Outside the harness it is a plain rclpy Node. Under the harness in lock-step mode, message
    callbacks are handed to the harness, which runs them in a deterministic order once
    everything published so far has arrived.
    """

    _lockstep: LockStepHook | None = None

    def __init__(
        self,
        node_name: str,
        *,
        context=None,
        namespace: str | None = None,
        parameter_overrides: dict | None = None,
    ) -> None:
        overrides = [rclpy.parameter.Parameter(k, value=v) for k, v in (parameter_overrides or {}).items()]
        super().__init__(
            node_name,
            context=context,
            namespace=namespace,
            parameter_overrides=overrides,
            allow_undeclared_parameters=False,
        )
        # Created now, not on first use, so that the harness and the recorder see it from the start.
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, conventions.TOPIC_DIAGNOSTICS, RELIABLE_QOS)
        self._config_parameters: set[str] = set()
        self.add_on_set_parameters_callback(self._refuse_config_changes)
        self._notes: set[str] = set()  # what _note has said
        self._forwarded_logs: list[tuple[logging.Logger, RosLogHandler]] = []  # forward_core_log's

    def _refuse_config_changes(self, parameters) -> SetParametersResult:
        """The configs are read once, at start-up: `ros2 param set` on one of them would be
        accepted and read back, and change nothing."""
        fixed = sorted(p.name for p in parameters if p.name in self._config_parameters)
        if fixed:
            return SetParametersResult(successful=False, reason=f"{', '.join(fixed)}: read at start-up only; "
                                       "restart the node with the new value")
        return SetParametersResult(successful=True)

    # --- lock-step hooks ---------------------------------------------------------------------
    def attach_lockstep(self, hook: LockStepHook | None) -> None:
        self._lockstep = hook
        for pub in self.publishers:
            if isinstance(pub, CountingPublisher):
                pub.on_publish = hook.published if hook else None

    def create_publisher(self, msg_type, topic, qos_profile, **kwargs):
        kwargs.setdefault("publisher_class", CountingPublisher)
        pub = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        if self._lockstep is not None and isinstance(pub, CountingPublisher):
            pub.on_publish = self._lockstep.published
        return pub

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        subscription = None

        def dispatch(msg):
            if self._lockstep is None:
                callback(msg)
            else:
                self._lockstep.deliver(self, subscription, callback, msg)

        subscription = super().create_subscription(msg_type, topic, dispatch, qos_profile, **kwargs)
        return subscription

    def close(self) -> None:
        """Release what the node holds (files, bags) before it is destroyed."""

    def _note(self, note: str, kind: str | None = None, warn: bool = False) -> None:
        """Log a remark about the input, once (once of each `kind`, where given); a warning where
        nothing would work without a fix."""
        if (kind or note) not in self._notes:
            self._notes.add(kind or note)
            if warn:  # (rclpy ties a severity to each line that logs)
                self.get_logger().warning(note)
            else:
                self.get_logger().info(note)

    def destroy_node(self) -> None:
        for logger, handler in self._forwarded_logs:
            logger.removeHandler(handler)
            if not any(isinstance(h, RosLogHandler) for h in logger.handlers):  # the last node to forward it
                logger.setLevel(_LEVELS_BEFORE_FORWARDING.pop(logger.name, logger.level))
        super().destroy_node()

    def forward_core_log(self, name: str) -> None:
        """Let the ROS-free core's `logging` records under `name` reach this node's ROS logger
        (the console and /rosout), as RosLogHandler passes them."""
        logger, handler = logging.getLogger(name), RosLogHandler(self.get_logger())
        _LEVELS_BEFORE_FORWARDING.setdefault(name, logger.level)
        logger.addHandler(handler)
        self._forwarded_logs.append((logger, handler))
        if self.get_logger().is_enabled_for(LoggingSeverity.DEBUG):
            logger.setLevel(logging.DEBUG)  # else the records below WARNING are never made

    # --- typed configs as parameters ---------------------------------------------------------
    def declare_config(self, config_cls, prefix: str = ""):
        """Declare one ROS parameter per dataclass field (nested dataclasses become dotted
        names) with the field's default, and return the config built from their values."""
        values = {}
        hints = typing.get_type_hints(config_cls)
        for field in dataclasses.fields(config_cls):
            name = f"{prefix}{field.name}"
            default = _field_default(field)
            if dataclasses.is_dataclass(hints[field.name]):
                values[field.name] = self.declare_config(hints[field.name], prefix=f"{name}.")
                continue
            ptype = _parameter_type(hints[field.name])
            given_empty = self._override_as_declared(name, ptype)
            # An empty array has no type of its own: declare the type, without a value.
            initial = rclpy.Parameter.Type(ptype) if default == () else _to_parameter_value(default)
            value = self.declare_parameter(name, initial, ParameterDescriptor(type=ptype)).value
            # ... then give it its empty value, which a query returns (also for a parameter file's or
            # the command line's [], which rclpy leaves unset)
            if given_empty or (value is None and isinstance(default, tuple)):
                self.set_parameters([rclpy.Parameter(name, rclpy.Parameter.Type(ptype), [])])
                value = ()
            self._config_parameters.add(name)
            if isinstance(default, tuple):
                value = tuple(value) if value is not None else ()
            values[field.name] = value
        return config_cls(**values)

    def undeclared_parameters(self) -> list[str]:
        """Parameters given (in a parameter file, with -p, by the harness) that the node has not
        declared: ROS ignores them without a word, so a misspelt name would run on its default."""
        return sorted(set(self._parameter_overrides) - set(self._parameters))

    def _override_as_declared(self, name: str, ptype: int) -> bool:
        """`-p resolution:=5` (or `5` in a parameter file) for a double parameter means 5.0, as
        the user meant it; rclpy would refuse it as an integer. An empty list given for an array
        (the overrides `s2l` commands and the harness pass) has no type of its own, and rclpy
        takes it for bytes whatever type it is given: it is taken out, and True returned, for the
        declaration to set the empty array itself."""
        given = self._parameter_overrides.get(name)
        if given is None:
            return False
        if isinstance(given.value, (list, tuple)) and not len(given.value) and ptype in _ARRAY_TYPES.values():
            del self._parameter_overrides[name]
            return True
        if ptype == ParameterType.PARAMETER_DOUBLE and given.type_ == rclpy.Parameter.Type.INTEGER:
            self._parameter_overrides[name] = rclpy.Parameter(name, value=float(given.value))
        elif ptype == ParameterType.PARAMETER_DOUBLE_ARRAY and given.type_ == rclpy.Parameter.Type.INTEGER_ARRAY:
            self._parameter_overrides[name] = rclpy.Parameter(name, value=[float(v) for v in given.value])
        return False

    # --- diagnostics -------------------------------------------------------------------------
    def publish_diagnostics(self, values: dict[str, object], level: int = 0, message: str = "ok",
                            stamp=None) -> None:
        """Publish one DiagnosticStatus for this node on /diagnostics, stamped `stamp` (default:
        the node's clock now)."""
        status = DiagnosticStatus(
            level=bytes([level]),
            name=self.get_fully_qualified_name(),
            message=message,
            hardware_id="s2l_slam",
            values=[KeyValue(key=k, value=_format_value(v)) for k, v in values.items()],
        )
        array = DiagnosticArray(status=[status])
        array.header.stamp = stamp or self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(array)


def subscribed_or_waited(publishers, since: float, wait_s: float) -> bool:
    """Whether a free-running source may start: every publisher has a subscriber, or `wait_s`
    of wall-clock time have gone by since `since` (time.monotonic())."""
    return time.monotonic() - since >= wait_s or all(pub.get_subscription_count() > 0 for pub in publishers)


class LatencyMeter:
    """Wall-clock latency of a node's work per message, for /diagnostics."""

    def __init__(self, window: int | None = 200) -> None:
        """window: the latest messages summarised (None: all of them)."""
        self._samples: deque[float] = deque(maxlen=window)
        self.count = 0

    def __enter__(self):
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        self._samples.append((time.perf_counter() - self._t0) * 1e3)
        self.count += 1

    def summary(self) -> dict[str, float]:
        if not self._samples:
            return {"messages": 0}
        a = np.asarray(self._samples)
        return {
            "messages": self.count,
            "latency_ms_p50": float(np.percentile(a, 50)),
            "latency_ms_p99": float(np.percentile(a, 99)),
        }


def _field_default(field: dataclasses.Field):
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    raise TypeError(f"config field {field.name!r} needs a default to become a ROS parameter")


_SCALAR_TYPES = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}
_ARRAY_TYPES = {
    bool: ParameterType.PARAMETER_BOOL_ARRAY,
    int: ParameterType.PARAMETER_INTEGER_ARRAY,
    float: ParameterType.PARAMETER_DOUBLE_ARRAY,
    str: ParameterType.PARAMETER_STRING_ARRAY,
}


def _parameter_type(hint) -> int:
    """ROS parameter type of a config field: scalars, or tuple[T, ...] as arrays (so that an
    empty default still has a type)."""
    if typing.get_origin(hint) in (tuple, list):
        return _ARRAY_TYPES[typing.get_args(hint)[0]]
    return _SCALAR_TYPES[hint]


def _to_parameter_value(value):
    if isinstance(value, tuple):
        return list(value)
    return value


def _format_value(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def run_node(node_cls, args: list[str] | None = None, *, until: Callable[[S2LNode], bool] | None = None,
             **kwargs) -> S2LNode:
    """Create and spin a node as its own process until Ctrl-C (or `until(node)`), then close it.
    The entry point of every console script: `ros2 run s2l_slam <node> --ros-args ...`."""
    # Ctrl-C and SIGTERM ask the loop below to stop, rather than rclpy shutting the context down
    # under the node: it then closes (a bag, its last word in the log) while the context stands,
    # and a second signal cannot break into the closing (a bag's metadata half written)
    stop: list[int] = []
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = own_process_discovery_range()
    try:
        rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
        for sig in previous:  # after init, which sets the process's first ones back
            signal.signal(sig, lambda signum, frame: stop.append(signum))
        node = node_cls(**kwargs)
    except (RCLError, OSError, ValueError, ParameterException, NameValidationException) as err:  # bad arguments,
        # parameter file, parameter or a topic or frame name
        rclpy.try_shutdown()
        _restore(previous)
        print(f"{node_cls.__name__}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    undeclared = node.undeclared_parameters()
    if undeclared:  # a warning, not an error: a parameter file's `/**:` section is shared by every node
        node.get_logger().warning(f"ignored parameter(s) this node does not have: {', '.join(undeclared)} "
                                  "(misspelt? the node's parameters are listed in config/)")
    try:
        while rclpy.ok() and not stop and not (until and until(node)):
            rclpy.spin_once(node, timeout_sec=0.05)
    except rclpy.executors.ExternalShutdownException:
        pass
    except RCLError:
        # The context shut down from elsewhere while the executor built its wait set; only an
        # error while the context is still valid is a real one.
        if rclpy.ok():
            raise
    finally:
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()
        _restore(previous)  # (`s2l bag play` goes on after its node)
    return node


def _restore(handlers: dict) -> None:
    for sig, handler in handlers.items():
        signal.signal(sig, handler)
