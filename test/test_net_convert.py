"""Range image -> scan conversion, the scan metrics and the baseline, on hand-made cases."""

import math

import numpy as np
import pytest

from s2l_slam.conventions import AZIMUTH_COUNT, ENERGYSCAPE_RANGE_BINS, RANGE_CLASS_COUNT
from s2l_slam.evaluation.net_metrics import best_threshold, scan_metrics, within_10cm_by_range
from s2l_slam.net.baseline import baseline_ranges, fit_threshold
from s2l_slam.net.convert import ConvertConfig, range_image_to_scan

INF = np.inf


def test_conversion_exact():
    p = np.zeros((4, RANGE_CLASS_COUNT), np.float32)
    p[0, 10] = 0.6  # a return at class 10 -> 0.105 m
    p[0, 11] = 0.4
    p[1, 499] = 0.45  # the last class -> 4.995 m, below the threshold alone
    p[1, 497] = 0.35
    p[1, 0] = 0.2
    p[2, 0] = 1.0  # the first class -> 0.005 m
    # p[3] all zero: no return
    ranges, confidences = range_image_to_scan(p, ConvertConfig(threshold=0.5, window_bins=0))
    assert ranges.tolist() == pytest.approx([0.105, INF, 0.005, INF])
    assert confidences.tolist() == pytest.approx([0.6, 0.45, 1.0, 0.0])
    # a window of 2 classes adds the neighbours' mass (clipped at the last class)
    ranges, confidences = range_image_to_scan(p, ConvertConfig(threshold=0.5, window_bins=2))
    assert ranges.tolist() == pytest.approx([0.105, 4.995, 0.005, INF])
    assert confidences.tolist() == pytest.approx([1.0, 0.8, 1.0, 0.0])


def test_conversion_with_no_return_class():
    p = np.zeros((2, 3, RANGE_CLASS_COUNT + 1), np.float32)
    p[..., RANGE_CLASS_COUNT] = 1.0  # everything: no return ...
    p[1, 2] = 0
    p[1, 2, 250] = 0.7  # ... except one column at class 250 -> 2.505 m
    p[1, 2, RANGE_CLASS_COUNT] = 0.3
    p[0, 1] = 0
    p[0, 1, [100, 300]] = 0.3  # ... and one the model can place neither way: no valid reading
    p[0, 1, RANGE_CLASS_COUNT] = 0.4
    ranges, confidences = range_image_to_scan(p, ConvertConfig(threshold=0.5))
    expected = np.full((2, 3), INF)
    expected[1, 2] = 2.505
    expected[0, 1] = np.nan
    np.testing.assert_allclose(ranges, expected)
    assert confidences[1, 2] == pytest.approx(0.7)
    assert confidences[0].tolist() == pytest.approx([0.0, 0.3, 0.0])


def test_conversion_rejects_wrong_class_count():
    with pytest.raises(ValueError, match="classes"):
        range_image_to_scan(np.zeros((181, 499)))


def test_scan_metrics_by_hand():
    true = np.array([[1.0, 2.0, 3.0, INF, INF], [1.0, INF, 2.0, 4.0, 6.0]])
    pred = np.array([[1.04, 2.08, INF, INF, 1.0], [1.2, INF, 2.0, 4.0, INF]])
    m = scan_metrics(pred, true)
    # true returns (range <= 5 m; 6 m is beyond): 1, 2, 3 | 1, 2, 4 -> 6 beams
    assert m["return_fraction"] == pytest.approx(6 / 10)
    # errors of the returns predicted as returns: 0.04, 0.08 | 0.2, 0, 0; one miss (3.0)
    assert m["within_5cm"] == pytest.approx(3 / 6)
    assert m["within_10cm"] == pytest.approx(4 / 6)
    assert m["mae_m"] == pytest.approx((0.04 + 0.08 + 0.2) / 5)
    assert m["misses"] == 1
    tp, fp, fn, tn = 5, 1, 1, 3
    assert m["detect_precision"] == pytest.approx(tp / (tp + fp))
    assert m["detect_recall"] == pytest.approx(tp / (tp + fn))
    assert m["detect_f1"] == pytest.approx(2 * tp / (2 * tp + fp + fn))
    assert m["detect_mcc"] == pytest.approx(
        (tp * tn - fp * fn) / math.sqrt((tp + fp) * (tp + fn) * (tn + fp) * (tn + fn)))
    assert m["no_return_recall"] == pytest.approx(tn / (tn + fp))
    assert m["unsure_fraction"] == 0.0
    unsure = np.where(np.isposinf(pred), np.nan, pred)  # the sure no-returns said as "not sure"
    assert scan_metrics(unsure, true)["unsure_fraction"] == pytest.approx(4 / 10)
    assert scan_metrics(unsure, true)["no_return_recall"] == m["no_return_recall"]  # NaN counts as none
    by_range = within_10cm_by_range(pred, true)
    assert math.isnan(by_range.pop("0-1m"))  # no true return under 1 m
    # 1-2 m: 1.04 right, 1.2 wrong; 2-3 m: 2.08 and 2.0 right; 3-4 m: missed; 4-5 m: right
    assert by_range == {"1-2m": 0.5, "2-3m": 1.0, "3-4m": 0.0, "4-5m": 1.0}


