"""Scan-to-map matching: a multi-resolution correlative search over a likelihood field (robust to
large, wrong initial guesses), then a point-to-line refinement that also yields the covariance.

The search follows Olson (2009) and the branch-and-bound matcher of Hess et al. (2016): a
pyramid of max-pooled likelihood fields bounds the score of a whole block of translations, so
coarse blocks are scored first and only the best blocks are split further (a beam search through
the pyramid rather than the exact depth-first bound, which vectorises well).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.spatial import cKDTree

from s2l_slam.slam.config import SlamConfig
from s2l_slam.slam.pose import bounds, wrap_angle

GAUSSIAN_TRUNCATE = 3.0  # the smear is cut off at this many standard deviations
MIN_ROTATION_STEP = math.radians(0.25)
MAX_ROTATION_STEP = math.radians(2.0)
# Weak prior (1 m, 1 rad) that keeps the refinement's information matrix invertible when the
# scene constrains a direction poorly (a featureless corridor); odometry factors then dominate it.
INFORMATION_PRIOR = np.diag([1.0, 1.0, 1.0])
REFINE_DAMPING_SCALE = np.eye(3) * 1e-3 + 1.0  # h * this: h plus 1e-3 of its diagonal
REFINE_DAMPING_FLOOR = np.eye(3) * 1e-2


@dataclass(frozen=True)
class MatchResult:
    pose: np.ndarray
    """Matched pose of the scan in the map frame."""
    response: float
    """Correlative score in [0, 1]: the mean likelihood of the scan points at the matched pose."""
    inlier_fraction: float
    """Fraction of scan points within the correspondence distance of the map after refinement."""
    covariance: np.ndarray
    """3x3 covariance of the pose (x, y, theta) from the refinement's information matrix."""
    weakest_constraint: float = 0.5
    """How much of the matched points' constraint on translation lies in the direction they
    constrain least: the smallest eigenvalue of the sum of n n^T over their map normals n, per
    matched point (0 along a featureless corridor, 0.5 when evenly constrained; an isolated map
    point has no normal and pins nothing). A few points carrying the weakest direction are where
    aliasing hides; the covariance, counting every point, does not show it."""
    weakest_direction: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0]))
    """Unit vector of that direction, in the map frame of the matcher."""
    on_window_edge: bool = False
    """The correlative search's best lattice pose lay on the edge of its window (outermost
    offset or rotation): the score still rose outward, so the window did not hold its peak."""


