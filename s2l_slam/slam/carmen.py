"""CARMEN log reader: FLASER / RLASER (180 deg field of view), ROBOTLASER1, RAWLASER1 and ODOM lines."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from s2l_slam.slam.pose import between, wrap_angle

SICK_NO_RETURN = 81.0  # a SICK LMS reports "nothing seen" as its maximum range (81.83 m in Intel)
# A log's largest reading, as often as this (a fraction of all readings, and at least a count),
# is its laser's "nothing seen".
SATURATED_FRACTION = 0.01
SATURATED_COUNT = 100
# How far a laser line's mounting may wander over a log (m, rad) and still be one mounting: the
# log's rounding of its two poses (to the centimetre in some logs), not a corrected pose written
# over the laser's, which moves off the odometry by its drift.
MOUNTING_TOLERANCE = (0.05, 0.05)
# A line stamped this far (s), and SEQUENCE_PERIODS of its kind's line periods, out of order with
# its neighbours is a clock's glitch and left out; lesser disorder (two lasers merged into one
# log, two lines swapped) is sorted; stamps that go back so far for good are a clock set back.
OUT_OF_SEQUENCE_S = 1.0
SEQUENCE_PERIODS = 3
GLITCH_RUN_LINES = 2  # lines in a row so far out of sequence that are still a glitch, not a clock set back
# The PARAM lines holding the mounting of each kind of laser line
MOUNTING_PARAMS = {"FLASER": "frontlaser", "ROBOTLASER1": "frontlaser", "RAWLASER1": "frontlaser", "RLASER": "rearlaser"}

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LaserReading:
    stamp: float
    """IPC timestamp (s)."""
    ranges: np.ndarray
    """Readings (m); no-return readings are +inf."""
    angles: np.ndarray
    """Beam angles in the laser frame (rad)."""
    range_max: float
    odom_pose: np.ndarray | None
    """Robot pose (x, y, theta) in the odometry frame; None in a log without odometry."""
    laser_pose: np.ndarray
    """The laser in the robot frame."""


@dataclass(frozen=True)
class CarmenLog:
    scans: list[LaserReading]
    odom_stamps: np.ndarray
    odom_poses: np.ndarray


def flaser_angles(count: int) -> np.ndarray:
    """FLASER/RLASER beams span 180 deg from -90 deg: an odd count includes both ends (181 beams
    at 1 deg, 361 at 0.5 deg); an even count is a SICK scan whose last beam is dropped (180 beams
    from -90 to +89 deg)."""
    step = math.pi / (count - 1 if count % 2 else count)
    return -math.pi / 2 + step * np.arange(count)


def _check_metres(path: Path, no_returns: list[np.ndarray], readings: int, limit: float) -> None:
    """A SICK says "nothing seen" by one value (81.83 m in Intel); readings at or beyond `limit`
    that are most of a log's and take many values are ranges in another unit (millimetres), which
    would all be taken for "nothing seen" and map nothing."""
    values = np.unique(np.concatenate(no_returns)) if no_returns else np.zeros(0)
    count = sum(len(v) for v in no_returns)
    if readings and count > 0.5 * readings and len(values) > SATURATED_COUNT:
        raise ValueError(f"{path}: {count / readings:.0%} of its FLASER/RLASER readings lie at {limit:g} m or beyond, "
                         f"in {len(values)} different values (a SICK's 'nothing seen' is one value): are they in "
                         "millimetres? CARMEN logs give metres")


def _no_return_to_inf(ranges: np.ndarray, limit: float) -> np.ndarray:
    return np.where(ranges >= limit, np.inf, ranges)


def _laser_readings(tok: list[str]) -> tuple[np.ndarray, np.ndarray, float, int]:
    """(ranges, angles, maximum range, index of the first token after them) of a ROBOTLASER1 or
    RAWLASER1 line: laser_type start_angle field_of_view angular_resolution maximum_range
    accuracy remission_mode num_readings [ranges] num_remissions [remissions] ..."""
    start, _fov, step, max_range = map(float, tok[2:6])
    n = int(tok[8])
    ranges = np.array(tok[9 : 9 + n], dtype=np.float64)
    k = 9 + n
    k += 1 + int(tok[k])  # remissions
    return _no_return_to_inf(ranges, max_range), start + step * np.arange(n), max_range, k


def _saturated_to_inf(scans: list[LaserReading]) -> list[LaserReading]:
    """+inf for the log's largest finite reading where it makes up SATURATED_FRACTION of all
    readings (and SATURATED_COUNT of them): a laser in a shorter range mode (a SICK's 8 m mode
    reports 8.191 m) or with a maximum range other than its header's says "nothing seen" so,
    and real ranges hardly ever repeat to the last digit."""
    finite = np.concatenate([s.ranges[np.isfinite(s.ranges)] for s in scans])
    if not len(finite):
        return scans
    top = finite.max()
    if np.count_nonzero(finite == top) < max(SATURATED_FRACTION * sum(len(s.ranges) for s in scans), SATURATED_COUNT):
        return scans
    return [replace(s, ranges=np.where(s.ranges == top, np.inf, s.ranges), range_max=min(s.range_max, top))
            for s in scans]


def _sequence_tolerance(stamps: list[float]) -> float:
    """How far (s) lines of one kind may be out of order and still be disorder to sort:
    OUT_OF_SEQUENCE_S, or SEQUENCE_PERIODS of their median period where that is longer (two
    swapped lines of a log 3.4 s a scan, as Intel's, are 3.4 s out of order)."""
    steps = np.diff(np.asarray(stamps, dtype=np.float64))
    steps = steps[steps > 0]
    return max(OUT_OF_SEQUENCE_S, SEQUENCE_PERIODS * float(np.median(steps))) if len(steps) else OUT_OF_SEQUENCE_S


def _out_of_sequence(stamps: list[float], tolerance: float) -> np.ndarray:
    """Which of `stamps`, in logging order, are more than `tolerance` out of order with a
    neighbour while the two beside them (at an end, the next two) are in order: one glitched
    line, not a clock set back. (A clock set back by less than a few line periods more than
    the tolerance looks like two glitches, the lines either side of the step; two glitched
    lines in a row are taken for disorder.)"""
    s = np.asarray(stamps, dtype=np.float64)
    if len(s) < 3:
        return np.zeros(len(s), dtype=bool)
    before, after = np.r_[-np.inf, s[:-1]], np.r_[s[1:], np.inf]
    beside = np.r_[s[1], s[:-2], s[-3]], np.r_[s[2], s[2:], s[-2]]
    out = (s < before - tolerance) | (s > after + tolerance)
    return out & (beside[0] <= beside[1] + tolerance)


def _in_sequence(stamps: list[float], line_nos: list[int], kinds: list[str], path: Path) -> np.ndarray:
    """Which lines to keep: not those whose stamp is out of sequence among their kind's
    (_out_of_sequence, and up to GLITCH_RUN_LINES in a row far ahead of or behind the lines either
    side), said once; lesser disorder is left to the sorting. Stamps that go back further and
    stay back are a clock set back (or two logs joined), whose halves sorting would interleave
    into two copies of the map: an error, naming the line."""
    kinds = np.array(kinds)
    glitch = np.zeros(len(stamps), dtype=bool)
    for kind in np.unique(kinds):
        mine = np.flatnonzero(kinds == kind)
        tolerance = _sequence_tolerance([stamps[i] for i in mine])
        glitch[mine] = _out_of_sequence([stamps[i] for i in mine], tolerance)
        while True:
            kept = mine[~glitch[mine]]
            s = np.array([stamps[i] for i in kept])
            steps = np.flatnonzero(np.diff(s) < -tolerance)
            if not len(steps):
                break
            k = int(steps[0])
            run = _glitch_run(s, k, tolerance)
            if run is None:
                raise ValueError(f"{path}:{line_nos[kept[k + 1]]}: the {kind} stamps go back by {s[k] - s[k + 1]:.1f} s from "
                                 f"line {line_nos[kept[k]]}'s and stay back (a clock set back, or two logs joined?): in "
                                 "stamp order the two parts would interleave into two copies of the map; split the log there")
            glitch[kept[run]] = True
    if glitch.any():
        first = int(np.flatnonzero(glitch)[0])
        log.warning("%s: %d line(s) stamped far out of sequence left out (the first: line %d, %s at %.3f s)",
                    path, int(glitch.sum()), line_nos[first], kinds[first], stamps[first])
    return ~glitch


def _glitch_run(s: np.ndarray, k: int, tolerance: float) -> list[int] | None:
    """The fewest lines in a row (GLITCH_RUN_LINES at most) at the step back from s[k] to s[k + 1]
    whose leaving out puts the lines around it in order again (one or two glitched ahead or
    behind, or one of each); None where none does: the stamps stay back."""
    for length in range(1, GLITCH_RUN_LINES + 1):
        for first in range(k + 1 - length, k + 2):
            run = list(range(max(first, 0), min(first + length, len(s))))
            around = [i for i in range(max(0, k - GLITCH_RUN_LINES - 1), min(len(s), k + GLITCH_RUN_LINES + 3)) if i not in run]
            if len(run) == length and np.all(np.diff(s[around]) >= -tolerance):
                return run
    return None


def _interpolate_pose(stamps: np.ndarray, poses: np.ndarray, t: float) -> np.ndarray:
    """The pose at stamp t, linear between the nearest two (held at either end)."""
    heading = np.unwrap(poses[:, 2])
    return np.array([np.interp(t, stamps, poses[:, 0]), np.interp(t, stamps, poses[:, 1]),
                     wrap_angle(float(np.interp(t, stamps, heading)))])


def _odom_at(odom_stamps: np.ndarray, odom_poses: np.ndarray, stamps: list[float]) -> list[np.ndarray]:
    """The ODOM lines' robot pose at each of `stamps`."""
    order = np.argsort(odom_stamps, kind="stable")
    return [_interpolate_pose(odom_stamps[order], odom_poses[order], t) for t in stamps]


def _mounting(params: dict[str, str], kind: str, path: Path) -> np.ndarray:
    """The mounting of a `kind` of laser line on the robot by the PARAM lines (0 where missing)."""
    laser = MOUNTING_PARAMS[kind]
    try:
        return np.array([float(params.get(f"robot_{laser}_{key}", 0.0)) for key in ("offset", "side_offset", "angular_offset")])
    except ValueError as err:
        raise ValueError(f"{path}: malformed robot_{laser} PARAM ({err})") from None


def _fixed_mountings(scans: list[LaserReading], kinds: list[str], params: dict[str, str], path: Path) -> list[LaserReading]:
    """A laser line's own pose is the robot's odometry pose moved by the laser's mounting. A
    corrected log (a SLAM's poses written back) carries the corrected pose there instead, and the
    "mounting" it implies wanders with the odometry's drift: then that kind of line takes its
    mounting from the PARAM lines, with a warning."""
    kinds = np.array(kinds)
    mountings = np.array([s.laser_pose for s in scans])
    for kind in np.unique(kinds):
        mine = kinds == kind
        off = mountings[mine] - mountings[mine][0]
        off[:, 2] = wrap_angle(off[:, 2])
        wander = float(np.hypot(off[:, 0], off[:, 1]).max()), float(np.abs(off[:, 2]).max())
        if wander[0] <= MOUNTING_TOLERANCE[0] and wander[1] <= MOUNTING_TOLERANCE[1]:
            continue
        laser = _mounting(params, kind, path)
        given = any(key.startswith(f"robot_{MOUNTING_PARAMS[kind]}_") for key in params)
        log.warning("%s: the %s lines' laser poses are not the odometry's moved by one mounting (they wander by "
                    "%.2f m / %.1f deg), so they are not used; the laser is mounted at %s %s",
                    path, kind, wander[0], math.degrees(wander[1]), laser.tolist(),
                    "by the PARAM lines" if given else f"(no robot_{MOUNTING_PARAMS[kind]}_* PARAM lines to say otherwise)")
        mountings[mine] = laser
    return [replace(s, laser_pose=m) for s, m in zip(scans, mountings)]


def read_carmen(path: str | Path, no_return_range: float = SICK_NO_RETURN) -> CarmenLog:
    """Parse a CARMEN log. FLASER/RLASER readings at or beyond `no_return_range` become +inf;
    ROBOTLASER1 and RAWLASER1 use their own maximum range for that, and any log its largest
    reading where that repeats often (_saturated_to_inf). RAWLASER1 (the front laser
    without a pose) is read only where a log has no laser lines with poses: its robot pose is
    interpolated from the ODOM lines, its mounting taken from the robot_frontlaser_offset,
    _side_offset and _angular_offset PARAM lines (0 where missing). Laser triplets that are no
    fixed mounting (_fixed_mountings) give way to the PARAM lines too. Laser lines whose odometry
    never changes take it from the ODOM lines, and without ODOM lines that change the log has
    none: odom_pose None. Scans come in stamp order."""
    path = Path(path)
    scans, kinds, odom_stamps, odom_poses = [], [], [], []
    raw, params = [], {}
    scan_lines, raw_lines, odom_lines = [], [], []
    no_returns, flaser_readings = [], 0  # the FLASER/RLASER readings taken for "nothing seen", of how many
    cut_off = None  # a malformed line, forgiven only if it is the last (a logger stopped mid-line)
    with path.open(errors="replace") as f:  # a stray byte fails its line's parse, named by number
        for line_no, line in enumerate(f, 1):
            tok = line.split()
            if not tok or tok[0].startswith("#"):
                continue
            if cut_off is not None:
                raise ValueError(cut_off)
            try:
                if tok[0] in ("FLASER", "RLASER"):
                    n = int(tok[1])
                    ranges = np.array(tok[2 : 2 + n], dtype=np.float64)
                    no_returns.append(ranges[ranges >= no_return_range])
                    flaser_readings += n
                    laser = np.array(tok[2 + n : 5 + n], dtype=np.float64)
                    robot = np.array(tok[5 + n : 8 + n], dtype=np.float64)
                    stamp = float(tok[8 + n])
                    scans.append(LaserReading(stamp, _no_return_to_inf(ranges, no_return_range), flaser_angles(n),
                                              no_return_range, robot, between(robot, laser)))
                    kinds.append(tok[0])
                    scan_lines.append(line_no)
                elif tok[0] == "ROBOTLASER1":
                    ranges, angles, max_range, k = _laser_readings(tok)
                    laser = np.array(tok[k : k + 3], dtype=np.float64)
                    robot = np.array(tok[k + 3 : k + 6], dtype=np.float64)
                    stamp = float(tok[k + 11])
                    scans.append(LaserReading(stamp, ranges, angles, max_range, robot, between(robot, laser)))
                    kinds.append(tok[0])
                    scan_lines.append(line_no)
                elif tok[0] == "RAWLASER1":
                    ranges, angles, max_range, k = _laser_readings(tok)
                    raw.append((float(tok[k]), ranges, angles, max_range))
                    raw_lines.append(line_no)
                elif tok[0] == "ODOM":
                    odom_poses.append([float(t) for t in tok[1:4]])
                    odom_stamps.append(float(tok[7]))
                    odom_lines.append(line_no)
                elif tok[0] == "PARAM" and len(tok) >= 3:
                    params[tok[1]] = tok[2]
            except (ValueError, IndexError) as err:
                cut_off = f"{path}:{line_no}: malformed {tok[0]} line ({err})"
    if cut_off is not None:
        if not scans and not raw:
            raise ValueError(cut_off)
        log.warning("%s; it is the last line, cut off: left out", cut_off)
    keep = _in_sequence([s.stamp for s in scans] + [r[0] for r in raw] + odom_stamps, scan_lines + raw_lines + odom_lines,
                        kinds + ["RAWLASER1"] * len(raw) + ["ODOM"] * len(odom_stamps), path)
    keep_scans, keep_raw, keep_odom = np.split(keep, [len(scans), len(scans) + len(raw)])
    scans, kinds = [s for s, k in zip(scans, keep_scans) if k], [kind for kind, k in zip(kinds, keep_scans) if k]
    raw = [r for r, k in zip(raw, keep_raw) if k]
    odom_stamps, odom_poses = np.array(odom_stamps)[keep_odom], np.array(odom_poses).reshape(-1, 3)[keep_odom]
    if not scans and raw:
        laser = _mounting(params, "RAWLASER1", path)
        # without ODOM lines, a LiDAR logged alone: a pose that never changes is no odometry (below)
        at = _odom_at(odom_stamps, odom_poses, [stamp for stamp, *_ in raw]) if len(odom_stamps) else [np.zeros(3)] * len(raw)
        scans = [LaserReading(stamp, ranges, angles, max_range, robot, laser)
                 for (stamp, ranges, angles, max_range), robot in zip(raw, at)]
    else:
        scans = _fixed_mountings(scans, kinds, params, path)
    if not scans:
        raise ValueError(f"{path}: no FLASER, RLASER, ROBOTLASER1 or RAWLASER1 lines")
    _check_metres(path, no_returns, flaser_readings, no_return_range)
    scans.sort(key=lambda scan: scan.stamp)  # lines come in logging order; merged logs interleave
    if len(scans) > 1 and not np.ptp([s.odom_pose for s in scans], axis=0).any():
        if len(odom_poses) > 1 and np.ptp(odom_poses, axis=0).any():
            log.warning("%s: the laser lines' odometry never changes: the robot's pose is taken from the ODOM lines", path)
            at = _odom_at(odom_stamps, odom_poses, [s.stamp for s in scans])
            scans = [replace(s, odom_pose=robot) for s, robot in zip(scans, at)]
        else:
            # a log of a LiDAR alone writes zeros (or one fixed pose) where the odometry goes
            log.warning("%s: the odometry never changes over %d scans: taken as none (scan matching alone)", path, len(scans))
            scans = [replace(s, odom_pose=None) for s in scans]
    return CarmenLog(_saturated_to_inf(scans), odom_stamps, odom_poses)
