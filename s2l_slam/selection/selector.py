"""The scan-source selector: LiDAR scans, predicted scans and smoke flags in; the scan the SLAM
should use, and the selector's state, out. ROS-free; `selector_node` puts it on topics.

Everything is decided on message stamps, never on arrival order or wall time, so that a run in
lock-step (where a tick's predicted scan arrives one wave after its LiDAR scan) and a replay give
the same output:

- a LiDAR scan is decided once a prediction stamped at or after it has arrived (it is paired
  with the prediction nearest in time within the timeout), or when the predictor is silent, or
  when the next LiDAR scan or a clock `timeout` later shows that no prediction is coming;
- a source is abandoned when its last message is `source_timeout_s` older than the stamp being
  decided (or the clock); while the LiDAR is silent each prediction is published on its own;
  when both are silent nothing is published and the state says why.

Modes: "switch" (the paper's: the prediction while the LiDAR is degraded), "fusion" (per beam:
the LiDAR where it is trusted, the prediction where it is not), "lidar" (always the LiDAR: the
baselines) and "odom" (nothing while the LiDAR is degraded: the SLAM rides on odometry). A
degraded LiDAR with no prediction to replace it is never published. A silent LiDAR counts as
degraded, so when it comes back it has to look clean for the dwell time first.
Every output is in the LiDAR's frame on the LiDAR's angle grid: predictions are reprojected from
the sonar's mounting.

The state's source names what leads the output: "lidar" (in fusion mode: the LiDAR, with the
beams it is not trusted on filled from the prediction), "predicted", "fused" (fusion mode while the
LiDAR is degraded: the prediction, with the LiDAR's beams still trusted) or "none". Every
change of source is a switch; its delay runs from the first evidence for it (the first scan of
the run of doubtful scans that led to it, at most min_dwell_s back; the last message of a source
that fell silent; the first prediction after both were silent).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import binary_dilation

from s2l_slam import conventions
from s2l_slam.frames import Mounting
from s2l_slam.selection.policy import Hysteresis
from s2l_slam.selection.quality import LidarQuality, QualityConfig, agrees, contradicted, measure, weak_echoes
from s2l_slam.selection.reprojection import AngleGrid, reproject

MODES = ("switch", "fusion", "lidar", "odom")
SOURCE_LIDAR, SOURCE_PREDICTED, SOURCE_FUSED, SOURCE_NONE = "lidar", "predicted", "fused", "none"

DEFAULT_GRID = AngleGrid(conventions.AZIMUTH_MIN, conventions.AZIMUTH_INCREMENT, conventions.AZIMUTH_COUNT)


@dataclass(frozen=True)
class SelectorConfig:
    """The selector (config/selector.yaml mirrors it)."""

    mode: str = "switch"
    """"switch", "fusion", "lidar" (always the LiDAR) or "odom" (nothing while degraded)."""
    use_smoke_detector: bool = True
    """The smoke detector tripping makes the LiDAR degraded (the quality measures work without
    it; its scans' quality, not the detector clearing, brings it back: policy.py)."""
    source_timeout_s: float = 0.5
    """s (of message stamps / sim time): a source silent this long is abandoned."""
    degrade_below: float = 0.5
    """The LiDAR becomes degraded at the first scan with a quality below this."""
    recover_above: float = 0.9
    """... and trusted again after min_dwell_s of scans all at or above this."""
    min_dwell_s: float = 1.0
    """s: how long the LiDAR must look clean before it is trusted again."""
    fusion_tolerance: float = 0.1
    """m, fusion mode, for a LiDAR whose echoes' strength is not known: a degraded LiDAR's
    beam is kept where it is this close to the prediction (a smoke echo kept that way is off by
    no more). Where it is known, a strong echo is kept wherever it is."""
    drop_weak_echoes: bool = True
    """Send the LiDAR's weak echoes (see QualityConfig.weak_echo_level) as invalid (NaN)
    wherever the LiDAR's scan goes out as it is: a fog filter for the scans that glance into
    smoke from outside, which otherwise pull the SLAM off (with a perfect predictor, the office
    run's largest error in smoke drops from 0.18 m to 0.05 m). Off: the paper's switch, which
    passes them. Set quality.weak_echo_level to 0 for a LiDAR whose intensities are not the
    received power over its detection threshold."""
    smoke_shadow_deg: float = 3.0
    """deg: a LiDAR no-return within this angle of a weak echo goes out as NaN, not +inf,
    wherever weak echoes are dropped and in fusion mode: the smoke there may have absorbed the
    echo of a surface behind it, and a +inf would clear free space through that surface up to
    range_max (REP-117), erasing walls mapped before. 0: no-returns always go out as they are."""
    base_frame: str = conventions.FRAME_BASE
    """Frame the mountings are given in (/tf_static base_frame -> sensor frame)."""
    lidar_frame: str = conventions.FRAME_LIDAR
    """Frame of the output until a LiDAR scan names its own."""
    lidar_mount: tuple[float, ...] = (0.0, 0.0, 0.0)
    """(x, y, yaw) of the LiDAR in base_frame (m, rad), used until /tf_static gives it."""
    sonar_mount: tuple[float, ...] = (0.0, 0.0, 0.0)
    """(x, y, yaw) of the predicted scan's frame (the sonar) in base_frame, used until
    /tf_static gives it."""
    quality: QualityConfig = field(default_factory=QualityConfig)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"selector.mode: {self.mode!r} is not one of {', '.join(MODES)}")
        if not self.source_timeout_s > 0.0:
            raise ValueError(f"selector.source_timeout_s must be > 0, got {self.source_timeout_s}")
        for name in ("smoke_shadow_deg", "fusion_tolerance"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"selector.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("lidar_mount", "sonar_mount"):
            try:
                Mounting(getattr(self, name))
            except (TypeError, ValueError):
                raise ValueError(f"selector.{name} must be a finite (x, y, yaw), got {getattr(self, name)}") from None


@dataclass(frozen=True)
class Scan:
    """A scan as the selector sees it: ranges (+inf = no return, NaN = invalid) on a grid."""

    stamp_ns: int
    frame_id: str
    ranges: np.ndarray
    grid: AngleGrid
    range_min: float
    range_max: float
    intensities: np.ndarray | None = None
    time_increment: float = 0.0
    """s between beams (a spinning LiDAR's sweep, for the SLAM's deskewing); the selector's own
    predicted and fused scans have 0: their beams are not a sweep."""
    scan_time: float = 0.0
    """s between scans, as LaserScan gives it; passed on with the LiDAR's scans and fused ones."""


@dataclass(frozen=True)
class State:
    """The selector's state after a decision (the fields of SelectorState)."""

    stamp_ns: int
    source: str
    quality: LidarQuality | None
    """Of the scan just decided; None when no LiDAR scan was."""
    smoke_detected: bool
    lidar_alive: bool
    predicted_alive: bool
    lidar_degraded: bool
    reason: str
    """Why the last switch happened (or why nothing is published)."""
    switches: int
    last_switch_delay: float
    """s from the first evidence to the last switch."""
    degraded_lidar_scans_published: int


@dataclass(frozen=True)
class Decision:
    state: State
    scan: Scan | None
    """What to publish on /scan; None: nothing."""


def _measurements_only(scan: Scan) -> Scan:
    """The scan with every finite reading at or below range_min (0 is many drivers' "no
    return": the TurtleBot3's LDS-01 writes it) or beyond range_max as NaN: REP-117 takes them
    for no measurement, and the SLAM drops them; counted as returns they would read as clutter
    and a clean LiDAR as smoke."""
    with np.errstate(invalid="ignore"):
        unmeasured = np.isfinite(scan.ranges) & ((scan.ranges <= scan.range_min) | (scan.ranges > scan.range_max))
    if not unmeasured.any():
        return scan
    return dataclasses.replace(scan, ranges=np.where(unmeasured, np.nan, scan.ranges))


def check_scan(scan: Scan, what: str) -> None:
    """Raise ValueError naming `what` if no consumer can read the scan."""
    for name in ("angle_min", "angle_increment"):
        if not math.isfinite(getattr(scan.grid, name)):
            raise ValueError(f"{what}: {name} is {getattr(scan.grid, name)}")
    if scan.grid.angle_increment == 0.0:
        raise ValueError(f"{what}: angle_increment is 0")
    if not (math.isfinite(scan.range_max) and math.isfinite(scan.range_min) and 0.0 <= scan.range_min < scan.range_max):
        raise ValueError(f"{what}: range limits [{scan.range_min}, {scan.range_max}] are not a valid interval")
    if len(scan.ranges) != scan.grid.count or scan.grid.count == 0:
        raise ValueError(f"{what}: {len(scan.ranges)} ranges on a grid of {scan.grid.count} beams")
    if scan.intensities is not None and len(scan.intensities) != len(scan.ranges):
        raise ValueError(f"{what}: {len(scan.ranges)} ranges but {len(scan.intensities)} intensities")


# Returns a scan needs for its intensities to tell whether they are all alike.
ALIKE_MIN_RETURNS = 10


def _intensities_all_alike(scan: Scan) -> bool | None:
    """Whether the scan's returns all carry one intensity (0 from a driver that has none, or a
    constant): no echo strength to judge. None with too few returns to tell."""
    returns = np.isfinite(scan.ranges) & np.isfinite(scan.intensities)
    if returns.sum() < ALIKE_MIN_RETURNS:
        return None
    values = scan.intensities[returns]
    return bool(values.min() == values.max())


# How far a LiDAR scan's grid may wander from the first scan's and be resampled onto it.
GRID_DRIFT = 0.02  # of the increment, and of the beam count
GRID_SHIFT_BEAMS = 2.0  # of angle_min, in beams
# LiDAR scans in a row on one other grid that make it the LiDAR's (a first scan of a partial
# turn, or a driver reconfigured while running, must not lock every later scan out)
GRID_CHANGE_SCANS = 3


def _onto_grid(scan: Scan, grid: AngleGrid) -> Scan:
    """A LiDAR scan on `grid`, the first scan's, so that /scan keeps one grid: drivers without
    angle compensation (RPLIDAR, YDLIDAR) give 1439 to 1442 beams a turn. Each beam takes the
    nearest of the scan's (at most half a beam off); one it does not cover is NaN (invalid). A
    scan of another field of view or resolution is refused (ValueError)."""
    inc, other = grid.angle_increment, scan.grid
    if not (abs(other.angle_increment - inc) <= GRID_DRIFT * abs(inc)
            and abs(math.remainder(other.angle_min - grid.angle_min, 2.0 * math.pi)) <= GRID_SHIFT_BEAMS * abs(inc)
            and abs(other.count - grid.count) <= GRID_DRIFT * grid.count):
        raise ValueError(f"lidar scan: grid {other} differs from the LiDAR's {grid}")
    source = other.beam_of(grid.angles())
    covered = source >= 0

    def resampled(values: np.ndarray) -> np.ndarray:
        return np.where(covered, values[np.maximum(source, 0)], np.nan)

    intensities = None if scan.intensities is None else resampled(scan.intensities)
    return dataclasses.replace(scan, ranges=resampled(scan.ranges), grid=grid, intensities=intensities)


@dataclass
class _PendingLidar:
    scan: Scan
    smoke_detected: bool | None
    """The detector's fresh reading at the scan's stamp; None: none (never heard, or stale)."""


class Selector:
    def __init__(self, config: SelectorConfig = SelectorConfig()) -> None:
        self.config = config
        self.timeout_ns = round(config.source_timeout_s * 1e9)
        self.hysteresis = Hysteresis(config.degrade_below, config.recover_above, config.min_dwell_s)
        self.mounts: dict[str, Mounting] = {}
        self._grid: AngleGrid | None = None  # the LiDAR's, from its first scan
        self._other_grid: tuple[AngleGrid, int] | None = None  # scans refused in a row for another grid
        self.grid_changes = 0
        self.strong_clutter_scans = 0
        """Degraded fused scans that kept a clutter ring of strong echoes: the LiDAR's
        intensities are then not on weak_echo_level's scale (smoke backscatter is weak)."""
        self._lidar_frame = config.lidar_frame
        self._lidar_range_min = 0.0
        self._pending: deque[_PendingLidar] = deque()
        self._predictions: deque[Scan] = deque()
        self._last_lidar_ns: int | None = None
        self._last_predicted_ns: int | None = None
        self._last_published_ns: int | None = None
        self._first_input_ns: int | None = None
        self._silence_reported_ns: int | None = None
        self._smoke = (False, None)  # (flag, time received)
        self.source: str | None = None
        self.reason = ""
        self.switches = 0
        self.last_switch_delay = 0.0
        self.degraded_published = 0
        self.resampled_lidar_scans = 0  # taken onto the first scan's grid (_onto_grid)
        self.flat_intensities: bool | None = None
        """Whether the LiDAR's intensities are all alike, and so taken for none; None until a
        scan with enough returns has told."""

    @property
    def lidar_grid(self) -> AngleGrid | None:
        """The LiDAR's angle grid, which /scan carries; None before its first scan."""
        return self._grid

    @property
    def last_lidar_ns(self) -> int | None:
        """Stamp of the last LiDAR scan taken; None before the first."""
        return self._last_lidar_ns

    # --- inputs ----------------------------------------------------------------------------------
    def set_mount(self, frame_id: str, mounting: Mounting) -> None:
        """A sensor frame's mounting in base_frame, from /tf_static."""
        self.mounts[frame_id] = mounting

    def smoke(self, time_ns: int, detected: bool) -> None:
        self._smoke = (bool(detected), time_ns)

    def lidar(self, scan: Scan) -> list[Decision]:
        """A LiDAR scan; raises ValueError (and changes nothing) for one it cannot use."""
        check_scan(scan, "lidar scan")
        scan = _measurements_only(scan)
        self._check_order(scan.stamp_ns, self._last_lidar_ns, "lidar scan")
        resampled = self._grid is not None and scan.grid != self._grid
        if resampled:
            try:
                scan = _onto_grid(scan, self._grid)
            except ValueError:
                if not self._grid_changes_to(scan.grid):
                    raise
                resampled = False
        self._other_grid = None
        self.resampled_lidar_scans += resampled
        if scan.intensities is not None:
            if self.flat_intensities is None:  # decided once for the LiDAR, by its first scan that can tell
                self.flat_intensities = _intensities_all_alike(scan)
            if self.flat_intensities:
                scan = dataclasses.replace(scan, intensities=None)
        # the scans before it are decided first, on the grid and in the frame they came in
        decisions = self._resolve(lambda p: True)  # their predictions will not come now
        self._grid, self._lidar_frame, self._lidar_range_min = scan.grid, scan.frame_id, scan.range_min
        self._last_lidar_ns = scan.stamp_ns
        self._pending.append(_PendingLidar(scan, self._smoke_at(scan.stamp_ns)))
        prediction_due = self._last_predicted_ns is None or self._last_predicted_ns < scan.stamp_ns
        if self._dead(self._last_predicted_ns, scan.stamp_ns) or not prediction_due:
            decisions += self._resolve(lambda p: True)
        return decisions

    def _grid_changes_to(self, grid: AngleGrid) -> bool:
        """Whether a grid `_onto_grid` refuses becomes the LiDAR's: at the GRID_CHANGE_SCANS-th
        scan on it in a row."""
        same = self._other_grid is not None and self._other_grid[0] == grid
        count = self._other_grid[1] + 1 if same else 1
        if count < GRID_CHANGE_SCANS:
            self._other_grid = (grid, count)
            return False
        self.grid_changes += 1
        return True

    def predicted(self, scan: Scan) -> list[Decision]:
        """A predicted scan (in the sonar's frame); raises ValueError for one it cannot use."""
        check_scan(scan, "predicted scan")
        self._check_order(scan.stamp_ns, self._last_predicted_ns, "predicted scan")
        self._last_predicted_ns = scan.stamp_ns
        self._predictions.append(scan)
        while self._predictions[0].stamp_ns <= scan.stamp_ns - self.timeout_ns:
            self._predictions.popleft()
        decisions = self._resolve(lambda p: p.scan.stamp_ns <= scan.stamp_ns)
        if self._dead(self._last_lidar_ns, scan.stamp_ns):
            decisions.append(self._decide_without_lidar(scan))
        return decisions

    def clock(self, time_ns: int) -> list[Decision]:
        """The current (sim) time: settles scans whose prediction is overdue, and reports when
        both sources have fallen silent."""
        decisions = self._resolve(lambda p: time_ns - p.scan.stamp_ns >= self.timeout_ns)
        seen = self._last_lidar_ns is not None or self._last_predicted_ns is not None
        silent = self._dead(self._last_lidar_ns, time_ns) and self._dead(self._last_predicted_ns, time_ns)
        if seen and silent and (
            self._silence_reported_ns is None or time_ns - self._silence_reported_ns >= self.timeout_ns
        ):
            self._silence_reported_ns = time_ns
            self.hysteresis.update(time_ns, 0.0, cause="lidar silent")
            since = max(t for t in (self._last_lidar_ns, self._last_predicted_ns) if t is not None)
            reason = f"lidar and predictor silent ({self._silence(self._last_lidar_ns, time_ns)}, {self._silence(self._last_predicted_ns, time_ns)})"
            self._record(SOURCE_NONE, time_ns, since, reason)
            decisions.append(Decision(self._state(time_ns, None, self._smoke[0]), None))
        return decisions

    # --- pairing ---------------------------------------------------------------------------------
    def _check_order(self, stamp_ns: int, last_ns: int | None, what: str) -> None:
        if last_ns is not None and stamp_ns <= last_ns:
            raise ValueError(f"{what}: stamp {stamp_ns * 1e-9:.9f} s is not after the previous one ({last_ns * 1e-9:.9f} s)")
        if self._first_input_ns is None:
            self._first_input_ns = stamp_ns

    def _dead(self, last_ns: int | None, now_ns: int) -> bool:
        """Silent for the timeout; a source never heard counts from the first input of all."""
        since = last_ns if last_ns is not None else self._first_input_ns
        return since is None or now_ns - since >= self.timeout_ns

    def _silence(self, last_ns: int | None, now_ns: int) -> str:
        return "never heard" if last_ns is None else f"{(now_ns - last_ns) * 1e-9:.2f} s"

    def _smoke_at(self, stamp_ns: int) -> bool | None:
        """The detector's reading if it is fresh, else None: a detector that publishes seldom
        (or only on change) must not read as clear between its messages, and then trip anew."""
        flag, received_ns = self._smoke
        return None if received_ns is None or self._dead(received_ns, stamp_ns) else flag

    def _resolve(self, ready) -> list[Decision]:
        decisions = []
        while self._pending and ready(self._pending[0]):
            decisions.append(self._decide(self._pending.popleft()))
        return decisions

    def _prediction_near(self, stamp_ns: int) -> Scan | None:
        near = [p for p in self._predictions if abs(p.stamp_ns - stamp_ns) < self.timeout_ns]
        return min(near, key=lambda p: (abs(p.stamp_ns - stamp_ns), p.stamp_ns), default=None)

    def _on_lidar_grid(self, prediction: Scan) -> tuple[np.ndarray, np.ndarray, float]:
        """The prediction as seen from the LiDAR on its grid: (ranges, confidences, reach);
        returns beyond `reach` (the prediction's range limit, shortened by the distance between
        the two mountings) are dropped, so +inf means free up to it. Sensors mounted so far
        apart that the reach is not past the LiDAR's range_min keep every return and say
        nothing about free space (NaN), out to the farthest a return can be."""
        lidar_mount = self._mount(self._lidar_frame)
        sonar_mount = self._mount(prediction.frame_id)
        values = prediction.intensities if prediction.intensities is not None else np.zeros(len(prediction.ranges))
        ranges, confidences = reproject(
            prediction.ranges, prediction.grid, sonar_mount, lidar_mount, self._grid or DEFAULT_GRID, values
        )
        apart = math.dist(sonar_mount.pose[:2], lidar_mount.pose[:2])
        reach = prediction.range_max - apart
        if reach <= self._lidar_range_min:
            ranges[np.isposinf(ranges)] = np.nan
            return ranges, confidences, prediction.range_max + apart
        beyond = ranges > reach
        ranges[beyond], confidences[beyond] = np.inf, 0.0
        return ranges, confidences, reach

    def _mount(self, frame_id: str) -> Mounting:
        """A frame's mounting from /tf_static, else from the parameters: the LiDAR's frame has
        lidar_mount, base_frame none, and any other frame (the predictions') sonar_mount."""
        if frame_id in self.mounts:
            return self.mounts[frame_id]
        if frame_id == self.config.base_frame:
            return Mounting((0.0, 0.0, 0.0))
        return Mounting(self.config.lidar_mount if frame_id == self._lidar_frame else self.config.sonar_mount)

    # --- deciding --------------------------------------------------------------------------------
    def _decide(self, pending: _PendingLidar) -> Decision:
        lidar, smoke = pending.scan, pending.smoke_detected
        t = lidar.stamp_ns
        prediction = self._prediction_near(t)
        predicted = self._on_lidar_grid(prediction) if prediction is not None else None
        quality = measure(
            lidar.ranges, predicted[0] if predicted else None, self.config.quality, lidar.intensities, lidar.range_max
        )
        detected = smoke if self.config.use_smoke_detector else None
        transition = self.hysteresis.update(t, quality.quality, detected, _explain(quality))
        source = self._source_for(self.hysteresis.degraded, prediction is not None)
        if transition is not None:
            self._record(source, t, transition.since_ns, transition.reason, transition=True)
        else:
            lidar_state = "degraded" if self.hysteresis.degraded else "trusted"
            if prediction is None:
                silent = self._silence(self._last_predicted_ns, t)
                since = t if self._last_predicted_ns is None else self._last_predicted_ns
                self._record(source, t, since, f"lidar {lidar_state}, predictor silent ({silent})")
            else:
                self._record(source, t, t, f"lidar {lidar_state}, predictor heard")
        if source == SOURCE_PREDICTED:
            out = self._predicted_output(prediction, predicted)
        elif source == SOURCE_NONE:
            out = None
        elif self.config.mode == "fusion" and predicted is not None:
            out = self._fused_output(lidar, predicted, self.hysteresis.degraded)
        else:
            out = self._filtered(lidar) if self.config.drop_weak_echoes else lidar
        out = self._publishable(out)
        if out is not None and out.stamp_ns == t and source == SOURCE_LIDAR and self.config.mode != "fusion":
            if quality.quality < self.config.degrade_below:  # only the lidar mode lets one through
                self.degraded_published += 1
        return Decision(self._state(t, quality, bool(smoke), lidar_alive=True), out)

    def _source_for(self, degraded: bool, have_prediction: bool) -> str:
        mode = self.config.mode
        if mode == "lidar" or not degraded:
            return SOURCE_LIDAR
        if mode == "odom" or not have_prediction:
            return SOURCE_NONE
        return SOURCE_PREDICTED if mode == "switch" else SOURCE_FUSED

    def _decide_without_lidar(self, prediction: Scan) -> Decision:
        """The LiDAR is silent: the prediction alone (where the mode allows it)."""
        t = prediction.stamp_ns
        silence = f"lidar silent ({self._silence(self._last_lidar_ns, t)})"
        transition = self.hysteresis.update(t, 0.0, cause=silence)
        if self.config.mode in ("switch", "fusion"):
            source, out = SOURCE_PREDICTED, self._predicted_output(prediction, self._on_lidar_grid(prediction))
        else:
            source, out = SOURCE_NONE, None
        # from silence, this prediction is the evidence; else the LiDAR's last scan
        since = t if self._last_lidar_ns is None or self.source == SOURCE_NONE else self._last_lidar_ns
        self._record(source, t, since, silence, transition=transition is not None)
        return Decision(self._state(t, None, self._smoke[0], predicted_alive=True), self._publishable(out))

    def _predicted_output(self, prediction: Scan, predicted) -> Scan:
        ranges, confidences, reach = predicted
        grid = self._grid or DEFAULT_GRID
        return Scan(prediction.stamp_ns, self._lidar_frame, ranges, grid, self._lidar_range_min, reach, confidences)

    def _judges_echoes(self, lidar: Scan) -> bool:
        """Whether the LiDAR's echo strengths can tell smoke from a surface."""
        return lidar.intensities is not None and self.config.quality.weak_echo_level > 0.0

    def _weak(self, lidar: Scan) -> np.ndarray:
        if not self._judges_echoes(lidar):
            return np.zeros(len(lidar.ranges), bool)
        return weak_echoes(lidar.ranges, lidar.intensities, lidar.range_max, self.config.quality.weak_echo_level)

    def _smoke_shadow(self, lidar: Scan, weak: np.ndarray) -> np.ndarray:
        """Per beam: a no-return within smoke_shadow_deg of one of the `weak` echoes."""
        reach = round(math.radians(self.config.smoke_shadow_deg) / abs(lidar.grid.angle_increment))
        if reach == 0 or not weak.any():
            return np.zeros(len(lidar.ranges), bool)
        return binary_dilation(weak, iterations=reach) & np.isposinf(lidar.ranges)

    def _filtered(self, lidar: Scan) -> Scan:
        weak = self._weak(lidar)
        untrusted = weak | self._smoke_shadow(lidar, weak)
        return dataclasses.replace(lidar, ranges=np.where(untrusted, np.nan, lidar.ranges))

    def _fused_output(self, lidar: Scan, predicted, degraded: bool) -> Scan:
        """Per beam, the LiDAR where it is trusted, else the prediction. A weak echo is never
        trusted, and a no-return in its smoke shadow goes out as NaN, not as free space. Where
        its echoes' strength is known, it alone judges a LiDAR return, clean or degraded: a
        strong echo is a surface, in smoke or not (even where the prediction disagrees or
        cannot reach); a degraded LiDAR's no-return may be an echo the smoke absorbed, so there
        the prediction holds. Without echo strengths, a clean LiDAR loses
        the beams the prediction contradicts; a degraded one keeps only the beams within
        fusion_tolerance of the prediction, and the scan is the prediction's: up to its reach,
        with its sure no-returns saying "free up to there" (which clears what smoke put in the
        map before the switch) and its unsure beams NaN."""
        ranges, confidences, reach = predicted
        judged = self._judges_echoes(lidar)
        weak = self._weak(lidar)
        if judged:
            # Every sure return of the network that contradicted a strong echo on the worlds
            # measured was wrong (docs/EXPERIMENT.md).
            use_lidar = ~weak & (np.isfinite(lidar.ranges) | (not degraded))
            with np.errstate(invalid="ignore"):
                ring = use_lidar & (lidar.ranges < self.config.quality.clutter_range)
            self.strong_clutter_scans += bool(degraded and ring.mean() >= self.config.quality.clutter_fraction_bad)
        elif not degraded:
            use_lidar = ~contradicted(lidar.ranges, ranges, self.config.quality.agreement_tolerance)
        else:
            use_lidar = agrees(lidar.ranges, ranges, self.config.fusion_tolerance)
        if degraded and not judged:
            fused, range_max = np.where(use_lidar, lidar.ranges, ranges), reach
        else:
            # where neither is sure: nothing (NaN); the prediction's sure no-return cannot say
            # "free" up to the LiDAR's range_max
            fused = np.where(use_lidar, lidar.ranges, np.where(np.isfinite(ranges), ranges, np.nan))
            fused[use_lidar & self._smoke_shadow(lidar, weak)] = np.nan
            range_max = lidar.range_max
        intensities = None if lidar.intensities is None else np.where(use_lidar, lidar.intensities, confidences)
        return Scan(lidar.stamp_ns, lidar.frame_id, fused, lidar.grid, lidar.range_min, range_max, intensities,
                    scan_time=lidar.scan_time)

    def _publishable(self, out: Scan | None) -> Scan | None:
        """Stamps on /scan only go forward (a prediction may serve two LiDAR stamps)."""
        if out is None or (self._last_published_ns is not None and out.stamp_ns <= self._last_published_ns):
            return None
        self._last_published_ns = out.stamp_ns
        return out

    def _record(self, source: str, stamp_ns: int, since_ns: int, reason: str, transition: bool = False) -> None:
        """Note the source now in use; a change is a switch, `since_ns` the first evidence for it."""
        if transition or source != self.source:
            self.reason = reason
        if source == self.source:
            return
        if self.source is not None:
            self.switches += 1
            self.last_switch_delay = (stamp_ns - since_ns) * 1e-9
        self.source = source
        if source != SOURCE_NONE:
            self._silence_reported_ns = None

    def _state(
        self, stamp_ns: int, quality: LidarQuality | None, smoke: bool, lidar_alive: bool = False, predicted_alive: bool = False
    ) -> State:
        return State(
            stamp_ns=stamp_ns,
            source=self.source,
            quality=quality,
            smoke_detected=smoke,
            lidar_alive=lidar_alive or not self._dead(self._last_lidar_ns, stamp_ns),
            predicted_alive=predicted_alive or not self._dead(self._last_predicted_ns, stamp_ns),
            lidar_degraded=self.hysteresis.degraded,
            reason=self.reason,
            switches=self.switches,
            last_switch_delay=self.last_switch_delay,
            degraded_lidar_scans_published=self.degraded_published,
        )


def _explain(q: LidarQuality) -> str:
    figures = {"valid": q.valid_fraction, "clutter": q.clutter_fraction, "weak": q.weak_fraction, "contradicted": q.contradicted_fraction}
    return ", ".join(f"{name} {'n/a' if math.isnan(v) else f'{v:.2f}'}" for name, v in figures.items())
