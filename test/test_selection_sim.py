"""The selector on simulated runs: real LiDAR scans from the simulator with and without smoke,
and as the predicted scan the ideal ranges ray-cast from the sonar (a stand-in for S2L-Net)."""

import dataclasses

import numpy as np
import pytest

from s2l_slam.selection.selector import SelectorConfig
from s2l_slam.selection.simulate import StandInPredictor, run_selection
from s2l_slam.sim.generator import generate_world
from s2l_slam.sim.scenario import Scenario, SimConfig
from s2l_slam.sim.world import default_world_path, load_world

OFFICE = load_world(default_world_path())
SONAR = StandInPredictor(mount=(0.1, -0.08, 0.0))
# a poor network: a third of its returns missing, 10 cm range noise
POOR_SONAR = StandInPredictor(mount=(0.1, -0.08, 0.0), dropout=0.3, range_noise=0.1, seed=1)


def office(smoke: bool, laps: int = 1) -> Scenario:
    world = dataclasses.replace(OFFICE, laps=laps, smoke=OFFICE.smoke if smoke else [])
    return Scenario(SimConfig(), world=world, seed=0)


@pytest.fixture(scope="module")
def smoke_runs():
    return {det: run_selection(office(True), SelectorConfig(use_smoke_detector=det), SONAR) for det in (True, False)}


@pytest.mark.parametrize("predictor", [SONAR, POOR_SONAR, None], ids=["sonar", "poor sonar", "no sonar"])
def test_no_switch_in_clean_air(predictor):
    run = run_selection(office(False), SelectorConfig(), predictor)
    assert run.final.switches == 0 and set(run.sources) == {"lidar"}
    assert min(d.state.quality.quality for d in run.decisions if d.state.quality) == 1.0


def test_no_switch_in_clean_air_in_generated_worlds():
    for seed in (1, 4):
        run = run_selection(Scenario(SimConfig(), world=generate_world(seed, smoke=False), seed=seed), SelectorConfig(), POOR_SONAR)
        assert run.final.switches == 0, f"generated world {seed}"


def test_no_lidar_from_inside_smoke_in_a_generated_world():
    world = generate_world(1, smoke=True)  # a room at sigma 0.76 /m on the route
    run = run_selection(Scenario(SimConfig(), world=world, seed=1), SelectorConfig(use_smoke_detector=False), POOR_SONAR)
    assert np.count_nonzero(run.inside_smoke) > 100
    assert {s for s, i in zip(run.sources, run.inside_smoke) if i} == {"predicted"}
    assert run.final.switches % 2 == 0 and run.sources[-1] == "lidar"


def test_switches_to_the_prediction_before_entering_smoke(smoke_runs):
    run = smoke_runs[True]
    entered = run.times[np.argmax(run.inside_smoke)]
    left = run.times[len(run.inside_smoke) - np.argmax(run.inside_smoke[::-1])]
    # into the prediction as the robot nears the smoke room's door, back after leaving the room
    into, back = run.switch_times()
    assert entered - 2.0 < into < entered and left < back < left + 5.0
    # no LiDAR scan from inside the smoke reaches /scan, nor any with half of its beams wrong;
    # scans glancing into the smoke from outside keep most of their beams and do go out
    inside = [s for s, i in zip(run.sources, run.inside_smoke) if i]
    assert set(inside) == {"predicted"}
    assert run.final.degraded_lidar_scans_published == 0  # by construction in switch mode; the truth:
    assert run.degraded_published(0.5) == 0 and np.count_nonzero(run.lidar_corrupted >= 0.5) > 150
    assert run.degraded_published(0.25) < 0.2 * np.count_nonzero(run.lidar_corrupted >= 0.25)


def test_the_quality_measures_do_the_job_without_the_detector(smoke_runs):
    with_detector, without = smoke_runs[True], smoke_runs[False]
    # into the prediction and back on the LiDAR by the LiDAR's own quality: the detector trips
    # late and clears late (2 s after the robot has left the smoke), and does not hold it back
    assert with_detector.switch_times() == without.switch_times()
    assert without.degraded_published(0.25) == with_detector.degraded_published(0.25)


def test_lidar_mode_lets_the_smoke_through():
    run = run_selection(office(True), SelectorConfig(mode="lidar", drop_weak_echoes=False), SONAR)
    assert set(run.sources) == {"lidar"} and run.final.switches == 0
    assert run.final.degraded_lidar_scans_published > 100
    assert run.degraded_published(0.5) > 100


@pytest.mark.parametrize("mode, source", [("fusion", "fused"), ("odom", "none")])
def test_fusion_and_odometry_modes_in_smoke(smoke_runs, mode, source):
    run = run_selection(office(True), SelectorConfig(mode=mode), SONAR)
    inside = {s for s, i in zip(run.sources, run.inside_smoke) if i}
    assert inside == {source}
    assert run.switch_times() == smoke_runs[True].switch_times()
    assert run.degraded_published(0.25) <= smoke_runs[True].degraded_published(0.25)
    if mode == "fusion":  # beam by beam, the smoke echoes of the glancing scans are gone too
        assert run.degraded_published(0.1) == 0


def test_lidar_stops_mid_run_the_prediction_takes_over_within_the_timeout():
    run = run_selection(office(False), SelectorConfig(), SONAR, lidar_until=5.0, max_scans=100)
    (switch,) = run.switch_times()
    assert 5.0 < switch <= 5.0 + 0.5 + 1e-9
    after = [s for s, t in zip(run.sources, run.times) if t >= switch]
    assert set(after) == {"predicted"}
    assert all(s == "none" for s, t in zip(run.sources, run.times) if 5.0 < t < switch)


def test_predictor_stops_in_smoke():
    run = run_selection(office(True), SelectorConfig(), SONAR, predictor_until=12.0, max_scans=300)
    later = [d.state for d in run.decisions if d.state.stamp_ns > 13e9 and d.state.stamp_ns < 20e9]
    assert {s.source for s in later} == {"none"} and all(not s.predicted_alive for s in later)
    assert later[-1].reason.startswith("lidar degraded, predictor silent")
    assert run.degraded_published(0.5) == 0
