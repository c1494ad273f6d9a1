"""The SLAM core on small ray-cast worlds: corridor, loop closure, bad input, free space, resume."""

from __future__ import annotations

import dataclasses
import logging
from types import SimpleNamespace

import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view
from scipy.ndimage import gaussian_filter

from s2l_slam.conventions import AZIMUTH_INCREMENT, AZIMUTH_MIN, azimuths
from s2l_slam.slam.config import SlamConfig
from s2l_slam.slam.graph import LOOP, MATCH, ODOMETRY, PoseGraph
from s2l_slam.slam.grid import log_odds
from s2l_slam.slam.matcher import GAUSSIAN_TRUNCATE, LikelihoodField, MatchResult, ScanMatcher
from s2l_slam.slam.pose import between, compose, inverse, wrap_angle
from s2l_slam.slam.scan import Seers, deskewed, make_scan, rays, seen_through, small_objects
from s2l_slam.slam.slam import Slam, _PendingClosure

LIDAR_RANGE = 10.0  # the simulated LiDAR of the project


# --- a tiny simulator ----------------------------------------------------------------------------
def box(x0, y0, x1, y1) -> list:
    return [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))]


def wall_with_doors(x0, x1, y, depth, every=4.0, width=1.0, first=1.0) -> list:
    """A wall along y from x0 to x1 with door niches (recesses `depth` deep) every `every` m."""
    out, x = [], x0
    for door in np.arange(x0 + first, x1 - width, every):
        out += [((x, y), (door, y)), ((door, y), (door, y + depth)), ((door, y + depth), (door + width, y + depth)),
                ((door + width, y + depth), (door + width, y))]
        x = door + width
    return out + [((x, y), (x1, y))]


def ray_cast(segments, pose, angles=None, max_range=LIDAR_RANGE) -> np.ndarray:
    """Ranges from `pose` along `angles` (default: the shared 181-beam grid); +inf: no return."""
    angles = azimuths() if angles is None else angles
    seg = np.asarray(segments, dtype=np.float64)
    a, e = seg[:, 0], seg[:, 1] - seg[:, 0]
    d = np.stack([np.cos(pose[2] + angles), np.sin(pose[2] + angles)], axis=1)
    denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
    w = a[None] - np.asarray(pose[:2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * e[None, :, 1] - w[..., 1] * e[None, :, 0]) / denom
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / denom
    t = np.where((t > 0) & (u >= 0) & (u <= 1), t, np.inf).min(axis=1)
    return np.where(t <= max_range, t, np.inf)


def drive(waypoints, step) -> np.ndarray:
    poses = []
    for p, q in zip(waypoints[:-1], waypoints[1:]):
        p, q = np.asarray(p, float), np.asarray(q, float)
        n = max(1, int(np.ceil(np.linalg.norm(q - p) / step)))
        heading = np.arctan2(q[1] - p[1], q[0] - p[0])
        poses += [(*(p + (q - p) * k / n), heading) for k in range(n)]
    return np.array(poses)


def odometry(truth, rng, trans_sigma=0.01, rot_sigma=0.005, rot_bias=0.0) -> np.ndarray:
    """Integrated noisy (and heading-biased) increments of the true motion."""
    odom = [truth[0].copy()]
    for a, b in zip(truth[:-1], truth[1:]):
        c, s = np.cos(a[2]), np.sin(a[2])
        d = b - a
        inc = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap_angle(d[2])])
        odom.append(compose(odom[-1], inc + rng.normal(0, [trans_sigma, trans_sigma, rot_sigma]) + [0, 0, rot_bias]))
    return np.array(odom)


def run(slam, walls, truth, odom, rng, noise=0.01, start=0, stop=None):
    results = []
    for k in range(start, len(truth) if stop is None else stop):
        ranges = ray_cast(walls, truth[k]) + rng.normal(0, noise, len(azimuths()))
        results.append(slam.add_scan(0.1 * k, ranges, angle_min=AZIMUTH_MIN, angle_increment=AZIMUTH_INCREMENT,
                                     odom_pose=None if odom is None else odom[k], range_max=LIDAR_RANGE))
    return results


def wall_distance(points, segments) -> np.ndarray:
    """Distance from each point to the nearest wall segment."""
    seg = np.asarray(segments, dtype=np.float64)
    a, e = seg[:, 0], seg[:, 1] - seg[:, 0]
    t = np.clip(((points[:, None] - a[None]) * e[None]).sum(-1) / (e**2).sum(-1)[None], 0.0, 1.0)
    return np.linalg.norm(points[:, None] - (a[None] + t[..., None] * e[None]), axis=-1).min(axis=1)


def position_errors(slam, truth) -> np.ndarray:
    _, path = slam.path()
    return np.hypot(*(path[:, :2] - truth[: len(path), :2]).T)


# A corridor with doors on both sides, closed behind the start.
CORRIDOR = wall_with_doors(-2, 32, 1, 0.5, every=3.0) + wall_with_doors(-2, 32, -1, -0.5, every=3.5, first=3.0) + [((-2, -1), (-2, 1))]
# A ring corridor around a block of rooms, with doors on the outer wall.
RING = (wall_with_doors(0, 20, 0, -0.5, every=5.0, first=3.0) + wall_with_doors(0, 20, 12, 0.5, every=6.0, first=4.0)
        + [((0, 0), (0, 12)), ((20, 0), (20, 12))] + box(2, 2, 18, 10))


# --- tests ---------------------------------------------------------------------------------------
def test_straight_corridor_follows_the_truth_and_maps_the_walls():
    rng = np.random.default_rng(1)
    truth = drive([(0, 0), (25, 0)], step=0.1)
    odom = odometry(truth, rng, rot_bias=0.003)  # drifting heading: 43 deg over the corridor
    slam = Slam()
    run(slam, CORRIDOR, truth, odom, rng)
    _, path = slam.path()
    assert len(path) == len(truth)
    assert np.abs(path[:, 1] - truth[:, 1]).max() < 0.05  # across the corridor
    assert np.abs(path[:, 0] - truth[:, 0]).max() < 0.1  # along it, from the doors
    assert np.abs(wrap_angle(path[:, 2] - truth[:, 2])).max() < np.radians(1.0)
    assert np.hypot(*(odom[-1, :2] - truth[-1, :2])) > 5.0  # odometry alone is lost
    grid = slam.occupancy_grid()
    p = grid.probabilities()

    def at(x, y):
        c = np.floor((np.array([x, y]) - grid.origin) / grid.resolution).astype(int)
        return p[c[1], c[0]]

    assert at(10.0, -1.0 - 0.02) > 0.65 and at(20.0, -1.0 - 0.02) > 0.65  # the wall
    assert at(10.0, 0.0) < 0.2 and at(20.0, 0.5) < 0.2  # the corridor


def test_featureless_corridor_leans_on_odometry_along_it():
    rng = np.random.default_rng(2)
    walls = [((-2, -1), (40, -1)), ((-2, 1), (40, 1))]
    truth = drive([(0, 0), (20, 0)], step=0.1)
    odom = odometry(truth, rng, trans_sigma=0.005, rot_sigma=0.002)
    slam = Slam()
    run(slam, walls, truth, odom, rng)
    _, path = slam.path()
    lateral = np.abs(path[:, 1] - truth[:, 1])
    along = np.abs(path[:, 0] - truth[:, 0])
    assert lateral.max() < 0.05
    assert along.max() < 0.05 * 20.0  # nothing along the corridor to match: no worse than 5 %


def test_loop_closure_removes_the_drift():
    rng = np.random.default_rng(3)
    truth = drive([(1, 1), (19, 1), (19, 11), (1, 11), (1, 1), (12, 1)], step=0.25)
    odom = odometry(truth, rng, trans_sigma=0.02, rot_sigma=0.01, rot_bias=0.01)
    errors = {}
    for closing in (False, True):
        slam = Slam(dataclasses.replace(SlamConfig(), do_loop_closing=closing))
        results = run(slam, RING, truth, odom, np.random.default_rng(4))
        errors[closing] = position_errors(slam, truth)
        n_closures = sum(len(r.loop_closures) for r in results)
        assert (n_closures > 0) == closing
    revisit = slice(len(truth) - 40, len(truth))  # back in the first corridor
    assert errors[True][revisit].mean() < 0.5 * errors[False][revisit].mean()
    assert errors[True][revisit].mean() < 0.1


def test_the_graph_s_marginal_covariance_is_given_in_the_map_frame():
    graph = PoseGraph()
    graph.add_node((0.0, 0.0, 0.0))
    graph.add_node((0.0, 1.0, np.pi / 4))  # facing north-east
    # the step measured in the second pose's frame: sure along its x (north-east), loose across
    # it (north-west): in the map frame x and y vary together, against each other
    graph.add_between(ODOMETRY, 0, 1, (0.0, 1.0, np.pi / 4), np.diag([0.01, 0.5, 0.001]) ** 2)
    graph.update()
    along, across = np.array([1.0, 1.0]) / np.sqrt(2.0), np.array([-1.0, 1.0]) / np.sqrt(2.0)
    expected = 0.01**2 * np.outer(along, along) + 0.5**2 * np.outer(across, across)
    np.testing.assert_allclose(graph.covariance(1)[:2, :2], expected, atol=2e-5)


