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
    """Publish /diagnostics every this many predictions."""
    threads: int = DEFAULT_THREADS
    """torch CPU threads (see s2l_slam.net.predict.DEFAULT_THREADS)."""
    precision: str = "auto"
    """Inference precision: auto (bfloat16 where the CPU has it natively), float32 or bfloat16
    (see s2l_slam.net.predict.inference_dtype)."""


def expected_axes(training: dict) -> EnergyscapeAxes:
    """The energyscape layout and scale the model was trained on, from its training record
    (the dataset's manifest); what the record lacks comes from the conventions."""
    return EnergyscapeAxes.from_record(training.get("energyscape", {}))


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
        if self.config.confidence_threshold > 1:
            raise ValueError(f"s2l_predictor: confidence_threshold must be at most 1 (a probability), "
                             f"got {self.config.confidence_threshold}")
        if self.config.confidence_threshold >= 0:
            convert = dataclasses.replace(convert, threshold=self.config.confidence_threshold)
        self.predictor = Predictor(model, convert, self.config.precision)
        self.axes = expected_axes(training)
        # torch sets its kernels up on the first call, several times slower than the next: on a
        # blank energyscape now, not on the first one that comes (whose successors it would drop)
        self.predictor(np.full((self.axes.azimuth_count, self.axes.range_count), self.axes.scale_floor, np.float32))
        self.get_logger().info(f"S2L-Net from {path} (confidence threshold {convert.threshold:g}, "
                               f"{self.predictor.precision})")
        self.latency = LatencyMeter()
        self.dropped = 0
        self._reported: set[str] = set()
        self.scan_pub = self.create_publisher(LaserScan, conventions.TOPIC_PREDICTED_SCAN, SENSOR_QOS)
        self.create_subscription(Energyscape, conventions.TOPIC_ENERGYSCAPE, self.on_energyscape, SENSOR_QOS)

    def _drop(self, why: str) -> None:
        self.dropped += 1
        if why not in self._reported:  # one clear error per kind of mismatch, not one per message
            self._reported.add(why)
            self.get_logger().error(f"dropping energyscapes: {why}")

    def on_energyscape(self, msg: Energyscape) -> None:
        try:
            image, axes = energyscape_arrays(msg)
        except ValueError as err:
            self._drop(str(err))
            return
        mismatch = self.axes.mismatch(axes)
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
        if self.latency.count % self.config.diagnostics_every == 0:
            self.publish_diagnostics({**self.latency.summary(), "dropped": self.dropped})


def main(args=None) -> None:
    run_node(PredictorNode, args)
