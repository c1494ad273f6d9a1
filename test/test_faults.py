"""The product's "Faults" acceptance point, shown through the SLAM: real nodes in the lock-step
harness (sim_node with its sonar, s2l_predictor with the shipped S2L-Net, selector, slam_node).

1. The LiDAR stream stops mid-run: the selector switches to the prediction within its 0.5 s
   timeout, /scan keeps coming, the SLAM keeps publishing /path and /map, and the map stays
   consistent with what it was before the stop.
2. The sonar stops while the robot is in the smoke room: the selector reports it (source none,
   predictor not alive, why), no degraded LiDAR scan reaches /scan, and the SLAM's pose rides on
   odometry (map->odom and /pose go on).
3. Malformed messages on every input are logged and dropped, and every node keeps going.
"""

import math
import re

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from graph_nodes import CorridorDriver, corridor_scan
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from s2l_interfaces.msg import Energyscape, SelectorState
from s2l_slam import conventions
from s2l_slam.evaluation.metrics import anchor
from s2l_slam.harness import Harness
from s2l_slam.net.weights import SHIPPED_WEIGHTS, load_weights
from s2l_slam.nodes.base import SENSOR_QOS, S2LNode
from s2l_slam.nodes.messages import (
    make_energyscape,
    make_scan,
    odometry_to_pose,
    pose_to_odometry,
    pose_to_transform,
    scan_arrays,
    scan_from_message,
    seconds_to_stamp,
    stamp_to_seconds,
    transform_to_pose,
)
from s2l_slam.nodes.predictor_node import PredictorNode, expected_axes
from s2l_slam.nodes.selector_node import SelectorNode
from s2l_slam.nodes.sim_node import SimNode
from s2l_slam.nodes.slam_node import SlamNode
from s2l_slam.sim.world import default_world_path, load_world
from s2l_slam.slam.pose import between, compose

OFFICE = load_world(default_world_path())
TIMEOUT = 0.5  # SelectorConfig.source_timeout_s
EPS = 1e-6


def _t(stamp) -> float:
    return stamp_to_seconds(stamp)


def _run_graph(steps: int, predictor=PredictorNode, slam_params=None, **faults) -> dict:
    """The s2l_smoke graph (smoke, sonar, S2L-Net, switch selector, SLAM with a map every
    second and `slam_params`) for `steps` LiDAR ticks, with the sim_node's fault injection
    `faults`."""
    with Harness() as h:
        h.add(SimNode, seed=0, **faults)
        h.add(predictor)
        h.add(SelectorNode)
        slam = h.add(SlamNode, map_update_interval=1.0, **(slam_params or {}))
        topics = {
            "lidar": (conventions.TOPIC_LIDAR_SCAN, LaserScan),
            "energyscapes": (conventions.TOPIC_ENERGYSCAPE, Energyscape),
            "scan": (conventions.TOPIC_SCAN, LaserScan),
            "states": (conventions.TOPIC_SELECTOR_STATE, SelectorState),
            "paths": (conventions.TOPIC_PATH, Path),
            "maps": (conventions.TOPIC_MAP, OccupancyGrid),
            "poses": (conventions.TOPIC_POSE, PoseWithCovarianceStamped),
            "tf": (conventions.TOPIC_TF, TFMessage),
            "odom": (conventions.TOPIC_ODOM, Odometry),
            "truth": (conventions.TOPIC_GROUND_TRUTH, Odometry),
        }
        got = {name: h.collect(topic, msg_type) for name, (topic, msg_type) in topics.items()}
        assert h.run(steps=steps) == steps
        got["slam"] = slam
    truth = np.array([odometry_to_pose(m) for m in got["truth"]])
    got["truth_world"] = truth
    got["truth_map"] = anchor(OFFICE.start, truth)  # in the map frame (where the robot started)
    got["tick_stamps"] = np.array([_t(m.header.stamp) for m in got["truth"]])
    return got


def _truth_at(run: dict, stamps) -> np.ndarray:
    i = np.searchsorted(run["tick_stamps"], np.asarray(stamps) - EPS)
    assert np.allclose(run["tick_stamps"][i], stamps, atol=EPS)
    return run["truth_map"][i]


