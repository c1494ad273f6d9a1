"""Sensor mountings from the static transform tree: chains, upside-down and tilted sensors."""

import math

import numpy as np
import pytest

from s2l_slam.frames import Mounting, StaticTransforms

LEVEL = (0.0, 0.0, 0.0, 1.0)


def yaw(angle):
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


ROLLED_OVER = (1.0, 0.0, 0.0, 0.0)  # 180 deg about x
PITCHED_OVER = (0.0, 1.0, 0.0, 0.0)  # 180 deg about y


def robot() -> StaticTransforms:
    """base_footprint -> base_link -> lidar_mount -> laser, as robot_state_publisher gives it."""
    tree = StaticTransforms()
    tree.add("base_footprint", "base_link", (0.0, 0.0, 0.1), LEVEL)
    tree.add("base_link", "lidar_mount", (0.2, 0.05, 0.3), yaw(0.5))
    tree.add("lidar_mount", "laser", (0.1, 0.0, 0.0), LEVEL)
    tree.add("base_link", "sonar_link", (0.3, -0.08, 0.2), LEVEL)
    return tree


def test_a_chain_composes_into_one_planar_mounting():
    tree = robot()
    m = tree.mounting("base_footprint", "laser")
    assert m.pose == pytest.approx((0.2 + 0.1 * math.cos(0.5), 0.05 + 0.1 * math.sin(0.5), 0.5))
    assert not m.upside_down and m.tilt == pytest.approx(0.0)
    # between two branches of the tree, through their common ancestor
    between = tree.mounting("sonar_link", "laser")
    assert between.pose[:2] == pytest.approx((m.pose[0] - 0.3, m.pose[1] + 0.08))
    assert tree.mounting("base_link", "base_link") == Mounting()
    assert tree.mounting("base_link", "camera") is None


@pytest.mark.parametrize("over, heading", [(ROLLED_OVER, 0.0), (PITCHED_OVER, math.pi)])
def test_an_upside_down_sensor_is_mirrored(over, heading):
    tree = StaticTransforms()
    tree.add("base_link", "mount", (0.2, 0.0, 0.3), yaw(0.4))
    tree.add("mount", "laser", (0.0, 0.0, 0.0), over)
    m = tree.mounting("base_link", "laser")
    assert m.upside_down and m.tilt == pytest.approx(0.0, abs=1e-9)
    assert math.remainder(m.pose[2] - (0.4 + heading), 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    # its beam at angle a looks along yaw - a: mirrored, in increasing order again
    ranges, angles = np.array([1.0, 2.0, 3.0]), np.array([-0.5, 0.0, 0.7])
    up_ranges, up_angles = m.upright(ranges, angles)
    assert up_ranges.tolist() == [3.0, 2.0, 1.0] and up_angles.tolist() == [-0.7, 0.0, 0.5]
    assert Mounting().upright(ranges, angles) == (ranges, angles)


def test_a_tilted_sensor_reports_its_tilt():
    tree = StaticTransforms()
    tree.add("base_link", "laser", (0.0, 0.0, 0.0), (math.sin(0.15), 0.0, 0.0, math.cos(0.15)))
    m = tree.mounting("base_link", "laser")
    assert m.tilt == pytest.approx(0.3) and not m.upside_down


def test_bad_transforms_are_refused_and_the_tree_kept():
    tree = robot()
    before = tree.mounting("base_footprint", "laser")
    with pytest.raises(ValueError, match="non-finite"):
        tree.add("lidar_mount", "laser", (math.nan, 0.0, 0.0), LEVEL)
    with pytest.raises(ValueError, match="zero length"):
        tree.add("lidar_mount", "laser", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="its own ancestor"):
        tree.add("laser", "base_link", (0.0, 0.0, 0.0), LEVEL)
    assert tree.mounting("base_footprint", "laser") == before
    # a transform given again replaces the old one (the lookup is not stale)
    tree.add("lidar_mount", "laser", (0.0, 0.0, 0.0), LEVEL)
    assert tree.mounting("base_footprint", "laser").pose == pytest.approx((0.2, 0.05, 0.5))
