"""The relations metric (Kuemmerle et al. 2009) on a hand-made case with a known answer."""

import numpy as np
import pytest

from s2l_slam.evaluation.relations import load_relations, nearest_within, relation_errors, summarize


def test_known_errors_skips_and_angle_wrap(tmp_path):
    stamps = np.array([0.0, 1.0, 2.0, 3.0])
    # the robot drives 1 m along x per step; then turns to face backwards
    poses = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 0, np.pi - 0.01]])
    rows = [
        (0.003, 1.0, 1.0, 0.0, 0.0),  # exact (0.003 s off, within max_dt): error 0
        (1.0, 2.0, 1.0, 0.1, np.radians(2)),  # truth 10 cm to the left, turned 2 deg: errors 0.1 m, 2 deg
        (0.0, 2.0, 2.1, 0.0, 0.0),  # a revisit-style (non-consecutive) relation: 0.1 m
        (2.0, 3.0, 0.0, 0.0, -np.pi + 0.01),  # wraps: |wrap(pi - 0.01 - (-pi + 0.01))| = 0.02 rad
        (0.5, 1.0, 1.0, 0.0, 0.0),  # t1 has no pose within max_dt: skipped
        (1.002, 0.999, 0.3, 0.0, 0.0),  # both ends on the same pose: skipped
    ]
    path = tmp_path / "rel.txt"
    np.savetxt(path, [(t1, t2, x, y, 0, 0, 0, yaw) for t1, t2, x, y, yaw in rows])
    relations = load_relations(path)
    errors = relation_errors(stamps, poses, relations, max_dt=0.01)
    np.testing.assert_allclose(errors["trans_err"], [0.0, 0.1, 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.degrees(errors["rot_err"]), [0.0, 2.0, 0.0, np.degrees(0.02)], atol=1e-9)
    np.testing.assert_array_equal(errors["consecutive"], [True, True, False, True])
    # pose 0 (t = 0) lies within max_dt of the stamps 0.0 and 0.003: those relations are ambiguous
    np.testing.assert_array_equal(errors["ambiguous"], [True, True, True, False])
    report = summarize(errors)
    assert report["n_relations"] == 4 and report["n_consecutive"] == 3 and report["n_revisit"] == 1
    assert report["abs_trans_err_mean_m"] == pytest.approx(0.05)
    assert report["abs_trans_err_std_m"] == pytest.approx(0.05)
    assert report["abs_trans_err_max_m"] == pytest.approx(0.1)
    assert report["abs_rot_err_mean_deg"] == pytest.approx((2.0 + np.degrees(0.02)) / 4)
    assert report["consecutive_trans_err_mean_m"] == pytest.approx(0.1 / 3)
    assert report["revisit_trans_err_mean_m"] == pytest.approx(0.1)
    assert report["n_unambiguous"] == 1 and report["unambiguous_trans_err_mean_m"] == pytest.approx(0.0)


def test_nearest_within_and_bad_files(tmp_path):
    np.testing.assert_array_equal(nearest_within(np.array([0.0, 1.0, 2.0]), np.array([-0.5, 0.995, 1.6, 2.004]), 0.01),
                                  [-1, 1, -1, 2])
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    with pytest.raises(ValueError, match=r"bad.txt:1: not 8 finite numbers \(t1 t2 x y z roll pitch yaw\)"):
        load_relations(bad)