def _path(msg: Path) -> tuple[np.ndarray, np.ndarray]:
    stamps = np.array([_t(p.header.stamp) for p in msg.poses])
    xy = np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses])
    return stamps, xy


def _occupied(msg: OccupancyGrid, free: bool = False) -> set[tuple[int, int]]:
    """Occupied (or free) cells as global cell indices, comparable between grids."""
    grid = np.asarray(msg.data).reshape(msg.info.height, msg.info.width)
    iy, ix = np.nonzero((grid >= 0) & (grid < 25) if free else grid >= 65)
    r = msg.info.resolution
    x0, y0 = round(msg.info.origin.position.x / r), round(msg.info.origin.position.y / r)
    return set(zip((x0 + ix).tolist(), (y0 + iy).tolist()))


def _near(cells: set, other: set) -> float:
    """Fraction of `cells` within one cell of one in `other`."""
    near = [any((x + i, y + j) in other for i in (-1, 0, 1) for j in (-1, 0, 1)) for x, y in cells]
    return float(np.mean(near))


# --- 1. the LiDAR stream stops mid-run ---------------------------------------------------------
LIDAR_STOP = 4.0  # s: in the corridor, before the smoke room
LIDAR_STEPS = 80


@pytest.fixture(scope="module")
def lidar_stops():
    return _run_graph(LIDAR_STEPS, lidar_until=LIDAR_STOP)


def test_lidar_stops_the_selector_switches_to_the_prediction_within_the_timeout(lidar_stops):
    run = lidar_stops
    assert _t(run["lidar"][-1].header.stamp) == pytest.approx(LIDAR_STOP)
    assert len(run["energyscapes"]) == LIDAR_STEPS  # the sonar goes on
    states = run["states"]
    before = [s for s in states if _t(s.stamp) <= LIDAR_STOP + EPS]
    after = [s for s in states if _t(s.stamp) > LIDAR_STOP + EPS]
    assert {s.source for s in before} == {"lidar"} and all(s.lidar_alive for s in before)
    switch = after[0]
    assert switch.source == "predicted" and switch.switches == 1
    assert _t(switch.stamp) <= LIDAR_STOP + TIMEOUT + EPS and switch.last_switch_delay <= TIMEOUT + EPS
    assert switch.reason.startswith("lidar silent") and not switch.lidar_alive and switch.predicted_alive
    assert all(s.source == "predicted" and not s.lidar_alive and s.switches == 1 for s in after)
    # /scan keeps coming: one predicted scan per tick from the switch on, in the LiDAR's frame
    stamps = np.array([_t(s.header.stamp) for s in run["scan"]])
    later = stamps[stamps > LIDAR_STOP + EPS]
    assert np.allclose(later, np.arange(round(_t(switch.stamp) * 10), LIDAR_STEPS + 1) / 10)
    predicted = [s for s in run["scan"] if _t(s.header.stamp) > LIDAR_STOP + EPS]
    assert all(s.header.frame_id == conventions.FRAME_LIDAR and s.range_max < conventions.RANGE_CLASS_MAX for s in predicted)