def test_chamfer_by_hand():
    true = np.full((3, AZIMUTH_COUNT), INF)
    pred = np.full((3, AZIMUTH_COUNT), INF)
    true[0, 90] = 2.0  # straight ahead (azimuth 0): the point (2, 0)
    pred[0, 90] = 2.1  # (2.1, 0): 0.1 m away both ways
    pred[0, 0] = 1.0  # (0, -1): sqrt(2^2 + 1) from the true point
    true[1, 90] = 1.0  # sample 1: nothing predicted -> left out, counted
    # sample 2: both empty -> left out, counted in both
    m = scan_metrics(pred, true)
    pred_to_true = (0.1 + math.sqrt(5.0)) / 2
    true_to_pred = 0.1
    assert m["chamfer_m"] == pytest.approx((pred_to_true + true_to_pred) / 2)
    assert m["chamfer_empty_pred"] == 2
    assert m["chamfer_empty_true"] == 1


def test_undefined_ratios_are_nan():
    m = scan_metrics(np.full((1, 3), INF), np.full((1, 3), INF))
    assert math.isnan(m["within_10cm"]) and math.isnan(m["detect_precision"])
    assert m["no_return_recall"] == 1.0 and math.isnan(m["chamfer_m"])


def test_scan_metrics_reject_bad_input():
    with pytest.raises(ValueError, match="NaN"):
        scan_metrics(np.zeros((1, 2)), np.array([[1.0, np.nan]]))
    with pytest.raises(ValueError, match="samples, beams"):
        scan_metrics(np.zeros(3), np.zeros(3))


def test_baseline_takes_the_strongest_peak_above_the_threshold():
    e = np.full((1, 3, ENERGYSCAPE_RANGE_BINS), -60.0)
    e[0, 0, 100] = -10.0  # strong peak at bin 100 -> 1.005 m
    e[0, 0, 300] = -20.0
    e[0, 1, 50] = -45.0  # too weak
    ranges = baseline_ranges(e, threshold_db=-30.0)
    np.testing.assert_allclose(ranges, [[1.005, INF, INF]])


def test_baseline_threshold_fit_gets_the_most_beams_right():
    e = np.full((2, 2, ENERGYSCAPE_RANGE_BINS), -60.0)
    e[:, :, 200] = [[-10.0, -50.0], [-12.0, -48.0]]  # strong peaks are true returns
    true = np.array([[2.0, INF], [2.0, INF]])
    threshold = fit_threshold(e, true)
    assert -48.0 < threshold <= -12.0
    np.testing.assert_allclose(baseline_ranges(e, threshold), [[2.005, INF], [2.005, INF]])


def test_best_threshold_gets_the_most_beams_right():
    scores = np.array([[0.9, 0.8, 0.3, 0.1]])
    ranges = np.array([[1.0, 2.0, 3.0, 4.0]])
    true = np.array([[1.05, 2.02, INF, INF]])
    # >= 0.8: the two returns found within 10 cm and the two empties left empty: all right;
    # 0.9 misses a return, 0.3 adds a false one
    assert best_threshold(scores, ranges, true) == 0.8