def test_the_pose_covariance_grows_along_a_featureless_corridor_and_shrinks_at_a_loop_closure():
    rng = np.random.default_rng(2)
    walls = [((-2, -1), (40, -1)), ((-2, 1), (40, 1))]
    truth = drive([(0, 0), (20, 0)], step=0.1)
    results = run(Slam(), walls, truth, odometry(truth, rng, trans_sigma=0.005, rot_sigma=0.002), rng)
    for r in results:
        np.testing.assert_allclose(r.covariance, r.covariance.T, atol=1e-12)
        assert np.linalg.eigvalsh(r.covariance).min() > 0.0
    sigma_x = np.array([np.sqrt(r.covariance[0, 0]) for r in results])
    assert sigma_x[-1] > 5 * sigma_x[10] and sigma_x[-1] > 0.1  # nothing pins the pose along the corridor
    # around the ring: uncertain after the lap, pinned back to the start by the loop closure
    rng = np.random.default_rng(3)
    truth = drive([(1, 1), (19, 1), (19, 11), (1, 11), (1, 1), (12, 1)], step=0.25)
    results = run(Slam(), RING, truth, odometry(truth, rng, trans_sigma=0.02, rot_sigma=0.01, rot_bias=0.01), np.random.default_rng(4))
    first = next(k for k, r in enumerate(results) if r.loop_closures)
    before, after = (np.sqrt(np.linalg.eigvalsh(results[k].covariance[:2, :2]).max()) for k in (first - 1, first))
    assert before > 0.1 and after < 0.2 * before
    # and honest: the position error stays within three standard deviations of its largest axis
    errors = np.hypot(*(np.array([r.pose[:2] for r in results]) - truth[:, :2]).T)
    assert (errors < 3 * np.array([np.sqrt(np.linalg.eigvalsh(r.covariance[:2, :2]).max()) for r in results])).all()


def test_corrupted_scans_mixed_beam_counts_and_bad_stamps():
    rng = np.random.default_rng(5)
    truth = drive([(0, 0), (12, 0)], step=0.1)
    odom = odometry(truth, rng)
    slam = Slam()
    angles_180 = AZIMUTH_MIN + AZIMUTH_INCREMENT * np.arange(180)  # a SICK-style 180-beam scan
    statuses = []
    for k, pose in enumerate(truth):
        angles = azimuths() if k % 2 else angles_180
        ranges = ray_cast(CORRIDOR, pose, angles) + rng.normal(0, 0.01, len(angles))
        bad = rng.choice(len(angles), 20, replace=False)
        ranges[bad] = [np.nan, 0.0, -1.0, 1e6, 55.0] * 4  # invalid and over-range readings
        if k == 50:
            ranges[:] = np.nan  # nothing usable: skipped, pose from odometry
        statuses.append(slam.add_scan(0.1 * k, ranges, angles, odom_pose=odom[k], range_max=LIDAR_RANGE).status)
    assert statuses[50] == "too_few_points"
    assert statuses.count("too_few_points") == 1
    assert slam.add_scan(0.1 * 10, np.ones(181), azimuths()).status == "rejected_stamp"  # out of order
    assert slam.add_scan(0.1 * (len(truth) - 1), np.ones(181), azimuths()).status == "rejected_stamp"  # duplicate
    stamps, path = slam.path()
    assert len(stamps) == len(truth) and np.all(np.diff(stamps) > 0)
    assert position_errors(slam, truth).max() < 0.25
    with pytest.raises(ValueError, match="angles"):
        slam.add_scan(100.0, np.ones(181), angles_180)


def test_a_library_user_s_mistakes_are_refused_or_said_and_leave_the_state_as_it_was(caplog):
    slam = Slam()
    pose = np.array([2.0, 0.5, 0.0])
    scan = ray_cast(CORRIDOR, pose)
    assert slam.add_scan(0.0, scan, azimuths(), odom_pose=[0.0, 0.0, 0.0]).status == "keyframe"  # a list will do
    for wrong, match in [(dict(odom_pose=(np.nan, 0.0, 0.0)), "odom_pose"), (dict(odom_pose=(0.0, 0.0)), "odom_pose"),
                         (dict(sensor_pose=(np.inf, 0.0, 0.0)), "sensor_pose"), (dict(stamp=np.nan), "stamp"),
                         (dict(angles=np.degrees(azimuths())), "degrees")]:
        with pytest.raises(ValueError, match=match):
            slam.add_scan(**{"stamp": 1.0, "ranges": scan, "angles": azimuths(), "odom_pose": (0.0, 0.0, 0.0), **wrong})
    assert len(slam.path()[0]) == 1
    assert slam.add_scan(1.0, scan, azimuths(), odom_pose=(0.0, 0.0, 0.0)).status == "tracked"  # nothing broken
    with caplog.at_level("WARNING"):
        for k in range(12):
            slam.add_scan(2.0 + k, scan * 1000.0, azimuths(), odom_pose=(0.0, 0.0, 0.0))  # millimetres
    assert sum("millimetres" in r.getMessage() for r in caplog.records) == 1
    grid = slam.occupancy_grid()
    grid.log_odds[:] = 9.0  # the caller's copy
    assert slam.occupancy_grid().log_odds.max() < 9.0
    assert slam.covariance(0).shape == (3, 3)
    with pytest.raises(TypeError, match="SlamConfig"):
        Slam({"resolution": 0.1})
    with pytest.raises(ValueError, match="minimum_valid_points: expected int"):
        SlamConfig(minimum_valid_points="20")
    numpy_numbers = SlamConfig(minimum_valid_points=np.int64(20), resolution=np.float32(0.05))
    assert type(numpy_numbers.minimum_valid_points) is int and type(numpy_numbers.resolution) is float  # JSON-able


