"""Wheel odometry's systematic errors, estimated online from scan matching.

A wheeled robot's odometry is off in two systematic ways (Borenstein and Feng 1996): a wrong
wheel radius scales every distance, and unequal wheel radii turn the heading by a fixed angle
per metre driven. Both grow without bound while the SLAM rides on odometry alone (through smoke,
down a featureless corridor), and both are in plain sight wherever scan matching works: between
two well-matched keyframes the match's motion is what the odometry's should have been.

`CalibratedOdometry` fits the two by least squares over the last `memory` metres of matched
travel (older evidence fades exponentially, so a changing load or floor is followed): the true
distance as scale x the odometry's, the heading error as drift x the odometry's signed path
(reversing turns the heading the other way; a turn on the spot, with no path, says nothing
about it). A pair whose distances disagree by more than a factor of `MAX_DISTANCE_RATIO` is no
wheel radius' doing (slip, a bump, a jump of the odometry) and is left out. It corrects
each odometry increment as it arrives, and integrates the corrected increments: the SLAM uses
that pose wherever it would use the odometry's. Until `min_travel` metres of evidence are in,
the odometry passes through unchanged. An increment faster than a robot drives (a reset of the
odometry to zero mid-log, a glitch) is no motion at all: it is left out, and the odometry goes on
from its new reading.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from s2l_slam.slam.pose import between, compose, wrap_angle

MAX_DISTANCE_RATIO = 2.0
ODOMETRY_JUMP_MIN_DT = 0.2  # s: odometry that updates less often than the scans moves in steps this long

log = logging.getLogger(__name__)


class CalibratedOdometry:
    def __init__(self, memory: float, min_travel: float, max_speed: float = math.inf) -> None:
        self.memory = memory
        self.min_travel = min_travel
        self.max_speed = max_speed
        self._raw: np.ndarray | None = None  # the odometry's last pose, as given ...
        self._stamp: float | None = None  # ... and when (s)
        self._pose: np.ndarray | None = None  # the same, integrated from corrected increments
        self._raw_at_keyframe: np.ndarray | None = None
        self._matched_pose: np.ndarray | None = None  # the last keyframe's, by a good match
        self._path_since_keyframe = 0.0  # m, as the odometry measured it, backwards negative
        # faded sums over the pairs: matched travel (m), odometry distance^2, odometry x matched
        # distance, heading error (odometry's turn - the match's, rad) x path, path^2
        self._sums = np.zeros(5)

    @property
    def scale(self) -> float:
        """True distance per metre the odometry measures."""
        travel, raw_sq, raw_true = self._sums[:3]
        return raw_true / raw_sq if travel >= self.min_travel and raw_sq > 0.0 else 1.0

    @property
    def heading_bias(self) -> float:
        """rad the odometry's heading gains per metre it measures, beyond the true turn."""
        travel, error_path, path_sq = self._sums[0], self._sums[3], self._sums[4]
        return error_path / path_sq if travel >= self.min_travel and path_sq > 0.0 else 0.0

    def correct(self, raw_pose, stamp: float | None = None) -> np.ndarray | None:
        """The calibrated odometry pose for the odometry's pose `raw_pose` (None: none) at
        `stamp` (s; None: not known, and then no increment counts as a jump)."""
        if raw_pose is None:
            return None
        raw = np.asarray(raw_pose, dtype=np.float64)
        if self._raw is None:
            self._pose = raw.copy()
        else:
            step = between(self._raw, raw)
            # since the last pose given, however many scans without odometry came in between
            dt = None if stamp is None or self._stamp is None else stamp - self._stamp
            if dt is not None and math.hypot(step[0], step[1]) > self.max_speed * max(dt, ODOMETRY_JUMP_MIN_DT):
                log.warning("odometry jumped %.2f m / %.0f deg in %.3f s: left out, going on from its new reading",
                            math.hypot(step[0], step[1]), math.degrees(abs(step[2])), dt)
                step = np.zeros(3)
                self.break_chain()
            self._path_since_keyframe += _signed_distance(step)
            self._pose = compose(self._pose, self.corrected(step))
        self._raw, self._stamp = raw, stamp
        return self._pose.copy()

    def corrected(self, step: np.ndarray) -> np.ndarray:
        """An odometry increment without the systematic errors: the heading bias taken out of
        its turn (and half of it out of its direction of travel, which runs along the mean
        heading), its distance scaled."""
        turn_error = self.heading_bias * _signed_distance(step)
        c, s = math.cos(-0.5 * turn_error), math.sin(-0.5 * turn_error)
        k = self.scale
        return np.array([k * (c * step[0] - s * step[1]), k * (s * step[0] + c * step[1]),
                         wrap_angle(step[2] - turn_error)])

    def keyframe(self, matched_pose: np.ndarray | None) -> None:
        """A keyframe at the odometry's last pose; `matched_pose`: its pose by a match that pins
        it well (None: no such match). The motion between two such keyframes in a row is
        evidence; taking it between the matches themselves, not the keyframes' fused poses,
        lets much of their errors cancel along a chain of them."""
        if self._raw is None:
            return
        if matched_pose is not None and self._matched_pose is not None:
            measured = between(self._raw_at_keyframe, self._raw)
            matched_motion = between(self._matched_pose, matched_pose)
            raw_distance = math.hypot(measured[0], measured[1])
            true_distance = math.hypot(matched_motion[0], matched_motion[1])
            consistent = max(raw_distance, true_distance) <= MAX_DISTANCE_RATIO * min(raw_distance, true_distance)
            if consistent:
                path = self._path_since_keyframe
                fade = math.exp(-true_distance / self.memory)
                self._sums = self._sums * fade + np.array([
                    true_distance, raw_distance**2, raw_distance * true_distance,
                    wrap_angle(measured[2] - matched_motion[2]) * path, path**2,
                ])
        self._raw_at_keyframe = self._raw
        self._matched_pose = None if matched_pose is None else np.asarray(matched_pose, dtype=np.float64).copy()
        self._path_since_keyframe = 0.0

    def restart(self) -> None:
        """The odometry starts over in a frame of its own (the robot restarted): its next pose
        is no motion from the last; what it has learnt of its errors stays."""
        self._raw = self._stamp = None
        self.break_chain()

    def break_chain(self) -> None:
        """The motion from the last match to the next one is no evidence: the map was corrected
        in between (a loop closure: the next match is in another frame), or scans too sparse to
        match came in between (the pair would span a stretch of odometry alone, its chord bent
        by the very drift it is to measure, and outweigh hundreds of short pairs)."""
        self._matched_pose = None

    def to_array(self) -> np.ndarray:
        """The whole state as 19 numbers (NaN for what is not known), for saving."""
        nan3 = np.full(3, np.nan)
        poses = [nan3 if p is None else p for p in (self._raw, self._pose, self._raw_at_keyframe, self._matched_pose)]
        stamp = np.nan if self._stamp is None else self._stamp
        return np.concatenate([*poses, [self._path_since_keyframe], self._sums, [stamp]])

    def restore(self, state: np.ndarray) -> None:
        """Take up the state `to_array` saved."""
        self._raw, self._pose, self._raw_at_keyframe, self._matched_pose = (
            None if np.isnan(p).any() else p.copy() for p in np.split(state[:12], 4))
        self._path_since_keyframe = float(state[12])
        self._sums = state[13:18].copy()
        # saved without it (18 numbers) before the jump check counted from the odometry's stamps
        self._stamp = float(state[18]) if len(state) > 18 and np.isfinite(state[18]) else None


def _signed_distance(step: np.ndarray) -> float:
    """The length of an odometry increment, negative where it runs backwards."""
    return math.copysign(math.hypot(step[0], step[1]), step[0])
