"""Whether the LiDAR is trusted: its quality and the smoke detector, through hysteresis and a
minimum dwell time, decided on message stamps.

Distrust is immediate: the first scan whose quality falls under `degrade_below` (or the smoke
detector tripping, or a silent LiDAR) makes the LiDAR degraded, because one smoke scan in the map
does more harm than a predicted one. Trust comes back only after `min_dwell_s` of scans that
are all above `recover_above`, so the decision cannot flap faster than once per dwell time, and
in clean air (quality 1, far above both levels) it never changes. The detector counts when it
trips, not while it stays tripped: it senses the smoke at the robot, late and lingering (the
simulated one clears 2 s after the robot has left the smoke), while whether the LiDAR sees again
is its scans' own quality; predicted scans kept on after the LiDAR is clean again only add error.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Transition:
    degraded: bool
    """The new state."""
    since_ns: int
    """Stamp of the first evidence for it: the first scan of the run that led to the change, at
    most min_dwell_s back for distrust (a doubt that lasted longer without leading to a switch
    is no evidence for it: 30 s of quality 0.8 and then smoke is a switch made at once)."""
    reason: str


class Hysteresis:
    def __init__(self, degrade_below: float, recover_above: float, min_dwell_s: float) -> None:
        if not 0.0 <= degrade_below <= recover_above <= 1.0:
            raise ValueError(
                f"selector: need 0 <= degrade_below ({degrade_below}) <= recover_above ({recover_above}) <= 1"
            )
        if min_dwell_s < 0.0:
            raise ValueError(f"selector: min_dwell_s must be >= 0, got {min_dwell_s}")
        self.degrade_below = degrade_below
        self.recover_above = recover_above
        self.min_dwell_ns = round(min_dwell_s * 1e9)
        self.degraded = False
        self._run_start_ns: int | None = None  # first scan of the current run towards a change
        self._detector_tripped = False

    def update(self, stamp_ns: int, quality: float, smoke_detected: bool | None = None, cause: str = "") -> Transition | None:
        """Feed one scan's evidence (quality in [0, 1]; the detector's reading, None for none with
        this scan; `cause` explains a low quality); returns the transition it caused, if any."""
        trips = bool(smoke_detected) and not self._detector_tripped
        if smoke_detected is not None:
            self._detector_tripped = smoke_detected
        if not self.degraded:
            if quality >= self.recover_above and not trips:
                self._run_start_ns = None  # the LiDAR looks clean: no doubt building up
                return None
            if self._run_start_ns is None:
                self._run_start_ns = stamp_ns
            if quality >= self.degrade_below and not trips:
                return None
            reason = "smoke detected" if trips else f"lidar quality {quality:.2f} < {self.degrade_below:.2f}"
            return self._change(True, f"{reason}{f' ({cause})' if cause else ''}", stamp_ns)
        if quality < self.recover_above:
            self._run_start_ns = None
            return None
        if self._run_start_ns is None:
            self._run_start_ns = stamp_ns
        if stamp_ns - self._run_start_ns < self.min_dwell_ns:
            return None
        dwell = self.min_dwell_ns * 1e-9
        return self._change(False, f"lidar quality >= {self.recover_above:.2f} for {dwell:g} s", stamp_ns)

    def _change(self, degraded: bool, reason: str, stamp_ns: int) -> Transition:
        since = max(self._run_start_ns, stamp_ns - self.min_dwell_ns) if degraded else self._run_start_ns
        self.degraded = degraded
        self._run_start_ns = None
        return Transition(degraded, since, reason)
