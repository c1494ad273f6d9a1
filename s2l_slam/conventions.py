"""The project's shared conventions: the one place these numbers live.

Every other module (simulator, network, SLAM, selector, nodes) imports from here.

- Azimuth grid shared by LiDAR, sonar and network: 181 directions from -90 deg to +90 deg in
  1 deg steps, counter-clockwise positive (REP-103); index 0 is -90 deg, so a LaserScan on this
  grid has angle_min = -pi/2 and angle_increment = pi/180.
- Network range classes: 500 classes over 0 to 5 m; class i covers [i, i+1) cm and stands for
  (i + 0.5) cm.
- Energyscape image: [azimuth][range], row-major (C order), shape (AZIMUTH_COUNT, n_range_bins).
- No return is +inf (REP-117); NaN is an invalid reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# --- azimuth grid ------------------------------------------------------------------------------
AZIMUTH_COUNT = 181
AZIMUTH_MIN = -math.pi / 2
AZIMUTH_INCREMENT = math.pi / 180
AZIMUTH_MAX = AZIMUTH_MIN + (AZIMUTH_COUNT - 1) * AZIMUTH_INCREMENT


def azimuths() -> np.ndarray:
    """The 181 beam angles in radians, index 0 at -pi/2, counter-clockwise positive."""
    return AZIMUTH_MIN + AZIMUTH_INCREMENT * np.arange(AZIMUTH_COUNT)


# --- network range classes ---------------------------------------------------------------------
RANGE_CLASS_COUNT = 500
RANGE_CLASS_WIDTH = 0.01  # metres
RANGE_CLASS_MAX = RANGE_CLASS_COUNT * RANGE_CLASS_WIDTH  # 5 m


def range_class_centres() -> np.ndarray:
    """Range (m) each class stands for: class i -> (i + 0.5) cm."""
    return (np.arange(RANGE_CLASS_COUNT) + 0.5) * RANGE_CLASS_WIDTH


def range_to_class(ranges: np.ndarray) -> np.ndarray:
    """Class index of each range: class i covers [i, i+1) cm; -1 where there is no class
    (no return, NaN, negative or at/after 5 m)."""
    r = np.asarray(ranges, dtype=np.float64)
    idx = np.full(r.shape, -1, dtype=np.int64)
    ok = np.isfinite(r) & (r >= 0.0) & (r < RANGE_CLASS_MAX)
    idx[ok] = np.floor(r[ok] / RANGE_CLASS_WIDTH).astype(np.int64)
    return idx


def class_to_range(classes: np.ndarray) -> np.ndarray:
    """Range (m) of each class index."""
    return (np.asarray(classes, dtype=np.float64) + 0.5) * RANGE_CLASS_WIDTH


# --- energyscape -------------------------------------------------------------------------------
ENERGYSCAPE_RANGE_MIN = 0.0
ENERGYSCAPE_RANGE_MAX = 5.0
ENERGYSCAPE_RANGE_BINS = 500  # 1 cm bins: the same resolution as the network's range classes
ENERGYSCAPE_SCALE_LINEAR = "linear"
ENERGYSCAPE_SCALE_DB = "dB"


@dataclass(frozen=True)
class EnergyscapeAxes:
    """What an energyscape's numbers mean; consumers compare it with what they expect."""

    azimuth_min: float = AZIMUTH_MIN
    azimuth_max: float = AZIMUTH_MAX
    azimuth_count: int = AZIMUTH_COUNT
    range_min: float = ENERGYSCAPE_RANGE_MIN
    range_max: float = ENERGYSCAPE_RANGE_MAX
    range_count: int = ENERGYSCAPE_RANGE_BINS
    energy_scale: str = ENERGYSCAPE_SCALE_DB
    scale_reference: float = 1.0
    scale_floor: float = 0.0

    @classmethod
    def from_record(cls, recorded: dict) -> EnergyscapeAxes:
        """The axes a record (a manifest, a training record) gives; the conventions' where it
        gives none, and whatever else it holds left out."""
        return cls(**{name: recorded[name] for name in cls.__dataclass_fields__ if name in recorded})

    def mismatch(self, other: EnergyscapeAxes, tol: float = 1e-4) -> str | None:
        """Why `other` cannot be read as this layout and scale, or None if it can."""
        for name in ("azimuth_count", "range_count", "energy_scale"):
            if getattr(self, name) != getattr(other, name):
                return f"{name} is {getattr(other, name)!r}, expected {getattr(self, name)!r}"
        for name in ("azimuth_min", "azimuth_max", "range_min", "range_max", "scale_reference", "scale_floor"):
            # relative: the message carries float32, and a reference energy may be ~1e-7
            if not math.isclose(getattr(self, name), getattr(other, name), rel_tol=tol, abs_tol=1e-12):
                return f"{name} is {getattr(other, name):g}, expected {getattr(self, name):g}"
        return None

# --- frames (REP-105) --------------------------------------------------------------------------
FRAME_WORLD = "world"  # simulator truth only
FRAME_MAP = "map"
FRAME_ODOM = "odom"
FRAME_BASE = "base_link"
FRAME_LIDAR = "lidar_link"
FRAME_SONAR = "sonar_link"

# --- topics (relative, so a whole graph can run under a namespace) -----------------------------
TOPIC_CLOCK = "/clock"  # the clock is global by ROS convention
TOPIC_LIDAR_SCAN = "lidar/scan"
TOPIC_ENERGYSCAPE = "sonar/energyscape"
TOPIC_ENERGYSCAPE_IMAGE = "sonar/energyscape_image"
TOPIC_SMOKE = "smoke_detected"
TOPIC_ODOM = "odom"
TOPIC_GROUND_TRUTH = "ground_truth/odom"
TOPIC_PREDICTED_SCAN = "s2l/scan"
TOPIC_SCAN = "scan"
TOPIC_SELECTOR_STATE = "selector/state"
TOPIC_DIAGNOSTICS = "/diagnostics"  # aggregated globally by ROS convention
TOPIC_MAP = "map"
TOPIC_MAP_METADATA = "map_metadata"
TOPIC_PATH = "path"
TOPIC_POSE = "pose"
TOPIC_TF = "/tf"
TOPIC_TF_STATIC = "/tf_static"
