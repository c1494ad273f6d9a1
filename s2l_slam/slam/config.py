"""Typed SLAM configuration; config/slam.yaml mirrors these defaults (a test checks they agree).

Names follow slam_toolbox where they mean the same thing. Distances in metres, angles in radians,
times in seconds. One parameter set serves real logs, the simulated LiDAR and predicted scans, so
nothing here assumes a particular sensor range, scan rate or environment.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from s2l_slam.config import check_signs, check_types, load_ros_yaml

# The ROS node reads the same file as its parameter file: <node>: ros__parameters: {...}.
NODE_NAME = "slam_node"


@dataclass(frozen=True)
class SlamConfig:
    # --- map -----------------------------------------------------------------------------------
    resolution: float = 0.05
    """Occupancy grid cell size (m)."""
    max_laser_range: float = 20.0
    """Readings beyond this are neither matched nor drawn as obstacles; no-return (+inf) beams
    clear free space up to the smaller of this and the scan's range_max."""
    hit_probability: float = 0.7
    """Occupancy probability a beam end point gives its cell."""
    miss_probability: float = 0.4
    """Occupancy probability a beam passing through gives a cell."""
    map_update_interval: float = 5.0
    """Seconds between map publications (used by the node; the core builds the map on demand)."""

    # --- scan sanity ---------------------------------------------------------------------------
    minimum_valid_points: int = 20
    """A scan with fewer valid readings is not matched; its pose comes from odometry."""
    sparse_map_window: float = 1.0
    """Such sparse scans are still drawn in the map (at their odometry poses; never matched,
    never graph nodes) once those of the last this many seconds hold minimum_valid_points
    between them; 0 = sparse scans are not mapped. Needs odometry."""

    # --- keyframes -----------------------------------------------------------------------------
    minimum_travel_distance: float = 0.2
    """Travel since the last keyframe that makes a scan a keyframe."""
    minimum_travel_heading: float = 0.2
    """Rotation since the last keyframe that makes a scan a keyframe."""
    keyframe_time_interval: float = 10.0
    """A scan also becomes a keyframe after this long without one, even standing still."""

    # --- scan matching (front end) ---------------------------------------------------------------
    scan_buffer_size: int = 10
    """Size of the local map the scan is matched to, in keyframes: the newest keyframes, a sparse
    one (fewer than match_independent_points points) counting in proportion to its points."""
    scan_buffer_maximum_scan_distance: float = 10.0
    """Keyframes farther than this from the newest one leave the local map."""
    seen_through_margin: float = 0.2
    """A return that a keyframe of the local map saw through (its returns on both sides of the
    bearing lie more than this (m) beyond it, and as far off its surface line) has moved: it is
    left out of scan matching (the scan is matched again without 3 or more such), and keyframes
    leave out what later ones see through. Only returns on objects at most 0.8 m across (people,
    not walls) and of full scans take part. .inf: off."""
    search_resolution: float = 0.1
    """Cell size of the likelihood field searched by the correlative matcher (m)."""
    correlation_search_space_smear_deviation: float = 0.1
    """Standard deviation of the Gaussian smear of map points in the likelihood field (m)."""
    surface_max_point_gap: float = 0.5
    """Neighbouring returns of a scan closer than this lie on one surface (normals, likelihood
    field); farther ones are taken for a depth jump."""
    search_linear_window: float = 0.6
    """Half-width of the translational search around the predicted pose (m)."""
    search_angular_window: float = 0.4
    """Half-width of the rotational search around the predicted heading (rad). A match that the
    refinement takes outside either window is distrusted, and so is a sparse one whose search
    peaked on a window's edge (with odometry)."""
    search_levels: int = 4
    """Levels of the max-pooled field pyramid used by the branch-and-bound style search."""
    search_beam_width: int = 24
    """Candidates kept per pyramid level (more is more robust and slower)."""
    search_max_points: int = 150
    """Scan points used by the correlative search (evenly subsampled)."""
    refine_iterations: int = 6
    """Point-to-line refinement iterations after the correlative search."""
    refine_max_correspondence: float = 0.15
    """Largest point-to-map distance that counts as a correspondence in the refinement (m)."""
    match_point_sigma: float = 0.03
    """Per-point noise (m) that scales the match covariance."""
    match_independent_points: float = 100.0
    """Correlated scan points count as this many independent measurements in the covariance;
    a scan with fewer, m, sees less of the scene and counts as m * m / this many. A keyframe
    with fewer points is sparse: it counts as part of a keyframe in the local map and in
    loop-closure submaps, and does not search for loop closures itself."""
    search_prior_weight: float = 0.2
    """Score penalty at the edge of the search window, so ties go to the predicted pose."""
    search_minimum_gain: float = 0.1
    """The search leaves the predicted pose only for one scoring at least this much higher."""
    minimum_match_response: float = 0.25
    """Below this correlative score a match is distrusted and odometry is used instead."""
    match_minimum_constraint: float = 0.08
    """A match whose matched points pin their weakest direction only this little (the share of
    their map normals along it, MatchResult.weakest_constraint: 0 down a featureless corridor,
    0.5 evenly) ..."""
    match_maximum_weak_correction: float = 0.3
    """... may move the pose along it at most this far from where it was expected (odometry's
    prediction in scan matching, the current estimate in loop closure); one that moves it
    farther is distrusted: a few points that happen to fit are all that put it there, which is
    where aliasing hides. Without odometry, scan matching is not held to it. A weakly pinned
    loop closure that passes enters the graph 1 m more uncertain along that direction."""
    match_sparse_gate: float = 16.3
    """A sparse scan's match (under match_independent_points matched points) is distrusted
    where its squared Mahalanobis distance from odometry's prediction, under both covariances,
    exceeds this (16.3: chi-square of 3 degrees of freedom at 99.9 %): a scan that sees that
    little is likelier aliased (an arc of a dozen points fits any rotation) than odometry off by
    that much. A full scan may still overrule odometry (wheel slip)."""
    match_unobserved_constraint: float = 0.03
    """A weakest direction pinned by under this share is not observed at all (about what the
    normals' noise alone gives along a flat wall: a normal tilted by 10 deg has 0.03 of it along
    the wall): scan matching leaves the pose along it where odometry predicts, and corrects the
    rest. A sparse scan (under match_independent_points inliers) needs as many points' worth of
    normals as a full one: 3 of its 21 inliers pinning a direction leave it unobserved, and its
    keyframe's factor 1 m more uncertain along it. Without odometry to predict the scan (none
    for it or for the scan before), the match stands."""

    # --- odometry noise (factor covariance) -----------------------------------------------------
    odometry_translation_sigma: float = 0.05
    """Odometry translation noise floor (m)."""
    odometry_translation_sigma_per_meter: float = 0.2
    """Odometry translation noise growth per metre travelled."""
    odometry_rotation_sigma: float = 0.02
    """Odometry rotation noise floor (rad)."""
    odometry_rotation_sigma_per_radian: float = 0.2
    """Odometry rotation noise growth per radian turned."""

    odometry_max_speed: float = 5.0
    """m/s: an odometry increment faster than this (over at least ODOMETRY_JUMP_MIN_DT, s2l_slam/slam/odometry.py)
    is a jump of the odometry (a reset, a glitch), not motion: it is left out, and the odometry
    goes on from its new reading. (Its turn alone is no sign: a log's scans may be a turn apart.)"""

    calibrate_odometry: bool = True
    """Estimate the odometry's systematic errors (distance scale, heading drift per metre) from
    the motion between well-matched keyframes and correct every odometry increment by them
    (s2l_slam/slam/odometry.py): what the SLAM rides on through smoke then drifts far less."""
    odometry_calibration_memory: float = 50.0
    """m of matched travel the calibration averages over (older evidence fades exponentially)."""
    odometry_calibration_min_travel: float = 5.0
    """m of matched travel before the calibration is applied (until then the odometry is used
    as given)."""

    # --- loop closure (back end) ------------------------------------------------------------------
    do_loop_closing: bool = True
    """Search for and add loop closures."""
    loop_search_maximum_distance: float = 3.0
    """Keyframes within this distance of the current estimate are loop-closure candidates."""
    loop_minimum_travel_distance: float = 6.0
    """A candidate must lie at least this far back along the trajectory."""
    loop_max_candidates: int = 2
    """At most this many candidates are tried per keyframe, nearest first, until one is verified:
    revisits stay cheap, and a nearest submap that cannot be verified (seen from the other
    side, along a corridor) does not hide the next one."""
    loop_submap_minimum_fill: float = 0.5
    """A candidate submap must hold at least this fraction of a full submap's points (its
    keyframes' points up to match_independent_points each): one made of sparse keyframes is too
    thin to rule out aliasing."""
    loop_closure_spacing: int = 2
    """Keyframes from one accepted loop closure to the next search: revisits stay cheap, and
    the graph is tied to the old map often enough."""
    loop_search_linear_window: float = 1.5
    """Half-width of the translational loop-closure search (m)."""
    loop_search_angular_window: float = 0.5
    """Half-width of the rotational loop-closure search (rad)."""
    loop_match_minimum_response: float = 0.55
    """Correlative score a loop closure needs."""
    loop_match_minimum_inliers: float = 0.7
    """Fraction of scan points a loop closure must explain after refinement."""
    loop_match_maximum_sigma: float = 0.03
    """A loop closure whose match leaves a direction this uncertain (m, standard deviation) is
    not trusted."""
    loop_max_correction: float = 0.3
    """A loop closure may move a keyframe this far from where the local matching put it..."""
    loop_max_correction_per_meter: float = 0.05
    """... plus this much per metre travelled since the last accepted loop closure (the drift the
    front end can have built up); larger corrections are taken for perceptual aliasing."""
    loop_consistency_translation: float = 0.3
    """Loop closures agree when the corrections they imply differ by at most this (m); a
    correction beyond it must be confirmed by a closure of a recent keyframe."""
    loop_consistency_rotation: float = 0.06
    """... and by at most this (rad)."""
    loop_confirmation_keyframes: int = 5
    """A loop closure waits this many keyframes for its confirmation."""
    loop_confirmation_travel: float = 0.5
    """... which must come from a keyframe at least this far further along the trajectory (m): the
    next keyframe sees nearly the same scan and would repeat the same aliasing. Keep it below
    loop_confirmation_keyframes x minimum_travel_distance, or no confirmation can arrive in time."""
    loop_robust_kernel_scale: float = 1.0
    """Huber kernel scale (in standard deviations) of the loop-closure factors."""
    loop_closure_optimizer_iterations: int = 5
    """Extra ISAM2 updates after a loop closure."""

    def __post_init__(self) -> None:
        check_types(self, "slam: ")
        # A zero or negative one of these crashes the first scan, or maps nothing with no word.
        check_signs(self, "slam: ", positive=(
            "resolution", "max_laser_range", "search_resolution", "search_linear_window", "search_angular_window",
            "search_levels", "search_beam_width", "search_max_points", "match_point_sigma", "match_independent_points",
            "loop_search_linear_window", "loop_search_angular_window", "odometry_translation_sigma",
            "odometry_rotation_sigma", "minimum_valid_points"))
        # a hit makes a cell more likely occupied, a beam passing through it less
        if not 0.5 < self.hit_probability < 1.0:
            raise ValueError(f"slam: hit_probability must lie between 0.5 and 1, got {self.hit_probability}")
        if not 0.0 < self.miss_probability < 0.5:
            raise ValueError(f"slam: miss_probability must lie between 0 and 0.5, got {self.miss_probability}")
        # the faded travel only approaches `memory`: a min_travel at or above it is never reached
        if not 0.0 <= self.odometry_calibration_min_travel < self.odometry_calibration_memory:
            raise ValueError(
                f"slam: odometry_calibration_min_travel ({self.odometry_calibration_min_travel}) must be >= 0 and "
                f"below odometry_calibration_memory ({self.odometry_calibration_memory})")


def load_slam_config(path: str | Path, node_config: type | None = None) -> SlamConfig:
    """SlamConfig from slam_node's ROS parameter file (missing fields keep their defaults).
    node_config: the node's own config (nodes.slam_node.SlamNodeConfig), whose fields, such as
    its topics, are left to it; any other field SlamConfig does not know is an error."""
    return load_ros_yaml(SlamConfig, path, NODE_NAME, beside=node_config)
