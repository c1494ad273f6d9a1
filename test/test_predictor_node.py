"""s2l_predictor in the harness: energyscapes in, scans with the same stamp out; mismatched or
malformed energyscapes are reported once and dropped; a bad weights file is a clear error."""

import numpy as np
import pytest
import torch
from graph_nodes import TickerNode, make_energyscape
from rclpy.time import Time
from sensor_msgs.msg import LaserScan

from s2l_interfaces.msg import Energyscape
from s2l_slam import conventions
from s2l_slam.harness import Harness
from s2l_slam.net.model import build_model, improved_config
from s2l_slam.net.weights import save_weights
from s2l_slam.nodes.base import SENSOR_QOS, S2LNode
from s2l_slam.nodes.predictor_node import PredictorNode

AXES = {"energy_scale": "dB", "scale_reference": 1.0, "scale_floor": -60.0}


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "tiny.safetensors"
    save_weights(path, build_model(improved_config(channels=(4, 6), input_offset_db=-30, input_scale_db=10)),
                 {"energyscape": AXES})
    return path


class OddEnergyscapes(S2LNode):
    """Sends a good energyscape, one of the wrong scale, one of the wrong shape, a good one."""

    def __init__(self, **kwargs):
        super().__init__("odd_energyscapes", **kwargs)
        self.pub = self.create_publisher(Energyscape, conventions.TOPIC_ENERGYSCAPE, SENSOR_QOS)
        self.k = 0
        self.rng = np.random.default_rng(0)

    def step(self):
        if self.k == 4:
            return False
        msg = make_energyscape(self.rng, Time(seconds=self.k + 1).to_msg())
        if self.k == 1:
            msg.energy_scale = Energyscape.SCALE_LINEAR
        if self.k == 2:
            msg.image = msg.image[:-500]
        self.pub.publish(msg)
        self.k += 1
        return True


def test_predicts_one_scan_per_energyscape_with_its_stamp(weights):
    with Harness() as h:
        h.add(TickerNode, seed=1, ticks=5)
        h.add(PredictorNode, model=str(weights))
        scans = h.collect(conventions.TOPIC_PREDICTED_SCAN, LaserScan)
        energyscapes = h.collect(conventions.TOPIC_ENERGYSCAPE, Energyscape)
        h.run()
    assert [s.header.stamp for s in scans] == [e.header.stamp for e in energyscapes]
    scan = scans[0]
    assert scan.header.frame_id == conventions.FRAME_SONAR and len(scan.ranges) == conventions.AZIMUTH_COUNT
    assert np.isclose(scan.angle_min, conventions.AZIMUTH_MIN) and np.isclose(scan.angle_increment, np.pi / 180)
    ranges = np.asarray(scan.ranges)
    # a return within 5 m, no return (+inf) or no valid reading (NaN: the model is sure of neither)
    assert np.all(np.isposinf(ranges) | np.isnan(ranges) | ((ranges > 0) & (ranges < 5.0)))
    assert len(scan.intensities) == len(ranges)


def test_mismatched_energyscapes_are_dropped_and_the_node_keeps_running(weights, capfd):
    with Harness() as h:
        h.add(OddEnergyscapes)
        predictor = h.add(PredictorNode, model=str(weights))
        scans = h.collect(conventions.TOPIC_PREDICTED_SCAN, LaserScan)
        h.run()
    assert [s.header.stamp.sec for s in scans] == [1, 4] and predictor.dropped == 2
    err = capfd.readouterr().err
    assert "energy_scale is 'linear', expected 'dB'" in err and "holds 90000 values" in err


def test_missing_or_bad_weights_name_the_file(tmp_path):
    bad = tmp_path / "model.safetensors"
    bad.write_bytes(b"not a model")
    with Harness() as h:
        with pytest.raises(FileNotFoundError, match="nowhere.safetensors"):
            h.add(PredictorNode, model=str(tmp_path / "nowhere.safetensors"))
        with pytest.raises(ValueError, match="model.safetensors"):
            h.add(PredictorNode, model=str(bad))


def test_a_confidence_threshold_above_one_is_refused():
    """Above 1 no beam could ever be sure: every one would come out NaN."""
    with Harness() as h, pytest.raises(ValueError, match="confidence_threshold must be at most 1"):
        h.add(PredictorNode, confidence_threshold=2.0)


class DriftingFloor(S2LNode):
    """A driver that sets scale_floor per scan (automatic gain): every one a little off, then
    one image blanked far under its own floor, then two good ones."""

    def __init__(self, **kwargs):
        super().__init__("drifting_floor", **kwargs)
        self.pub = self.create_publisher(Energyscape, conventions.TOPIC_ENERGYSCAPE, SENSOR_QOS)
        self.k = 0
        self.rng = np.random.default_rng(0)

    def step(self):
        if self.k == 8:
            return False
        msg = make_energyscape(self.rng, Time(seconds=self.k + 1).to_msg())
        if self.k < 5:
            msg.scale_floor = -61.0 - 0.37 * self.k
        if self.k == 5:
            msg.image = np.full(len(msg.image), -200.0, np.float32)
        self.pub.publish(msg)
        self.k += 1
        return True


def test_a_mismatch_whose_value_drifts_is_one_error_and_diagnostics_say_so(weights, capfd):
    from diagnostic_msgs.msg import DiagnosticArray

    with Harness() as h:
        h.add(DriftingFloor)
        predictor = h.add(PredictorNode, model=str(weights), diagnostics_every=4)
        scans = h.collect(conventions.TOPIC_PREDICTED_SCAN, LaserScan)
        diagnostics = h.collect(conventions.TOPIC_DIAGNOSTICS, DiagnosticArray)
        h.run()
    assert [s.header.stamp.sec for s in scans] == [7, 8] and predictor.dropped == 6
    err = capfd.readouterr().err
    assert err.count("dropping energyscapes: scale_floor is") == 1
    assert err.count("values under its scale_floor (-200 < -60)") == 1
    levels = [s.level for d in diagnostics for s in d.status if s.name.endswith("s2l_predictor")]
    assert levels == [b"\x02", b"\x01"]  # all 4 dropped, then 2 of 4


def test_weights_without_an_energyscape_record_take_energyscapes_unchecked(tmp_path, capfd):
    path = tmp_path / "bare.safetensors"
    save_weights(path, build_model(improved_config(channels=(4, 6), input_offset_db=-30, input_scale_db=10)))
    with Harness() as h:
        h.add(TickerNode, seed=1, ticks=2)
        h.add(PredictorNode, model=str(path))
        scans = h.collect(conventions.TOPIC_PREDICTED_SCAN, LaserScan)
        h.run()
    assert len(scans) == 2 and "records no energyscape layout and scale" in capfd.readouterr().err


def test_a_training_record_of_another_version_is_an_error_naming_the_file(tmp_path):
    from s2l_slam.net.weights import load_weights

    model = build_model(improved_config(channels=(4, 6)))
    for name, record in (("newer", {"convert_config": {"offset_head": True}}), ("typed", {"energyscape": {"azimuth_count": "181"}})):
        save_weights(tmp_path / f"{name}.safetensors", model, record)
        with pytest.raises(ValueError, match=f"{name}.safetensors: its training record cannot be read here"):
            load_weights(tmp_path / f"{name}.safetensors")


def test_a_nan_confidence_threshold_is_refused():
    with Harness() as h, pytest.raises(ValueError, match="confidence_threshold must be at most 1"):
        h.add(PredictorNode, confidence_threshold=float("nan"))
