"""Trajectory and map metrics on hand-made cases with known answers."""

import numpy as np
import pytest

from s2l_slam.evaluation.metrics import (
    align_se2,
    ate_against_truth,
    map_metrics,
    match_by_stamp,
    paired_with_truth,
    trajectory_metrics,
)
from s2l_slam.slam.pose import between, compose


def test_match_by_stamp_pairs_only_equal_stamps():
    ia, ib = match_by_stamp([0.1, 0.2, 0.35], [0.0, 0.1, 0.2, 0.3])
    assert ia.tolist() == [0, 1] and ib.tolist() == [1, 2]


def test_se2_alignment_removes_a_rigid_offset():
    truth = np.column_stack([np.linspace(0, 5, 20), np.sin(np.linspace(0, 3, 20)), np.zeros(20)])
    moved = compose(np.array([1.0, -2.0, 0.3]), truth)
    assert np.allclose(align_se2(moved, truth)[:, :2], truth[:, :2], atol=1e-9)


def test_trajectory_metrics_anchor_smoke_and_recovery():
    start = np.array([2.0, 1.0, np.pi / 2])
    t = np.arange(10) * 1.0
    local = np.column_stack([t, np.zeros(10), np.zeros(10)])  # driving along the start heading
    world = compose(start, local)
    online = local.copy()
    online[4:7, 1] = [0.3, 0.5, 0.2]  # off while in smoke (steps 4..6), back at step 8
    online[7, 1] = 0.15
    smoke = [np.array([[-1, 5.5], [5, 5.5], [5, 7.5], [-1, 7.5]])]  # world y 5.5..7.5 = local x 4.5..6.5
    m = trajectory_metrics(t, world, start, t, online, t, local, smoke)
    assert np.isclose(m.max_error_in_smoke_m, 0.5)
    assert np.isclose(m.time_to_recover_s, 1.0)  # first out of smoke at step 7; error < 0.1 at step 8
    assert np.isclose(m.ate_rmse_m, np.sqrt((0.09 + 0.25 + 0.04 + 0.0225) / 10))
    assert np.isclose(m.final_ate_rmse_m, 0.0)
    never_in_smoke = trajectory_metrics(t, world, start, t, online, t, local, [])
    assert np.isnan(never_in_smoke.max_error_in_smoke_m)  # nothing to measure, not an error of 0
    assert np.isnan(never_in_smoke.time_to_recover_s)


def test_recovery_is_the_worst_exit_from_smoke_and_none_where_no_exit_is_measured():
    start = np.zeros(3)
    t = np.arange(12) * 1.0
    truth = np.column_stack([t, np.zeros(12), np.zeros(12)])
    smoke = [np.array([[1.5, -1], [3.5, -1], [3.5, 1], [1.5, 1]]), np.array([[7.5, -1], [9.5, -1], [9.5, 1], [7.5, 1]])]
    online = truth.copy()
    online[2:6, 1] = 0.3  # the first pass (x 2, 3) leaves 0.3 m off until step 6
    m = trajectory_metrics(t, truth, start, t, online, t, truth, smoke)
    assert np.isclose(m.time_to_recover_s, 2.0)  # out at 4, back at 6; the second pass is right at once (0 s)
    cut = trajectory_metrics(t[:9], truth[:9], start, t[:9], online[:9], t[:9], truth[:9], smoke)
    assert np.isclose(cut.time_to_recover_s, 2.0)  # ends in the second smoke: its first exit still counts
    stays = trajectory_metrics(t[:4], truth[:4], start, t[:4], online[:4], t[:4], truth[:4], smoke)
    assert np.isnan(stays.time_to_recover_s)  # out at step 4 is past the end: no exit to measure


def test_the_final_path_rides_on_the_online_estimate_where_the_slam_took_no_scan():
    start = np.zeros(3)
    t = np.arange(10) * 1.0
    truth = np.column_stack([t, np.zeros(10), np.zeros(10)])
    online = truth + [0.0, 0.05, 0.0]
    online[4:7] += [0.0, 0.2, 0.0]  # riding on odometry, drifting
    scanned = np.r_[0:4, 7:10]  # no scans at steps 4-6 (odom_smoke in the smoke)
    final = truth[scanned]  # where it saw, the optimised path is right
    m = trajectory_metrics(t, truth, start, t, online, t[scanned], final, [])
    # steps 4-6 carry on from step 3's final pose as the online estimate moved: 0.2 m off
    assert np.isclose(m.final_ate_rmse_m, np.sqrt(3 * 0.2**2 / 10))
    nothing = trajectory_metrics(t, truth, start, t, online, np.zeros(0), np.zeros((0, 3)), [])  # no scan taken
    assert np.isnan(nothing.final_ate_rmse_m) and np.isfinite(nothing.ate_rmse_m)


def test_map_metrics_precision_recall():
    walls = np.column_stack([np.linspace(0, 1, 21), np.zeros(21)])
    start = np.array([0.0, 0.0, 0.0])
    half = walls[:11] + [0.0, 0.05]  # half the wall, 5 cm off: within tolerance
    clutter = np.array([[0.5, 1.0], [0.5, 2.0]])
    m = map_metrics(np.vstack([half, clutter]), start, walls)
    assert np.isclose(m.map_precision, 11 / 13)
    assert np.isclose(m.map_recall, 12 / 21)  # wall points up to x = 0.55 are within 0.1 m of it


def test_ate_against_a_truth_in_its_own_frame_matches_by_stamp_and_aligns():
    t = np.arange(50) * 0.1
    truth = np.column_stack([np.cos(t), np.sin(t), t + np.pi / 2])  # an arc
    estimate = compose(np.array([3.0, -1.0, 0.7]), between(truth[0], truth))  # the same, elsewhere
    m = ate_against_truth(*paired_with_truth(t + 0.004, estimate, t, truth, max_dt=0.01))
    assert m["poses_paired"] == 50 and m["ate_rmse_aligned_m"] < 1e-9 and m["ate_rmse_anchored_m"] < 1e-9
    # a truth ten times as dense pairs each estimated pose once, with the truth at its stamp
    dense = np.arange(500) * 0.01
    dense_truth = np.column_stack([np.cos(dense), np.sin(dense), dense + np.pi / 2])
    m = ate_against_truth(*paired_with_truth(t, estimate, dense, dense_truth, max_dt=0.05))
    assert m["poses_paired"] == 50 and m["ate_rmse_aligned_m"] < 1e-9
    shifted = estimate + np.column_stack([np.full(50, 0.02), np.zeros(50), np.zeros(50)])
    shifted[0] = estimate[0]  # all but the first pose 2 cm off
    assert ate_against_truth(*paired_with_truth(t, shifted, t, truth, 0.01))["ate_rmse_anchored_m"] > 0.019
    with pytest.raises(ValueError, match="only 0 of the 50 estimated poses"):
        paired_with_truth(t + 100.0, estimate, t, truth, 0.01)
