"""The selector's core on hand-made scans: quality measures, hysteresis and dwell, reprojection,
pairing on stamps, fusion, source timeouts and malformed input."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from s2l_slam import conventions
from s2l_slam.config import as_dict, load_ros_yaml
from s2l_slam.frames import Mounting
from s2l_slam.selection.policy import Hysteresis
from s2l_slam.selection.quality import QualityConfig, measure
from s2l_slam.selection.reprojection import AngleGrid, reproject
from s2l_slam.selection.selector import DEFAULT_GRID, Scan, Selector, SelectorConfig, _intensities_all_alike

N = conventions.AZIMUTH_COUNT
MS = 1_000_000  # ns
CONFIG = Path(__file__).parents[1] / "config"


def lidar_scan(t_ms: int, ranges) -> Scan:
    return Scan(t_ms * MS, conventions.FRAME_LIDAR, np.asarray(ranges, float), DEFAULT_GRID, 0.05, 10.0)


def predicted_scan(t_ms: int, ranges) -> Scan:
    return Scan(t_ms * MS, conventions.FRAME_SONAR, np.asarray(ranges, float), DEFAULT_GRID, 0.0, 5.0, np.full(N, 0.9))


CLEAN = np.full(N, 3.0)
RING = np.where(np.arange(N) % 4 == 0, 3.0, 0.4)  # smoke backscatter around the sensor: 75 % clutter


def test_yaml_mirrors_the_dataclass_defaults():
    assert as_dict(load_ros_yaml(SelectorConfig, CONFIG / "selector.yaml", "selector")) == as_dict(SelectorConfig())


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="selector.mode"):
        SelectorConfig(mode="paper")
    with pytest.raises(ValueError, match="degrade_below"):
        Selector(SelectorConfig(degrade_below=0.95, recover_above=0.9))
    with pytest.raises(ValueError, match="fusion_tolerance"):
        SelectorConfig(fusion_tolerance=-0.1)
    # a step threshold would divide by zero, and reversed levels distrust every clean scan
    for good, bad in ((0.3, 0.3), (0.5, 0.25), (0.2, 1.5)):
        with pytest.raises(ValueError, match=f"clutter_fraction_good \\({good}\\) < clutter_fraction_bad"):
            QualityConfig(clutter_fraction_good=good, clutter_fraction_bad=bad)
    with pytest.raises(ValueError, match="quality.min_compared_beams"):
        QualityConfig(min_compared_beams=0)


# --- quality -----------------------------------------------------------------------------------
def test_quality_of_a_clean_scan_is_one():
    q = measure(CLEAN, CLEAN + 0.02, QualityConfig())
    assert (q.valid_fraction, q.clutter_fraction, q.contradicted_fraction, q.quality) == (1.0, 0.0, 0.0, 1.0)
    assert q.disagreement == pytest.approx(0.02)


def test_a_clutter_ring_lowers_the_quality_and_open_space_does_not():
    cfg = QualityConfig()
    ring = measure(RING, None, cfg)
    assert ring.clutter_fraction == pytest.approx(135 / N) and ring.quality == 0.0
    assert math.isnan(ring.contradicted_fraction) and math.isnan(ring.disagreement)
    # half the beams find nothing within range: a hall larger than the LiDAR's reach, or absorbed
    # echoes; only a prediction that sees a surface there tells them apart
    half_missing = np.where(np.arange(N) < 90, np.inf, 3.0)
    q = measure(half_missing, None, cfg)
    assert q.valid_fraction == pytest.approx(91 / N) and q.quality == 1.0
    assert measure(half_missing, np.where(np.arange(N) < 90, np.inf, 3.1), cfg).quality == 1.0
    assert measure(half_missing, CLEAN, cfg).quality == pytest.approx((0.5 - 90 / N) / 0.3)
    # a third of the beams at 0.6 m: clutter 61/181, between good 0.25 and bad 0.5
    near = np.where(np.arange(N) % 3 == 0, 0.6, 3.0)
    assert measure(near, None, cfg).quality == pytest.approx((0.5 - 61 / N) / 0.25)


def test_a_lidar_that_writes_zero_for_no_return_is_clean():
    # the TurtleBot3's LDS-01 (3.5 m) in a room larger than its reach: REP-117 takes readings at
    # or below range_min for no measurement, and so does /scan
    s = Selector()
    ranges = np.where(np.arange(N) % 3 == 0, 3.0, 0.0)
    for t in (100, 200):
        s.predicted(predicted_scan(t, np.full(N, 4.2)))  # walls the LiDAR cannot reach
        (d,) = s.lidar(dataclasses.replace(lidar_scan(t, ranges), range_max=3.5))
    assert d.state.source == "lidar" and d.state.quality.quality == 1.0 and d.state.quality.clutter_fraction == 0.0
    assert math.isnan(d.state.quality.contradicted_fraction)  # nothing it could have seen
    assert np.isnan(d.scan.ranges[ranges == 0.0]).all() and (d.scan.ranges[ranges == 3.0] == 3.0).all()
    # a reading beyond range_max is none either: a scan of nothing else measures nothing
    s.predicted(predicted_scan(300, np.full(N, 4.2)))
    (d,) = s.lidar(dataclasses.replace(lidar_scan(300, np.full(N, 12.0)), range_max=10.0))
    assert d.state.quality.valid_fraction == 0.0 and d.state.quality.quality == 0.0 and d.state.source == "predicted"


def test_a_scan_with_no_valid_reading_is_not_trusted():
    assert measure(np.full(N, np.nan), None, QualityConfig()).quality == 0.0
    assert measure(np.full(N, np.inf), None, QualityConfig()).quality == 1.0  # open space


def test_weak_echoes_are_smoke_wherever_they_are():
    cfg = QualityConfig()
    # a 60 % wall at 3 m returns 6 x (10 m / 3 m)^2 times the detection threshold; the smoke
    # at a doorway 2 m away only just clears it
    wall = 6.0 * (10.0 / CLEAN) ** 2
    doorway = np.arange(N) < 72
    ranges = np.where(doorway, 2.0, CLEAN)
    intensities = np.where(doorway, 1.5, wall)
    q = measure(ranges, None, cfg, intensities, range_max=10.0)
    assert (q.valid_fraction, q.clutter_fraction) == (1.0, 0.0)  # the other measures see nothing
    assert q.weak_fraction == pytest.approx(72 / N) and q.quality == pytest.approx((0.5 - 72 / N) / 0.25)
    assert measure(CLEAN, None, cfg, wall, range_max=10.0).weak_fraction == 0.0
    off = QualityConfig(weak_echo_level=0.0)  # for a LiDAR whose intensities are on another scale
    assert math.isnan(measure(ranges, None, off, intensities, range_max=10.0).weak_fraction)


def test_contradiction_with_the_prediction():
    cfg = QualityConfig()
    # a pseudo-wall at 1 m over 40 % of the beams where the sonar sees 3 m
    wall = np.where(np.arange(N) < 72, 1.0, 3.0)
    q = measure(wall, CLEAN, cfg)
    assert q.contradicted_fraction == pytest.approx(72 / N)
    assert q.quality == pytest.approx((0.5 - 72 / N) / 0.3)
    # the LiDAR missing what the sonar sees counts; seeing beyond it, or where it sees nothing, does not
    missing = np.where(np.arange(N) < 100, np.inf, 3.0)
    assert measure(missing, CLEAN, cfg).contradicted_fraction == pytest.approx(100 / N)
    assert measure(CLEAN + 2.0, CLEAN, cfg).contradicted_fraction == 0.0
    sparse = np.full(N, np.inf)
    sparse[:10] = 5.0  # fewer predicted returns than min_compared_beams: no verdict
    assert math.isnan(measure(CLEAN, sparse, cfg).contradicted_fraction)


# --- hysteresis --------------------------------------------------------------------------------
def test_hysteresis_degrades_at_once_and_recovers_after_the_dwell():
    h = Hysteresis(degrade_below=0.5, recover_above=0.9, min_dwell_s=1.0)
    assert h.update(0, 1.0) is None
    assert h.update(100 * MS, 0.7) is None  # doubtful, not degraded
    change = h.update(200 * MS, 0.3)
    assert change.degraded and change.since_ns == 100 * MS and h.degraded
    assert h.update(300 * MS, 1.0) is None  # clean again, but not for long enough
    assert h.update(400 * MS, 0.85) is None  # under recover_above: the clean run starts over
    for t in range(500, 1500, 100):
        assert h.update(t * MS, 1.0) is None
    change = h.update(1500 * MS, 1.0)
    assert not change.degraded and change.since_ns == 500 * MS and not h.degraded
    # a long doubt that leads nowhere is no evidence for the switch that comes after it
    for t in range(1600, 31_600, 100):
        assert h.update(t * MS, 0.8) is None
    change = h.update(31_600 * MS, 0.2)
    assert change.degraded and change.since_ns == 30_600 * MS


def test_hysteresis_never_flaps_on_a_noisy_quality():
    h = Hysteresis(0.5, 0.9, 1.0)
    rng = np.random.default_rng(0)
    qualities = np.where(rng.random(1000) < 0.08, 0.3, 1.0)  # now and then a bad scan
    changes = [(t * 100 * MS, h.update(t * 100 * MS, q)) for t, q in enumerate(qualities)]
    degrades = [t for t, c in changes if c is not None and c.degraded]
    recoveries = [t for t, c in changes if c is not None and not c.degraded]
    assert len(degrades) >= 5 and len(recoveries) >= len(degrades) - 1
    # each stay in the degraded state lasts at least the dwell time
    assert all(r - d >= 1000 * MS for d, r in zip(degrades, recoveries))


def test_the_smoke_detector_trips_the_lidar_and_its_own_quality_brings_it_back():
    # The detector senses the smoke at the robot, late and lingering: tripping, it makes the LiDAR
    # degraded at once; clean scans bring it back after the dwell though the detector is still
    # tripped; it trips the LiDAR again only after it has cleared; bad scans keep it degraded.
    h = Hysteresis(0.5, 0.9, 0.5)
    assert h.update(0, 1.0, smoke_detected=True).reason == "smoke detected"
    for t in range(1, 6):
        assert h.update(t * 100 * MS, 1.0, smoke_detected=True) is None
    assert h.update(600 * MS, 1.0, smoke_detected=True).reason == "lidar quality >= 0.90 for 0.5 s"
    assert h.update(700 * MS, 1.0, smoke_detected=True) is None  # still tripped: no new evidence
    assert h.update(800 * MS, 1.0) is None  # a tick without a detector reading is no news either
    assert h.update(900 * MS, 1.0, smoke_detected=True) is None
    assert h.update(1000 * MS, 1.0, smoke_detected=False) is None
    assert h.update(1100 * MS, 1.0, smoke_detected=True).degraded is True  # tripped again
    for t in range(12, 30):
        assert h.update(t * 100 * MS, 0.3, smoke_detected=True) is None


def test_a_detector_that_speaks_seldom_trips_the_lidar_once():
    # Tripped all along but publishing once a second (a reading counts as fresh for
    # source_timeout_s): between its messages there is no reading, which is not "clear", so it
    # trips the LiDAR once and the LiDAR's clean scans bring it back for good.
    s = Selector(SelectorConfig(min_dwell_s=0.3))
    out = []
    for k in range(1, 40):
        if k % 10 == 1:
            s.smoke(100 * k * MS, True)
        out += s.lidar(lidar_scan(100 * k, CLEAN)) + s.predicted(predicted_scan(100 * k, CLEAN))
    sources = [src for _, src in published(out)]
    assert sources[0] == "predicted" and set(sources[4:]) == {"lidar"}
    assert out[-1].state.switches == 1  # onto the LiDAR, once


# --- reprojection ------------------------------------------------------------------------------
def test_reprojection_onto_the_lidar_grid_is_exact():
    grid = DEFAULT_GRID
    ranges = np.full(N, np.inf)
    ranges[90] = 1.0  # straight ahead of the sonar
    ranges[180] = 1.0  # to the sonar's left
    ranges[0] = 0.05  # to its right, close: behind the LiDAR's field of view
    values = np.arange(N, dtype=float)
    out, kept = reproject(ranges, grid, Mounting((0.3, 0.0, 0.0)), Mounting((0.1, 0.0, 0.0)), grid, values)
    # ahead: (1.3, 0) in base_link is (1.2, 0) from the LiDAR
    assert out[90] == pytest.approx(1.2) and kept[90] == 90
    # left: (0.3, 1.0) in base_link is (0.2, 1.0) from the LiDAR: 78.69 deg -> beam 79 deg
    assert out[90 + 79] == pytest.approx(math.hypot(0.2, 1.0)) and kept[90 + 79] == 180
    # right, close: (0.3, -0.05) is (0.2, -0.05) from the LiDAR: -14.04 deg -> beam -14 deg
    assert out[90 - 14] == pytest.approx(math.hypot(0.2, 0.05)) and kept[90 - 14] == 0
    # the LiDAR's own beams towards the left and right returns saw them land elsewhere: unknown
    assert np.isnan(out[[180, 0]]).all()
    assert np.isinf(np.delete(out, [90, 169, 76, 180, 0])).all() and (np.delete(kept, [90, 169, 76]) == 0).all()


def test_reprojection_mirrors_for_an_upside_down_sensor():
    grid = DEFAULT_GRID
    ranges = np.random.default_rng(3).choice([0.7, 2.5, np.inf, np.nan], N)
    upright, flipped = Mounting((0.0, 0.0, 0.0)), Mounting((0.0, 0.0, 0.0), upside_down=True)
    # at the same place an upside-down LiDAR's beam i looks where the sonar's beam N - 1 - i does:
    # returns, no-returns and unknown beams alike
    out, _ = reproject(ranges, grid, upright, flipped, grid)
    np.testing.assert_allclose(out, ranges[::-1], rtol=1e-12)
    out, _ = reproject(ranges, grid, flipped, flipped, grid)
    np.testing.assert_allclose(out, ranges, rtol=1e-12)
    # the first test's sonar 0.2 m ahead of an upside-down LiDAR: its left return, at 78.69 deg
    # in base_link from the LiDAR, is the LiDAR's own -78.69 deg, beam 11
    ranges = np.full(N, np.inf)
    ranges[90], ranges[180] = 1.0, 1.0
    out, _ = reproject(ranges, grid, Mounting((0.3, 0.0, 0.0)), Mounting((0.1, 0.0, 0.0), upside_down=True), grid)
    assert out[90] == pytest.approx(1.2) and out[90 - 79] == pytest.approx(math.hypot(0.2, 1.0))
    assert np.isnan(out[0]) and np.isinf(np.delete(out, [0, 11, 90])).all()


def test_reprojection_keeps_the_nearest_return_and_turns_with_yaw():
    grid = AngleGrid(-math.pi / 2, math.pi / 180, N)
    ranges = np.full(N, np.inf)
    ranges[90], ranges[89] = 2.0, 1.0  # both land in one coarse beam
    coarse = AngleGrid(-math.pi / 2, math.pi / 18, 19)  # 10 deg beams
    out, _ = reproject(ranges, grid, Mounting((0.0, 0.0, 0.0)), Mounting((0.0, 0.0, 0.0)), coarse)
    assert out[9] == 1.0 and np.isinf(np.delete(out, 9)).all()
    # a sonar turned 90 deg left sees its "ahead" on the LiDAR's left
    out, _ = reproject(ranges, grid, Mounting((0.0, 0.0, math.pi / 2)), Mounting((0.0, 0.0, 0.0)), grid)
    assert out[180] == pytest.approx(2.0) and out[179] == pytest.approx(1.0)
    # its field of view covers the LiDAR's left half only: the right half is unknown, not free
    assert np.isnan(out[:90]).all() and np.isinf(out[90:179]).all()


def test_reprojection_keeps_no_valid_reading_apart_from_no_return():
    grid = DEFAULT_GRID
    ranges = np.full(N, np.inf)
    ranges[:60] = np.nan  # the model could place nothing on the right ...
    ranges[60] = 2.0  # ... one return in between
    out, _ = reproject(ranges, grid, Mounting((0.1, -0.08, 0.0)), Mounting((0.1, 0.0, 0.0)), grid)
    # the return lands two beams to the right (the sonar sits 8 cm right of the LiDAR); beams in
    # the unknown directions stay unknown (nothing to clear there), and so does the one towards
    # the return (the wall is there, its point landed next to it); the rest have no return
    assert np.flatnonzero(np.isfinite(out)).tolist() == [58]
    assert np.isnan(np.delete(out[:61], 58)).all() and np.isinf(out[61:]).all()
    # for training labels the beam towards the return takes its range instead
    filled, _ = reproject(ranges, grid, Mounting((0.1, -0.08, 0.0)), Mounting((0.1, 0.0, 0.0)), grid, fill_gaps=True)
    assert filled[60] == pytest.approx(out[58]) and np.array_equal(np.isnan(filled), np.isnan(out) & (np.arange(N) != 60))


def test_beams_outside_the_grid_are_dropped():
    grid = AngleGrid(-0.1, 0.1, 3)
    assert list(grid.beam_of(np.array([-0.149, -0.151, 0.149, 0.151, 2 * math.pi]))) == [0, -1, 2, -1, 1]


# --- pairing, timeouts, fusion -----------------------------------------------------------------
def published(decisions):
    return [(d.scan.stamp_ns // MS, d.state.source) for d in decisions if d.scan is not None]


def test_lidar_scan_waits_for_the_prediction_of_its_stamp():
    s = Selector()
    assert s.lidar(lidar_scan(100, CLEAN)) == []
    assert published(s.predicted(predicted_scan(100, CLEAN))) == [(100, "lidar")]
    assert s.lidar(lidar_scan(200, CLEAN)) == []
    assert published(s.predicted(predicted_scan(200, CLEAN))) == [(200, "lidar")]
    # in either arrival order
    assert s.predicted(predicted_scan(300, CLEAN)) == []
    assert published(s.lidar(lidar_scan(300, CLEAN))) == [(300, "lidar")]
    # a missing prediction: the next LiDAR scan settles the waiting one with the latest prediction
    assert s.lidar(lidar_scan(400, CLEAN)) == []
    assert published(s.lidar(lidar_scan(500, CLEAN))) == [(400, "lidar")]
    # a predictor that never speaks holds the LiDAR up for the timeout only
    s = Selector()
    assert published(s.lidar(lidar_scan(100, CLEAN)) + s.lidar(lidar_scan(200, CLEAN))) == [(100, "lidar")]
    assert published(s.lidar(lidar_scan(600, CLEAN))) == [(200, "lidar"), (600, "lidar")]


def test_the_lidar_s_sweep_and_scan_time_go_out_with_its_own_scans_only():
    s = Selector(SelectorConfig(min_dwell_s=0.0))
    sweep = dataclasses.replace(lidar_scan(100, CLEAN), time_increment=1e-4, scan_time=0.1)
    (d,) = s.lidar(sweep) + s.predicted(predicted_scan(100, CLEAN))
    assert d.state.source == "lidar" and d.scan.time_increment == 1e-4  # for slam_node's deskewing
    assert d.scan.scan_time == 0.1
    # while the LiDAR is silent the prediction goes out: its beams are not a sweep
    (d,) = [d for d in s.clock(700 * MS) + s.predicted(predicted_scan(700, CLEAN)) if d.scan is not None]
    assert d.state.source == "predicted" and d.scan.time_increment == 0.0


def run_arrivals(order: str, mode: str = "switch"):
    s = Selector(SelectorConfig(mode=mode, min_dwell_s=0.3))
    out = []
    for k in range(1, 16):
        lidar = lidar_scan(100 * k, RING if 5 <= k < 9 else CLEAN)
        pred = predicted_scan(100 * k, CLEAN)
        first, second = (s.lidar, s.predicted) if order == "lidar first" else (s.predicted, s.lidar)
        args = (lidar, pred) if order == "lidar first" else (pred, lidar)
        out += first(args[0]) + second(args[1])
    return out


def test_decisions_depend_on_stamps_not_arrival_order():
    a, b = run_arrivals("lidar first"), run_arrivals("prediction first")
    assert published(a) == published(b)
    assert [repr(d.state) for d in a] == [repr(d.state) for d in b]  # repr: NaN figures compare equal
    sources = dict(published(a))
    assert [sources[t] for t in range(500, 900, 100)] == ["predicted"] * 4  # the smoke scans
    assert sources[1100] == "predicted" and sources[1200] == "lidar"  # clean for 0.3 s first
    assert a[-1].state.switches == 2 and a[-1].state.degraded_lidar_scans_published == 0


def test_lidar_mode_publishes_and_counts_degraded_scans():
    out = run_arrivals("lidar first", mode="lidar")
    assert {src for _, src in published(out)} == {"lidar"}
    assert out[-1].state.switches == 0 and out[-1].state.degraded_lidar_scans_published == 4


def test_odom_mode_publishes_nothing_while_degraded():
    sources = dict(published(run_arrivals("lidar first", mode="odom")))
    assert not any(t in sources for t in range(500, 1200, 100)) and sources[1200] == "lidar"


def test_a_lidar_whose_beam_count_wanders_is_resampled_onto_its_first_grid():
    s = Selector()
    first = AngleGrid(-math.pi, 2 * math.pi / 1440, 1440)  # an RPLIDAR's turn, 1439 to 1442 beams
    s.predicted(predicted_scan(50, CLEAN))
    s.lidar(Scan(50 * MS, conventions.FRAME_LIDAR, np.full(1440, 3.0), first, 0.05, 10.0))
    for t, count in ((150, 1442), (250, 1439)):
        wandered = AngleGrid(-math.pi, 2 * math.pi / count, count)
        s.predicted(predicted_scan(t, CLEAN))
        (d,) = s.lidar(Scan(t * MS, conventions.FRAME_LIDAR, 3.0 + 1e-3 * np.arange(count), wandered, 0.05, 10.0))
        assert d.scan.grid == first
        covered = np.isfinite(d.scan.ranges)
        source = np.rint((d.scan.ranges[covered] - 3.0) / 1e-3).astype(int)  # each range names its beam
        assert covered.sum() >= 1439 and np.abs(wandered.angles()[source] - first.angles()[covered]).max() <= 0.5 * wandered.angle_increment + 1e-9
    assert s.resampled_lidar_scans == 2
    with pytest.raises(ValueError, match="differs from the LiDAR"):  # another LiDAR altogether
        s.lidar(Scan(350 * MS, conventions.FRAME_LIDAR, np.full(720, 3.0), AngleGrid(-math.pi, 2 * math.pi / 720, 720), 0.05, 10.0))
    with pytest.raises(ValueError, match="not after the previous"):  # refused: counts nothing
        s.lidar(Scan(250 * MS, conventions.FRAME_LIDAR, np.full(1442, 3.0), AngleGrid(-math.pi, 2 * math.pi / 1442, 1442), 0.05, 10.0))
    assert s.resampled_lidar_scans == 2 and s.grid_changes == 0
    # a turn that starts at +pi is the turn that starts at -pi
    s.predicted(predicted_scan(350, CLEAN))
    (d,) = s.lidar(Scan(350 * MS, conventions.FRAME_LIDAR, np.full(1441, 3.0), AngleGrid(math.pi, 2 * math.pi / 1441, 1441), 0.05, 10.0))
    assert d.scan.grid == first and np.isfinite(d.scan.ranges).sum() >= 1439


def test_a_lidar_whose_first_scan_is_a_partial_turn_is_taken_on_its_full_grid():
    s = Selector()
    partial, full = AngleGrid(-math.pi, 2 * math.pi / 1440, 700), AngleGrid(-math.pi, 2 * math.pi / 1440, 1440)
    s.lidar(Scan(100 * MS, conventions.FRAME_LIDAR, np.full(700, 3.0), partial, 0.05, 10.0))
    for t in (200, 300):
        with pytest.raises(ValueError, match="differs from the LiDAR"):
            s.lidar(Scan(t * MS, conventions.FRAME_LIDAR, np.full(1440, 3.0), full, 0.05, 10.0))
    s.lidar(Scan(400 * MS, conventions.FRAME_LIDAR, np.full(1440, 3.0), full, 0.05, 10.0))
    d = s.clock(900 * MS)[0]  # no predictor: settled once it is overdue
    assert d.scan.grid == full == s.lidar_grid and s.grid_changes == 1
    with pytest.raises(ValueError, match="differs from the LiDAR"):  # one odd scan is refused again
        s.lidar(Scan(500 * MS, conventions.FRAME_LIDAR, np.full(700, 3.0), partial, 0.05, 10.0))
    # with a predictor, the scan still pending on the old grid is decided on it
    s = Selector()
    s.predicted(predicted_scan(50, CLEAN))
    s.lidar(Scan(100 * MS, conventions.FRAME_LIDAR, np.full(700, 3.0), partial, 0.05, 10.0))
    for t in (200, 300):
        with pytest.raises(ValueError, match="differs from the LiDAR"):
            s.lidar(Scan(t * MS, conventions.FRAME_LIDAR, np.full(1440, 3.0), full, 0.05, 10.0))
    (d,) = s.lidar(Scan(400 * MS, conventions.FRAME_LIDAR, np.full(1440, 3.0), full, 0.05, 10.0))
    assert d.state.stamp_ns == 100 * MS and d.scan.grid == partial and s.lidar_grid == full


def test_intensities_all_alike_are_taken_for_none():
    # a driver that sends 0 (or one constant) for every beam tells no echo strength: without
    # this, every return would be a weak echo, dropped, and the LiDAR judged degraded
    s = Selector()
    s.lidar(Scan(50 * MS, conventions.FRAME_LIDAR, np.full(N, np.inf), DEFAULT_GRID, 0.05, 10.0, np.zeros(N)))
    assert s.flat_intensities is None  # no return: nothing to tell by
    s = Selector()
    s.predicted(predicted_scan(100, CLEAN))
    (d,) = s.lidar(Scan(100 * MS, conventions.FRAME_LIDAR, CLEAN, DEFAULT_GRID, 0.05, 10.0, np.zeros(N)))
    assert d.state.source == "lidar" and np.array_equal(d.scan.ranges, CLEAN) and d.scan.intensities is None
    assert s.flat_intensities is True
    # decided once for the LiDAR: a later scan whose few returns differ by chance does not undo it
    varied = np.zeros(N)
    varied[:3] = (0.0, 1.0, np.nan)
    s.predicted(predicted_scan(150, CLEAN))
    (d,) = s.lidar(Scan(150 * MS, conventions.FRAME_LIDAR, CLEAN, DEFAULT_GRID, 0.05, 10.0, varied))
    assert d.scan.intensities is None
    assert _intensities_all_alike(Scan(0, "l", CLEAN, DEFAULT_GRID, 0.05, 10.0, np.linspace(1.0, 2.0, N))) is False


def test_fusion_takes_each_beam_from_the_source_it_trusts():
    s = Selector(SelectorConfig(mode="fusion"))
    truth = np.full(N, 3.0)
    pseudo_wall = truth.copy()
    pseudo_wall[:30] = 1.0  # smoke at a doorway, seen from outside: the LiDAR is still trusted
    s.predicted(predicted_scan(100, truth + 0.1))
    (d,) = s.lidar(lidar_scan(100, pseudo_wall))
    assert d.state.source == "lidar"
    np.testing.assert_allclose(d.scan.ranges[:30], 3.1)  # the contradicted beams from the prediction
    np.testing.assert_array_equal(d.scan.ranges[30:], 3.0)  # the rest from the LiDAR
    # a weak echo is not trusted either: the prediction, or nothing where it sees nothing
    weak = Scan(150 * MS, conventions.FRAME_LIDAR, truth, DEFAULT_GRID, 0.05, 10.0, np.where(np.arange(N) < 10, 0.5, 66.0))
    gap = truth + 0.1
    gap[:5] = np.inf
    s.predicted(predicted_scan(150, gap))
    (d,) = s.lidar(weak)
    assert np.isnan(d.scan.ranges[:5]).all() and np.allclose(d.scan.ranges[5:10], 3.1)
    np.testing.assert_array_equal(d.scan.ranges[10:], 3.0)
    # where the echoes' strength is known, it alone judges a clean beam: a strong echo in front
    # of the predicted wall is an obstacle the network missed, not smoke
    strong_in_front = Scan(170 * MS, conventions.FRAME_LIDAR, pseudo_wall, DEFAULT_GRID, 0.05, 10.0, np.linspace(500.0, 700.0, N))
    s.predicted(predicted_scan(170, truth + 0.1))
    (d,) = s.lidar(strong_in_front)
    np.testing.assert_array_equal(d.scan.ranges, pseudo_wall)
    ring = RING.copy()
    ring[100], ring[101] = 3.05, 2.9  # in the smoke, one beam still sees the wall, one nearly
    prediction = truth + 0.1
    prediction[150:] = np.inf  # the prediction sees nothing there
    s.predicted(predicted_scan(200, prediction))
    (d,) = s.lidar(lidar_scan(200, ring))
    assert d.state.source == "fused"
    assert d.scan.ranges[100] == 3.05 and d.scan.ranges[101] == pytest.approx(3.1)
    # where the prediction sees nothing it says: free up to its reach
    assert np.isinf(d.scan.ranges[150:]).all() and d.scan.range_max == 5.0
    assert d.scan.frame_id == conventions.FRAME_LIDAR


def test_fusion_keeps_a_degraded_lidars_strong_echoes():
    # In smoke (a clutter ring of weak echoes), where the echoes' strength is known: every strong
    # echo is kept, also where the prediction disagrees or cannot reach; the weak ones and the
    # no-returns (absorbed?) take the prediction, or nothing where it is sure of none, since its
    # "free up to 5 m" cannot be said under the LiDAR's 10 m range_max.
    ranges = RING.copy()
    ranges[100] = 7.0  # beyond the prediction's reach
    ranges[[5, 9]] = np.inf
    intensities = np.where(ranges >= 3.0, 600.0, 1.0)
    prediction = np.full(N, 3.1)
    prediction[104] = 4.0  # contradicts the LiDAR's strong echo at 3.0 m
    prediction[[9, 13]] = np.inf
    s = Selector(SelectorConfig(mode="fusion"))
    s.predicted(predicted_scan(100, prediction))
    (d,) = s.lidar(Scan(100 * MS, conventions.FRAME_LIDAR, ranges, DEFAULT_GRID, 0.05, 10.0, intensities))
    assert d.state.source == "fused" and d.scan.range_max == 10.0
    out = d.scan.ranges
    assert out[100] == 7.0 and out[104] == 3.0 and out[108] == 3.0
    assert out[1] == 3.1 and out[5] == 3.1  # a weak echo, a no-return: the prediction
    assert np.isnan(out[9]) and np.isnan(out[13])
    assert s.strong_clutter_scans == 0
    # intensities on another scale (a Hokuyo's thousands): the ring passes as strong, and is counted
    s.predicted(predicted_scan(200, prediction))
    (d,) = s.lidar(Scan(200 * MS, conventions.FRAME_LIDAR, ranges, DEFAULT_GRID, 0.05, 10.0, 2000.0 + intensities))
    assert d.state.source == "fused" and s.strong_clutter_scans == 1


def test_unsure_predicted_beams_reach_slam_as_no_valid_reading():
    # In smoke (a clutter ring), a prediction sure of a wall on the left half and of nothing on
    # the right, unsure in between: the wall comes through (reprojected), the free beams as +inf,
    # the unsure ones as NaN, so that nothing clears free space where the network could not say.
    prediction = np.where(np.arange(N) >= 120, 3.0, np.inf)
    prediction[60:120] = np.nan
    for mode in ("switch", "fusion"):
        s = Selector(SelectorConfig(mode=mode))
        s.predicted(predicted_scan(100, prediction))
        (d,) = s.lidar(lidar_scan(100, RING))
        assert d.state.source == ("predicted" if mode == "switch" else "fused"), mode
        out = d.scan.ranges
        assert np.isfinite(out[125:]).all() and np.isnan(out[62:118]).all(), mode
        if mode == "switch":
            assert np.isposinf(out[:58]).all()


def test_lidar_stops_the_prediction_takes_over_within_the_timeout():
    s = Selector()
    for k in range(1, 6):
        s.lidar(lidar_scan(100 * k, CLEAN))
        s.predicted(predicted_scan(100 * k, CLEAN))
    out = []
    for k in range(6, 12):
        out += s.clock(100 * k * MS) + s.predicted(predicted_scan(100 * k, CLEAN))
    assert published(out) == [(t, "predicted") for t in range(1000, 1200, 100)]
    switch = next(d.state for d in out if d.state.switches)
    assert switch.stamp_ns == 1000 * MS and switch.last_switch_delay == pytest.approx(0.5)
    assert switch.reason == "lidar silent (0.50 s)" and not switch.lidar_alive and switch.predicted_alive
    # predictions are moved into the LiDAR's frame and limited to what they can see from there
    s.set_mount(conventions.FRAME_SONAR, Mounting((0.3, 0.0, 0.0)))
    (d,) = s.predicted(predicted_scan(1200, CLEAN))
    assert d.scan.ranges[90] == pytest.approx(3.3) and d.scan.range_max == pytest.approx(4.7)
    # a sonar farther from the LiDAR than it can see claims no free space, and keeps its returns
    s.set_mount(conventions.FRAME_SONAR, Mounting((6.0, 0.0, 0.0)))
    (far,) = s.predicted(predicted_scan(1250, np.where(np.arange(N) < 90, np.inf, 3.0)))
    assert far.scan.range_max == pytest.approx(11.0) and far.scan.range_max > far.scan.range_min
    assert np.isnan(far.scan.ranges[:90]).sum() > 80 and far.scan.ranges[90] == pytest.approx(9.0, abs=0.01)
    s.set_mount(conventions.FRAME_SONAR, Mounting((0.3, 0.0, 0.0)))
    # the LiDAR comes back: trusted again once it has looked clean for the dwell time
    back = []
    for k in range(13, 30):
        back += s.lidar(lidar_scan(100 * k, CLEAN)) + s.predicted(predicted_scan(100 * k, CLEAN))
    assert dict(published(back))[2200] == "predicted" and dict(published(back))[2300] == "lidar"


def test_predictor_stops_in_smoke_nothing_is_published_and_the_state_says_why():
    s = Selector()
    for k in range(1, 4):
        s.lidar(lidar_scan(100 * k, CLEAN))
        s.predicted(predicted_scan(100 * k, CLEAN))
    s.lidar(lidar_scan(400, RING))
    (d,) = s.predicted(predicted_scan(400, CLEAN))
    assert d.state.source == "predicted" and d.state.lidar_degraded
    out = []
    for k in range(5, 15):  # the predictor is gone, the LiDAR sees only smoke
        out += s.clock(100 * k * MS) + s.lidar(lidar_scan(100 * k, RING))
    assert published(out) == []
    last = out[-1].state
    assert last.source == "none" and last.lidar_degraded and not last.predicted_alive
    assert last.reason.startswith("lidar degraded, predictor silent")
    assert last.degraded_lidar_scans_published == 0
    # the LiDAR clears: it is used on its own after the dwell time, without a prediction
    clear = []
    for k in range(15, 30):
        clear += s.lidar(lidar_scan(100 * k, CLEAN))
    assert published(clear)[0] == (2500, "lidar")


def test_both_stop_nothing_is_published_and_the_state_says_why():
    s = Selector()
    for k in range(1, 4):
        s.lidar(lidar_scan(100 * k, CLEAN))
        s.predicted(predicted_scan(100 * k, CLEAN))
    assert s.clock(700 * MS) == []
    (d,) = s.clock(800 * MS)
    assert d.scan is None and d.state.source == "none"
    assert d.state.reason == "lidar and predictor silent (0.50 s, 0.50 s)"
    assert not d.state.lidar_alive and not d.state.predicted_alive
    assert s.clock(900 * MS) == [] and len(s.clock(1300 * MS)) == 1  # reminded every timeout
    # the predictor comes back alone: the switch's evidence is its prediction, not the LiDAR's silence
    (d,) = s.predicted(predicted_scan(1400, CLEAN))
    assert d.state.source == "predicted" and d.state.last_switch_delay == 0.0


def test_predictions_in_a_frame_tf_static_does_not_know_take_that_frame_s_mounting():
    s = Selector(SelectorConfig(lidar_mount=(0.3, 0.0, 0.0), sonar_mount=(0.1, 0.0, 0.0)))
    s.lidar(lidar_scan(100, CLEAN))
    ahead = {}
    for t, frame in ((700, conventions.FRAME_LIDAR), (800, conventions.FRAME_SONAR), (900, conventions.FRAME_BASE)):
        d = s.predicted(dataclasses.replace(predicted_scan(t, np.full(N, 2.0)), frame_id=frame))[-1]
        ahead[frame] = d.scan.ranges[90]
    assert ahead == pytest.approx({conventions.FRAME_LIDAR: 2.0, conventions.FRAME_SONAR: 1.8, conventions.FRAME_BASE: 1.7})


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: lidar_scan(100, CLEAN[:100]), "100 ranges on a grid of 181"),
        (lambda: Scan(100 * MS, "lidar_link", CLEAN, AngleGrid(-1.5, 0.0, N), 0.05, 10.0), "angle_increment is 0"),
        (lambda: Scan(100 * MS, "lidar_link", CLEAN, AngleGrid(math.nan, 0.01, N), 0.05, 10.0), "angle_min is nan"),
        (lambda: Scan(100 * MS, "lidar_link", CLEAN, DEFAULT_GRID, 0.05, math.nan), "range limits"),
        (lambda: Scan(100 * MS, "lidar_link", CLEAN, DEFAULT_GRID, 0.05, 10.0, np.ones(3)), "3 intensities"),
        (lambda: Scan(100 * MS, "lidar_link", CLEAN[:90], AngleGrid(-1.5, 0.02, 90), 0.05, 10.0), "differs from the LiDAR"),
    ],
)
def test_malformed_lidar_scans_are_refused_and_change_nothing(make, match):
    s = Selector()
    s.lidar(lidar_scan(50, CLEAN))
    with pytest.raises(ValueError, match=match):
        s.lidar(make())
    assert published(s.lidar(lidar_scan(600, CLEAN))) == [(50, "lidar"), (600, "lidar")]


def test_malformed_predictions_and_stale_stamps_are_refused():
    s = Selector()
    with pytest.raises(ValueError, match="range limits"):
        s.predicted(dataclasses.replace(predicted_scan(100, np.full(N, 3.0)), range_max=math.inf))
    s.lidar(lidar_scan(100, np.where(np.arange(N) == 3, np.nan, 3.0)))  # a NaN reading is just invalid
    with pytest.raises(ValueError, match="not after the previous one"):
        s.lidar(lidar_scan(100, CLEAN))
    assert published(s.lidar(lidar_scan(600, CLEAN))) == [(100, "lidar"), (600, "lidar")]


def test_no_returns_in_a_weak_echos_smoke_shadow_do_not_say_free():
    # smoke at 3 m (weak echoes, beams 10-19) in front of a wall its neighbours' echoes do not
    # come back from; beam 100 looks out of an open door
    beam = np.arange(N)
    ranges = np.where((beam >= 20) & (beam < 30), np.inf, 3.0)
    ranges[100] = np.inf
    intensities = np.where((beam >= 10) & (beam < 20), 0.5, np.where(np.isinf(ranges), 0.0, 66.0))
    scan = Scan(100 * MS, conventions.FRAME_LIDAR, ranges, DEFAULT_GRID, 0.05, 10.0, intensities)
    for shadow_deg, shadowed in ((3.0, 3), (0.0, 0)):
        s = Selector(SelectorConfig(smoke_shadow_deg=shadow_deg))
        s.lidar(scan)
        *_, d = s.lidar(dataclasses.replace(scan, stamp_ns=700 * MS))  # the predictor is silent
        assert d.state.source == "lidar"
        out = d.scan.ranges
        assert np.isnan(out[10:20 + shadowed]).all() and np.isposinf(out[20 + shadowed:30]).all()
        assert np.isposinf(out[100]) and (out[:10] == 3.0).all()  # out of the shadow: free
    # fusion: the weak echoes take the prediction's sure returns, the shadowed no-returns say nothing
    s = Selector(SelectorConfig(mode="fusion"))
    s.predicted(predicted_scan(100, np.full(N, 2.5)))
    (d,) = s.lidar(scan)
    np.testing.assert_allclose(d.scan.ranges[10:20], 2.5)
    assert np.isnan(d.scan.ranges[20:23]).all() and np.isposinf(d.scan.ranges[23:30]).all()
    with pytest.raises(ValueError, match="smoke_shadow_deg"):
        SelectorConfig(smoke_shadow_deg=-1.0)


def test_weak_echoes_can_be_dropped_from_the_lidar_scans_that_go_out():
    intensities = np.where(np.arange(N) < 10, 0.5, 66.0)  # ten smoke echoes at 3 m
    for drop in (False, True):
        s = Selector(SelectorConfig(drop_weak_echoes=drop))
        s.lidar(Scan(100 * MS, conventions.FRAME_LIDAR, CLEAN, DEFAULT_GRID, 0.05, 10.0, intensities))
        *_, d = s.lidar(Scan(700 * MS, conventions.FRAME_LIDAR, CLEAN, DEFAULT_GRID, 0.05, 10.0, intensities))
        assert d.state.source == "lidar"
        assert np.isnan(d.scan.ranges[:10]).all() == drop and (d.scan.ranges[10:] == 3.0).all()
