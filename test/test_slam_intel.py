"""Real data: the CARMEN reader on the Intel log, and SLAM on a short piece of it (loose bound)."""

from pathlib import Path

import numpy as np
import pytest

from s2l_slam.evaluation.relations import load_relations, relation_errors, summarize
from s2l_slam.slam.carmen import flaser_angles, read_carmen
from s2l_slam.slam.slam import Slam

INTEL = Path("/work/shared/datasets/intel")


def test_reader_parses_flaser_lines():
    log = read_carmen(INTEL / "intel_odom.clf")
    assert len(log.scans) == 910
    first = log.scans[0]
    assert first.ranges.shape == (180,) and first.angles.shape == (180,)
    assert first.angles[0] == pytest.approx(-np.pi / 2) and first.angles[-1] == pytest.approx(np.radians(89))
    assert np.isposinf(first.ranges).sum() > 0 and np.nanmax(first.ranges[np.isfinite(first.ranges)]) < 81.0
    assert first.stamp == pytest.approx(976052890.244111)
    np.testing.assert_allclose(first.odom_pose, [0.698, -0.015, -0.463373])
    np.testing.assert_allclose(first.laser_pose, 0.0, atol=1e-12)
    assert np.all(np.diff([s.stamp for s in log.scans]) > 0)


def test_slam_on_the_first_part_of_the_log():
    scans = read_carmen(INTEL / "intel_odom.clf").scans[:200]
    slam = Slam()
    for s in scans:
        slam.add_scan(s.stamp, s.ranges, s.angles, odom_pose=s.odom_pose, range_max=s.range_max, sensor_pose=s.laser_pose)
    stamps, poses = slam.path()
    assert len(stamps) == len(scans)
    report = summarize(relation_errors(stamps, poses, load_relations(INTEL / "intel.relations"), 0.01))
    assert report["n_relations"] >= 10
    assert report["abs_trans_err_mean_m"] < 0.06
    assert report["abs_rot_err_mean_deg"] < 1.0


def test_flaser_angles_span_180_degrees():
    assert flaser_angles(181)[-1] == pytest.approx(np.pi / 2)
    assert flaser_angles(361)[1] - flaser_angles(361)[0] == pytest.approx(np.radians(0.5))