@lru_cache(maxsize=8)
def _peak_of_single_point(sigma_cells: float) -> float:
    size = 2 * int(math.ceil(GAUSSIAN_TRUNCATE * sigma_cells)) + 1
    delta = np.zeros((size, size))
    delta[size // 2, size // 2] = 1.0
    return float(gaussian_filter(delta, sigma_cells, truncate=GAUSSIAN_TRUNCATE).max())


class LikelihoodField:
    """Smeared map points on a grid, with its max-pooled pyramid.

    levels[h][i, j] is the largest value of levels[0] over cells [i, i + 2^h) x [j, j + 2^h), so
    one lookup bounds the score of 2^h x 2^h translations.
    """

    def __init__(self, points: np.ndarray, resolution: float, sigma: float, margin: float, n_levels: int):
        self.resolution = resolution
        lo, hi = bounds(points)
        lo, hi = lo - margin, hi + margin
        self.origin = lo
        self.shape = tuple(np.ceil((hi - lo) / resolution).astype(int)[::-1] + 1)  # (rows=y, cols=x)
        cells = np.floor((points - lo) / resolution).astype(int)
        sigma_cells = sigma / resolution
        # Smear and pool only the window that can be non-zero (the margin is mostly empty):
        # the smear's reach around the points, and below them a pyramid block's width of
        # zeros, which is all a block starting there can see.
        reach = int(GAUSSIAN_TRUNCATE * sigma_cells + 0.5)  # gaussian_filter's kernel radius
        low, high = bounds(cells)
        c0, r0 = np.maximum(low - reach - 2 ** (n_levels - 1), 0).tolist()
        c1, r1 = np.minimum(high + reach + 1, self.shape[::-1]).tolist()
        hits = np.zeros((r1 - r0, c1 - c0), dtype=np.float32)
        hits[cells[:, 1] - r0, cells[:, 0] - c0] = 1.0
        field = gaussian_filter(hits, sigma_cells, truncate=GAUSSIAN_TRUNCATE, mode="constant")
        pooled = [np.minimum(field / _peak_of_single_point(sigma_cells), 1.0)]
        for h in range(n_levels - 1):  # beyond the window is 0, and the field is never below it
            d, finer = 2**h, pooled[-1]
            down = finer.copy()
            np.maximum(down[:-d], finer[d:], out=down[:-d])
            block = down.copy()
            np.maximum(block[:, :-d], down[:, d:], out=block[:, :-d])
            pooled.append(block)
        self.levels = []
        for window in pooled:
            level = np.zeros(self.shape, dtype=np.float32)
            level[r0:r1, c0:c1] = window
            self.levels.append(level)
        self.flat = [level.ravel() for level in self.levels]

    def flat_cells(self, x: np.ndarray, y: np.ndarray, keep_off: int) -> np.ndarray:
        """Flat index of the cell of each point (x, y in the map frame), clamped `keep_off`
        cells inside the border so that offsets up to that size stay on the grid (clamped
        points land in the empty margin)."""
        rows, cols = self.shape
        # Truncation is the floor on the grid; below it, both clamp to keep_off alike.
        cx = ((x - self.origin[0]) / self.resolution).astype(np.int64)
        cy = ((y - self.origin[1]) / self.resolution).astype(np.int64)
        np.clip(cx, keep_off, cols - 1 - keep_off, out=cx)
        np.clip(cy, keep_off, rows - 1 - keep_off, out=cy)
        cy *= cols
        cy += cx
        return cy


def top_level(n_lin: int) -> int:
    """The coarsest pyramid level worth searching a window of +-n_lin cells from: its blocks
    are at most half the window wide."""
    return max(0, int(math.floor(math.log2(2 * n_lin + 1))) - 1)


def correlative_search(
    field: LikelihoodField,
    points: np.ndarray,
    prediction: np.ndarray,
    linear_window: float,
    angular_window: float,
    beam_width: int,
    prior_weight: float,
    min_gain: float = 0.0,
) -> tuple[np.ndarray, float, bool]:
    """Best pose (on the search lattice) of `points` (robot frame) around `prediction`, its
    score, and whether that pose lies on the window's edge."""
    r = field.resolution
    reach = np.hypot(points[:, 0], points[:, 1])
    tenth_farthest = int(0.9 * (len(reach) - 1))  # np.percentile costs ten times as much
    far = max(float(np.partition(reach, tenth_farthest)[tenth_farthest]), r)
    rot_step = float(np.clip(r / far, MIN_ROTATION_STEP, MAX_ROTATION_STEP))
    n_rot = int(math.ceil(angular_window / rot_step))
    thetas = prediction[2] + rot_step * np.arange(-n_rot, n_rot + 1)
    n_lin = int(math.ceil(linear_window / r))
    top = min(len(field.levels) - 1, top_level(n_lin))

    c, s = np.cos(thetas)[:, None], np.sin(thetas)[:, None]
    px, py = points[:, 0], points[:, 1]
    base = field.flat_cells(c * px - s * py + prediction[0], s * px + c * py + prediction[1], keep_off=n_lin + 2**top)  # (rotations, points)
    cols = field.shape[1]

    def prior(rot_idx, ox, oy):
        if prior_weight == 0.0:
            return 0.0
        dt2 = ((ox * r) ** 2 + (oy * r) ** 2) / max(linear_window, r) ** 2
        dr2 = ((rot_idx - n_rot) * rot_step / max(angular_window, rot_step)) ** 2
        return prior_weight * (dt2 + dr2)

    # Top level: every rotation, translation blocks of 2^top cells.
    step = 2**top
    offs = np.arange(-n_lin, n_lin + 1, step)
    ox, oy = np.repeat(offs, len(offs)), np.tile(offs, len(offs))  # every (x, y) offset pair
    scores = field.flat[top][base[:, None, :] + (oy * cols + ox)[None, :, None]].mean(axis=-1)
    rot_idx, t_idx = np.divmod(np.arange(scores.size), len(ox))
    cand_rot, cand_x, cand_y = rot_idx, ox[t_idx], oy[t_idx]
    cand_score = scores.ravel() - prior(cand_rot, cand_x, cand_y)

    for level in range(top - 1, -1, -1):
        keep = np.argsort(cand_score)[::-1][:beam_width]
        d = 2**level
        kids = np.array([[0, 0], [d, 0], [0, d], [d, d]])
        cand_rot = np.repeat(cand_rot[keep], 4)
        cand_x = (cand_x[keep][:, None] + kids[:, 0]).ravel()
        cand_y = (cand_y[keep][:, None] + kids[:, 1]).ravel()
        inside = (cand_x <= n_lin) & (cand_y <= n_lin)
        cand_rot, cand_x, cand_y = cand_rot[inside], cand_x[inside], cand_y[inside]
        idx = base[cand_rot] + (cand_y * cols + cand_x)[:, None]
        cand_score = field.flat[level][idx].mean(axis=-1) - prior(cand_rot, cand_x, cand_y)

    best = int(np.argmax(cand_score))
    exact = float(field.flat[0][base[cand_rot[best]] + cand_y[best] * cols + cand_x[best]].mean())
    # Leave the prediction only for a clearly better pose: a scan that sees farther than the
    # map (down a corridor) would otherwise be pulled back to where more of it lands on the map.
    at_prediction = float(field.flat[0][base[n_rot]].mean())
    if exact - at_prediction < min_gain:
        return np.asarray(prediction, dtype=np.float64).copy(), at_prediction, False
    pose = np.array([prediction[0] + cand_x[best] * r, prediction[1] + cand_y[best] * r, wrap_angle(thetas[cand_rot[best]])])
    on_edge = max(abs(cand_x[best]), abs(cand_y[best])) >= n_lin or cand_rot[best] in (0, 2 * n_rot)
    return pose, exact, bool(on_edge)


def refine(
    points: np.ndarray,
    targets: np.ndarray,
    target_normals: np.ndarray,
    tree: cKDTree,
    initial: np.ndarray,
    iterations: int,
    max_correspondence: float,
    point_sigma: float,
    independent_points: float,
    response: float,
) -> MatchResult:
    """Gauss-Newton point-to-line alignment with Huber weights from `initial`, the correlative
    search's pose of score `response`. targets/target_normals: the tree's points and their
    normals, and one more row (a zero normal) for a point with no correspondence, so that it
    drops out of every sum without being indexed out (each numpy call counts here)."""
    pose = np.array(initial, dtype=np.float64)
    for _ in range(iterations):
        n, err, jac, matched = _point_to_line(pose, points, targets, target_normals, tree, max_correspondence)
        if matched < 3:
            break
        wj = jac * (point_sigma / np.maximum(np.abs(err), point_sigma))[:, None]  # Huber
        h = wj.T @ jac
        # Marquardt damping, with a floor that keeps a direction the scene does not constrain
        # (along a featureless corridor) where it is instead of letting it wander.
        delta = _solve_spd3(h * REFINE_DAMPING_SCALE + REFINE_DAMPING_FLOOR, -(wj.T @ err))
        pose = np.array([pose[0] + delta[0], pose[1] + delta[1], wrap_angle(pose[2] + delta[2])])
        if max(abs(delta[0]), abs(delta[1])) < 1e-4 and abs(delta[2]) < 1e-5:
            break
    n, _, jac, matched = _point_to_line(pose, points, targets, target_normals, tree, max_correspondence)
    # Neighbouring points of a scan are far from independent: the information of the mean
    # point, counted `independent_points` times, keeps the covariance realistic. A scan with
    # fewer matched points sees less of the scene, so what the points cannot show (an error in
    # the map, a wall seen from one side only) weighs more: its m points count as m * m / I.
    share = max(matched, 1) / independent_points
    counted = min(share, 1.0 / share)  # per point: I / m for a dense scan, m / I for a sparse one
    information = jac.T @ jac * (counted / point_sigma**2) + INFORMATION_PRIOR
    strength, directions = np.linalg.eigh(n.T @ n)
    return MatchResult(pose=pose, response=response, inlier_fraction=matched / len(points) if len(points) else 0.0,
                       covariance=np.linalg.inv(information), weakest_constraint=float(strength[0] / max(matched, 1)),
                       weakest_direction=directions[:, 0])


def _solve_spd3(a: np.ndarray, b: np.ndarray) -> list[float]:
    """x with a x = b for a symmetric positive definite 3x3 a, by Cholesky in plain floats:
    np.linalg.solve costs ten times as much at this size, and the refinement solves one per step."""
    (a00, _, _), (a10, a11, _), (a20, a21, a22) = a.tolist()
    b0, b1, b2 = b.tolist()
    l00 = math.sqrt(a00)
    l10, l20 = a10 / l00, a20 / l00
    l11 = math.sqrt(a11 - l10 * l10)
    l21 = (a21 - l20 * l10) / l11
    l22 = math.sqrt(a22 - l20 * l20 - l21 * l21)
    y0 = b0 / l00
    y1 = (b1 - l10 * y0) / l11
    y2 = (b2 - l20 * y0 - l21 * y1) / l22
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    return [(y0 - l10 * x1 - l20 * x2) / l00, x1, x2]


def _point_to_line(pose, points, targets, target_normals, tree, max_correspondence):
    """Each point's nearest target within max_correspondence at `pose`: the target's normal,
    the point-to-line residual and its Jacobian in (x, y, theta) (all zero where there is no
    target), and the number of points with one."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rotated = points @ np.array([[c, s], [-s, c]])
    q = rotated + pose[:2]
    _, idx = tree.query(q, distance_upper_bound=max_correspondence)
    n = target_normals[idx]
    err = np.einsum("ij,ij->i", q - targets[idx], n)
    jac = np.concatenate([n, (n[:, 1] * rotated[:, 0] - n[:, 0] * rotated[:, 1])[:, None]], axis=1)
    return n, err, jac, int(np.count_nonzero(idx < tree.n))


class ScanMatcher:
    """Matches scans against one fixed set of map points (a local map or a loop-closure submap)."""

    def __init__(self, map_points: np.ndarray, map_normals: np.ndarray, config: SlamConfig, linear_window: float,
                 field_points: np.ndarray | None = None):
        """map_points/map_normals: the refinement's target; field_points: what the likelihood
        field is drawn from (default: map_points)."""
        self.config = config
        self.tree = cKDTree(map_points, balanced_tree=False)  # a quarter quicker to build, same answers
        self._targets = np.vstack([map_points, np.zeros((1, 2))])
        self._target_normals = np.vstack([map_normals, np.zeros((1, 2))])
        r = config.search_resolution
        n_lin = int(math.ceil(linear_window / r))
        n_levels = min(config.search_levels, top_level(n_lin) + 1)
        # Scan points off the map are clamped `keep_off` cells inside the border and then
        # shifted by up to as much again: all of that must stay in the empty margin.
        keep_off = n_lin + 2 ** (n_levels - 1)
        margin = (2 * keep_off + 1) * r + GAUSSIAN_TRUNCATE * config.correlation_search_space_smear_deviation
        self.field = LikelihoodField(
            map_points if field_points is None else field_points, r, config.correlation_search_space_smear_deviation, margin, n_levels
        )

    def match(
        self, points: np.ndarray, prediction, linear_window: float, angular_window: float, prior_weight: float = 0.0,
        min_gain: float = 0.0, minimum_response: float = 0.0, search_points: np.ndarray | None = None,
    ) -> MatchResult:
        """Correlative search around `prediction`, then refinement unless the search scored
        below `minimum_response` (then the lattice pose comes back with a prior covariance).
        search_points: the points the search scores (default: all)."""
        cfg = self.config
        search_points = points if search_points is None or len(search_points) < 3 else search_points
        stride = max(1, int(math.ceil(len(search_points) / cfg.search_max_points)))
        coarse, response, on_edge = correlative_search(
            self.field, search_points[::stride], np.asarray(prediction, dtype=np.float64),
            linear_window, angular_window, cfg.search_beam_width, prior_weight, min_gain,
        )
        if response < minimum_response:
            return MatchResult(pose=coarse, response=response, inlier_fraction=0.0, covariance=np.linalg.inv(INFORMATION_PRIOR),
                               weakest_constraint=0.0, on_window_edge=on_edge)
        refined = refine(
            points, self._targets, self._target_normals, self.tree, coarse,
            cfg.refine_iterations, cfg.refine_max_correspondence, cfg.match_point_sigma, cfg.match_independent_points,
            response,
        )
        return replace(refined, on_window_edge=on_edge)
