"""The LiDAR, its smoke model and the smoke detector."""

import math
import re
from pathlib import Path

import numpy as np
import pytest

from s2l_slam import conventions
from s2l_slam.sim.geometry import compose, polygon_segments, ray_cast
from s2l_slam.sim.lidar import Lidar, LidarConfig, SmokeConfig
from s2l_slam.sim.scenario import Scenario, SimConfig, SmokeDetector, smoke_return_fractions
from s2l_slam.sim.world import SmokeRegion, World, default_world_path, load_world

OFFICE = load_world(default_world_path())
DOCS = Path(__file__).resolve().parents[1] / "docs" / "SIMULATOR.md"


def lidar(world, seed=0, **changes) -> Lidar:
    return Lidar(world, LidarConfig(**changes), SmokeConfig(), np.random.default_rng(seed))


def box_world(smoke: list[SmokeRegion]) -> World:
    """An 11 m x 12 m box; from (1, 6) facing +x the far wall is 9 m ahead."""
    outline = np.array([[-1.0, 0.0], [10.0, 0.0], [10.0, 12.0], [-1.0, 12.0]])
    return World("box", polygon_segments(outline), (1.0, 6.0, 0.0), np.array([[2.0, 6.0], [1.0, 6.0]]), 1, smoke)


def slab(sigma: float) -> SmokeRegion:
    return SmokeRegion(np.array([[4.0, 0.0], [8.0, 0.0], [8.0, 12.0], [4.0, 12.0]]), sigma)


def test_clear_scan_matches_ray_casting_within_noise():
    config = LidarConfig()
    pose = (4.0, 7.5, 0.3)
    scan = lidar(OFFICE.with_smoke_sigma(0.0)).scan(pose)
    x, y, heading = compose(pose, config.mount)
    truth, _ = ray_cast(OFFICE.segments, (x, y), heading + conventions.azimuths(), config.max_range)
    assert scan.ranges.shape == (conventions.AZIMUTH_COUNT,)
    seen = np.isfinite(truth)
    np.testing.assert_array_equal(np.isfinite(scan.ranges), seen)
    errors = scan.ranges[seen] - truth[seen]
    assert np.abs(errors).max() < 5 * config.range_noise
    assert np.std(errors) == pytest.approx(config.range_noise, rel=0.3)
    assert np.all(scan.intensities[seen] >= 1.0) and not scan.false_return.any()
    # Intensity is the Lambertian return over the threshold: falls as 1 / r^2.
    expected = config.surface_reflectance / config.detection_reflectance * (config.max_range / truth[seen]) ** 2
    np.testing.assert_allclose(scan.intensities[seen], expected, rtol=1e-9)


def test_nothing_in_range_is_inf_with_zero_intensity():
    scan = lidar(OFFICE, max_range=3.0).scan((10.0, 7.5, 0.0))  # corridor ends are 10 m away
    azimuths = np.abs(conventions.azimuths())
    ahead = azimuths < math.radians(20)
    assert np.all(np.isposinf(scan.ranges[ahead])) and np.all(scan.intensities[ahead] == 0.0)
    assert np.all(np.isfinite(scan.ranges[azimuths > math.radians(80)]))  # corridor walls 1 m aside


def test_lidar_is_deterministic_by_seed():
    pose = (10.0, 3.5, 0.0)  # inside the smoke room: noise and smoke fluctuations
    a, b, c = (lidar(OFFICE, seed).scan(pose) for seed in (3, 3, 4))
    np.testing.assert_array_equal(a.ranges, b.ranges)
    np.testing.assert_array_equal(a.intensities, b.intensities)
    assert not np.array_equal(a.ranges, c.ranges)


def test_dense_smoke_makes_a_pseudo_wall_at_its_near_edge():
    scan = lidar(box_world([slab(2.0)])).scan((0.9, 6.0, 0.0))  # LiDAR at x = 1, smoke from x = 4
    ahead = np.abs(conventions.azimuths()) < math.radians(25)  # the far wall is within range
    assert np.mean(scan.false_return[ahead]) > 0.75
    assert np.all(scan.false_return[ahead] | scan.missing_return[ahead])  # the wall behind is hidden
    edge = 3.0 / np.cos(conventions.azimuths()[ahead & scan.false_return])
    assert np.all(np.abs(scan.ranges[ahead & scan.false_return] - edge) < 0.45)  # within a pulse length


