"""The in-process harness: lock-step delivery, determinism, message round trips."""

import numpy as np
import pytest
from graph_nodes import EchoNode, TickerNode
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String

from s2l_interfaces.msg import Energyscape, SelectorState
from s2l_slam import conventions
from s2l_slam.harness import Harness


def run_graph(seed: int, ticks: int = 10):
    with Harness() as h:
        h.add(TickerNode, seed=seed, ticks=ticks)
        h.add(EchoNode)
        echoes = h.collect("echo", String)
        raw_scans = h.collect(conventions.TOPIC_LIDAR_SCAN, LaserScan, raw=True)
        per_step = []
        h.start()
        while h.step():
            per_step.append(len(echoes))
        return [e.data for e in echoes], raw_scans, per_step


def test_lockstep_processes_each_step_downstream_before_the_next():
    echoes, scans, per_step = run_graph(seed=1, ticks=10)
    assert per_step == list(range(1, 11))  # each step's scan was echoed within the step
    # the echo node saw the sim time of its own step: /clock is delivered first
    assert [int(e.split()[0]) for e in echoes] == [int(i * 1e8) for i in range(1, 11)]


def test_same_seed_gives_identical_messages():
    a, scans_a, _ = run_graph(seed=5)
    b, scans_b, _ = run_graph(seed=5)
    c, scans_c, _ = run_graph(seed=6)
    assert a == b and scans_a == scans_b
    assert scans_a != scans_c


def test_energyscape_round_trips_with_axes_and_scale():
    with Harness() as h:
        h.add(TickerNode, seed=3, ticks=1)
        got = h.collect(conventions.TOPIC_ENERGYSCAPE, Energyscape)
        h.run()
    (es,) = got
    assert (es.azimuth_count, es.range_count) == (181, 500)
    assert np.isclose(es.azimuth_min, -np.pi / 2) and np.isclose(es.azimuth_max, np.pi / 2)
    assert (es.range_min, es.range_max) == (0.0, 5.0)
    assert es.energy_scale == Energyscape.SCALE_DB and es.scale_floor == -60.0
    image = np.asarray(es.image, dtype=np.float32).reshape(es.azimuth_count, es.range_count)
    expected = np.random.default_rng(3)
    expected.uniform(0.1, 10.0, 181)  # the ticker draws the scan first
    assert np.array_equal(image.ravel(), expected.uniform(-60, 0, 181 * 500).astype(np.float32))
    assert es.header.frame_id == conventions.FRAME_SONAR


def test_selector_state_message_exists():
    state = SelectorState(source=SelectorState.SOURCE_PREDICTED, switches=2, reason="smoke")
    assert state.source == "predicted" and state.switches == 2


def test_parameter_overrides_reach_the_typed_config():
    with Harness() as h:
        ticker = h.add(TickerNode, seed=9, ticks=3, period_s=0.5)
        assert ticker.config.seed == 9 and ticker.config.period_s == 0.5
        assert h.run() == 3
        with pytest.raises(ValueError, match="TickerNode has no parameter.s. sed"):  # a typo is not run on the default
            h.add(TickerNode, sed=9)


def test_a_second_run_in_the_same_ros_domain_is_refused_not_listened_to(monkeypatch):
    """Two runs on one machine with the same ROS_DOMAIN_ID would feed each other's nodes."""
    import pytest

    from s2l_slam import harness

    monkeypatch.setattr(harness, "GRAPH_CHECK_PERIOD_S", 0.0)  # look at every step
    with Harness() as first:
        first.add(TickerNode, seed=1, ticks=500)
        first.start()
        with Harness(domain_id=first.domain_id) as second:
            second.add(TickerNode, seed=2, ticks=500)
            second.add(EchoNode)
            with pytest.raises(harness.SharedDomainError, match=r"has \d+ publisher\(s\) outside this run in ROS domain"):
                second.run()
