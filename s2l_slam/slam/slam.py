"""The SLAM core: `Slam.add_scan` in, poses, path and occupancy grid out (ROS-free).

Every scan is matched against a local map of recent keyframes (correlative search, then
point-to-line refinement, with odometry as the prior). Scans that moved far enough become
keyframes: nodes of a gtsam pose graph with odometry and scan-match factors, and loop-closure
factors from matching against older submaps (chunks of consecutive keyframes) near the current
estimate. Scans between keyframes keep their pose relative to a keyframe, so the whole path
follows the optimised graph.
"""

from __future__ import annotations

import json
import logging
import os
import zipfile
from dataclasses import dataclass, field, replace
from itertools import islice
from pathlib import Path

import numpy as np

from s2l_slam.config import as_dict, from_dict
from s2l_slam.slam.config import SlamConfig
from s2l_slam.slam.graph import LOOP, MATCH, ODOMETRY, OptimizationInfo, PoseGraph
from s2l_slam.slam.grid import GridBuilder, OccupancyGrid
from s2l_slam.slam.matcher import MatchResult, ScanMatcher
from s2l_slam.slam.odometry import CalibratedOdometry
from s2l_slam.slam.pose import between, compose, compose_covariance, inverse, rotated_covariance, transform_points, wrap_angle
from s2l_slam.slam.scan import (Scan, Seers, beam_angles, densify, make_scan, rays, seen_free, seen_through, small_objects,
                                surface_normals)

log = logging.getLogger(__name__)

STATE_FORMAT = 2  # 2: with runs of sparse scans in the map; format 1 (keyframes only) still loads
NO_KEYFRAME = -1  # a path entry before the first keyframe holds an absolute pose
SEEN_THROUGH_MAX_EXTENT = 0.8  # m: what is wider (a wall) does not walk away
SEEN_THROUGH_REMATCH_POINTS = 3  # fewer returns seen through cannot drag a full scan's match
SUBMAP_CACHE_SIZE = 32  # loop-closure submaps kept (a few MB each); others are rebuilt on demand
# A state's arrays uncompressed, at most: a file declaring more is no state of this SLAM's (a
# 10,000-scan run's is about 0.1 GB) and is not inflated into memory
MAX_STATE_BYTES = 4 << 30
UNITS_WARNING_SCANS = 10  # scans in a row with every reading out of reach before _check_units says so


@dataclass(frozen=True)
class LoopClosure:
    keyframe: int
    """The keyframe matched to the submap: the new one, or, for a closure confirmed only now by
    a keyframe further on, the one it was found at."""
    anchor: int
    """First keyframe of the submap it was matched to."""
    relative_pose: np.ndarray
    """The keyframe's pose in the anchor's frame, as matched."""
    response: float
    """Correlative score of the match."""
    correction_m: float
    """Distance between the matched pose and the pose the local matching had given."""


@dataclass(frozen=True)
class ScanResult:
    stamp: float
    status: str
    """'keyframe', 'tracked' (matched, not a keyframe), 'too_few_points' (pose from odometry)
    or 'rejected_stamp' (not after the last scan; no pose)."""
    pose: np.ndarray | None
    """Pose of the robot in the map frame when the scan was added."""
    keyframe_index: int | None = None
    match_response: float | None = None
    loop_closures: tuple[LoopClosure, ...] = ()
    optimization: OptimizationInfo | None = None
    covariance: np.ndarray | None = None
    """(3, 3) covariance of the pose (x, y, theta) in the map frame: the pose graph's marginal for
    a keyframe; from the last keyframe's, by the match or odometry since, otherwise."""

    @property
    def accepted(self) -> bool:
        """Whether the scan became a keyframe (a graph node, matched against and drawn in the map)."""
        return self.status == "keyframe"


@dataclass(frozen=True)
class _PendingClosure:
    keyframe: int
    anchor: int
    match: MatchResult
    correction: np.ndarray


@dataclass
class _Submap:
    relative_poses: np.ndarray  # members' poses in the anchor's frame when it was built
    matcher: ScanMatcher = field(repr=False)