def test_lidar_stops_the_slam_keeps_mapping_and_the_map_stays_consistent(lidar_stops):
    run = lidar_stops
    end = LIDAR_STEPS / 10
    # /path and /map go on after the stop
    paths_after = [m for m in run["paths"] if _t(m.header.stamp) > LIDAR_STOP + EPS]
    assert len(paths_after) >= 3 and _t(paths_after[-1].header.stamp) > end - 2.5
    maps_after = [m for m in run["maps"] if _t(m.header.stamp) > LIDAR_STOP + TIMEOUT - EPS]
    assert len(maps_after) >= 3
    # The final path has a pose for every scan and no jump at the switch: each step there agrees
    # with the true step (the robot drives 7 cm per tick) within a few cm, and nowhere does it
    # jump by much more than two ticks' travel (one graph correction on the predicted scans,
    # after the switch, moves it by 0.14 m with float32 inference and 0.15 m with bfloat16).
    # (How close the path stays to the truth on predicted scans alone is the network's accuracy,
    # measured by `s2l experiment`: here only that the SLAM does not lose itself.)
    stamps, xy = _path(run["paths"][-1])
    scans = np.array([_t(m.header.stamp) for m in run["scan"]])
    assert np.allclose(stamps, scans[scans <= stamps[-1] + EPS])
    truth = _truth_at(run, stamps)[:, :2]
    jumps = np.hypot(*(np.diff(xy, axis=0) - np.diff(truth, axis=0)).T)
    at_switch = (stamps[1:] > LIDAR_STOP + EPS) & (stamps[1:] <= LIDAR_STOP + 1.0 + EPS)
    assert at_switch.sum() == 6 and jumps[at_switch].max() < 0.05 and jumps.max() < 0.2
    error = np.hypot(*(xy - truth).T)
    assert error[stamps <= LIDAR_STOP + EPS].max() < 0.05 and error.max() < 0.4
    # The map: the walls drawn before the stop are still there (within a cell), and next to
    # nothing drawn since lies on what the LiDAR had seen free.
    last_lidar_map = [m for m in run["maps"] if _t(m.header.stamp) <= LIDAR_STOP + EPS][-1]
    walls, free = _occupied(last_lidar_map), _occupied(last_lidar_map, free=True)
    final = _occupied(run["maps"][-1])
    assert len(walls) > 200 and len(free) > 5000 and _near(walls, final) > 0.85
    assert len((final - walls) & free) < 0.02 * len(final)


# --- 2. the sonar stops while in smoke ---------------------------------------------------------
SONAR_STOP = 12.0  # s: in the smoke room
SONAR_STEPS = 150


@pytest.fixture(scope="module")
def sonar_stops():
    # the odometry's calibration from the first metre of matching on, so that the pose rides on
    # calibrated odometry once the sonar stops (the default 5 m take most of the way to the smoke)
    return _run_graph(SONAR_STEPS, slam_params={"odometry_calibration_min_travel": 1.0}, sonar_until=SONAR_STOP)


def test_sonar_stops_in_smoke_the_selector_reports_it_and_publishes_no_degraded_lidar(sonar_stops):
    run = sonar_stops
    assert _t(run["energyscapes"][-1].header.stamp) == pytest.approx(SONAR_STOP)
    in_smoke = OFFICE.smoke_density(run["truth_world"][:, :2]) > 0
    assert in_smoke[run["tick_stamps"] >= SONAR_STOP - EPS].all()  # from the stop to the end
    states = run["states"]
    assert any(s.source == "predicted" and _t(s.stamp) < SONAR_STOP for s in states)  # in smoke on S2L
    silent = [s for s in states if not s.predicted_alive]
    assert _t(silent[0].stamp) <= SONAR_STOP + TIMEOUT + EPS
    assert all(_t(s.stamp) > SONAR_STOP for s in silent)
    for s in silent:
        assert s.source == "none" and s.lidar_alive and s.lidar_degraded and s.smoke_detected
        assert s.reason.startswith("lidar degraded, predictor silent")
    assert _t(states[-1].stamp) == pytest.approx(SONAR_STEPS / 10)
    # nothing goes out on /scan once the prediction is gone: no degraded LiDAR scan
    assert _t(run["scan"][-1].header.stamp) <= SONAR_STOP + EPS
    assert states[-1].degraded_lidar_scans_published == 0


