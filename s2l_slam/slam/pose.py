"""SE(2) helpers on (x, y, theta) arrays; theta in radians, counter-clockwise positive.

Each function takes single poses (3,) or stacks (N, 3) on either side (numpy broadcasting).
Single poses, most of the calls, are worked out in plain floats: numpy's cost per call is
ten times the arithmetic there."""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a, b) -> np.ndarray:
    """a (+) b: pose b, given in the frame of a, expressed in a's parent frame."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.ndim == b.ndim == 1:
        (ax, ay, at), (bx, by, bt) = a.tolist(), b.tolist()
        c, s = math.cos(at), math.sin(at)
        return np.array([ax + c * bx - s * by, ay + s * bx + c * by, _wrap(at + bt)])
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [a[..., 0] + c * b[..., 0] - s * b[..., 1], a[..., 1] + s * b[..., 0] + c * b[..., 1], wrap_angle(a[..., 2] + b[..., 2])],
        axis=-1,
    )


def inverse(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        x, y, t = a.tolist()
        c, s = math.cos(t), math.sin(t)
        return np.array([-c * x - s * y, s * x - c * y, _wrap(-t)])
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], wrap_angle(-a[..., 2])], axis=-1)


def between(a, b) -> np.ndarray:
    """a^-1 (+) b: pose b expressed in the frame of pose a."""
    return compose(inverse(a), b)


def transform_points(pose, points: np.ndarray) -> np.ndarray:
    """Points (N, 2) given in the frame of `pose`, expressed in its parent frame; `pose` is one
    pose or one per point (N, 3)."""
    pose = np.asarray(pose, dtype=float)
    if pose.ndim == 1:
        c, s = math.cos(pose[2]), math.sin(pose[2])
        return points @ np.array([[c, s], [-s, c]]) + pose[:2]
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    x, y = points[:, 0], points[:, 1]
    return np.stack([c * x - s * y + pose[:, 0], s * x + c * y + pose[:, 1]], axis=-1)


def rotated_covariance(covariance: np.ndarray, theta: float) -> np.ndarray:
    """An (x, y, theta) covariance given in the frame of a pose with heading theta, expressed in
    the pose's parent frame (theta negated: the other way)."""
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rot @ covariance @ rot.T


def compose_covariance(a, covariance_a: np.ndarray, b, covariance_b: np.ndarray) -> np.ndarray:
    """Covariance (x, y, theta; parent frame) of compose(a, b) to first order, from a's (parent
    frame) and an independent b's (in the frame of a): a's heading error swings b's offset."""
    ax, ay, at = (float(v) for v in a)
    offset = compose(a, b)[:2] - (ax, ay)
    swing = np.array([[1.0, 0.0, -offset[1]], [0.0, 1.0, offset[0]], [0.0, 0.0, 1.0]])
    return swing @ covariance_a @ swing.T + rotated_covariance(covariance_b, at)


def bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corner of the bounding box of points (N, 2); a column at a time, since
    numpy's axis-0 reduction over two columns is ten times slower."""
    x, y = points[:, 0], points[:, 1]
    return np.array([x.min(), y.min()]), np.array([x.max(), y.max()])


def _wrap(a: float) -> float:
    """wrap_angle of one float, without numpy."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
