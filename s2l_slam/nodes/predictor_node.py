"""`s2l_predictor`: S2L-Net on ROS topics — /sonar/energyscape in, /s2l/scan out.

The predicted scan keeps the energyscape's stamp and frame (sonar_link), lies on the shared
181-direction grid, holds +inf where the network is sure of no return, NaN where it can place
neither a return nor its absence (REP-117; s2l_slam.net.convert), and the confidences as
intensities. An energyscape whose axes or energy scale differ from what the model was
trained on is reported once, clearly, and such messages are dropped. The model loads once, at
start; a missing or incompatible weights file stops the node with an error naming the file.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from sensor_msgs.msg import LaserScan

from s2l_interfaces.msg import Energyscape
from s2l_slam import conventions
from s2l_slam.net.predict import DEFAULT_THREADS, Predictor
from s2l_slam.net.weights import SHIPPED_WEIGHTS, convert_config_of, load_weights
from s2l_slam.nodes.base import SENSOR_QOS, LatencyMeter, S2LNode, run_node
from s2l_slam.conventions import EnergyscapeAxes
from s2l_slam.nodes.messages import energyscape_arrays, make_scan


@dataclass
class PredictorConfig:
    model: str = ""
    """S2L-Net weights (safetensors); empty: the model shipped with the package."""
    confidence_threshold: float = 0.95
    """Minimum confidence for a return (and, for a model with a no-return class, for +inf;
    below both the beam is NaN); negative: the threshold stored with the model (fitted
    to get the most beams right). The SLAM is hurt by wrong returns far more than by missing
    ones: the network's errors repeat from scan to scan, so the scan matcher accepts them and
    the graph drifts (docs/EXPERIMENT.md). Of the returns the shipped model makes on held-out
    generated worlds, 0.99 are within 10 cm at 0.95 (a fifth of the beams kept), 0.94 at 0.5
    (three fifths) and 0.83 at the fitted 0.07; where too few are left, the SLAM skips the scan
    and carries on with odometry."""
    diagnostics_every: int = 50
    """Publish /diagnostics every this many energyscapes (WARN where some were dropped since
    the last report, ERROR where all were)."""
    threads: int = DEFAULT_THREADS
    """torch CPU threads (see s2l_slam.net.predict.DEFAULT_THREADS)."""
    precision: str = "auto"
    """Inference precision: auto (bfloat16 where the CPU has it natively), float32 or bfloat16
    (see s2l_slam.net.predict.inference_dtype)."""


def expected_axes(training: dict) -> EnergyscapeAxes | None:
    """The energyscape layout and scale the model was trained on, from its training record
    (the dataset's manifest; what the record lacks comes from the conventions); None where the
    record names none (weights saved without one), as for eval-net and training."""
    recorded = training.get("energyscape")
    return EnergyscapeAxes.from_record(recorded) if recorded else None


def _kind(why: str) -> str:
    """What a drop's reason is about, its figures left out: a field whose wrong value changes
    from message to message (a driver's automatic gain) is one kind of mismatch."""
    return re.sub(r"[-+]?\d[\d.]*(e[-+]?\d+)?", "#", why)


class PredictorNode(S2LNode):
    def __init__(self, **kwargs) -> None:
        super().__init__("s2l_predictor", **kwargs)
        self.config: PredictorConfig = self.declare_config(PredictorConfig)
        if self.config.diagnostics_every < 1 or self.config.threads < 1:
            raise ValueError("s2l_predictor: diagnostics_every and threads must be at least 1")
        path = Path(self.config.model) if self.config.model else SHIPPED_WEIGHTS
        torch.set_num_threads(self.config.threads)
        model, training = load_weights(path)  # FileNotFoundError / ValueError name the file
        convert = convert_config_of(training)
        if math.isnan(self.config.confidence_threshold) or self.config.confidence_threshold > 1:
            raise ValueError(f"s2l_predictor: confidence_threshold must be at most 1 (a probability), "
                             f"got {self.config.confidence_threshold}")
        if self.config.confidence_threshold >= 0:
            convert = dataclasses.replace(convert, threshold=self.config.confidence_threshold)
        self.predictor = Predictor(model, convert, self.config.precision)
        self.axes = expected_axes(training)
        if self.axes is None:
            self.get_logger().warning(f"{path} records no energyscape layout and scale: energyscapes are taken "
                                      "unchecked")
        # torch sets its kernels up on the first call, several times slower than the next: on a
        # blank energyscape now, not on the first one that comes (whose successors it would drop)
        blank = self.axes or EnergyscapeAxes()
        self.predictor(np.full((blank.azimuth_count, blank.range_count), blank.scale_floor, np.float32))
        self.get_logger().info(f"S2L-Net from {path} (confidence threshold {convert.threshold:g}, "
                               f"{self.predictor.precision})")
        self.latency = LatencyMeter()
        self.received = self.dropped = 0
        self._last_report = (0, 0)  # (received, dropped) at the last /diagnostics
        self._last_drop = ""
        self._reported: set[str] = set()
        self.scan_pub = self.create_publisher(LaserScan, conventions.TOPIC_PREDICTED_SCAN, SENSOR_QOS)
        self.create_subscription(Energyscape, conventions.TOPIC_ENERGYSCAPE, self.on_energyscape, SENSOR_QOS)

    def _drop(self, why: str) -> None:
        self.dropped += 1
        self._last_drop = why
        if _kind(why) not in self._reported:  # one clear error per kind of mismatch, not one per message
            self._reported.add(_kind(why))
            self.get_logger().error(f"dropping energyscapes: {why} (such messages are dropped from now on; "
                                    "/diagnostics counts them)")

    def on_energyscape(self, msg: Energyscape) -> None:
        self.received += 1
        try:
            self._predict(msg)
        finally:
            if self.received % self.config.diagnostics_every == 0:
                self._diagnose()

    def _predict(self, msg: Energyscape) -> None:
        try:
            image, axes = energyscape_arrays(msg)
        except ValueError as err:
            self._drop(str(err))
            return
        mismatch = self.axes.mismatch(axes) if self.axes else None
        if mismatch:
            self._drop(f"{mismatch} (the model was trained on other energyscapes)")
            return
        with self.latency:
            ranges, confidences = self.predictor(image)
        self.scan_pub.publish(
            make_scan(
                ranges,
                msg.header.stamp,
                msg.header.frame_id or conventions.FRAME_SONAR,
                range_min=0.0,
                range_max=conventions.RANGE_CLASS_MAX,
                intensities=confidences,
                angle_min=axes.azimuth_min,
                angle_increment=(axes.azimuth_max - axes.azimuth_min) / (axes.azimuth_count - 1),
            )
        )

    def _diagnose(self) -> None:
        received, dropped = self.received - self._last_report[0], self.dropped - self._last_report[1]
        self._last_report = (self.received, self.dropped)
        level = 0 if not dropped else 1 if dropped < received else 2
        message = "ok" if not dropped else f"dropped {dropped} of the last {received} energyscapes: {self._last_drop}"
        self.publish_diagnostics({**self.latency.summary(), "dropped": self.dropped}, level=level, message=message)


def main(args=None) -> None:
    run_node(PredictorNode, args)