def test_thin_smoke_only_adds_clutter():
    for pose in ((0.9, 6.0, 0.0), (5.9, 6.0, 0.0)):  # looking into the slab, and inside it
        scans = [lidar(box_world([slab(0.05)]), seed).scan(pose) for seed in range(20)]
        in_range = np.concatenate([np.isfinite(s.surface_ranges) for s in scans])
        true = np.concatenate([s.true_return for s in scans])[in_range].mean()
        false = np.concatenate([s.false_return for s in scans])[in_range].mean()
        assert true > 0.85 and false < 0.15


def test_inside_dense_smoke_false_returns_surround_the_robot():
    world = OFFICE.with_smoke_sigma(2.0)
    for pose in ((9.0, 3.5, 0.0), (11.0, 2.5, 2.0)):
        scan = lidar(world).scan(pose)
        assert np.mean(scan.false_return) > 0.7
        false = scan.ranges[scan.false_return]
        assert np.all(false < 1.5) and np.median(false) < 1.0  # a ring close to the sensor
        assert np.mean(scan.true_return) < 0.05


def documented_fractions() -> dict[float, dict[str, float]]:
    """The table in docs/SIMULATOR.md: | sigma | visibility | true | false | missing |."""
    text = DOCS.read_text().split("<!-- smoke-fractions -->")[1]
    rows = re.findall(r"^\|\s*([\d.]+)\s*\|\s*[\d.]+\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|\s*([\d.]+)\s*\|", text, re.M)
    return {float(s): {"true": float(t), "false": float(f), "missing": float(m)} for s, t, f, m in rows}


def test_documented_smoke_fractions_hold():
    table = documented_fractions()
    assert sorted(table) == [0.05, 0.3, 1.0, 3.0]
    for sigma, documented in table.items():
        for seed, tolerance in ((0, 0.01), (1, 0.04)):  # the documented run and another seed
            measured = smoke_return_fractions(sigma, seed=seed)
            for kind in ("true", "false", "missing"):
                assert measured[kind] == pytest.approx(documented[kind], abs=tolerance), (sigma, seed, kind)


def test_thin_smoke_mostly_true_dense_smoke_blinds():
    thin, dense = smoke_return_fractions(0.05, seed=2), smoke_return_fractions(1.0, seed=2)
    assert thin["true"] > 0.85 and 0.0 < thin["false"] < 0.15
    assert dense["true"] < 0.05 and dense["false"] + dense["missing"] > 0.95
    assert smoke_return_fractions(3.0, seed=2)["true"] < 0.05


def test_smoke_detector_reports_the_density_after_its_delay():
    detector = SmokeDetector(threshold=0.05, delay=2.0)
    times = np.arange(0, 10, 0.02)
    density = np.where((times >= 3.0) & (times < 6.0), 2.0, 0.0)
    flags = np.array([detector.update(t, d) for t, d in zip(times, density)])
    on = times[flags]
    assert on.min() == pytest.approx(5.0, abs=0.03) and on.max() == pytest.approx(8.0, abs=0.03)


def test_smoke_detector_ignores_smoke_seen_from_outside():
    frames = [f for f in Scenario(seed=0).scans() if f.time < 60.0]
    looking_only = [f for f in frames if f.smoke_density == 0.0 and f.scan.false_return.any() and not f.smoke_detected]
    assert looking_only  # the LiDAR sees smoke from the corridor; the detector stays quiet


def test_scenario_step_api():
    scenario = Scenario(SimConfig(), seed=0)
    frames = [scenario.step() for _ in range(12)]
    assert [f.scan is not None for f in frames] == [(i + 1) % 5 == 0 for i in range(12)]
    assert frames[-1].time == pytest.approx(12 / 50)
    np.testing.assert_allclose(frames[0].odom_pose[:2], [frames[0].odom_velocity[0] / 50, 0.0], atol=1e-3)
    assert frames[0].true_pose[0] > OFFICE.start[0] and frames[0].lap == 0