def test_sonar_stops_in_smoke_the_slam_pose_rides_on_odometry(sonar_stops):
    run = sonar_stops
    slam = run["slam"]
    last_scan = _t(run["scan"][-1].header.stamp)
    # the SLAM's path is intact up to its last scan
    stamps, xy = _path(run["paths"][-1])
    assert stamps[-1] <= last_scan + EPS and len(stamps) >= 0.9 * last_scan * 10
    # from a scan timeout on, each odometry message gives a /pose and a fresh map->odom
    ride = [p for p in run["poses"] if _t(p.header.stamp) >= last_scan + TIMEOUT - EPS]
    ride_stamps = np.array([_t(p.header.stamp) for p in ride])
    assert np.allclose(ride_stamps, np.arange(round((last_scan + TIMEOUT) * 10), SONAR_STEPS + 1) / 10)
    assert slam.odometry_poses == len(ride)
    corrections = [
        (_t(t.header.stamp), transform_to_pose(t))
        for m in run["tf"] for t in m.transforms if t.header.frame_id == conventions.FRAME_MAP
    ]
    fresh = [c for c in corrections if c[0] >= last_scan + TIMEOUT - EPS]
    assert [c[0] for c in fresh] == pytest.approx(ride_stamps.tolist())
    odom = {round(_t(m.header.stamp) * 10): odometry_to_pose(m) for m in run["odom"]}
    # (the simulator's /odom says how far its own dead reckoning may have drifted: test_sim_robot.py)
    odom_variance = [np.array(m.pose.covariance).reshape(6, 6)[[0, 1], [0, 1]].sum() for m in run["odom"]]
    assert 0.0 < odom_variance[0] < odom_variance[-1]
    ridden = [compose(map_to_odom, odom[round(_t(p.header.stamp) * 10)]) for p, (_, map_to_odom) in zip(ride, fresh)]
    for p, pose in zip(ride, ridden):
        assert (p.pose.pose.position.x, p.pose.pose.position.y) == pytest.approx(tuple(pose[:2]), abs=1e-9)
    # the pose is the last scan's, moved by each odometry step since as the SLAM corrects it (its
    # calibration of the odometry: test_slam_odometry.py), and by nothing else
    assert slam.slam.odometry_calibration != (1.0, 0.0)
    scan_tick = round(last_scan * 10)
    pose = odometry_to_pose(next(p for p in run["poses"] if round(_t(p.header.stamp) * 10) == scan_tick))
    expected = {round(t * 10): p for t, p in zip(ride_stamps, ridden)}
    for tick in range(scan_tick + 1, max(expected) + 1):
        pose = compose(pose, slam.slam.odometry_step(between(odom[tick - 1], odom[tick])))
        if tick in expected:
            np.testing.assert_allclose(expected[tick], pose, atol=1e-9)
    # dead reckoning over 2.5 s (1.7 m) adds little to the error the SLAM had at its last scan
    truth = _truth_at(run, ride_stamps)[:, :2]
    error = np.hypot(*(np.array([(p.pose.pose.position.x, p.pose.pose.position.y) for p in ride]) - truth).T)
    at_last_scan = float(np.hypot(*(xy[-1] - _truth_at(run, [stamps[-1]])[0, :2])))
    assert error.max() < at_last_scan + 0.25
    # and says so: the position's variance on /pose grows with every step ridden, by the
    # SLAM's odometry noise (0.2 m per metre, added in quadrature)
    variance = np.array([np.array(p.pose.covariance).reshape(6, 6)[[0, 1], [0, 1]] for p in ride])
    assert (np.diff(variance, axis=0) > 0).all()
    assert (variance[-1] - variance[0] > (0.2 * 1.0) ** 2).all()


# --- 3. malformed messages on every input ------------------------------------------------------
# The selector's inputs (NaN, zero increment, wrong grid, NaN mounting) are covered by
# test_selection_node.py, the energyscape's shape and scale by test_predictor_node.py; here the
# rest: every LaserScan consumer's field checks, the SLAM's inputs, and non-finite energyscapes.

MOUNT = (0.1, 0.0, 0.0)
TICKS = 60


def _wrong_length(stamp):
    msg = corridor_scan(np.ones(90), stamp)
    msg.angle_max = float(conventions.AZIMUTH_MAX)  # the angles say 181 beams
    return msg


def _nan_angle_min(stamp):
    msg = corridor_scan(np.ones(181), stamp)
    msg.angle_min = math.nan
    return msg


# tick -> a malformed /scan sent half a tick before that tick's good one
BAD_SCANS = {
    15: _wrong_length,
    20: lambda stamp: corridor_scan(np.ones(181), stamp, angle_increment=0.0),
    25: lambda stamp: corridor_scan(np.ones(181), stamp, intensities=np.ones(10)),
    30: _nan_angle_min,
}
NAN_SCAN_TICK = 5  # a scan of NaN ranges only: invalid beams, none of them drawn
NAN_ODOM_TICK = 10  # a NaN odometry pose, with the same stamp as that tick's good one
NAN_MOUNT_TICK = 2  # a NaN base_link -> lidar_link mounting on /tf_static