def test_a_state_file_that_is_not_one_is_refused_naming_it(tmp_path, monkeypatch):
    slam = Slam()
    slam.add_scan(0.0, ray_cast(CORRIDOR, (2.0, 0.5, 0.0)), azimuths(), odom_pose=(0.0, 0.0, 0.0))
    slam.save_state(tmp_path / "state.npz")
    data = (tmp_path / "state.npz").read_bytes()
    (tmp_path / "truncated.npz").write_bytes(data[: len(data) // 2])
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    np.save(tmp_path / "pickled.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    for name in ("truncated.npz", "other.npz", "pickled.npy"):
        with pytest.raises(ValueError, match=f"{tmp_path / name}: not a SLAM state"):
            Slam.load_state(tmp_path / name)
    # arrays that would inflate beyond what any state holds are not read at all
    np.savez_compressed(tmp_path / "inflating.npz", a=np.zeros(4096))
    monkeypatch.setattr("s2l_slam.slam.slam.MAX_STATE_BYTES", 16 << 10)
    with pytest.raises(ValueError, match="inflating.npz: not a SLAM state .* uncompressed"):
        Slam.load_state(tmp_path / "inflating.npz")


def test_without_odometry_a_featureless_corridor_neither_breaks_the_graph_nor_runs_away():
    # Nothing along the corridor to match: only the motion so far tells where along it the robot
    # is, and it starts from standing. Before, the unpinned matches alone made the pose graph
    # unsolvable; carrying on the motion with matches free to jump within the loop-closure
    # window ran 186 m ahead over these 20 m.
    rng = np.random.default_rng(2)
    walls = [((-2, -1), (40, -1)), ((-2, 1), (40, 1))]
    truth = drive([(0, 0), (20, 0)], step=0.1)
    slam = Slam()
    run(slam, walls, truth, None, rng)
    _, path = slam.path()
    assert np.abs(path[:, 1] - truth[:, 1]).max() < 0.05
    assert np.abs(path[:, 0] - truth[:, 0]).max() < 0.25 * 20.0  # 2.6 m at the end


def test_a_graph_too_poorly_conditioned_for_cholesky_is_solved_by_qr(caplog):
    # Sixty links as loose as a search window (no odometry, no match) pin the far end some
    # 10^12 times less than the prior pins the first node; a tight match there then broke Cholesky
    # (the Intel log without odometry stopped at its 125th scan).
    graph = PoseGraph()
    graph.add_node((0.0, 0.0, 0.0))
    graph.update()
    step, loose = np.array([0.9, 0.0, 0.05]), np.diag([0.6, 0.6, 0.4]) ** 2
    for k in range(1, 61):
        graph.add_node(compose(graph.poses[-1], step))
        graph.add_between(ODOMETRY, k - 1, k, step, loose)
        if k == 60:
            graph.add_between(MATCH, k - 1, k, step, np.diag([2e-3, 3e-3, 2e-3]) ** 2)
        graph.update()
    assert "solving by QR" in caplog.text
    expected = [np.zeros(3)]
    for _ in range(60):
        expected.append(compose(expected[-1], step))
    np.testing.assert_allclose(graph.poses, expected, atol=1e-6)
    resumed = PoseGraph.from_arrays(graph.to_arrays())  # replays the record, switching at the same batch
    np.testing.assert_allclose(resumed.poses, graph.poses, atol=1e-12)


def test_no_odometry_falls_back_to_scan_matching():
    rng = np.random.default_rng(6)
    truth = drive([(0, 0), (20, 0)], step=0.1)
    slam = Slam()
    run(slam, CORRIDOR, truth, None, rng)
    assert position_errors(slam, truth).max() < 0.2


def test_seen_through_flags_what_a_view_looked_past_and_nothing_on_its_surfaces():
    angles = np.radians(np.arange(-45.0, 45.5, 1.0))
    ranges = 3.0 / np.cos(angles)  # a wall at x = 3 m
    ranges[np.abs(np.degrees(angles) + 30.0) < 3.0] = np.nan  # a 5 deg gap in the returns
    seer = make_scan(0.0, ranges, angles, range_max=LIDAR_RANGE, max_laser_range=LIDAR_RANGE)
    gap = 3.0 * np.array([1.0, np.tan(np.radians(-30.0))])
    points = np.array([(2.0, 0.5), (2.85, -0.8), (3.0, 0.5), (3.0, 2.9), (2.9, 0.2), (3.6, 0.0), 0.5 * gap, (4.0, 5.0),
                       (2.0, 0.5), (2.0, 0.0)])
    facing = np.tile([-1.0, 0.0], (len(points), 1))  # surfaces facing the seer
    facing[-2] = (0.0, 0.0)  # an isolated return: no surface to tell
    facing[-1] = (0.0, 1.0)  # the end of a surface that runs on towards the wall, seen edge-on
    seen = seen_through(points, facing, np.zeros(len(points), dtype=np.int64), Seers([rays(seer)], [seer.origin]), margin=0.2)
    # in front of the wall; 0.15 m in front; on it, head-on and at a glancing 44 deg; within the
    # margin; behind it; in the gap of the returns; outside the field of view; the last two
    assert seen.tolist() == [True, False, False, False, False, False, False, False, False, False]
    moved_on = make_scan(0.0, ranges, angles + 0.3, range_max=LIDAR_RANGE, max_laser_range=LIDAR_RANGE)
    assert seen_through(points[:1], facing[:1], np.array([1]), Seers([rays(moved_on), rays(seer)], [moved_on.origin, seer.origin]), margin=0.2).tolist() == [True]  # per-point seers


def legs(x, y) -> list:
    """A person at a 2D LiDAR's height: two legs 12 cm across."""
    return box(x - 0.06, y - 0.19, x + 0.06, y - 0.07) + box(x - 0.06, y + 0.07, x + 0.06, y + 0.19)


def test_small_objects_are_people_and_boxes_not_walls_seen_at_any_angle():
    # A corridor wall 1 m to the side, seen up to 10 m along it (at a glancing 6 deg), a person
    # 2 m ahead and a 1.2 m wide cabinet face 5 m ahead.
    walls = [((-1, 1), (20, 1))] + legs(2.0, 0.0) + [((5, -1.0), (5, -2.2))]
    scan = make_scan(0.0, ray_cast(walls, np.zeros(3)), azimuths(), range_max=LIDAR_RANGE, max_laser_range=LIDAR_RANGE)
    small = small_objects(scan, max_extent=0.8)
    # where beams hit the wall over 10 deg from along it (beyond 5.8 m); farther, they hit it too
    # far apart (over 0.5 m) to give a normal, and a return without one is never seen through
    on_wall = (np.abs(scan.points[:, 1] - 1.0) < 0.01) & scan.normals.any(axis=1)
    on_person = (np.abs(scan.points[:, 0] - 2.0) < 0.1) & (np.abs(scan.points[:, 1]) < 0.3)
    assert on_wall.sum() > 50 and not small[on_wall].any()
    assert on_person.sum() >= 4 and small[on_person].all()
    assert not small[np.abs(scan.points[:, 0] - 5.0) < 0.01].any()


def test_people_walking_along_a_corridor_do_not_drag_the_estimate_with_them():
    rng = np.random.default_rng(1)
    walls = (wall_with_doors(-2, 40, 1.2, 0.5, every=7.0) + wall_with_doors(-2, 40, -1.2, -0.5, every=8.0, first=4.0)
             + [((-2, -1.2), (-2, 1.2))])  # few doors: little else fixes the motion along it
    walkers = [(3.0, 0.75, 0.05), (6.0, -0.75, 0.03), (24.0, 0.75, -0.08)]  # (x, y, m per scan)
    truth = drive([(0, 0), (25, 0)], step=0.1)
    odom = odometry(truth, rng)
    scans = [ray_cast(walls + [s for x, y, v in walkers for s in legs(x + v * k, y)], pose) + rng.normal(0, 0.01, len(azimuths()))
             for k, pose in enumerate(truth)]
    along = {}
    for margin in (SlamConfig().seen_through_margin, np.inf):
        slam = Slam(dataclasses.replace(SlamConfig(), seen_through_margin=margin))
        for k, ranges in enumerate(scans):
            slam.add_scan(0.1 * k, ranges, angle_min=AZIMUTH_MIN, angle_increment=AZIMUTH_INCREMENT, odom_pose=odom[k],
                          range_max=LIDAR_RANGE)
        _, path = slam.path()
        along[margin] = np.abs(path[:, 0] - truth[:, 0]).max()
    assert along[np.inf] > 0.5  # matched with the people in the local map, it walks with them
    assert along[SlamConfig().seen_through_margin] < 0.25


def test_a_reading_of_range_max_is_no_return_as_many_drivers_write_it():
    scan = make_scan(0.0, np.array([2.0, 8.0, 7.99, np.inf, 9.0]), np.radians([-20.0, -10.0, 0.0, 10.0, 20.0]),
                     range_max=8.0, max_laser_range=10.0)
    np.testing.assert_allclose(np.hypot(*scan.points.T), [2.0, 7.99])  # 9 m is beyond range_max: invalid
    np.testing.assert_allclose(np.hypot(*scan.free_ends.T), [8.0, 8.0])  # the 8.0 and the +inf: free to 8 m
    single = make_scan(0.0, np.array([5.6, 2.0], dtype=np.float32), np.radians([0.0, 10.0]), range_max=5.6,
                       max_laser_range=10.0)  # float32 readings, as a LaserScan holds them
    assert len(single.points) == 1 and len(single.free_ends) == 1


def test_no_return_clears_free_space_up_to_range_max_and_nan_does_not():
    slam = Slam()
    angles = np.radians([-30.0, 0.0, 30.0] + list(np.linspace(-90, 90, 60)))
    ranges = np.r_[np.inf, np.nan, np.inf, np.full(60, 2.0)]  # a 2 m circle of returns ...
    ranges[3 + 25 : 3 + 35] = np.inf  # ... with a gap straight ahead
    result = slam.add_scan(0.0, ranges, angles, odom_pose=(0.0, 0.0, 0.0), range_max=5.0)
    assert result.accepted
    grid = slam.occupancy_grid()
    p, seen = grid.probabilities(), grid.observed

    def cell(x, y):
        c = np.floor((np.array([x, y]) - grid.origin) / grid.resolution).astype(int)
        return c[1], c[0]

    along_30 = [cell(r * np.cos(np.radians(30)), r * np.sin(np.radians(30))) for r in (1.03, 3.07, 4.77)]
    assert all(seen[c] and p[c] < 0.5 for c in along_30)  # +inf clears to range_max ...
    assert not seen[cell(5.5 * np.cos(np.radians(30)), 5.5 * np.sin(np.radians(30)))]  # ... and no farther
    gap = cell(3.07 * np.cos(angles[3 + 30]), 3.07 * np.sin(angles[3 + 30]))
    assert seen[gap] and p[gap] < 0.5  # the +inf gap ahead is free
    assert p[cell(2.0 * np.cos(np.radians(-60)), 2.0 * np.sin(np.radians(-60)))] > 0.5  # a return
    assert not seen[cell(2.5 * np.cos(np.radians(-100)), 2.5 * np.sin(np.radians(-100)))]  # never looked


def test_a_scan_swept_while_the_robot_moved_is_deskewed_onto_its_start_pose():
    room, mount, start = box(-4, -3, 6, 5), np.array([0.2, 0.05, 0.1]), np.array([0.5, 0.3, 0.4])
    angles = azimuths()
    sweep = np.linspace(0.0, 0.1, len(angles))  # s: a 10 Hz LiDAR's half turn
    motion = np.column_stack([1.0 * sweep, 0.1 * sweep, 1.0 * sweep])  # 1 m/s, turning 1 rad/s
    sensor_at_beam = compose(compose(start, motion), mount)
    ranges = np.array([ray_cast(room, p, np.array([a]))[0] for p, a in zip(sensor_at_beam, angles)])
    ranges[[10, 11]] = np.nan, 0.0  # no point: kept as they are
    fixed, turned = deskewed(ranges, angles, mount, motion, range_min=0.05)
    # every return as the sensor at the start pose sees its wall point: the same range along
    # the turned beam
    truth = ray_cast(room, compose(start, mount), turned)
    point = np.isfinite(ranges) & (ranges > 0.05)
    np.testing.assert_allclose(fixed[point], truth[point], atol=1e-9)
    as_if_still = ray_cast(room, compose(start, mount), angles)
    assert np.abs(ranges[point] - as_if_still[point]).max() > 0.1  # as swept: 10 cm and 6 deg off
    assert np.isnan(fixed[10]) and fixed[11] == 0.0 and np.all(np.diff(turned) > 0)


def test_a_full_turn_scan_deskewed_while_turning_is_taken():
    # a 5 Hz 360-degree LiDAR on a robot turning at 2.84 rad/s (a TurtleBot's most): its beams,
    # deskewed, span the turn and the 0.57 rad the robot turned during the sweep
    room, mount = box(-4, -3, 6, 5), np.zeros(3)
    angles = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    sweep = np.linspace(0.0, 0.2, len(angles))
    motion = np.column_stack([0.0 * sweep, 0.0 * sweep, 2.84 * sweep])
    ranges = np.array([ray_cast(room, (0.0, 0.0, m), np.array([a]))[0] for a, m in zip(angles, motion[:, 2])])
    fixed, turned = deskewed(ranges, angles, mount, motion)
    assert np.ptp(turned) > 2.0 * np.pi + 0.5
    slam = Slam()
    assert slam.add_scan(0.0, fixed, turned, odom_pose=(0.0, 0.0, 0.0)).status == "keyframe"


def test_save_and_resume_continue_exactly_like_an_uninterrupted_run(tmp_path):
    truth = drive([(1, 1), (19, 1), (19, 11), (1, 11), (1, 1), (8, 1)], step=0.3)
    odom = odometry(truth, np.random.default_rng(7), trans_sigma=0.02, rot_sigma=0.01, rot_bias=0.01)
    whole = Slam()
    run(whole, RING, truth, odom, np.random.default_rng(8))
    first = Slam()
    rng = np.random.default_rng(8)
    half = len(truth) // 2
    run(first, RING, truth, odom, rng, stop=half)
    first.occupancy_grid()
    assert first.odometry_calibration != (1.0, 0.0)  # the odometry's calibration is part of the state
    first.save_state(tmp_path / "state.npz")
    resumed = Slam.load_state(tmp_path / "state.npz")
    results = run(resumed, RING, truth, odom, rng, start=half)
    assert sum(len(r.loop_closures) for r in results) > 0  # the continuation closes the loop
    np.testing.assert_allclose(resumed.path()[1], whole.path()[1], atol=1e-9)
    np.testing.assert_array_equal(resumed.path()[0], whole.path()[0])
    np.testing.assert_allclose(resumed.occupancy_grid().log_odds, whole.occupancy_grid().log_odds, atol=1e-4)


def test_a_resumed_map_goes_on_from_a_given_pose_after_the_odometry_restarted(tmp_path, caplog):
    # A new session on a saved map: the robot rebooted (its odometry starts at zero) somewhere
    # along the ring, and the pose it is given is 0.3 m and 5 deg off.
    first = drive([(1, 1), (19, 1), (19, 11), (1, 11), (1, 1)], step=0.3)
    mapped = Slam()
    run(mapped, RING, first, odometry(first, np.random.default_rng(3), rot_bias=0.005), np.random.default_rng(4))
    mapped.save_state(tmp_path / "state.npz")
    second = drive([(19, 3), (19, 11), (6, 11)], step=0.3)
    odom = odometry(second, np.random.default_rng(5), rot_bias=0.005)
    odom = compose(inverse(odom[0]), odom)  # its own frame, from where it restarted

    def go_on(slam):
        rng, t0 = np.random.default_rng(6), 0.1 * len(first)
        for k, (pose, o) in enumerate(zip(second, odom)):
            ranges = ray_cast(RING, pose) + rng.normal(0, 0.01, len(azimuths()))
            slam.add_scan(t0 + 0.1 * (k + 1), ranges, angle_min=AZIMUTH_MIN, angle_increment=AZIMUTH_INCREMENT,
                          odom_pose=o, range_max=LIDAR_RANGE)
        _, path = slam.path()
        return np.hypot(*(path[len(first):, :2] - second[:, :2]).T)

    resumed = Slam.load_state(tmp_path / "state.npz")
    resumed.restart_at(second[0] + (0.25, -0.15, np.radians(5)))
    assert not resumed._pending  # an old session's unconfirmed closures confirm nothing of the new one
    resumed.save_state(tmp_path / "restarted.npz")  # a restart not yet taken up is part of the state
    errors = go_on(resumed)
    assert errors.max() < 0.1 and errors.mean() < 0.05
    start = len(mapped.keyframes)  # the restart drives no distance: the loop closures' drift bound is not loosened
    assert resumed._keyframe_travel[start] == resumed._keyframe_travel[start - 1]
    np.testing.assert_allclose(go_on(Slam.load_state(tmp_path / "restarted.npz")), errors, atol=1e-9)
    assert go_on(Slam.load_state(tmp_path / "state.npz")).mean() > 3.0  # without the pose it is lost
    lost = Slam.load_state(tmp_path / "state.npz")
    lost.restart_at(second[0] + (4.0, 0.0, 0.0))  # outside the building: nothing there to match
    with caplog.at_level(logging.WARNING, logger="s2l_slam.slam.slam"):
        go_on(lost)
    assert "the first keyframe since restart_at, has no trusted match on the map" in caplog.text
    caplog.clear()
    elsewhere = Slam.load_state(tmp_path / "state.npz")
    elsewhere.restart_at((60.0, 60.0, 0.0))  # nothing mapped within reach: the pose given it is
    with caplog.at_level(logging.WARNING, logger="s2l_slam.slam.slam"):
        result = elsewhere.add_scan(100.0, ray_cast(RING, (10.0, 1.0, 0.0)), angle_min=AZIMUTH_MIN,
                                    angle_increment=AZIMUTH_INCREMENT, odom_pose=(0.0, 0.0, 0.0), range_max=LIDAR_RANGE)
    np.testing.assert_allclose(result.pose, (60.0, 60.0, 0.0), atol=1e-6)
    assert result.accepted and "has no trusted match" in caplog.text


def test_a_new_map_starts_at_the_pose_given():
    slam = Slam()
    slam.restart_at((2.0, -1.0, 0.5))
    ranges = ray_cast(RING, (3.0, 1.0, 0.0))
    result = slam.add_scan(0.0, ranges, angle_min=AZIMUTH_MIN, angle_increment=AZIMUTH_INCREMENT,
                           odom_pose=(7.0, 7.0, 1.0), range_max=LIDAR_RANGE)
    np.testing.assert_allclose(result.pose, (2.0, -1.0, 0.5))


def test_a_pending_loop_closure_resumes_with_how_weakly_it_is_pinned(tmp_path):
    # Accepted after the resume, its factor must be as loose along its weakest direction as it
    # would have been without the interruption.
    truth = drive([(0, 0), (6, 0)], step=0.1)
    slam = Slam()
    run(slam, CORRIDOR, truth, truth, np.random.default_rng(9))
    match = MatchResult(np.array([1.0, 2.0, 0.3]), 0.9, 0.8, np.eye(3) * 1e-4, weakest_constraint=0.02,
                        weakest_direction=np.array([0.6, 0.8]))
    slam._pending = [_PendingClosure(len(slam.keyframes) - 1, 0, match, np.array([0.4, 0.0, 0.0]))]
    slam.save_state(tmp_path / "state.npz")
    (pending,) = Slam.load_state(tmp_path / "state.npz")._pending
    assert pending.match.weakest_constraint == 0.02
    np.testing.assert_array_equal(pending.match.weakest_direction, [0.6, 0.8])
    np.testing.assert_array_equal(pending.match.pose, match.pose)
    assert (pending.match.response, pending.match.inlier_fraction) == (0.9, 0.8)


def test_a_state_saved_in_format_1_resumes(tmp_path):
    # Format 1 (before runs of sparse scans were mapped) had keyframes only in the map.
    truth = drive([(0, 0), (8, 0)], step=0.1)
    odom = odometry(truth, np.random.default_rng(12))
    slam = Slam()
    run(slam, CORRIDOR, truth, odom, np.random.default_rng(13), stop=40)
    slam.occupancy_grid()
    slam.save_state(tmp_path / "state.npz")
    with np.load(tmp_path / "state.npz") as data:
        old = {k: data[k] for k in data.files
               if not k.startswith(("sparse_", "unmapped_", "map_")) and k != "kf_n_origins"}
    np.savez(tmp_path / "format1.npz", **{**old, "format": np.array(1)})
    resumed = [Slam.load_state(tmp_path / name) for name in ("state.npz", "format1.npz")]
    for s in resumed:
        run(s, CORRIDOR, truth, odom, np.random.default_rng(14), start=40)
    np.testing.assert_array_equal(resumed[0].path()[1], resumed[1].path()[1])
    np.testing.assert_array_equal(resumed[0].occupancy_grid().log_odds, resumed[1].occupancy_grid().log_odds)


def test_noisy_short_range_scans_with_many_no_returns():
    """Like scans predicted from sonar: 5 m range, 5 cm noise, half the beams +inf."""
    rng = np.random.default_rng(9)
    truth = drive([(1, 1), (19, 1), (19, 11), (1, 11), (1, 1), (6, 1)], step=0.15)
    odom = odometry(truth, rng, trans_sigma=0.01, rot_sigma=0.005, rot_bias=0.004)
    slam = Slam()
    for k, pose in enumerate(truth):
        ranges = ray_cast(RING, pose, max_range=5.0) + rng.normal(0, 0.05, len(azimuths()))
        ranges[rng.random(len(ranges)) < 0.5] = np.inf
        slam.add_scan(0.1 * k, ranges, azimuths(), odom_pose=odom[k], range_max=5.0)
    errors = position_errors(slam, truth)
    odom_errors = np.hypot(*(odom[:, :2] - truth[:, :2]).T)
    assert errors.mean() < 0.25 and errors.mean() < 0.2 * odom_errors.mean()


def test_a_sparse_scan_is_matched_with_a_wider_covariance_than_a_dense_one():
    # The same room seen by every beam and by every seventh one: a scan of m points counts as
    # min(m, I) * min(1, m / I) independent ones (I = match_independent_points), so the sparse
    # scan, which covers less of the room, must come out far less certain than the dense one.

    cfg = SlamConfig()
    room = box(-3, -2, 4, 3)
    ranges = ray_cast(room, (0.0, 0.0, 0.0))
    scans = {
        every: make_scan(0.0, ranges[::every], azimuths()[::every], LIDAR_RANGE, cfg.max_laser_range, 0.0,
                         (0.0, 0.0, 0.0), cfg.surface_max_point_gap)
        for every in (1, 7)
    }
    dense = scans[1]
    matcher = ScanMatcher(dense.points, dense.normals, cfg, cfg.search_linear_window)
    sigma = {}
    for every, scan in scans.items():
        m = matcher.match(scan.points, np.zeros(3), cfg.search_linear_window, cfg.search_angular_window)
        assert np.abs(m.pose).max() < 0.02
        sigma[every] = np.sqrt(np.diag(m.covariance))
    assert len(scans[7].points) < cfg.match_independent_points / 3
    # 181 points count as 100, 26 as 26 * 0.26 ~ 6.8: about sqrt(100 / 6.8) ~ 3.8 times the
    # standard deviation (counting each of the 26 once would give 2)
    assert (sigma[7] / sigma[1] > 3.0).all()


def sparse(ranges: np.ndarray, every: int = 6) -> np.ndarray:
    """Every `every`-th beam kept, the others no valid reading: a scan like a predicted one."""
    out = np.full_like(ranges, np.nan)
    out[::every] = ranges[::every]
    return out


def test_sparse_keyframes_count_in_proportion_in_the_local_map_and_close_no_loops():
    # A lap of the ring and the start of a second one with full scans, then 31-beam scans: the
    # local map reaches back past the sparse keyframes to a full map's worth of points, and the
    # sparse keyframes, too thin to tell a revisit from aliasing, close no loop.
    cfg = SlamConfig()
    rng = np.random.default_rng(8)
    lap = drive([(1, 1), (19, 1), (19, 11), (1, 11), (1, 1)], step=0.25)
    truth = np.vstack([lap, lap[:50]])
    blind = len(lap) + 30
    odom = odometry(truth, rng)
    slam = Slam(cfg)
    closures = []
    for k, pose in enumerate(truth):
        ranges = ray_cast(RING, pose) + rng.normal(0, 0.01, len(azimuths()))
        r = slam.add_scan(0.1 * k, sparse(ranges) if k >= blind else ranges, angle_min=AZIMUTH_MIN,
                          angle_increment=AZIMUTH_INCREMENT, odom_pose=odom[k], range_max=LIDAR_RANGE)
        closures += [k >= blind for _ in r.loop_closures]
        if k == blind - 1:
            n_full = len(slam.keyframes)
            assert slam._local_members() == list(range(n_full - cfg.scan_buffer_size, n_full))
    assert closures.count(False) > 0  # the full scans close on the first lap
    assert closures.count(True) == 0
    members = slam._local_members()
    points = np.array([len(slam.keyframes[k].points) for k in members])
    assert points[-1] < cfg.match_independent_points < points[0]  # sparse ones, then full ones
    assert len(members) > cfg.scan_buffer_size
    evidence = np.minimum(1.0, points / cfg.match_independent_points)
    assert evidence.sum() >= cfg.scan_buffer_size > evidence[1:].sum()


def test_runs_of_sparse_scans_are_mapped_but_never_move_the_estimate(tmp_path):
    # Full scans, then scans sure of only 8 beams (sideways, onto the corridor walls): each is
    # too sparse to match, but runs of them are drawn in the map at their odometry poses. A lone
    # sparse scan among full ones, here seeing a phantom 2.5 m away behind the walls, is not.
    truth = drive([(0, 0), (24, 0)], step=0.1)
    odom = odometry(truth, np.random.default_rng(10), trans_sigma=0.002, rot_sigma=0.0005)  # drawn by it
    blind, lone = 60, 30
    side = np.r_[0:4, 177:181]
    runs = {}
    for window in (0.0, 1.0):
        # This odometry has no systematic error, and 6 m of its random walk (all there is before
        # the sparse scans) would be taken for one (odometry.py; SLAM.md, Odometry): the walls 18 m
        # on would move by that. What is tested here is the sparse scans, on the odometry as given.
        slam = Slam(SlamConfig(sparse_map_window=window, calibrate_odometry=False))
        rng = np.random.default_rng(11)
        for k, pose in enumerate(truth):
            ranges = ray_cast(CORRIDOR, pose) + rng.normal(0, 0.01, len(azimuths()))
            if k >= blind or k == lone:
                few = np.full_like(ranges, np.nan)
                few[side] = 2.5 if k == lone else ranges[side]
                ranges = few
            result = slam.add_scan(0.1 * k, ranges, angle_min=AZIMUTH_MIN, angle_increment=AZIMUTH_INCREMENT,
                                   odom_pose=odom[k], range_max=LIDAR_RANGE)
            assert (result.status == "too_few_points") == (k >= blind or k == lone)
        runs[window] = slam
    np.testing.assert_array_equal(runs[0.0].path()[1], runs[1.0].path()[1])  # the estimate is the same
    np.testing.assert_array_equal(runs[0.0].poses, runs[1.0].poses)

    def occupied(slam):
        g = slam.occupancy_grid()
        rows, cols = np.nonzero(g.probabilities() >= 0.65)
        return g.origin + (np.column_stack([cols, rows]) + 0.5) * g.resolution

    without, with_sparse = occupied(runs[0.0]), occupied(runs[1.0])
    beyond = truth[blind, 0] + LIDAR_RANGE + 1.0  # farther than any full scan reached
    assert not (without[:, 0] > beyond).any()
    far = with_sparse[with_sparse[:, 0] > beyond]
    assert len(far) > 20  # the sparse runs drew the corridor walls ...
    assert wall_distance(far, CORRIDOR).max() < 0.1  # ... where they are
    assert not (np.hypot(with_sparse[:, 0] - truth[lone, 0], np.abs(with_sparse[:, 1]) - 2.5) < 0.3).any()

    slam = runs[1.0]  # the mapped sparse scans, and those not mapped yet, are part of the state
    few = np.full(len(azimuths()), np.nan)
    few[side] = 2.0
    for stamp in (40.0, 40.1):  # well after the others: 16 returns waiting
        slam.add_scan(stamp, few, azimuths(), odom_pose=odom[-1], range_max=LIDAR_RANGE)
    slam.save_state(tmp_path / "state.npz")
    resumed = Slam.load_state(tmp_path / "state.npz")
    before = slam.occupancy_grid().log_odds.copy()
    for s in (slam, resumed):
        s.add_scan(40.2, few, azimuths(), odom_pose=odom[-1], range_max=LIDAR_RANGE)
    assert not np.array_equal(slam.occupancy_grid().log_odds, before)  # the third one completes a run
    np.testing.assert_array_equal(resumed.occupancy_grid().log_odds, slam.occupancy_grid().log_odds)


def test_sparse_scans_standing_still_are_drawn_once_like_a_keyframe():
    # 10 s at rest, 8 returns a scan: runs complete every third scan, but only the first one is
    # a new view (as for keyframes: no travel, under keyframe_time_interval); each cell of it
    # counts once, so no return is burned into the map by repetition.
    slam = Slam()
    few = np.full(len(azimuths()), np.nan)
    few[np.r_[0:4, 177:181]] = 2.0
    for k in range(99):
        slam.add_scan(0.1 * k, few, azimuths(), odom_pose=(0.0, 0.0, 0.0), range_max=LIDAR_RANGE)
    assert slam.occupancy_grid().log_odds.max() == pytest.approx(log_odds(SlamConfig().hit_probability))


def test_a_large_loop_correction_needs_confirmation_from_farther_on():
    # The same 1 m correction, as aliasing would repeat it: from the very next keyframe it is not
    # confirmed (that keyframe sees nearly the same scan), from one 0.5 m further on it is.

    rng = np.random.default_rng(9)
    truth = drive([(0, 0), (6, 0)], step=0.1)
    slam = Slam()
    run(slam, CORRIDOR, truth, truth, rng)
    slam._pending = []
    correction = np.array([1.0, 0.0, 0.0])
    offered = {}
    slam._verified_closure = lambda j, scan, pose: offered.get(j)
    newest = len(slam.keyframes) - 1
    first = newest - 4
    for j in (first, first + 1, newest):
        match = MatchResult(np.zeros(3), 0.9, 0.9, np.eye(3) * 1e-4)
        offered[j] = _PendingClosure(j, 0, match, correction)
    travel = np.array(slam._keyframe_travel)
    assert travel[first + 1] - travel[first] < slam.config.loop_confirmation_travel <= travel[newest] - travel[first]
    assert slam._close_loops(first, None, None) == ()  # pending
    assert slam._close_loops(first + 1, None, None) == ()  # its neighbour does not confirm it
    closures = slam._close_loops(newest, None, None)
    assert [c.keyframe for c in closures] == [first, first + 1, newest]


def test_loop_candidates_skip_thin_submaps_and_the_next_one_is_tried():
    # A lap of the ring whose first stretch is seen by 31-beam scans, then the start again with
    # full ones: the sparse submaps near the start are no candidates. Of two candidates, the
    # nearest failing to match, the second is taken; with one candidate allowed, none is.

    rng = np.random.default_rng(10)
    lap = drive([(1, 1), (19, 1), (19, 11), (1, 11), (1, 1)], step=0.25)
    truth = np.vstack([lap, lap[:40]])
    slam = Slam(dataclasses.replace(SlamConfig(), do_loop_closing=False))
    for k, pose in enumerate(truth):
        ranges = ray_cast(RING, pose) + rng.normal(0, 0.01, len(azimuths()))
        slam.add_scan(0.1 * k, sparse(ranges) if k < 40 else ranges, angle_min=AZIMUTH_MIN,
                      angle_increment=AZIMUTH_INCREMENT, odom_pose=truth[k], range_max=LIDAR_RANGE)
    j = len(slam.keyframes) - 1
    pose = slam.graph.poses[j]
    size = slam.config.scan_buffer_size
    sparse_chunks = {c for c in range(j // size) if len(slam.keyframes[c * size].points) < 100}
    candidates = slam._loop_candidates(j, pose)
    slam.config = dataclasses.replace(slam.config, loop_submap_minimum_fill=0.0, loop_max_candidates=100)
    everything = slam._loop_candidates(j, pose)
    assert sparse_chunks & set(everything) and not sparse_chunks & set(candidates)
    assert len(candidates) == 2

    def submap(chunk):
        good = chunk == candidates[1]
        relative = between(slam.graph.poses[chunk * size], pose)
        match = MatchResult(relative, 0.9 if good else 0.1, 0.9, np.eye(3) * 1e-4)
        return SimpleNamespace(matcher=SimpleNamespace(match=lambda *args, **kwargs: match))

    slam._submap = submap
    slam._saw_free = lambda *args: True  # these matches are made up: the view rule has its own test
    for n_candidates, anchor in ((2, candidates[1] * size), (1, None)):
        slam.config = dataclasses.replace(SlamConfig(), loop_max_candidates=n_candidates)
        closure = slam._verified_closure(j, slam.keyframes[j], pose)
        assert (closure and closure.anchor) == anchor


def test_a_match_reports_how_little_its_points_pin_their_weakest_direction():
    # A corridor's side walls pin nothing along it; an end wall does, in the share of the points
    # it holds (the normals are axis-aligned, so the share is exact).

    xs = np.arange(-5.0, 5.0, 0.05)
    sides = np.vstack([np.c_[xs, np.full_like(xs, 1.0)], np.c_[xs, np.full_like(xs, -1.0)]])
    ys = np.arange(-1.0, 1.0, 0.05)
    end = np.c_[np.full_like(ys, 5.0), ys]
    normals = np.vstack([np.tile([0.0, 1.0], (len(sides), 1)), np.tile([-1.0, 0.0], (len(end), 1))])
    for points, share in ((sides, 0.0), (np.vstack([sides, end]), len(end) / (len(sides) + len(end)))):
        matcher = ScanMatcher(points, normals[: len(points)], SlamConfig(), 0.5)
        m = matcher.match(points, (0.0, 0.0, 0.0), 0.5, 0.1)
        assert m.weakest_constraint == pytest.approx(share, abs=1e-6)
        assert abs(m.weakest_direction[0]) == pytest.approx(1.0)  # along the corridor


def test_the_likelihood_field_is_the_clipped_smear_and_each_level_the_maximum_of_its_blocks():
    points = np.random.default_rng(3).uniform(-4.0, 4.0, (300, 2)) * (1.0, 0.4)
    field = LikelihoodField(points, 0.1, 0.1, margin=3.2, n_levels=4)
    hits = np.zeros(field.shape, np.float32)
    cells = np.floor((points - field.origin) / 0.1).astype(int)
    hits[cells[:, 1], cells[:, 0]] = 1.0
    delta = np.zeros((9, 9), np.float32)
    delta[4, 4] = 1.0
    one_point = gaussian_filter(delta, 1.0, truncate=GAUSSIAN_TRUNCATE).max()  # a lone point scores 1
    smear = gaussian_filter(hits, 1.0, truncate=GAUSSIAN_TRUNCATE)
    np.testing.assert_allclose(field.levels[0], np.minimum(smear / one_point, 1.0), rtol=1e-6, atol=1e-7)
    for h, level in enumerate(field.levels):
        d = 2**h
        padded = np.pad(field.levels[0], ((0, d - 1), (0, d - 1)))
        np.testing.assert_array_equal(level, sliding_window_view(padded, (d, d)).max(axis=(-2, -1)))


def test_points_with_nothing_near_them_neither_pull_the_match_nor_count_as_inliers():
    # An L of walls, and a scan of it shifted by (3, -2) cm with as many points again out in empty space.
    xs = np.arange(0.0, 4.0, 0.05)
    walls = np.vstack([np.c_[xs, np.zeros_like(xs)], np.c_[np.zeros_like(xs), xs]])
    normals = np.vstack([np.tile([0.0, 1.0], (len(xs), 1)), np.tile([1.0, 0.0], (len(xs), 1))])
    stray = np.c_[np.full(len(walls), 9.0), np.linspace(-3.0, 3.0, len(walls))]
    scan = np.vstack([walls + (0.03, -0.02), stray])
    m = ScanMatcher(walls, normals, SlamConfig(), 0.5).match(scan, (0.0, 0.0, 0.0), 0.5, 0.1)
    np.testing.assert_allclose(m.pose, (-0.03, 0.02, 0.0), atol=2e-3)
    assert m.inlier_fraction == pytest.approx(0.5, abs=0.01)


def test_a_search_reports_a_best_pose_on_its_window_s_edge():
    # An L of walls and a scan of it: offset within the window, the search finds the offset
    # inside; offset beyond it (or turned beyond it), the best it can do is the window's edge.
    xs = np.arange(0.0, 4.0, 0.05)
    walls = np.vstack([np.c_[xs, np.zeros_like(xs)], np.c_[np.zeros_like(xs), xs]])
    normals = np.vstack([np.tile([0.0, 1.0], (len(xs), 1)), np.tile([1.0, 0.0], (len(xs), 1))])
    matcher = ScanMatcher(walls, normals, SlamConfig(), 0.5)
    assert not matcher.match(walls, (0.3, -0.2, 0.1), 0.5, 0.2).on_window_edge
    assert matcher.match(walls, (0.9, 0.0, 0.0), 0.5, 0.2).on_window_edge
    assert matcher.match(walls, (0.0, 0.0, 0.3), 0.5, 0.2).on_window_edge


def _north_then_east():
    """A drive north, then east through RING, mapped without loop closures: (the SLAM, now with
    the default config and the first keyframe's submap as the only loop candidate, the last
    keyframe's index, its pose, the first keyframe's pose, facing north)."""
    truth = drive([(1, 1), (1, 11), (19, 11)], step=0.25)
    slam = Slam(dataclasses.replace(SlamConfig(), do_loop_closing=False))
    run(slam, RING, truth, truth, np.random.default_rng(11))
    slam.config = SlamConfig()
    slam._loop_candidates = lambda j, pose: [0]
    slam._saw_free = lambda *args: True  # the matches of these tests are made up, far from that submap
    j = len(slam.keyframes) - 1
    anchor = slam.graph.poses[0]
    assert abs(wrap_angle(anchor[2] - np.pi / 2)) < 0.05
    return slam, j, slam.graph.poses[j], anchor


def test_a_loop_closure_may_not_move_a_keyframe_far_along_a_direction_few_of_its_points_pin():
    # The submap's first keyframe faces north, so the match's weakest direction, the submap's x,
    # is north in the map. A 1 m correction along it is aliasing's signature when under
    # match_minimum_constraint of the points pin it; across it, within
    # match_maximum_weak_correction, or well pinned, the closure stands.

    slam, j, pose, anchor = _north_then_east()

    def verified(correction, constraint) -> bool:
        matched = between(anchor, pose + np.array([*correction, 0.0]))
        m = MatchResult(matched, 0.9, 0.9, np.eye(3) * 1e-4, weakest_constraint=constraint,
                        weakest_direction=np.array([1.0, 0.0]))
        slam._submap = lambda chunk: SimpleNamespace(matcher=SimpleNamespace(match=lambda *args, **kwargs: m))
        slam._pass_match = lambda *args: m  # the whole pass agrees
        return slam._verified_closure(j, slam.keyframes[j], pose) is not None

    weak = slam.config.match_minimum_constraint / 2
    assert not verified((0.0, 1.0), weak)
    assert verified((1.0, 0.0), weak)
    assert verified((0.0, 0.25), weak)
    assert verified((0.0, 1.0), 2 * slam.config.match_minimum_constraint)


def test_a_large_loop_correction_must_hold_in_the_submap_s_whole_pass_which_else_closes_the_loop():
    # Along a corridor and back, the truth for odometry: a submap of the way out sees a few
    # metres of it; a scan looking back along it can land metres off as well (it shares only
    # the side walls), and its match then claims a correction the pass it belongs to refutes.
    truth = drive([(0, 0), (20, 0), (8, 0)], step=0.25)
    slam = Slam(dataclasses.replace(SlamConfig(), do_loop_closing=False))
    run(slam, CORRIDOR, truth, truth, np.random.default_rng(12))
    slam.config = SlamConfig()
    j = len(slam.keyframes) - 1
    pose = slam.graph.poses[j]
    assert pose[0] < 9.0 and abs(abs(pose[2]) - np.pi) < 0.05  # on the way back, facing it
    way_out = next(k for k in range(j) if slam.graph.poses[k, 0] > 8.0)
    chunk = way_out // slam.config.scan_buffer_size
    anchor = slam.graph.poses[chunk * slam.config.scan_buffer_size]
    slam._loop_candidates = lambda j, pose: [chunk]

    def closure(estimate, claimed):
        m = MatchResult(between(anchor, claimed), 0.9, 0.9, np.eye(3) * 1e-4, weakest_constraint=0.3)
        slam._submap = lambda chunk: SimpleNamespace(matcher=SimpleNamespace(match=lambda *args, **kwargs: m))
        found = slam._verified_closure(j, slam.keyframes[j], estimate)
        return found, m, compose(anchor, found.match.pose)

    # aliased: the submap's match 1 m off along the corridor; the pass's, where the robot is
    found, claimed, world = closure(pose, pose + np.array([1.0, 0.0, 0.0]))
    true_pose = truth[round(slam.keyframes[j].stamp / 0.1)]
    assert found.match is not claimed and np.hypot(*(world[:2] - true_pose[:2])) < 0.1
    # drifted: the estimate 0.5 m off, which the submap's match corrects and the pass confirms
    found, claimed, world = closure(pose + np.array([0.5, 0.0, 0.0]), pose)
    assert found.match is claimed
    # a pass of sparse keyframes alone has nothing to say
    slam._evidence = lambda k: 0.5
    found, claimed, _ = closure(pose, pose + np.array([1.0, 0.0, 0.0]))
    assert found.match is claimed


def _in_map(covariance: np.ndarray, heading: float) -> np.ndarray:
    """An (x, y, theta) covariance in the frame of a pose with `heading`, in the map frame."""
    c, s = np.cos(heading), np.sin(heading)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rot @ covariance @ rot.T


def _loop_factor_in_map(covariance, constraint) -> np.ndarray:
    """The covariance (map frame) of the factor a loop closure adds for the last keyframe of a
    drive north, then east through RING, matched by the submap of the first keyframe (facing
    north, a quarter turn from the last) with `covariance` in the submap's frame, its weakest
    direction the submap's x pinned by `constraint` of the points' normals."""
    slam, j, pose, anchor = _north_then_east()
    assert abs(pose[2]) < 0.05
    m = MatchResult(between(anchor, pose + np.array([0.05, 0.05, 0.0])), 0.9, 0.9, covariance,
                    weakest_constraint=constraint, weakest_direction=np.array([1.0, 0.0]))
    slam._submap = lambda chunk: SimpleNamespace(matcher=SimpleNamespace(match=lambda *args, **kwargs: m))
    assert slam._close_loops(j, slam.keyframes[j], pose)
    _, kind, i, k, measurement, factor_covariance, _ = slam.graph.factor_rows[-1]
    assert (kind, i, k) == (LOOP, 0, j)
    return _in_map(factor_covariance, compose(anchor, measurement)[2]), _in_map(covariance, anchor[2])


def test_a_loop_closure_pins_the_keyframe_in_the_map_where_its_match_pins_it():
    # The match's covariance is in the submap's frame; the factor's, in the keyframe's. In the
    # map both must say the same: here, certain north, less so east. With the submap's x pinned
    # by under match_minimum_constraint of the points (where aliasing hides), the factor leaves
    # north to the rest of the graph (1 m more variance) and pins east as the match does.
    pinned_north = np.diag([2.5e-5, 8e-4, 1e-4])
    factor, match = _loop_factor_in_map(pinned_north, 0.5)
    assert match[1, 1] == pytest.approx(2.5e-5, rel=0.01)
    assert factor == pytest.approx(match, abs=1e-9)
    factor, match = _loop_factor_in_map(pinned_north, SlamConfig().match_minimum_constraint / 2)
    assert factor[1, 1] == pytest.approx(match[1, 1] + 1.0, rel=1e-3)
    assert factor[0, 0] == pytest.approx(match[0, 0], rel=1e-3) and factor[2, 2] == pytest.approx(match[2, 2])


def _front_end_pose_after(shift, constraint, odometry=True, direction=(1.0, 0.0), previous_odometry=True,
                          turn=0.0, inliers=0.9, on_edge=False):
    """Where the last scan of a drive north through RING ends up, relative to where it was
    expected, when scan matching finds it `shift` (map frame) and `turn` (rad) off that, with
    `inliers` of its points matched and its weakest direction `direction` (map frame) pinned by
    `constraint` of the points' normals, its search's best pose on the window's edge if
    `on_edge`. previous_odometry=False: the scan before it comes without odometry, so the last
    one is predicted at constant velocity."""

    rng = np.random.default_rng(12)
    truth = drive([(1, 1), (1, 4)], step=0.1)
    # The match is made up: its pose need not put the scan's points on the map, so none of
    # them may count as seen through there.
    slam = Slam(dataclasses.replace(SlamConfig(), seen_through_margin=np.inf))
    run(slam, RING, truth, truth if odometry else None, rng, stop=len(truth) - 2)
    run(slam, RING, truth, truth if odometry and previous_odometry else None, rng, start=len(truth) - 2, stop=len(truth) - 1)
    previous = slam.path()[1][-1]
    expected = compose(previous, between(truth[-2], truth[-1])) if odometry else previous
    m = MatchResult(expected + np.array([*shift, turn]), 0.9, inliers, np.eye(3) * 1e-6, weakest_constraint=constraint,
                    weakest_direction=np.array(direction), on_window_edge=on_edge)
    slam._local_matcher = lambda window, near=None: SimpleNamespace(match=lambda *args, **kwargs: m)
    return run(slam, RING, truth, truth if odometry else None, rng, start=len(truth) - 1)[0].pose - expected


def test_scan_matching_may_not_move_the_pose_far_from_odometry_along_a_direction_few_points_pin():
    # The same rule in the front end: a scan whose match would move it 0.6 m along the map's x,
    # its weakest direction, pinned by under match_minimum_constraint of the points' normals,
    # keeps odometry's pose; moved across it, or well pinned, it follows the match. Without
    # odometry there is no evidence to hold it to. The robot faces north, so a direction taken
    # in its frame instead of the map's would be caught.
    cfg = SlamConfig()
    weak = (cfg.match_unobserved_constraint + cfg.match_minimum_constraint) / 2
    # (The scan is a keyframe: the graph update may move it by a centimetre or so.)
    assert np.abs(_front_end_pose_after((0.6, 0.0), weak)).max() < 0.02
    assert _front_end_pose_after((0.0, 0.6), weak)[1] == pytest.approx(0.6, abs=0.01)
    assert _front_end_pose_after((0.6, 0.0), 2 * cfg.match_minimum_constraint)[0] == pytest.approx(0.6, abs=0.01)
    assert _front_end_pose_after((0.6, 0.0), weak, odometry=False)[0] == pytest.approx(0.6, abs=0.01)


def test_scan_matching_leaves_an_unobserved_direction_to_odometry():
    # Pinned by under match_unobserved_constraint, the weakest direction (the map's x; the robot
    # faces north) is not observed: however small the match's move along it, the pose keeps
    # odometry's prediction there and takes the match's correction across it. Pinned a little
    # more, a small move along it stands. Without odometry the motion so far holds the pose
    # along it instead: the map frame is then the first scan's, so its x is the way the robot
    # drove, and the pose keeps the scan's 0.1 m step where the made-up match stood still.
    cfg = SlamConfig()
    unobserved = cfg.match_unobserved_constraint / 2
    np.testing.assert_allclose(_front_end_pose_after((0.05, 0.05), unobserved)[:2], [0.0, 0.05], atol=1e-3)
    pinned = (cfg.match_unobserved_constraint + cfg.match_minimum_constraint) / 2
    np.testing.assert_allclose(_front_end_pose_after((0.05, 0.05), pinned)[:2], [0.05, 0.05], atol=1e-3)
    np.testing.assert_allclose(_front_end_pose_after((0.05, 0.05), unobserved, odometry=False)[:2], [0.1, 0.05], atol=2e-3)
    np.testing.assert_allclose(_front_end_pose_after((0.05, 0.05), pinned, odometry=False)[:2], [0.05, 0.05], atol=1e-3)
    # Predicted at constant velocity (the scan before had no odometry), the prediction is no
    # evidence to keep.
    np.testing.assert_allclose(_front_end_pose_after((0.05, 0.05), unobserved, previous_odometry=False)[:2], [0.05, 0.05], atol=1e-3)
    # Only the component along the direction goes, here one 30 deg off the map's x.
    d = np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)])
    shift = np.array([0.05, 0.02])
    np.testing.assert_allclose(_front_end_pose_after(shift, unobserved, direction=d)[:2], shift - (shift @ d) * d, atol=1e-3)


def test_a_sparse_scan_matched_far_from_odometry_keeps_odometry_s_pose():
    # Found on a generated world: the first predicted scan out of a smoke room, 25 points, was
    # matched 23 deg off odometry's heading, and the estimate never came back. A scan with under
    # match_independent_points matched points (here 30 % of about 180) whose match lies beyond
    # the gate from odometry's prediction keeps the prediction; a small correction it still
    # makes, and a full scan may overrule odometry by as much (wheel slip).
    assert abs(_front_end_pose_after((0.0, 0.0), 0.5, turn=0.4, inliers=0.3)[2]) < 0.005
    assert _front_end_pose_after((0.0, 0.0), 0.5, turn=0.01, inliers=0.3)[2] == pytest.approx(0.01, abs=0.002)
    assert _front_end_pose_after((0.0, 0.0), 0.5, turn=0.4)[2] == pytest.approx(0.4, abs=0.01)


def test_a_match_refined_out_of_the_search_window_keeps_odometry_s_pose():
    # Found on a generated world: a predicted scan of 23 points, 6 of them on one wall, was
    # searched 13 deg off odometry's heading and then refined to 39 deg off; fused with
    # odometry along the correlations of its broad covariance, it moved the estimate 0.75 m back
    # along the path. The refinement only polishes the search's pose: a match outside the
    # searched window keeps odometry's pose, even a full, well-pinned one; just inside, it
    # stands; without odometry, too (around the motion so far, 0.1 m along the map's x, which
    # is then the first scan's frame).
    cfg = SlamConfig()
    assert abs(_front_end_pose_after((0.0, 0.0), 0.5, turn=cfg.search_angular_window + 0.05)[2]) < 0.005
    assert np.abs(_front_end_pose_after((0.0, cfg.search_linear_window + 0.05), 0.5)).max() < 0.02
    inside = cfg.search_linear_window - 0.05
    assert _front_end_pose_after((0.0, inside), 0.5)[1] == pytest.approx(inside, abs=0.01)
    beyond = cfg.search_linear_window + 0.05
    assert _front_end_pose_after((0.0, beyond), 0.5, odometry=False)[1] == pytest.approx(0.0, abs=0.01)
    assert _front_end_pose_after((0.0, inside), 0.5, odometry=False)[1] == pytest.approx(inside, abs=0.01)


def test_a_sparse_match_whose_search_peaked_on_the_window_s_edge_keeps_odometry_s_pose():
    # Found on a generated world: a fused scan of 20 points on two short parallel walls, 11 s
    # after the last keyframe and half a turn later (so odometry's covariance let it through),
    # was searched to the window's edge, 0.6 m and 18 deg off odometry, and the estimate stayed
    # 24 deg off for the rest of the run. A peak on the edge is no peak: a sparse scan (30 % of
    # its points matched) keeps odometry's pose, however small the correction; found inside the
    # window, the same match stands. A full scan on the edge may still overrule odometry (wheel
    # slip), and without odometry there is nothing better to keep.
    assert abs(_front_end_pose_after((0.0, 0.0), 0.5, turn=0.01, inliers=0.3, on_edge=True)[2]) < 0.002
    assert _front_end_pose_after((0.0, 0.0), 0.5, turn=0.01, inliers=0.3)[2] == pytest.approx(0.01, abs=0.002)
    assert _front_end_pose_after((0.0, 0.3), 0.5, turn=0.2, on_edge=True)[1] == pytest.approx(0.3, abs=0.01)
    assert _front_end_pose_after((0.0, 0.0), 0.5, turn=0.01, inliers=0.3, on_edge=True, odometry=False)[2] == pytest.approx(0.01, abs=0.002)


def test_a_sparse_scan_needs_as_many_points_pinning_a_direction_as_a_full_one():
    # Down the corridor, then a keyframe's match that moves the pose 0.1 m along its weakest
    # direction, pinned by 12 % of the normals: of a sparse scan's 21 inliers that is 2.5 points'
    # worth, no more than a full scan's noise, so the pose stays where odometry put it along the
    # corridor and the keyframe's factor does not claim that direction; of a full scan's 150
    # inliers it is 18, and the match stands.
    truth = drive([(0, 0), (6, 0)], step=0.1)
    for beams, inlier_fraction, sparse in ((26, 0.84, True), (181, 0.83, False)):
        slam = Slam(dataclasses.replace(SlamConfig(), do_loop_closing=False))
        run(slam, CORRIDOR, truth, truth, np.random.default_rng(5), stop=len(truth) - 1)
        slam.config = dataclasses.replace(slam.config, minimum_travel_distance=0.05)  # the next scan is a keyframe
        predictions, factors = [], []

        def match(points, prediction, *args, **kwargs):
            predictions.append(np.asarray(prediction, float))
            return MatchResult(predictions[-1] + (0.1, 0.0, 0.0), 0.9, inlier_fraction, np.eye(3) * 1e-4,
                               weakest_constraint=0.12, weakest_direction=np.array([1.0, 0.0]))

        slam._local_matcher = lambda window, near=None: SimpleNamespace(match=match)
        add_between = slam.graph.add_between
        slam.graph.add_between = lambda kind, *args, **kwargs: (factors.append((kind, args[3])), add_between(kind, *args, **kwargs))
        full = ray_cast(CORRIDOR, truth[-1])
        ranges = full if beams == 181 else np.where(np.arange(len(full)) % 7 == 0, full, np.nan)  # 26 beams
        result = slam.add_scan(0.1 * (len(truth) - 1), ranges, angle_min=AZIMUTH_MIN, angle_increment=AZIMUTH_INCREMENT,
                               odom_pose=truth[-1], range_max=LIDAR_RANGE)
        assert result.status == "keyframe"
        assert result.pose[0] - predictions[0][0] == pytest.approx(0.0 if sparse else 0.1, abs=0.01)
        (match_covariance,) = [covariance for kind, covariance in factors if kind == MATCH]
        assert match_covariance[0, 0] == pytest.approx(1.0 if sparse else 0.0, abs=1e-3)  # the keyframe heads along x


def test_a_loop_closes_from_an_estimate_drifted_across_the_corridor():
    # The view rule judges where the match puts the keyframe, not the estimate: an estimate
    # 1.2 m across a 2 m corridor (after smoke ridden on odometry, say) lies where no submap
    # saw free space, and the closure must still come.
    lap = drive([(1, 1), (19, 1), (19, 11), (1, 11), (1, 1)], step=0.25)
    truth = np.vstack([lap, lap[:55]])
    slam = Slam(dataclasses.replace(SlamConfig(), do_loop_closing=False))
    run(slam, RING, truth, truth, np.random.default_rng(10))
    j = len(slam.keyframes) - 1
    for across in (1.2, -1.2):
        drifted = slam.graph.poses[j] + (0.0, across, 0.0)
        closure = slam._verified_closure(j, slam.keyframes[j], drifted)
        assert closure is not None
        assert compose(slam.graph.poses[closure.anchor], closure.match.pose)[:2] == pytest.approx(truth[-1][:2], abs=0.05)
