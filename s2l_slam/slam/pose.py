"""SE(2) helpers on (x, y, theta) arrays; theta in radians, counter-clockwise positive.

Each function takes single poses (3,) or stacks (N, 3) on either side (numpy broadcasting)."""

from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a, b) -> np.ndarray:
    """a (+) b: pose b, given in the frame of a, expressed in a's parent frame."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack(
        [a[..., 0] + c * b[..., 0] - s * b[..., 1], a[..., 1] + s * b[..., 0] + c * b[..., 1], wrap_angle(a[..., 2] + b[..., 2])],
        axis=-1,
    )


def inverse(a) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], wrap_angle(-a[..., 2])], axis=-1)


def between(a, b) -> np.ndarray:
    """a^-1 (+) b: pose b expressed in the frame of pose a."""
    return compose(inverse(a), b)


def transform_points(pose, points: np.ndarray) -> np.ndarray:
    """Points (N, 2) given in the frame of `pose`, expressed in its parent frame."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return points @ np.array([[c, s], [-s, c]]) + np.asarray(pose[:2])
