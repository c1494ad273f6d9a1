"""The SLAM core, with its default parameters, on the project's simulated office LiDAR."""

from pathlib import Path

import numpy as np

from s2l_slam.conventions import azimuths
from s2l_slam.sim.scenario import Scenario, SimConfig
from s2l_slam.sim.world import default_world_path, load_world
from s2l_slam.slam.pose import compose, inverse
from s2l_slam.slam.slam import Slam

SCANS = 400  # 40 s of driving: about 25 m, with turns


def test_clean_office_lidar_beats_odometry_by_far():
    config = SimConfig()
    world = load_world(default_world_path()).with_smoke_sigma(0.0)
    scenario = Scenario(config, world, seed=1)
    slam = Slam()
    truth, odom = [], []
    for frame, _ in zip(scenario.scans(), range(SCANS)):
        slam.add_scan(frame.time, frame.scan.ranges, azimuths(), odom_pose=frame.odom_pose,
                      range_max=config.lidar.max_range, sensor_pose=config.lidar.mount)
        truth.append(frame.true_pose)
        odom.append(frame.odom_pose)
    truth, odom = np.array(truth), np.array(odom)
    _, path = slam.path()

    def errors(poses):  # both start in the odometry frame; compare in the world frame
        aligned = compose(compose(truth[0], inverse(poses[0])), poses)
        return np.hypot(*(aligned[:, :2] - truth[:, :2]).T)

    assert len(path) == SCANS
    assert errors(path).mean() < 0.05 and errors(path).max() < 0.15
    assert errors(odom).mean() > 3 * errors(path).mean()


def test_a_loop_closed_where_its_submap_never_looked_does_not_bend_the_map():
    """eval_wing's first lap ends just behind where the run began: its first submap never saw
    that spot (the LiDAR looks ahead), and a closure matched from there slid 0.14 m along the
    corridor to the wall ends that submap saw, leaving the whole lap 0.12 m off. Tried only
    from where the submap saw free space, the closures come a keyframe later and are right."""
    config = SimConfig()
    world = load_world(Path(default_world_path()).parent / "eval_wing.yaml").with_smoke_sigma(0.0)
    scenario = Scenario(config, world, seed=0)
    slam = Slam()
    truth = []
    for frame, _ in zip(scenario.scans(), range(1000)):  # the first lap and the start of the second
        slam.add_scan(frame.time, frame.scan.ranges, azimuths(), odom_pose=frame.odom_pose,
                      range_max=config.lidar.max_range, sensor_pose=config.lidar.mount)
        truth.append(frame.true_pose)
    truth = np.array(truth)
    _, path = slam.path()
    aligned = compose(compose(truth[0], inverse(path[0])), path)
    errors = np.hypot(*(aligned[:, :2] - truth[:, :2]).T)
    assert errors.mean() < 0.02 and errors.max() < 0.05  # 0.056 and 0.135 m with that closure
