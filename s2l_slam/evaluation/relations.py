"""The relations metric of Kuemmerle et al., "On measuring the accuracy of SLAM algorithms"
(Autonomous Robots, 2009).

Each relation (t1, t2, x, y, yaw) gives the pose at t2 in the frame of the pose at t1. The
estimate at each stamp is the trajectory pose nearest in time, if one lies within max_dt; a
relation is skipped when either end has none or both ends fall on the same pose. The error of a
relation is the difference of the estimated and the true relative pose: its translation norm
(m) and |wrap(delta theta)|. Relations joining consecutive poses are reported apart from the
rest (revisits), which show whether loops were closed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from s2l_slam.slam.io import read_table


def load_relations(path: str | Path) -> np.ndarray:
    """(M, 5) array of t1, t2, x, y, yaw from a `t1 t2 x y z roll pitch yaw` file (a malformed
    line is a ValueError naming it)."""
    return read_table(path, "t1 t2 x y z roll pitch yaw")[:, [0, 1, 2, 3, 7]]


def nearest_within(stamps: np.ndarray, queries: np.ndarray, max_dt: float) -> np.ndarray:
    """Index of the stamp nearest to each query (stamps sorted), or -1 if none within max_dt."""
    stamps = np.asarray(stamps, dtype=np.float64)
    right = np.clip(np.searchsorted(stamps, queries), 1, len(stamps) - 1)
    left = right - 1
    idx = np.where(np.abs(stamps[left] - queries) <= np.abs(stamps[right] - queries), left, right)
    return np.where(np.abs(stamps[idx] - queries) <= max_dt, idx, -1)


def _relation_ends(stamps, relations, max_dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i1, i2, used): each relation's end poses (-1 where none is within max_dt), and whether
    it is scored: both ends found, and not the same pose."""
    i1 = nearest_within(stamps, relations[:, 0], max_dt)
    i2 = nearest_within(stamps, relations[:, 1], max_dt)
    return i1, i2, (i1 >= 0) & (i2 >= 0) & (i1 != i2)


def scored_relations(stamps, relations, max_dt: float) -> np.ndarray:
    """Which relations a trajectory with these (sorted) stamps is scored on."""
    return _relation_ends(stamps, relations, max_dt)[2]


def relation_errors(stamps, poses, relations, max_dt: float) -> dict[str, np.ndarray]:
    """Per-relation errors of a trajectory (stamps sorted, poses (N, 3)) for the relations used.

    Returns i1, i2 (trajectory indices), trans_err (m), rot_err (rad), consecutive (bool) and
    ambiguous (bool): an end's pose also lies within max_dt of another stamp of the relations
    file, so the relation may refer to a scan of the full log that this log does not have.
    """
    stamps = np.asarray(stamps, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    if len(stamps) < 2:
        raise ValueError("the trajectory needs at least two poses")
    i1, i2, used = _relation_ends(stamps, relations, max_dt)
    i1, i2, rel = i1[used], i2[used], relations[used]
    a, b = poses[i1], poses[i2]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    est_x, est_y = c * dx + s * dy, -s * dx + c * dy
    est_yaw = b[:, 2] - a[:, 2]
    all_stamps = np.unique(relations[:, :2])
    nearby = np.searchsorted(all_stamps, stamps + max_dt, side="right") - np.searchsorted(all_stamps, stamps - max_dt)
    return {
        "i1": i1,
        "i2": i2,
        "ambiguous": (nearby[i1] > 1) | (nearby[i2] > 1),
        "trans_err": np.hypot(est_x - rel[:, 2], est_y - rel[:, 3]),
        "rot_err": np.abs((est_yaw - rel[:, 4] + np.pi) % (2 * np.pi) - np.pi),
        "consecutive": np.abs(i2 - i1) == 1,
    }


def summarize(errors: dict[str, np.ndarray]) -> dict[str, float]:
    """The report: counts, mean / std / max of both errors, and the means split into
    consecutive-pose relations and the rest (revisits), and over the unambiguous relations;
    NaN where a group is empty."""
    t, r = errors["trans_err"], np.degrees(errors["rot_err"])
    cons, clear = errors["consecutive"], ~errors["ambiguous"]

    def mean(x):
        return float(x.mean()) if len(x) else float("nan")

    def stat(fn, x):
        return float(fn(x)) if len(x) else float("nan")

    return {
        "n_relations": int(len(t)),
        "abs_trans_err_mean_m": mean(t),
        "abs_trans_err_std_m": stat(np.std, t),
        "abs_trans_err_max_m": stat(np.max, t),
        "abs_rot_err_mean_deg": mean(r),
        "abs_rot_err_std_deg": stat(np.std, r),
        "abs_rot_err_max_deg": stat(np.max, r),
        "n_consecutive": int(cons.sum()),
        "consecutive_trans_err_mean_m": mean(t[cons]),
        "consecutive_rot_err_mean_deg": mean(r[cons]),
        "n_revisit": int((~cons).sum()),
        "revisit_trans_err_mean_m": mean(t[~cons]),
        "revisit_rot_err_mean_deg": mean(r[~cons]),
        "n_unambiguous": int(clear.sum()),
        "unambiguous_trans_err_mean_m": mean(t[clear]),
        "unambiguous_rot_err_mean_deg": mean(r[clear]),
        "unambiguous_revisit_trans_err_mean_m": mean(t[clear & ~cons]),
    }
