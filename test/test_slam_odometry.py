"""Online calibration of the odometry's systematic errors (s2l_slam/slam/odometry.py)."""

import numpy as np
from test_slam import CORRIDOR, drive, position_errors, ray_cast

from s2l_slam.conventions import AZIMUTH_INCREMENT, AZIMUTH_MIN, azimuths
from s2l_slam.slam.config import SlamConfig
from s2l_slam.slam.odometry import CalibratedOdometry
from s2l_slam.slam.pose import between, compose, wrap_angle
from s2l_slam.slam.slam import Slam

KEYFRAME_EVERY = 3  # steps of 0.1 m


def wheel_odometry(truth, rng, scale=1.0, bias=0.0, distance_sigma=0.0, heading_sigma=0.0):
    """The truth's increments as a wheel odometry measures them: distances times `scale`, the
    heading turning `bias` rad more per metre forwards (less backwards), random walks of the
    given sigmas per sqrt(m)."""
    odom = [truth[0].copy()]
    for a, b in zip(truth[:-1], truth[1:]):
        step = between(a, b)
        ds = float(np.hypot(*step[:2]))
        noise = rng.normal(0.0, [distance_sigma, heading_sigma]) * np.sqrt(ds)
        turn = wrap_angle(step[2] + np.sign(step[0]) * bias * ds + noise[1])
        odom.append(compose(odom[-1], np.r_[step[:2] * (scale + noise[0] / max(ds, 1e-9)), turn]))
    return np.array(odom)


def calibrate(truth, odom, rng, match_sigma=(0.005, 0.002)):
    """Feed `odom` to a calibration, a keyframe every 0.3 m matched at the truth (with noise)."""
    calibration = CalibratedOdometry(memory=50.0, min_travel=5.0)
    for k, pose in enumerate(odom):
        calibration.correct(pose)
        if k % KEYFRAME_EVERY == 0:
            noise = rng.normal(0.0, [match_sigma[0], match_sigma[0], match_sigma[1]])
            calibration.keyframe(truth[k] + noise)
    return calibration


def test_the_calibration_finds_a_wrong_wheel_radius_and_a_heading_drift():
    rng = np.random.default_rng(0)
    truth = drive([(0, 0), (10, 0), (10, 8), (0, 8), (0, 0)], step=0.1)  # 36 m
    odom = wheel_odometry(truth, rng, scale=0.95, bias=0.01, distance_sigma=0.005, heading_sigma=0.002)
    calibration = calibrate(truth, odom, rng)
    assert abs(calibration.scale - 1 / 0.95) < 0.005
    assert abs(calibration.heading_bias - 0.01) < 0.001
    # its corrected increments then dead-reckon the same loop far better
    again = wheel_odometry(truth, rng, scale=0.95, bias=0.01, distance_sigma=0.005, heading_sigma=0.002)
    corrected = [again[0]]
    for a, b in zip(again[:-1], again[1:]):
        corrected.append(compose(corrected[-1], calibration.corrected(between(a, b))))
    corrected = np.array(corrected)
    raw_error = np.hypot(*(again[-1, :2] - truth[-1, :2]))
    assert raw_error > 1.0 and np.hypot(*(corrected[-1, :2] - truth[-1, :2])) < 0.2 * raw_error


def test_reversing_turns_the_drift_around_and_turns_on_the_spot_do_not_count():
    # 6 m forwards, a full turn on the spot (its error 0.05 rad: a wheelbase error, not a drift
    # per metre), 6 m backwards: the fit finds the drift, and corrects it both ways.
    rng = np.random.default_rng(4)
    forward = drive([(0, 0), (6, 0)], step=0.1)
    spin = forward[-1] + np.column_stack([np.zeros((30, 2)), np.linspace(0.2, 2 * np.pi, 30)])
    backward = forward[::-1]
    truth = np.vstack([forward, spin, backward])
    odom = wheel_odometry(truth, rng, bias=0.01)
    odom[len(forward):, 2] += np.r_[np.linspace(0.05 / 30, 0.05, 30), np.full(len(backward), 0.05)]
    calibration = calibrate(truth, odom, rng, match_sigma=(0.0, 0.0))
    assert abs(calibration.heading_bias - 0.01) < 1e-4
    for part in (forward, backward):
        step = between(*wheel_odometry(part[[0, -1]], rng, bias=0.01))
        np.testing.assert_allclose(calibration.corrected(step)[2], between(part[0], part[-1])[2], atol=1e-3)


def test_the_odometry_is_used_as_given_until_enough_travel_is_matched():
    # Over the first metres a random heading walk looks like a bias: nothing is corrected before
    # min_travel metres of matched travel (here 5 m: the keyframe pairs of the first 4.5 m are
    # surely fewer), everything after.
    rng = np.random.default_rng(3)
    truth = drive([(0, 0), (8, 0)], step=0.1)
    odom = wheel_odometry(truth, rng, scale=0.95, bias=0.01, distance_sigma=0.005, heading_sigma=0.002)
    calibration = CalibratedOdometry(memory=50.0, min_travel=5.0)
    corrected = []
    for k, pose in enumerate(odom):
        corrected.append(calibration.correct(pose))
        if 0.1 * k < 4.5:
            np.testing.assert_allclose(corrected[-1], pose, atol=1e-12)
        if k % KEYFRAME_EVERY == 0:
            calibration.keyframe(truth[k])
    # over the last 2 m the corrected motion is the true one, the odometry's is 10 cm short
    last = slice(-21, None)
    raw_error, corrected_error = (between(p[last][0], p[last][-1]) - between(truth[last][0], truth[last][-1])
                                  for p in (odom, np.array(corrected)))
    assert abs(raw_error[0]) > 0.08 and np.abs(corrected_error[:2]).max() < 0.02