class Slam:
    """Online 2D SLAM, in the spirit of MATLAB's lidarSLAM: `add_scan` each scan with its
    odometry, in stamp order; read `poses` (keyframes), `path()` (every scan), `occupancy_grid()`
    and `covariance(k)`; `save_state` and `Slam.load_state` to stop and resume."""

    def __init__(self, config: SlamConfig | None = None):
        if config is not None and not isinstance(config, SlamConfig):
            raise TypeError(f"config must be a SlamConfig (from a dict: s2l_slam.config.from_dict(SlamConfig, d)), "
                            f"got {type(config).__name__}")
        self.config = config or SlamConfig()
        self.graph = PoseGraph()
        self.keyframes: list[Scan] = []
        self._surfaces: list[np.ndarray] = []  # each keyframe's densified surfaces (its frame)
        self._moved: list[np.ndarray] = []  # per keyframe: which of its returns a later look saw through
        self._static: list[Scan] = []  # per keyframe: the scan without them, which matching uses
        self._rays: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # per keyframe: its rays()
        self._views: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # ... and rays(free=True)
        self._movable: list[np.ndarray] = []  # per keyframe: its _movable_returns()
        self._keyframe_odom: list[np.ndarray | None] = []
        self._keyframe_travel: list[float] = []
        self._path_stamp: list[float] = []
        self._path_ref: list[int] = []
        self._path_rel: list[np.ndarray] = []
        cfg = self.config
        min_travel = cfg.odometry_calibration_min_travel if cfg.calibrate_odometry else np.inf
        self._odometry = CalibratedOdometry(cfg.odometry_calibration_memory, min_travel, cfg.odometry_max_speed)
        self._last_odom: np.ndarray | None = None  # calibrated, as all odometry below add_scan
        self._last_motion = np.zeros(3)
        self._restart_pose: np.ndarray | None = None  # where restart_at put the robot, until its next scan
        self._session_start: int | None = None  # the first keyframe since the last restart_at
        self._closure_travel = 0.0  # trajectory length at the last accepted loop closure ...
        self._closure_keyframe: int | None = None  # ... and its keyframe
        self._pending: list[_PendingClosure] = []
        self._local: dict[float, ScanMatcher] = {}  # local-map matcher per search window
        self._submaps: dict[int, _Submap] = {}
        self._map_scans: list[Scan] = []  # what the grid draws: keyframes and runs of sparse scans,
        self._map_path_index: list[int] = []  # each at the pose of this path entry
        self._sparse: list[tuple[int, Scan]] = []  # recent sparse scans not mapped yet (path entry, scan)
        self._scans_too_far = 0  # in a row, for _check_units
        cfg = self.config
        self._grid = GridBuilder(cfg.resolution, cfg.hit_probability, cfg.miss_probability, cfg.max_laser_range)

    # --- input ---------------------------------------------------------------------------------
    def add_scan(
        self,
        stamp: float,
        ranges,
        angles=None,
        *,
        angle_min: float | None = None,
        angle_increment: float | None = None,
        odom_pose=None,
        range_min: float = 0.0,
        range_max: float = float("inf"),
        sensor_pose=(0.0, 0.0, 0.0),
    ) -> ScanResult:
        """Add one scan.

        ranges: readings (m) of beams at `angles` (rad, sensor frame) or at angle_min +
        k * angle_increment; odom_pose: (x, y, theta) of the robot in the odometry frame, or None
        to rely on scan matching alone; sensor_pose: the sensor in the robot frame. Input that no
        scan can have (a stamp or pose that is not finite numbers, beams spanning more than a
        turn and a half) raises ValueError and leaves the state as it was.
        """
        stamp = float(stamp)
        if not np.isfinite(stamp):
            raise ValueError(f"stamp is {stamp}")
        odom_pose = None if odom_pose is None else _planar_pose("odom_pose", odom_pose)
        sensor_pose = _planar_pose("sensor_pose", sensor_pose)
        ranges = np.asarray(ranges, dtype=np.float64).ravel()
        angles = beam_angles(len(ranges), angles, angle_min, angle_increment)
        if self._path_stamp and stamp <= self._path_stamp[-1]:
            log.warning("scan at %.6f rejected: not after the previous scan (%.6f)", stamp, self._path_stamp[-1])
            return ScanResult(stamp, "rejected_stamp", None)
        cfg = self.config
        scan = make_scan(stamp, ranges, angles, range_max, cfg.max_laser_range, range_min, sensor_pose, cfg.surface_max_point_gap)
        self._check_units(scan, ranges)
        odom = self._odometry.correct(odom_pose, stamp)
        prediction = self._predict(odom)
        predicted_by_odometry = odom is not None and self._last_odom is not None
        previous = None if self._restart_pose is not None else self._last_pose()  # no motion from there
        self._last_odom, self._restart_pose = odom, None

        if len(scan.points) < cfg.minimum_valid_points:
            log.info("scan at %.6f skipped: %d valid points (< %d); pose from odometry",
                     stamp, len(scan.points), cfg.minimum_valid_points)
            self._append_path(stamp, prediction, previous)
            self._odometry.break_chain()
            if odom is not None:
                self._map_sparse(scan)
            return ScanResult(stamp, "too_few_points", prediction, covariance=self.covariance_by_odometry(prediction))

        if not self.keyframes:
            return self._add_keyframe(scan, prediction, odom, previous, match=None)

        # Without odometry the motion so far, carried on, stands in for it (as Cartographer's pose
        # extrapolator does), searched as narrowly (wider, a corridor's flat score let the pose
        # jump along it). It is a prior only: no minimum gain to leave it, which held a robot
        # that set off at speed where it had stood.
        window = (cfg.search_linear_window, cfg.search_angular_window)
        if self._session_start == len(self.keyframes):  # restarted: placed on the map as a loop closure would be
            if not self._local_members(prediction):  # where nothing is mapped: the pose given it is
                return self._add_keyframe(scan, prediction, odom, previous, match=None)
            window = (cfg.loop_search_linear_window, cfg.loop_search_angular_window)
        search = dict(prior_weight=cfg.search_prior_weight, min_gain=cfg.search_minimum_gain if odom is not None else 0.0)
        matcher = self._local_matcher(window[0], near=prediction)
        matched = scan
        match = matcher.match(scan.points, prediction, *window, **search, search_points=scan.surface_points)
        # What the local map's keyframes saw through, where the match put it, has moved (people
        # walking by); the match may have followed it, so it is matched again without it (a
        # return or two cannot drag a full scan's match, and another match costs as much again).
        moved, movable = np.zeros(len(scan.points), dtype=bool), None
        if len(scan.points) >= cfg.match_independent_points:  # only a full scan's returns are judged
            movable = self._movable_returns(scan)
            moved[movable[self._seen_through(scan.points[movable], scan.normals[movable], match.pose, self._local_members(prediction))]] = True
        if moved.sum() >= SEEN_THROUGH_REMATCH_POINTS:
            matched = self._keeping(scan, ~moved)
            match = matcher.match(matched.points, prediction, *window, **search, search_points=matched.surface_points)
        trusted = match.response >= cfg.minimum_match_response
        inliers = match.inlier_fraction * len(matched.points)
        sparse = inliers < cfg.match_independent_points
        if not trusted:
            log.info("scan at %.6f: weak match (response %.2f); using the prediction", stamp, match.response)
        elif odom is not None and sparse and match.on_window_edge:
            # The search's best pose on the window's edge: the peak lies outside, unsearched, and
            # what few points were matched lie on the nearest stretch of some other structure. A
            # full scan may still pull the pose that way, step by step (wheel slip).
            trusted = False
            log.info("scan at %.6f: the search's best pose lies on its window's edge (%d points); using the prediction", stamp, len(matched.points))
        elif _outside(match.pose, prediction, *window):
            # The refinement only polishes the search's pose; one that slides out of the
            # searched window follows points too few or too wrong to pin it.
            trusted = False
            log.info("scan at %.6f: the match's refinement left the search window; using the prediction", stamp)
        elif odom is not None and _moves_along_weak_direction(match, 0.0, match.pose[:2] - prediction[:2], cfg):
            trusted = False
            log.info("scan at %.6f: the match moves it far along a direction few of its points pin; using the prediction", stamp)
        last = len(self.keyframes) - 1
        # Odometry since the last keyframe, and how uncertain it makes the prediction; without
        # odometry the motion so far, carried on, as uncertain as odometry over the same step.
        if odom is None:
            step = between(self.graph.poses[last], prediction)
        else:
            step = between(self._keyframe_odom[last], odom) if self._keyframe_odom[last] is not None else None
        odometry_covariance = None
        if trusted and step is not None:
            odometry_covariance = rotated_covariance(self._odometry_covariance(step), prediction[2])
        if (odometry_covariance is not None and sparse
                and _mahalanobis2(match.pose, prediction, odometry_covariance + match.covariance) > cfg.match_sparse_gate):
            trusted = False
            log.info("scan at %.6f: a sparse scan's match is far from what odometry predicts; using the prediction", stamp)
        pose = match.pose if trusted else prediction
        if trusted and odometry_covariance is not None:
            # Odometry since the last keyframe holds what the scan leaves open (along a corridor).
            pose = _fuse(prediction, odometry_covariance, match.pose, match.covariance)
            if (predicted_by_odometry or odom is None) and match.weakest_constraint < _unobserved_share(inliers, cfg):
                pose = _keep_along(match.weakest_direction, pose, prediction)
                if sparse:
                    # Its factor must not claim what the scan left open: the pose there is
                    # odometry's, after what may have been a long stretch without matching, and a
                    # run of such keyframes would hold the graph to it (for a full scan the loose
                    # factor was measured and not adopted: docs/SLAM.md).
                    match = replace(match, covariance=_loose_along_weakest(match))
        # Travel by the match or by odometry: a scan seeing too little to fix its pose along
        # a corridor must not keep the keyframes (and so the local map) from moving on.
        steps = [between(self.graph.poses[last], pose)]
        if step is not None:
            steps.append(step)
        if self._new_view(steps, stamp - self.keyframes[last].stamp):
            return self._add_keyframe(scan, pose, odom, previous, match if trusted else None, moved, movable)
        self._append_path(stamp, pose, previous)
        if not trusted:
            covariance = self.covariance_by_odometry(pose)
        elif odometry_covariance is None:
            covariance = self._covariance_from_keyframe(pose, match.covariance)
        else:
            covariance = self._covariance_from_keyframe(pose, np.linalg.inv(np.linalg.inv(odometry_covariance) + np.linalg.inv(match.covariance)))
        return ScanResult(stamp, "tracked", pose, match_response=match.response, covariance=covariance)

    def _check_units(self, scan: Scan, ranges: np.ndarray) -> None:
        """Says once when scan after scan has readings, all of them beyond max_laser_range:
        millimetres, most likely, which would map nothing and clear free space all round."""
        with np.errstate(invalid="ignore"):
            too_far = len(scan.points) == 0 and np.any(np.isfinite(ranges) & (ranges > self.config.max_laser_range))
        self._scans_too_far = self._scans_too_far + 1 if too_far else 0
        if self._scans_too_far == UNITS_WARNING_SCANS:
            log.warning("%d scans in a row have finite readings, every one beyond max_laser_range (%g m): are the "
                        "ranges in millimetres (metres expected), or is max_laser_range too short?", UNITS_WARNING_SCANS, self.config.max_laser_range)

    # --- accessors -----------------------------------------------------------------------------
    @property
    def poses(self) -> np.ndarray:
        """(K, 3) optimised keyframe poses in the map frame."""
        return self.graph.poses.copy()

    @property
    def keyframe_stamps(self) -> np.ndarray:
        """(K,) stamps of the keyframes: keyframe k (a row of `poses`, a node of the graph, the
        index in ScanResult.keyframe_index and LoopClosure) is the scan added at stamp k."""
        return np.array([k.stamp for k in self.keyframes])

    def covariance(self, keyframe: int) -> np.ndarray:
        """(3, 3) covariance (x, y, theta) of a keyframe's pose in the map frame, as the graph
        stands now (after later loop closures, too)."""
        if not 0 <= keyframe < len(self.keyframes):
            raise IndexError(f"keyframe {keyframe} of {len(self.keyframes)}")
        return self.graph.covariance(keyframe).copy()

    def path(self) -> tuple[np.ndarray, np.ndarray]:
        """(stamps, poses): a pose for every scan added (all but rejected ones), optimised."""
        ref = np.array(self._path_ref, dtype=np.int64)
        rel = np.array(self._path_rel, dtype=np.float64).reshape(-1, 3)
        base = np.zeros_like(rel)
        anchored = ref != NO_KEYFRAME
        base[anchored] = self.graph.poses[ref[anchored]]
        return np.array(self._path_stamp), compose(base, rel)

    def map_scans(self) -> tuple[list[Scan], np.ndarray]:
        """What the grid is drawn from: the keyframes and the runs of sparse scans, with their
        optimised poses (a snapshot: later scans change neither)."""
        _, path = self.path()
        return list(self._map_scans), path[self._map_path_index]

    def occupancy_grid(self, map_scans: tuple[list[Scan], np.ndarray] | None = None) -> OccupancyGrid:
        """The grid of map_scans() (redrawn when they have moved), or of a snapshot of it taken
        earlier: drawing touches nothing add_scan does, so a node may draw in another thread
        while scans come in, one drawing at a time. A copy: later scans do not change it, and
        changing it does not change the map."""
        return self._grid.update(*(map_scans or self.map_scans())).copy()

    @property
    def map_rebuilds(self) -> int:
        """How often the grid had to be redrawn from scratch (after loop closures)."""
        return self._grid.rebuilds

    # --- internals -----------------------------------------------------------------------------
    def _last_pose(self) -> np.ndarray | None:
        return self._path_pose(-1) if self._path_ref else None

    def _path_pose(self, i: int) -> np.ndarray:
        ref, rel = self._path_ref[i], self._path_rel[i]
        return rel if ref == NO_KEYFRAME else compose(self.graph.poses[ref], rel)

    def _new_view(self, steps: list[np.ndarray], elapsed: float) -> bool:
        """Whether a scan `steps` (motions, by whatever estimates) and `elapsed` seconds from the
        last one drawn sees enough that is new to be drawn (as a keyframe or a sparse run)."""
        cfg = self.config
        return (
            max(np.hypot(s[0], s[1]) for s in steps) >= cfg.minimum_travel_distance
            or max(abs(s[2]) for s in steps) >= cfg.minimum_travel_heading
            or elapsed >= cfg.keyframe_time_interval
        )

    def restart_at(self, pose) -> None:
        """The robot starts over at `pose` (x, y, yaw in the map frame) with odometry of its own:
        a resumed map's new session, after the odometry restarted with the robot, or a new map
        whose frame is not where the robot starts. Its next scan is searched around `pose`
        (within the loop-closure windows) against the keyframes mapped nearest it, and its first
        keyframe is linked to the nearest of them by that match alone, not by odometry (where
        nothing is mapped near, or nothing matches, by the pose given)."""
        pose = _planar_pose("pose", pose)
        self._restart_pose = pose
        self._session_start = len(self.keyframes)
        self._odometry.restart()
        self._last_odom, self._last_motion, self._local, self._pending = None, np.zeros(3), {}, []
        if self._keyframe_odom:
            self._keyframe_odom[-1] = None  # in an odometry frame that is gone

    def _predict(self, odom: np.ndarray | None) -> np.ndarray:
        if self._restart_pose is not None:
            return self._restart_pose.copy()
        last = self._last_pose()
        if last is None:
            return odom.copy() if odom is not None else np.zeros(3)
        if odom is not None and self._last_odom is not None:
            return compose(last, between(self._last_odom, odom))
        return compose(last, self._last_motion)  # no odometry: constant velocity

    def _append_path(self, stamp: float, pose: np.ndarray, previous: np.ndarray | None, arrived=None) -> None:
        """arrived: where the motion from `previous` ended before the graph moved it (a loop
        closure's correction is no motion to carry on); default `pose`."""
        ref = len(self.keyframes) - 1
        self._path_stamp.append(stamp)
        self._path_ref.append(ref)
        self._path_rel.append(pose.copy() if ref == NO_KEYFRAME else between(self.graph.poses[ref], pose))
        if previous is not None:
            self._last_motion = between(previous, pose if arrived is None else arrived)

    def _add_keyframe(self, scan: Scan, pose, odom, previous, match: MatchResult | None, moved=None,
                      movable=None) -> ScanResult:
        """moved: which of the scan's returns the local map saw through (None: none); movable: its
        _movable_returns(), where add_scan has worked them out already (None: not yet)."""
        cfg = self.config
        j = self.graph.add_node(pose)
        travel = 0.0
        if j and j == self._session_start:
            travel = self._link_restart(j, scan, pose, match)
        elif j > 0:
            i = j - 1
            travel = self._keyframe_travel[i] + float(np.hypot(*between(self.graph.poses[i], pose)[:2]))
            if match is not None:
                self.graph.add_between(MATCH, i, j, between(self.graph.poses[i], pose), rotated_covariance(match.covariance, -pose[2]))
            if odom is not None and self._keyframe_odom[i] is not None:
                step = between(self._keyframe_odom[i], odom)
                self.graph.add_between(ODOMETRY, i, j, step, self._odometry_covariance(step))
            else:
                # No odometry between the two: the chain is kept connected by the estimated
                # motion. Besides a match (which may leave a direction unpinned, down a corridor)
                # as uncertain as odometry over it would be; alone, a guess, as uncertain as the
                # search window.
                motion = between(self.graph.poses[i], pose)
                if match is not None:
                    covariance = self._odometry_covariance(motion)
                else:
                    covariance = np.diag([cfg.search_linear_window, cfg.search_linear_window, cfg.search_angular_window]) ** 2
                self.graph.add_between(ODOMETRY, i, j, motion, covariance)
        self.keyframes.append(scan)
        self._moved.append(np.zeros(len(scan.points), dtype=bool) if moved is None else moved)
        self._static.append(self._keeping(scan, ~self._moved[j]))
        self._rays.append(rays(scan))
        self._views.append(rays(scan, free=True))
        self._movable.append(self._movable_returns(scan) if movable is None else movable)
        self._surfaces.append(self._surface(self._static[j]))
        self._keyframe_odom.append(odom)
        self._keyframe_travel.append(travel)
        full = self._evidence(j) >= 1.0
        if odom is not None:  # only a full scan's good match is evidence of the odometry's errors
            pins_it = full and match is not None and match.weakest_constraint >= cfg.match_minimum_constraint
            self._odometry.keyframe(match.pose if pins_it else None)
        # A sparse keyframe does not search: too few points to tell a revisit from aliasing.
        search = cfg.do_loop_closing and full and (
            self._closure_keyframe is None or j - self._closure_keyframe >= cfg.loop_closure_spacing
        )
        closures = self._close_loops(j, scan, pose) if search else ()
        if closures:
            self._odometry.break_chain()
        info = self.graph.update(cfg.loop_closure_optimizer_iterations if closures else 0)
        self._drop_moved(j)
        self._local = {}
        self._append_path(scan.stamp, self.graph.poses[j], previous, arrived=pose)
        self._map_scans.append(scan)
        self._map_path_index.append(len(self._path_stamp) - 1)
        return ScanResult(
            scan.stamp, "keyframe", self.graph.poses[j].copy(), keyframe_index=j,
            match_response=None if match is None else match.response, loop_closures=closures, optimization=info,
            covariance=self.graph.covariance(j).copy(),
        )

    def _link_restart(self, j: int, scan: Scan, pose, match: MatchResult | None) -> float:
        """The first keyframe since restart_at, linked to the keyframe mapped nearest it: by its
        match against the map there, or else by the pose given, as uncertain as the window it
        was searched in (no odometry spans the restart). Returns its travel: the last keyframe's
        (the robot did not drive the jump)."""
        cfg = self.config
        anchor = int(np.argmin(np.hypot(*(self.graph.poses[:j, :2] - pose[:2]).T)))
        if match is not None:
            self.graph.add_between(MATCH, anchor, j, between(self.graph.poses[anchor], pose),
                                   rotated_covariance(match.covariance, -pose[2]))
            log.info("scan at %.6f, the first keyframe since restart_at, placed on the map (response %.2f)",
                     scan.stamp, match.response)
        else:
            window = np.diag([cfg.loop_search_linear_window, cfg.loop_search_linear_window, cfg.loop_search_angular_window])
            self.graph.add_between(ODOMETRY, anchor, j, between(self.graph.poses[anchor], pose), window**2)
            log.warning("scan at %.6f, the first keyframe since restart_at, has no trusted match on the map around "
                        "the pose given: mapping goes on from that pose (is it right?)", scan.stamp)
        return self._keyframe_travel[j - 1]

    def _map_sparse(self, scan: Scan) -> None:
        """Collect sparse scans into runs for the map: once the sparse scans of the last
        sparse_map_window seconds hold minimum_valid_points returns between them, they are merged
        (each ray from where it was cast, by the path poses) into one scan drawn at the newest
        one's pose, if it moved as far from the last drawn scan as a keyframe must. So a stretch
        of predicted scans, each sure of only a few beams, still maps the room it crosses, and
        weighs in the grid like the keyframes it stands in for; a lone stray return is not
        drawn. Runs stay out of matching and the graph."""
        cfg = self.config
        newest = len(self._path_stamp) - 1
        self._sparse = [(i, s) for i, s in self._sparse if scan.stamp - s.stamp < cfg.sparse_map_window]
        self._sparse.append((newest, scan))
        if sum(len(s.points) for _, s in self._sparse) < cfg.minimum_valid_points:
            return
        run, self._sparse = self._sparse, []
        pose = self._path_pose(newest)
        if self._map_path_index:
            drawn = self._map_path_index[-1]
            if not self._new_view([between(self._path_pose(drawn), pose)], scan.stamp - self._path_stamp[drawn]):
                return
        moves = [between(pose, self._path_pose(i)) for i, _ in run]
        origins = [transform_points(m, s.origin[None]) for m, (_, s) in zip(moves, run)]
        self._map_scans.append(Scan(
            scan.stamp,
            np.vstack([transform_points(m, s.points) for m, (_, s) in zip(moves, run)]),
            np.vstack([transform_points((0.0, 0.0, m[2]), s.normals) for m, (_, s) in zip(moves, run)]),
            np.vstack([transform_points(m, s.free_ends) for m, (_, s) in zip(moves, run)]),
            np.vstack([np.repeat(o, len(s.points), axis=0) for o, (_, s) in zip(origins, run)]
                      + [np.repeat(o, len(s.free_ends), axis=0) for o, (_, s) in zip(origins, run)]),
        ))
        self._map_path_index.append(newest)

    def covariance_by_odometry(self, pose) -> np.ndarray:
        """Covariance (x, y, theta; map frame) of `pose` reached from the last keyframe by
        odometry (or the motion so far): the keyframe's marginal, carried there, and the odometry
        noise the SLAM assumes over the way."""
        return self._covariance_from_keyframe(pose, None)

    def _covariance_from_keyframe(self, pose, relative: np.ndarray | None) -> np.ndarray:
        """The last keyframe's covariance carried to `pose` (the map frame's origin stands in
        before the first), plus `relative` (map frame), how uncertain `pose` is given the
        keyframe's; default: odometry's over the way."""
        anchor, anchor_covariance = np.zeros(3), np.zeros((3, 3))
        if self.keyframes:
            last = len(self.keyframes) - 1
            anchor, anchor_covariance = self.graph.poses[last], self.graph.covariance(last)
        step = between(anchor, pose)
        relative = self._odometry_covariance(step) if relative is None else rotated_covariance(relative, -anchor[2])
        return compose_covariance(anchor, anchor_covariance, step, relative)

    def odometry_step(self, step) -> np.ndarray:
        """An odometry increment (between two of the odometry's poses) as the SLAM would use it:
        without the systematic errors estimated so far."""
        return self._odometry.corrected(np.asarray(step, dtype=np.float64))

    @property
    def odometry_calibration(self) -> tuple[float, float]:
        """(distance scale, heading bias in rad per metre) the odometry is corrected by now."""
        return self._odometry.scale, self._odometry.heading_bias

    def _odometry_covariance(self, step: np.ndarray) -> np.ndarray:
        cfg = self.config
        st = cfg.odometry_translation_sigma + cfg.odometry_translation_sigma_per_meter * np.hypot(step[0], step[1])
        sr = cfg.odometry_rotation_sigma + cfg.odometry_rotation_sigma_per_radian * abs(step[2])
        return np.diag([st**2, st**2, sr**2])

    def _local_matcher(self, linear_window: float, near=None) -> ScanMatcher:
        if linear_window not in self._local:
            members = self._local_members(near)
            self._local[linear_window] = self._matcher(members, [self.graph.poses[k] for k in members], linear_window)
        return self._local[linear_window]

    def _local_members(self, near=None) -> list[int]:
        """The newest keyframes, back until they hold scan_buffer_size full keyframes' worth of
        points or leave scan_buffer_maximum_scan_distance: after a stretch of sparse keyframes
        (predicted scans, a degraded LiDAR) the local map still holds the dense ones before it,
        so the first full scan after the stretch can be placed against them. After restart_at
        the newest are those since; until they hold enough, the keyframes before it nearest
        the robot (`near`, else the newest keyframe) make up the rest."""
        cfg = self.config
        newest = len(self.keyframes) - 1
        start = self._session_start or 0
        centre = self.graph.poses[newest, :2] if near is None or newest >= start else np.asarray(near)[:2]
        members, evidence = [], 0.0
        for k in range(newest, start - 1, -1):
            far = np.hypot(*(self.graph.poses[k, :2] - centre)) > cfg.scan_buffer_maximum_scan_distance
            if evidence >= cfg.scan_buffer_size or far:
                break
            members.append(k)
            evidence += self._evidence(k)
        if start and evidence < cfg.scan_buffer_size:
            distance = np.hypot(*(self.graph.poses[:start, :2] - centre).T)
            for k in np.argsort(distance, kind="stable"):
                if evidence >= cfg.scan_buffer_size or distance[k] > cfg.scan_buffer_maximum_scan_distance:
                    break
                members.append(int(k))
                evidence += self._evidence(int(k))
        return sorted(members)

    def _evidence(self, k: int) -> float:
        """Keyframe k's points as a fraction of a full scan's (match_independent_points)."""
        return min(1.0, len(self.keyframes[k].points) / self.config.match_independent_points)

    def _drop_moved(self, j: int) -> None:
        """Leave out of matching the returns of the local map's keyframes that keyframe j sees
        through, as j's own that they saw through were (people walking by): left in, they pull
        the matches along with them, and a corridor has little else to pin the motion along it.
        The keyframes keep every return: what was seen through is still where a beam ended."""
        members = [m for m in self._local_members()[:-1] if self._evidence(m) >= 1.0]
        if not members or self._evidence(j) < 1.0:
            return
        movable = [self._movable[m] for m in members]
        owner = np.repeat(np.arange(len(members)), [len(i) for i in movable])
        at = between(self.graph.poses[j], self.graph.poses[members])[owner]  # in j's frame
        points = transform_points(at, np.vstack([self.keyframes[m].points[i] for m, i in zip(members, movable)]))
        normals = transform_points(at * (0.0, 0.0, 1.0), np.vstack([self.keyframes[m].normals[i] for m, i in zip(members, movable)]))
        seen = self._seen_through(points, normals, self.graph.poses[j], [j])
        for o in np.unique(owner[seen]):
            moved = np.zeros(len(self.keyframes[members[o]].points), dtype=bool)
            moved[movable[o][seen[owner == o]]] = True
            self._mark_moved(members[o], moved)

    def _seen_through(self, points: np.ndarray, normals: np.ndarray, pose: np.ndarray, seers: list[int]) -> np.ndarray:
        """Which of `points` (movable returns, in the robot frame at `pose`, with their normals)
        one of the full keyframes among `seers` saw through. Only full scans
        (match_independent_points returns) take part, as seers or (the callers' check) seen: a
        sparse one's few, noisy returns (a predicted scan) cannot tell what moved from what its
        noise and gaps hide."""
        margin = self.config.seen_through_margin
        seers = [k for k in seers if self._evidence(k) >= 1.0]
        if not np.isfinite(margin) or not seers or not len(points):
            return np.zeros(len(points), dtype=bool)
        at = np.repeat(between(self.graph.poses[seers], pose).reshape(-1, 3), len(points), axis=0)  # seer by seer
        in_seers = transform_points(at, np.tile(points, (len(seers), 1)))
        turned = transform_points(at * (0.0, 0.0, 1.0), np.tile(normals, (len(seers), 1)))
        seer_of_point = np.repeat(np.arange(len(seers)), len(points))
        looks = Seers([self._rays[k] for k in seers], [self.keyframes[k].origin for k in seers])
        looked = seen_through(in_seers, turned, seer_of_point, looks, margin)
        return looked.reshape(len(seers), len(points)).any(axis=0)

    def _movable_returns(self, scan: Scan) -> np.ndarray:
        """Indices of the scan's returns that may be seen through: those with a normal (an
        isolated return is never judged) on objects at most SEEN_THROUGH_MAX_EXTENT across:
        people, not the ends of walls, which a few centimetres of disagreement along a wall seen
        at a glancing angle may put between two beams that pass through the doorway beside them."""
        return np.flatnonzero(scan.normals.any(axis=1) & small_objects(scan, SEEN_THROUGH_MAX_EXTENT))

    def _keeping(self, scan: Scan, keep: np.ndarray) -> Scan:
        if keep.all():
            return scan
        points = scan.points[keep]
        return Scan(scan.stamp, points, surface_normals(points, self.config.surface_max_point_gap), scan.free_ends, scan.origin)

    def _mark_moved(self, k: int, moved: np.ndarray) -> None:
        if not (moved & ~self._moved[k]).any():
            return
        self._moved[k] = self._moved[k] | moved
        self._static[k] = self._keeping(self.keyframes[k], ~self._moved[k])
        self._surfaces[k] = self._surface(self._static[k])

    def _surface(self, scan: Scan) -> np.ndarray:
        return densify(scan.points, self.config.surface_max_point_gap, self.config.search_resolution / 2)

    def _matcher(self, members: list[int], poses, linear_window: float) -> ScanMatcher:
        """A matcher for the points of `members` drawn at `poses` (in whatever frame those are)."""
        poses = np.asarray(poses, dtype=np.float64)
        scans = [self._static[k] for k in members]
        at_points = np.repeat(poses, [len(s.points) for s in scans], axis=0)  # each point's keyframe pose
        points = transform_points(at_points, np.vstack([s.points for s in scans]))
        normals = transform_points(at_points * (0.0, 0.0, 1.0), np.vstack([s.normals for s in scans]))
        surfaces = [self._surfaces[k] for k in members]
        surfaces = transform_points(np.repeat(poses, [len(s) for s in surfaces], axis=0), np.vstack(surfaces))
        return ScanMatcher(points, normals, self.config, linear_window, field_points=surfaces)

    def _submap(self, chunk: int) -> _Submap:
        """Keyframes chunk*S .. chunk*S+S-1 in the frame of the first; rebuilt when their
        relative poses have changed by more than a search cell."""
        cfg = self.config
        size = cfg.scan_buffer_size
        members = list(range(chunk * size, (chunk + 1) * size))
        rel = between(self.graph.poses[members[0]], self.graph.poses[members])
        cached = self._submaps.pop(chunk, None)  # re-inserted last: the cache is least-recently-used
        if cached is None or np.abs(cached.relative_poses[:, :2] - rel[:, :2]).max() > cfg.search_resolution / 2:
            cached = _Submap(rel, self._matcher(members, rel, cfg.loop_search_linear_window))
        self._submaps[chunk] = cached
        if len(self._submaps) > SUBMAP_CACHE_SIZE:
            del self._submaps[next(iter(self._submaps))]
        return cached

    def _loop_candidates(self, j: int, pose: np.ndarray) -> list[int]:
        """Chunks near `pose`, entirely at least loop_minimum_travel_distance back and holding
        loop_submap_minimum_fill of a full submap's points, nearest first."""
        cfg = self.config
        size = cfg.scan_buffer_size
        travel = np.array(self._keyframe_travel)
        n_chunks = int(np.searchsorted(travel, travel[j] - cfg.loop_minimum_travel_distance, side="right")) // size
        if n_chunks == 0:
            return []
        old = self.graph.poses[: n_chunks * size]
        dist = np.hypot(old[:, 0] - pose[0], old[:, 1] - pose[1])
        near = np.flatnonzero(dist <= cfg.loop_search_maximum_distance)
        chunks = near // size
        order = np.argsort(dist[near], kind="stable")
        _, first = np.unique(chunks[order], return_index=True)
        filled = (
            int(c) for c in chunks[order][np.sort(first)]
            if sum(self._evidence(k) for k in range(c * size, (c + 1) * size)) >= cfg.loop_submap_minimum_fill * size
        )
        return list(islice(filled, cfg.loop_max_candidates))

    def _saw_free(self, seers, pose: np.ndarray, origin: np.ndarray) -> bool:
        """Whether one of the keyframes `seers` saw the point `origin` (in the robot frame at
        `pose`) as free space."""
        seers = list(seers)
        at = between(self.graph.poses[seers], pose).reshape(-1, 3)  # the robot at `pose` in each seer's frame
        points = transform_points(at, np.tile(np.asarray(origin, float), (len(seers), 1)))
        looks = Seers([self._views[k] for k in seers], [self.keyframes[k].origin for k in seers])
        return bool(seen_free(points, np.arange(len(seers)), looks).any())

    def _close_loops(self, j: int, scan: Scan, pose: np.ndarray) -> tuple[LoopClosure, ...]:
        cfg = self.config
        # A correction larger than the consistency bounds must be confirmed by a pending closure
        # of a recent keyframe, loop_confirmation_travel back, implying the same correction:
        # aliasing rarely repeats consistently from another viewpoint (the next keyframe, seeing
        # nearly the same scan, would repeat it). Pending closures nearer than that are dropped
        # with the rest: they add no evidence the confirming one does not carry.
        self._pending = [p for p in self._pending if j - p.keyframe <= cfg.loop_confirmation_keyframes]
        closure = self._verified_closure(j, scan, pose)
        if closure is None:
            return ()
        accepted = [closure]
        if not self._consistent(closure.correction, np.zeros(3)):
            confirming = [
                p for p in self._pending
                if self._consistent(closure.correction, p.correction)
                and self._keyframe_travel[j] - self._keyframe_travel[p.keyframe] >= cfg.loop_confirmation_travel
            ]
            if not confirming:
                log.debug("loop closure of keyframe %d pending: correction %.2f m needs confirmation",
                          j, np.hypot(*closure.correction[:2]))
                self._pending.append(closure)
                return ()
            accepted = confirming + accepted
        self._pending = []
        closures = []
        for p in accepted:
            m = p.match
            # The submap is in the anchor's frame: so are the match's pose and covariance.
            self.graph.add_between(LOOP, p.anchor, p.keyframe, m.pose, rotated_covariance(_loosened(m, cfg), -m.pose[2]),
                                   cfg.loop_robust_kernel_scale)
            closures.append(LoopClosure(p.keyframe, p.anchor, m.pose, m.response, float(np.hypot(*p.correction[:2]))))
        self._closure_travel = self._keyframe_travel[j]
        self._closure_keyframe = j
        return tuple(closures)

    def _verified_closure(self, j: int, scan: Scan, pose: np.ndarray) -> _PendingClosure | None:
        """The first candidate submap, nearest first, that the keyframe's scan matches well. A
        match that would correct the estimate beyond the consistency bounds must also hold in the
        whole pass the submap is part of; where the pass places the scan elsewhere, its match is
        the closure's (if it too matches well)."""
        cfg = self.config
        max_correction = cfg.loop_max_correction + cfg.loop_max_correction_per_meter * (
            self._keyframe_travel[j] - self._closure_travel)
        for chunk in self._loop_candidates(j, pose):
            anchor = chunk * cfg.scan_buffer_size
            prediction = between(self.graph.poses[anchor], pose)
            m = self._submap(chunk).matcher.match(
                scan.points, prediction, cfg.loop_search_linear_window, cfg.loop_search_angular_window,
                min_gain=cfg.search_minimum_gain, minimum_response=cfg.loop_match_minimum_response,
                search_points=scan.surface_points)
            if not self._closes_well(j, anchor, m, pose, max_correction):
                continue
            correction = _correction(compose(self.graph.poses[anchor], m.pose), pose)
            if not self._consistent(correction, np.zeros(3)):
                whole = self._pass_match(j, scan, pose, anchor, m)
                offset = between(m.pose, whole.pose)
                if (np.hypot(offset[0], offset[1]) > cfg.loop_consistency_translation
                        or abs(offset[2]) > cfg.loop_consistency_rotation):
                    log.debug("loop closure %d -> %d: its pass places the scan %.2f m from the submap's match", anchor, j,
                              np.hypot(offset[0], offset[1]))
                    if not self._closes_well(j, anchor, whole, pose, max_correction):
                        continue
                    m, correction = whole, _correction(compose(self.graph.poses[anchor], whole.pose), pose)
            return _PendingClosure(j, anchor, m, correction)
        return None

    def _closes_well(self, j: int, anchor: int, m: MatchResult, pose: np.ndarray, max_correction: float) -> bool:
        """Whether a match of keyframe j (at `pose`) in the frame of keyframe `anchor` may close
        a loop: it scores well, pins every direction, and corrects within the drift bound and
        not far along a direction few of its points pin."""
        cfg = self.config
        if m.response < cfg.loop_match_minimum_response or m.inlier_fraction < cfg.loop_match_minimum_inliers:
            return False
        if np.sqrt(np.linalg.eigvalsh(m.covariance[:2, :2]).max()) > cfg.loop_match_maximum_sigma:
            return False  # a direction the scan does not pin (a corridor): aliasing would go unseen
        world = compose(self.graph.poses[anchor], m.pose)
        if np.hypot(*(world[:2] - pose[:2])) > max_correction:
            log.debug("loop closure %d -> %d rejected: correction beyond the drift bound", anchor, j)
            return False
        if _moves_along_weak_direction(m, self.graph.poses[anchor][2], world[:2] - pose[:2], cfg):
            log.debug("loop closure %d -> %d rejected: large correction along a direction few points pin", anchor, j)
            return False
        # Matched from where its submap never looked (behind the start of a corridor), a scan
        # sees what the submap did not (the corridor's true end), and the match slides it to the
        # ends the submap saw: a closure biased along the corridor that the correct ones after
        # it cannot undo. Judged where the match puts the keyframe, not at the estimate, which
        # may have drifted through a wall.
        if not self._saw_free(range(anchor, anchor + cfg.scan_buffer_size), world, self.keyframes[j].origin):
            log.debug("loop closure %d -> %d rejected: its submap never saw where the match puts the keyframe", anchor, j)
            return False
        return True

    def _pass_match(self, j: int, scan: Scan, pose: np.ndarray, anchor: int, submap_match: MatchResult) -> MatchResult:
        """Keyframe j's scan matched, from `pose`, against the whole pass submap `anchor` is part
        of: the old full keyframes before and after it, as long as they stay within the scan's
        reach of `pose`; in the anchor's frame, as the submap's match. A submap holds a few metres
        of a corridor: a scan looking the other way along it shares only the side walls and
        lands where most of its points overlap them, metres off, as well as a submap ever
        matches; the pass holds what pins the scan along the corridor (its far end, seen on the
        way in)."""
        cfg = self.config
        origin = self.graph.poses[anchor]
        travel = np.array(self._keyframe_travel)
        n_old = int(np.searchsorted(travel, travel[j] - cfg.loop_minimum_travel_distance, side="right"))
        reach = min(float(np.hypot(*scan.points.T).max()), cfg.max_laser_range)
        prediction = between(origin, pose)
        window = max(cfg.loop_search_linear_window,
                     float(np.hypot(*(submap_match.pose[:2] - prediction[:2]))) + cfg.loop_consistency_translation)
        # driven within as far of the submap as the scan reaches (not the way back, which
        # carries the very drift in question), and that near the estimate
        within = ((np.hypot(*(self.graph.poses[:n_old, :2] - pose[:2]).T) <= reach + window)
                  & (np.abs(travel[:n_old] - travel[anchor]) <= reach + window))
        first, last = anchor, min(anchor + cfg.scan_buffer_size, n_old) - 1
        while first > 0 and within[first - 1]:
            first -= 1
        while last + 1 < n_old and within[last + 1]:
            last += 1
        members = [k for k in range(first, last + 1) if self._evidence(k) >= 1.0]
        if not members:  # a submap of sparse keyframes alone: no pass to ask
            return submap_match
        return self._matcher(members, between(origin, self.graph.poses[members]), window).match(
            scan.points, prediction, window, cfg.loop_search_angular_window, min_gain=cfg.search_minimum_gain,
            minimum_response=cfg.loop_match_minimum_response, search_points=scan.surface_points)

    def _consistent(self, a: np.ndarray, b: np.ndarray) -> bool:
        d = compose(a, inverse(b))
        return np.hypot(d[0], d[1]) <= self.config.loop_consistency_translation and abs(d[2]) <= self.config.loop_consistency_rotation

    # --- persistence ---------------------------------------------------------------------------
    def save_state(self, path: str | Path) -> None:
        """Everything needed to resume: config, keyframe and mapped sparse scans, graph record,
        path, tracking state, submap cache poses and the grid (npz, no pickles)."""
        grid = self._grid.grid
        nan3 = np.full(3, np.nan)
        keyframe_ids = {id(k): j for j, k in enumerate(self.keyframes)}
        map_keyframe = np.array([keyframe_ids.get(id(s), -1) for s in self._map_scans], dtype=np.int64)
        arrays = {
            "format": np.array(STATE_FORMAT),
            "config_json": np.array(json.dumps(as_dict(self.config))),
            **_scan_arrays("kf", self.keyframes),
            **_scan_arrays("sparse", [s for s, k in zip(self._map_scans, map_keyframe) if k < 0]),
            "map_keyframe": map_keyframe,  # per drawn scan: its keyframe, or -1 for the next sparse one
            "map_path_index": np.array(self._map_path_index, dtype=np.int64),
            **_scan_arrays("unmapped", [s for _, s in self._sparse]),
            "unmapped_path_index": np.array([i for i, _ in self._sparse], dtype=np.int64),
            "kf_odom": np.array([nan3 if o is None else o for o in self._keyframe_odom]).reshape(-1, 3),
            "kf_travel": np.array(self._keyframe_travel, dtype=np.float64),
            "kf_moved": np.concatenate(self._moved) if self._moved else np.zeros(0, dtype=bool),
            "path_stamp": np.array(self._path_stamp, dtype=np.float64),
            "path_ref": np.array(self._path_ref, dtype=np.int64),
            "path_rel": np.array(self._path_rel, dtype=np.float64).reshape(-1, 3),
            "last_odom": nan3 if self._last_odom is None else self._last_odom,
            "odometry_calibration": self._odometry.to_array(),
            "last_motion": self._last_motion,
            "restart_pose": nan3 if self._restart_pose is None else self._restart_pose,
            "session_start": np.array(-1 if self._session_start is None else self._session_start),
            "closure_travel": np.array(self._closure_travel),
            "closure_keyframe": np.array(-1 if self._closure_keyframe is None else self._closure_keyframe),
            "pending_ints": np.array([(p.keyframe, p.anchor) for p in self._pending], dtype=np.int64).reshape(-1, 2),
            "pending_pose": np.array([p.match.pose for p in self._pending]).reshape(-1, 3),
            "pending_covariance": np.array([p.match.covariance for p in self._pending]).reshape(-1, 3, 3),
            "pending_score": np.array([(p.match.response, p.match.inlier_fraction, p.match.weakest_constraint, *p.match.weakest_direction)
                                       for p in self._pending]).reshape(-1, 5),
            "pending_correction": np.array([p.correction for p in self._pending]).reshape(-1, 3),
            "submap_chunks": np.array(list(self._submaps), dtype=np.int64),  # in LRU order
            "submap_poses": np.array([m.relative_poses for m in self._submaps.values()]).reshape(
                -1, self.config.scan_buffer_size, 3),
            "grid_drawn_poses": self._grid.drawn_poses,
            "grid_rebuilds": np.array(self._grid.rebuilds),
            **self.graph.to_arrays(),
        }
        if grid is not None:
            arrays.update(grid_log_odds=grid.log_odds, grid_observed=grid.observed, grid_origin=grid.origin)
        # whole or not at all: a state may be written over the one it was resumed from
        partial = Path(path).with_name(Path(path).name + ".partial")
        with open(partial, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(partial, path)

    @classmethod
    def load_state(cls, path: str | Path) -> "Slam":
        """The SLAM saved by `save_state`, with the config it was saved with, ready to go on.
        Reads arrays and JSON only (never pickles); a file that is not such a state, or is
        damaged, raises ValueError naming it."""
        try:
            return cls._from_state(path)
        except FileNotFoundError:
            raise
        except (OSError, EOFError, zipfile.BadZipFile, KeyError, IndexError, TypeError, ValueError, MemoryError) as err:
            if str(path) in str(err):  # said already
                raise
            why = "it holds pickled objects, which are never loaded" if "pickled" in str(err) else f"{type(err).__name__}: {err}"
            raise ValueError(f"{path}: not a SLAM state, or a damaged one ({why})") from err

    @classmethod
    def _from_state(cls, path: str | Path) -> "Slam":
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as archive:
                size = sum(member.file_size for member in archive.infolist())
            if size > MAX_STATE_BYTES:
                raise ValueError(f"{path}: not a SLAM state ({size / 2**30:.1f} GiB of arrays uncompressed, over the "
                                 f"{MAX_STATE_BYTES / 2**30:g} GiB a state can hold); not loaded")
        with np.load(path, allow_pickle=False) as data:
            a = {k: data[k] for k in data.files}
        if int(a["format"]) not in (1, STATE_FORMAT):
            raise ValueError(f"{path}: SLAM state format {int(a['format'])}, expected {STATE_FORMAT}")
        if int(a["format"]) == 1:  # keyframes were all the map, each drawn at its own path entry
            n_kf = len(a["kf_stamp"])
            empty = _scan_arrays("", [])
            for group in ("sparse", "unmapped"):
                a.update({group + k: v for k, v in empty.items()})
            a.update(map_keyframe=np.arange(n_kf), unmapped_path_index=np.zeros(0, dtype=np.int64),
                     map_path_index=np.searchsorted(a["path_stamp"], a["kf_stamp"]),
                     kf_n_origins=np.ones(n_kf, dtype=np.int64))
        slam = cls(from_dict(SlamConfig, json.loads(str(a["config_json"])), source=str(path)))
        slam.keyframes = _scans_from_arrays(a, "kf")
        counts = [len(k.points) for k in slam.keyframes]
        moved = a.get("kf_moved", np.zeros(sum(counts), dtype=bool))  # none before seen_through_margin
        slam._moved = np.split(moved, np.cumsum(counts)[:-1]) if counts else []
        slam._static = [slam._keeping(k, ~m) for k, m in zip(slam.keyframes, slam._moved)]
        slam._rays = [rays(k) for k in slam.keyframes]
        slam._views = [rays(k, free=True) for k in slam.keyframes]
        slam._movable = [slam._movable_returns(k) for k in slam.keyframes]
        slam._surfaces = [slam._surface(k) for k in slam._static]
        sparse = iter(_scans_from_arrays(a, "sparse"))
        slam._map_scans = [slam.keyframes[k] if k >= 0 else next(sparse) for k in a["map_keyframe"]]
        slam._map_path_index = a["map_path_index"].tolist()
        slam._sparse = list(zip(a["unmapped_path_index"].tolist(), _scans_from_arrays(a, "unmapped")))
        slam._keyframe_odom = [None if np.isnan(o).any() else o for o in a["kf_odom"]]
        slam._keyframe_travel = a["kf_travel"].tolist()
        slam._path_stamp = a["path_stamp"].tolist()
        slam._path_ref = a["path_ref"].tolist()
        slam._path_rel = list(a["path_rel"])
        slam._last_odom = None if np.isnan(a["last_odom"]).any() else a["last_odom"]
        if "odometry_calibration" in a:  # else saved before the calibration: it starts afresh
            slam._odometry.restore(a["odometry_calibration"])
        slam._last_motion = a["last_motion"]
        restart_pose = a.get("restart_pose", np.full(3, np.nan))  # none before restart_at
        slam._restart_pose = None if np.isnan(restart_pose).any() else restart_pose
        slam._session_start = int(a["session_start"]) if int(a.get("session_start", -1)) >= 0 else None
        slam._closure_travel = float(a["closure_travel"])
        slam._closure_keyframe = None if int(a["closure_keyframe"]) < 0 else int(a["closure_keyframe"])
        slam._pending = [  # saved before 8b0fc89 without the weakest direction: taken as well pinned
            _PendingClosure(int(k), int(anchor), MatchResult(pose, score[0], score[1], cov, *_weakest(score[2:])), corr)
            for (k, anchor), pose, cov, score, corr in zip(
                a["pending_ints"], a["pending_pose"], a["pending_covariance"], a["pending_score"], a["pending_correction"])
        ]
        slam.graph = PoseGraph.from_arrays(a)
        for chunk, rel in zip(a["submap_chunks"], a["submap_poses"]):
            members = range(chunk * len(rel), (chunk + 1) * len(rel))
            slam._submaps[int(chunk)] = _Submap(rel, slam._matcher(list(members), rel, slam.config.loop_search_linear_window))
        if "grid_log_odds" in a:
            slam._grid.grid = OccupancyGrid(a["grid_log_odds"], a["grid_observed"], a["grid_origin"], slam.config.resolution)
        slam._grid.drawn_poses = a["grid_drawn_poses"]
        slam._grid.rebuilds = int(a["grid_rebuilds"])
        return slam


def _planar_pose(name: str, pose) -> np.ndarray:
    """(x, y, theta) as an array, or ValueError naming `name`."""
    try:
        pose = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (x, y, theta) numbers, got {pose!r}") from None
    if pose.shape != (3,) or not np.isfinite(pose).all():
        raise ValueError(f"{name} must be (x, y, theta), finite, got {pose.tolist()}")
    return pose


def _weakest(saved: np.ndarray) -> tuple:
    """(weakest_constraint, weakest_direction) of a saved pending closure, MatchResult's defaults
    for a state that has none."""
    return (float(saved[0]), saved[1:3].copy()) if len(saved) == 3 else ()


def _fuse(a: np.ndarray, cov_a: np.ndarray, b: np.ndarray, cov_b: np.ndarray) -> np.ndarray:
    """Information-weighted mean of two pose estimates."""
    info_a, info_b = np.linalg.inv(cov_a), np.linalg.inv(cov_b)
    fused = b + np.linalg.solve(info_a + info_b, info_a @ _difference(a, b))
    fused[2] = wrap_angle(fused[2])
    return fused


def _difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b for poses (x, y, theta), theta wrapped."""
    d = np.asarray(a, dtype=np.float64) - b
    d[2] = wrap_angle(d[2])
    return d


def _mahalanobis2(a: np.ndarray, b: np.ndarray, covariance: np.ndarray) -> float:
    """Squared Mahalanobis length of the difference of poses a and b."""
    d = _difference(a, b)
    return float(d @ np.linalg.solve(covariance, d))


def _outside(pose: np.ndarray, centre: np.ndarray, linear_window: float, angular_window: float) -> bool:
    """Whether `pose` lies outside the search window around `centre`."""
    d = np.abs(_difference(pose, centre))
    return bool(d[0] > linear_window or d[1] > linear_window or d[2] > angular_window)


def _moves_along_weak_direction(match: MatchResult, frame_heading: float, moved: np.ndarray, cfg: SlamConfig) -> bool:
    """Whether `match` moves a pose by `moved` (map frame) farther than
    match_maximum_weak_correction along its weakest direction, where that holds under
    match_minimum_constraint of the matched points' normals; frame_heading: the heading of the
    matcher's frame in the map frame."""
    if match.weakest_constraint >= cfg.match_minimum_constraint:
        return False
    weakest = transform_points(np.array([0.0, 0.0, frame_heading]), match.weakest_direction[None])[0]
    return abs(moved @ weakest) > cfg.match_maximum_weak_correction


def _loosened(match: MatchResult, cfg: SlamConfig) -> np.ndarray:
    """The match's covariance, 1 m more uncertain along a weakest direction that under
    match_minimum_constraint of its points pin: those few points may be aliased (a doorway
    along a corridor), yet the covariance, counting every point, would let such a loop closure
    and the revisit's next ones outweigh one that pins the direction well."""
    return match.covariance if match.weakest_constraint >= cfg.match_minimum_constraint else _loose_along_weakest(match)


def _loose_along_weakest(match: MatchResult) -> np.ndarray:
    """The match's covariance, 1 m more uncertain along its weakest direction."""
    loose = match.covariance.copy()
    loose[:2, :2] += np.outer(match.weakest_direction, match.weakest_direction)
    return loose


def _unobserved_share(inliers: float, cfg: SlamConfig) -> float:
    """The share of the normals under which a direction counts as not observed: a full scan's
    match_unobserved_constraint, as many points' worth of normals for a sparse scan (of 21
    points, 3 that pin it are no more than a full scan's noise)."""
    return cfg.match_unobserved_constraint * max(1.0, cfg.match_independent_points / max(inliers, 1.0))


def _keep_along(direction: np.ndarray, pose: np.ndarray, prediction: np.ndarray) -> np.ndarray:
    """`pose` with its position along the unit `direction` (map frame) taken from `prediction`:
    what a few points suggest along a direction the scene does not pin is noise, and its
    small, same-signed nudges add up down a corridor (solution remapping, Zhang et al. 2016)."""
    kept = pose.copy()
    kept[:2] -= ((pose[:2] - prediction[:2]) @ direction) * direction
    return kept


def _correction(matched: np.ndarray, estimated: np.ndarray) -> np.ndarray:
    """The map-frame transform that moves the estimated pose onto the matched one."""
    return compose(matched, inverse(estimated))


def _scan_arrays(prefix: str, scans: list[Scan]) -> dict[str, np.ndarray]:
    return {
        f"{prefix}_stamp": np.array([s.stamp for s in scans], dtype=np.float64),
        f"{prefix}_n_origins": np.array([len(np.atleast_2d(s.origin)) for s in scans], dtype=np.int64),
        f"{prefix}_origin": _stack([np.atleast_2d(s.origin) for s in scans]),
        f"{prefix}_n_points": np.array([len(s.points) for s in scans], dtype=np.int64),
        f"{prefix}_n_free": np.array([len(s.free_ends) for s in scans], dtype=np.int64),
        f"{prefix}_points": _stack([s.points for s in scans]),
        f"{prefix}_normals": _stack([s.normals for s in scans]),
        f"{prefix}_free_ends": _stack([s.free_ends for s in scans]),
    }


def _scans_from_arrays(a: dict[str, np.ndarray], prefix: str) -> list[Scan]:
    cut_p = np.cumsum(a[f"{prefix}_n_points"])[:-1]
    cut_f = np.cumsum(a[f"{prefix}_n_free"])[:-1]
    cut_o = np.cumsum(a[f"{prefix}_n_origins"])[:-1]
    origins = [o[0] if len(o) == 1 else o for o in np.split(a[f"{prefix}_origin"], cut_o)]
    return [
        Scan(float(stamp), pts, nrm, free, origin)
        for stamp, origin, pts, nrm, free in zip(
            a[f"{prefix}_stamp"], origins, np.split(a[f"{prefix}_points"], cut_p),
            np.split(a[f"{prefix}_normals"], cut_p), np.split(a[f"{prefix}_free_ends"], cut_f))
    ]


def _stack(arrays: list[np.ndarray]) -> np.ndarray:
    return np.vstack(arrays) if arrays else np.zeros((0, 2))