class Corridor(CorridorDriver):
    """The corridor drive of the clean run; FaultyCorridor sends the same good messages."""

    ticks = TICKS
    mount = MOUNT


class FaultyCorridor(Corridor):
    """... and the malformed ones above besides."""

    def before_odometry(self, k, stamp):
        if k == NAN_MOUNT_TICK:
            nan_mount = (math.nan, 0.0, 0.0)
            self.tf_static.publish(TFMessage(transforms=[pose_to_transform(nan_mount, stamp, conventions.FRAME_BASE, conventions.FRAME_LIDAR)]))
        if k == NAN_ODOM_TICK:
            self.odom.publish(pose_to_odometry((math.nan, 0.0, 0.0), stamp, conventions.FRAME_ODOM, conventions.FRAME_BASE))

    def before_scan(self, k, stamp):
        before = seconds_to_stamp(stamp_to_seconds(stamp) - 0.05)
        if k == NAN_SCAN_TICK:
            self.scan.publish(corridor_scan(np.full(181, np.nan), before))
        if k in BAD_SCANS:
            self.scan.publish(BAD_SCANS[k](before))


def _map_slam(driver):
    with Harness() as h:
        h.add(driver)
        slam = h.add(SlamNode, map_update_interval=1.0)
        paths = h.collect(conventions.TOPIC_PATH, Path)
        maps = h.collect(conventions.TOPIC_MAP, OccupancyGrid)
        h.run()
        grid = slam.slam.occupancy_grid()
        stamps, poses = slam.slam.path()
    return slam, paths, maps, grid, stamps, poses


@pytest.mark.parametrize(
    "make, problem",
    [
        (_wrong_length, "has 90 ranges, but its angles say 181"),
        (lambda stamp: corridor_scan(np.ones(181), stamp, angle_increment=0.0), "angle_increment is 0.0"),
        (lambda stamp: corridor_scan(np.ones(181), stamp, intensities=np.ones(10)), "181 ranges but 10 intensities"),
        (_nan_angle_min, "angle_min is nan"),
        (lambda stamp: corridor_scan(np.ones(0), stamp), "no ranges"),
        (lambda stamp: make_scan(np.ones(181), stamp, "lidar_link", range_min=0.0, range_max=0.0),
         "range_max 0.0 is not above range_min 0.0"),
    ],
    ids=["wrong length", "zero increment", "intensities", "NaN angle_min", "empty", "no range_max"],
)
def test_every_scan_consumer_rejects_a_scan_whose_fields_do_not_fit(make, problem):
    msg = make(seconds_to_stamp(1.0))
    for read in (scan_arrays, scan_from_message):  # the SLAM's and the selector's reading
        with pytest.raises(ValueError, match=re.escape(problem)):
            read(msg)


def test_every_scan_consumer_takes_a_reading_of_range_max_for_no_return():
    # as ROS 1 drivers and a SICK in its 8 m mode write it: the SLAM and the selector alike
    msg = make_scan(np.array([2.0, 5.6, 5.5]), seconds_to_stamp(1.0), "laser", range_min=0.1, range_max=5.6,
                    angle_min=-0.1, angle_increment=0.1)  # (5.6 is no float32: the ranges hold it rounded)
    for read in (scan_arrays, scan_from_message):
        np.testing.assert_allclose(read(msg).ranges, [2.0, np.inf, 5.5], rtol=1e-6)


@pytest.mark.parametrize("angle_max_beams", [359, 360], ids=["last beam", "end excluded"])
def test_a_full_circle_scan_may_end_at_its_last_beam_or_one_past_it(angle_max_beams):
    # 360 beams from 0: angle_max 2 pi - increment, or 2 pi as many 360-degree drivers write it
    increment = 2 * math.pi / 360
    msg = make_scan(np.ones(360), seconds_to_stamp(1.0), "laser", range_min=0.12, range_max=3.5,
                    angle_min=0.0, angle_increment=increment)
    msg.angle_max = angle_max_beams * increment
    for read in (scan_arrays, scan_from_message):
        np.testing.assert_allclose(np.diff(read(msg).angles if read is scan_arrays else read(msg).grid.angles()), increment)
    msg.angle_max = 361 * increment  # two past: the count or the increment is wrong
    with pytest.raises(ValueError, match="has 360 ranges, but its angles say 362"):
        scan_arrays(msg)


