"""Robot kinematics and wheel odometry: drift, noise statistics, determinism."""

import math

import numpy as np
import pytest

from s2l_slam.sim.geometry import compose
from s2l_slam.sim.robot import Odometry, Robot, RobotConfig, integrate
from s2l_slam.sim.world import default_world_path, load_world

OFFICE = load_world(default_world_path())


def drive(world, config: RobotConfig, seed: int) -> Robot:
    robot = Robot(world, config, np.random.default_rng(seed))
    while not robot.done:
        robot.step(1.0 / config.control_rate_hz)
    return robot


def odometry_error(world, robot: Robot) -> float:
    in_world = compose(world.start, robot.odometry.pose)  # odom starts at the start pose
    return float(np.hypot(*(in_world[:2] - robot.pose[:2])))


@pytest.mark.parametrize("seed", range(5))
def test_default_odometry_drifts_at_least_a_metre_over_the_default_run(seed):
    robot = drive(OFFICE, RobotConfig(), seed)
    assert odometry_error(OFFICE, robot) >= 1.0


def test_noise_free_odometry_is_exact_and_truth_does_not_depend_on_the_seed():
    exact = RobotConfig(distance_scale_error=0.0, heading_bias=0.0, distance_noise=0.0, heading_noise=0.0, turn_noise=0.0)
    robot = drive(OFFICE, exact, 0)
    assert odometry_error(OFFICE, robot) < 1e-9
    np.testing.assert_array_equal(robot.pose, drive(OFFICE, RobotConfig(), 3).pose)


def test_systematic_errors_alone_drift():
    systematic = RobotConfig(distance_noise=0.0, heading_noise=0.0, turn_noise=0.0)
    assert odometry_error(OFFICE, drive(OFFICE, systematic, 0)) >= 1.0


def test_increment_statistics_match_the_configured_noise():
    config = RobotConfig()
    odometry = Odometry(config, np.random.default_rng(1))
    ds, dtheta, n = 0.014, 0.02, 40000
    measured = np.array([odometry.measure(ds, dtheta) for _ in range(n)])
    tolerance = 4.0 / math.sqrt(n)  # a few standard errors, relative
    assert measured[:, 0].mean() == pytest.approx(ds * (1 + config.distance_scale_error), rel=tolerance)
    assert measured[:, 0].std() == pytest.approx(config.distance_noise * math.sqrt(ds), rel=3 * tolerance)
    assert measured[:, 1].mean() == pytest.approx(dtheta + config.heading_bias * ds, rel=tolerance)
    turn_std = math.sqrt(config.heading_noise**2 * ds + config.turn_noise**2 * dtheta)
    assert measured[:, 1].std() == pytest.approx(turn_std, rel=3 * tolerance)


def test_random_walk_grows_with_the_square_root_of_distance():
    # Straight 10 m drives: the spread of the measured distance is distance_noise * sqrt(10 m).
    config = RobotConfig(distance_scale_error=0.0, heading_bias=0.0)
    ends = []
    for seed in range(300):
        odometry = Odometry(config, np.random.default_rng(seed))
        for _ in range(1000):
            odometry.update(0.01, 0.0)
        ends.append(odometry.pose[0])
    assert np.mean(ends) == pytest.approx(10.0, abs=0.01)
    assert np.std(ends) == pytest.approx(config.distance_noise * math.sqrt(10.0), rel=0.15)


def test_the_odometry_covariance_is_the_spread_of_its_random_errors():
    # 400 drives of 10 m along an arc that turns 2 rad: the first-order covariance of the end
    # pose against the spread of the end poses
    config = RobotConfig(distance_scale_error=0.0, heading_bias=0.0)
    ends, covariances = [], []
    for seed in range(400):
        odometry = Odometry(config, np.random.default_rng(seed))
        for _ in range(250):
            odometry.update(0.04, 0.008)
        ends.append(odometry.pose)
        covariances.append(odometry.covariance)
    spread, model = np.cov(np.array(ends).T), np.mean(covariances, axis=0)
    np.testing.assert_allclose(np.diag(model), np.diag(spread), rtol=0.2)
    np.testing.assert_allclose(model[0, 1] / np.sqrt(model[0, 0] * model[1, 1]),
                               spread[0, 1] / np.sqrt(spread[0, 0] * spread[1, 1]), atol=0.1)


def test_odometry_is_deterministic_by_seed():
    a, b, c = (drive(OFFICE, RobotConfig(), s).odometry.pose for s in (4, 4, 5))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_robot_follows_the_route_at_the_configured_speed():
    config = RobotConfig(speed=0.5)
    robot = Robot(OFFICE, config, np.random.default_rng(0))
    reached = set()
    speeds = []
    while not robot.done:
        robot.step(0.02)
        speeds.append(robot.velocity[0])
        reached.update(np.flatnonzero(np.hypot(*(OFFICE.waypoints - robot.pose[:2]).T) < config.waypoint_radius + 0.05))
    assert reached == set(range(len(OFFICE.waypoints)))
    assert max(speeds) == pytest.approx(0.5)
    assert np.median(speeds) > 0.45  # mostly cruising; slower only while turning


def test_integrate_follows_an_arc():
    pose = np.zeros(3)
    for _ in range(1000):  # a quarter circle of radius 2 m
        pose = integrate(pose, math.pi / 1000, math.pi / 2 / 1000)
    np.testing.assert_allclose(pose, [2.0, 2.0, math.pi / 2], atol=1e-5)