def test_a_blind_stretch_rides_on_the_calibrated_odometry():
    # 20 m of corridor with the LiDAR, then 8 m blind (every reading invalid): the pose there
    # comes from odometry 4 % short that turns 0.01 rad per metre too much.
    truth = drive([(0, 0), (28, 0)], step=0.1)
    odom = wheel_odometry(truth, np.random.default_rng(1), scale=0.96, bias=0.01, distance_sigma=0.002, heading_sigma=0.001)
    blind = 200
    errors = {}
    for calibrate_odometry in (False, True):
        slam = Slam(SlamConfig(calibrate_odometry=calibrate_odometry))
        rng = np.random.default_rng(2)
        for k, pose in enumerate(truth):
            ranges = ray_cast(CORRIDOR, pose) + rng.normal(0, 0.01, len(azimuths()))
            if k >= blind:
                ranges[:] = np.nan
            slam.add_scan(0.1 * k, ranges, angle_min=AZIMUTH_MIN, angle_increment=AZIMUTH_INCREMENT,
                          odom_pose=odom[k], range_max=10.0)
        errors[calibrate_odometry] = position_errors(slam, truth)
        if calibrate_odometry:
            scale, bias = slam.odometry_calibration
            assert abs(scale - 1 / 0.96) < 0.01 and abs(bias - 0.01) < 0.003
    assert errors[False][:blind].max() < 0.1 and errors[True][:blind].max() < 0.1
    assert errors[False][-1] > 0.4  # 8 m of dead reckoning as measured ...
    assert errors[True][-1] < 0.25 * errors[False][-1]  # ... and as calibrated


def test_a_broken_chain_is_no_evidence():
    # Keyframes every 0.3 m matched at the truth, and between two of them a stretch the SLAM
    # could not match (sparse scans: Slam breaks the chain there, as at loop closures) in which
    # a bump turns the odometry by 0.03 rad: taken as evidence it would count as drift.
    truth = drive([(0, 0), (12, 0)], step=0.1)
    rng = np.random.default_rng(5)
    odom = wheel_odometry(truth, rng, scale=0.97, bias=0.008)
    bump = 60
    odom[bump:] = [compose(compose(odom[bump - 1], [0.0, 0.0, 0.03]), between(odom[bump - 1], p)) for p in odom[bump:]]
    estimates = {}
    for breaks in (False, True):
        calibration = CalibratedOdometry(memory=50.0, min_travel=5.0)
        for k, pose in enumerate(odom):
            calibration.correct(pose)
            if 40 <= k < 80:  # no match
                if breaks:
                    calibration.break_chain()
                continue
            if k % KEYFRAME_EVERY == 0:
                calibration.keyframe(truth[k])
        estimates[breaks] = calibration.scale, calibration.heading_bias
    assert abs(estimates[True][0] - 1 / 0.97) < 1e-3 and abs(estimates[True][1] - 0.008 / 0.97) < 1e-4  # per metre measured
    assert estimates[False][1] > 0.012  # the bump, spread over the 4 m the pair spans


def test_a_reset_of_the_odometry_mid_run_is_left_out():
    # Halfway down the corridor the odometry restarts from zero (10+ m back, 10 Hz scans): as
    # motion it would throw the estimate far beyond any search window.
    rng = np.random.default_rng(6)
    truth = drive([(0, 0), (25, 0)], step=0.1)
    odom = wheel_odometry(truth, rng, scale=0.98, bias=0.004)
    reset = 120
    odom[reset:] = [between(odom[reset], p) for p in odom[reset:]]
    errors = {}
    for speed in (SlamConfig().odometry_max_speed, np.inf):
        slam = Slam(SlamConfig(odometry_max_speed=speed))
        for k, pose in enumerate(truth):
            ranges = ray_cast(CORRIDOR, pose) + rng.normal(0, 0.01, len(azimuths()))
            slam.add_scan(0.1 * k, ranges, angle_min=AZIMUTH_MIN, angle_increment=AZIMUTH_INCREMENT, odom_pose=odom[k])
        errors[speed] = position_errors(slam, truth)
    assert errors[np.inf].max() > 5.0
    assert errors[SlamConfig().odometry_max_speed].max() < 0.1
    calibration = CalibratedOdometry(memory=50.0, min_travel=5.0, max_speed=5.0)
    poses = [calibration.correct(p, 0.1 * k) for k, p in enumerate(odom)]
    assert np.hypot(*np.diff(np.array(poses)[:, :2], axis=0).T).max() < 0.2  # no step of the jump's size
    # odometry updating at 10 Hz steps 0.1 m between scans a few ms apart: no jump
    last = calibration.correct(compose(odom[-1], [0.1, 0.0, 0.0]), 0.1 * len(odom) - 0.095)
    assert np.hypot(*(last[:2] - poses[-1][:2])) > 0.09
    # 20 m in 40 s, scans without odometry in between, is a drive, not a jump
    after_a_gap = calibration.correct(compose(odom[-1], [20.0, 0.0, 0.0]), 0.1 * len(odom) + 40.0)
    assert np.hypot(*(after_a_gap[:2] - last[:2])) > 19.0