def test_slam_node_drops_malformed_scans_odometry_and_mountings_and_maps_from_the_good_ones(capfd):
    clean = _map_slam(Corridor)
    slam, paths, maps, grid, stamps, poses = _map_slam(FaultyCorridor)
    assert slam.rejected == len(BAD_SCANS) and slam.rejected_odometry == 1
    err = capfd.readouterr().err
    assert "dropped a scan: LaserScan has 90 ranges, but its angles say 181" in err  # the first one; then throttled
    assert "dropped an odometry message at 1.100 s: non-finite pose" in err
    assert "ignored a static transform: base_link -> lidar_link: non-finite" in err
    # The all-NaN scan draws nothing: its pose comes from odometry, between its neighbours'.
    i = int(np.flatnonzero(np.isclose(stamps, 0.1 * (NAN_SCAN_TICK + 1) - 0.05))[0])
    assert poses[i - 1][0] < poses[i][0] < poses[i + 1][0]
    # The node kept going: /path (on keyframes, and once more on the all-NaN scan, too sparse to
    # match) and /map as in the clean run, to the end, and exactly the clean run's map and final
    # path at the good scans' stamps.
    assert len(paths) == len(clean[1]) + 1 and paths[-1].header.stamp == clean[1][-1].header.stamp
    assert any(_t(p.header.stamp) == pytest.approx(stamps[i]) for p in paths)
    assert _t(paths[-1].header.stamp) > 0.1 * TICKS - 1.0 and len(maps) == len(clean[2]) >= 5
    assert np.array_equal(grid.log_odds, clean[3].log_odds)
    good = ~np.isclose(stamps, 0.1 * (NAN_SCAN_TICK + 1) - 0.05)
    assert np.array_equal(stamps[good], clean[4])
    assert np.allclose(poses[good], clean[5], atol=1e-6)
    # ... and it is right: walls and free space, and the final pose (truth: x = 1 + 0.05 * 59,
    # odometry alone says 95 % of the way)
    occupancy = grid.occupancy_values()
    assert (occupancy >= 65).sum() > 200 and ((occupancy >= 0) & (occupancy < 25)).sum() > 1000
    assert abs(poses[-1][0] - 0.05 * (TICKS - 1)) < 0.05


class OddEnergyscapes(S2LNode):
    """Energyscapes as the shipped model was trained on: good, one NaN value, one -inf, good."""

    def __init__(self, **kwargs):
        super().__init__("odd_energyscapes", **kwargs)
        self.pub = self.create_publisher(Energyscape, conventions.TOPIC_ENERGYSCAPE, SENSOR_QOS)
        self.axes = expected_axes(load_weights(SHIPPED_WEIGHTS)[1])
        self.k = 0
        self.rng = np.random.default_rng(0)

    def step(self):
        if self.k == 4:
            return False
        image = self.rng.uniform(self.axes.scale_floor, 0.0, (self.axes.azimuth_count, self.axes.range_count))
        if self.k == 1:
            image[10, 100] = np.nan
        if self.k == 2:
            image[90, 7] = -np.inf
        stamp = seconds_to_stamp(self.k + 1.0)
        self.pub.publish(make_energyscape(image, self.axes, stamp, speed_of_sound=343.0, frequency_min=20e3, frequency_max=80e3))
        self.k += 1
        return True


def test_predictor_drops_non_finite_energyscapes(capfd):
    with Harness() as h:
        h.add(OddEnergyscapes)
        predictor = h.add(PredictorNode)
        scans = h.collect(conventions.TOPIC_PREDICTED_SCAN, LaserScan)
        h.run()
    assert [s.header.stamp.sec for s in scans] == [1, 4] and predictor.dropped == 2
    assert all(np.isfinite(s.intensities).all() for s in scans)
    assert capfd.readouterr().err.count("dropping energyscapes: energyscape holds non-finite values") == 1
