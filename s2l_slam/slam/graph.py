"""The pose graph: gtsam Pose2 factors optimised incrementally with ISAM2.

Every update is recorded (new nodes, new factors, extra iterations), so a saved graph is
restored by replaying the same updates: ISAM2 is deterministic, and a resumed run continues
exactly as an uninterrupted one would.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import gtsam
import numpy as np

from s2l_slam.slam.pose import rotated_covariance

PRIOR_SIGMAS = np.array([1e-3, 1e-3, 1e-4])  # pins the first keyframe (the map frame's anchor)

# Factor kinds in the record.
PRIOR, ODOMETRY, MATCH, LOOP = 0, 1, 2, 3

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OptimizationInfo:
    iterations: int
    """ISAM2 updates run for this keyframe."""
    time_ms: float
    """Wall-clock time of those updates."""
    max_correction_m: float
    """Largest change of any keyframe position in this update."""


class PoseGraph:
    def __init__(self):
        self._isam = _isam2("CHOLESKY")
        self._qr_from: int | None = None  # the update from which QR factorises (_refactor_by_qr)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._batch = 0
        self.poses = np.zeros((0, 3))
        # The record: nodes (batch, initial pose), factors (batch, kind, i, j, measurement,
        # covariance, robust scale or 0) and extra iterations per batch.
        self.node_batch: list[int] = []
        self.node_initial: list[np.ndarray] = []
        self.factor_rows: list[tuple] = []
        self.extra_iterations: dict[int, int] = {}
        self._covariances: dict[int, np.ndarray] = {}  # marginals asked for since the last update

    def __len__(self) -> int:
        return len(self.node_initial)

    def add_node(self, initial) -> int:
        index = len(self.node_initial)
        self.node_batch.append(self._batch)
        self.node_initial.append(np.asarray(initial, dtype=np.float64))
        self._new_values.insert(index, gtsam.Pose2(*initial))
        if index == 0:
            self._add_factor(PRIOR, 0, 0, initial, np.diag(PRIOR_SIGMAS**2), 0.0)
        return index

    def add_between(self, kind: int, i: int, j: int, measurement, covariance, robust_scale: float = 0.0) -> None:
        """Pose j seen from pose i; covariance in the frame of j (gtsam's BetweenFactor error)."""
        self._add_factor(kind, i, j, np.asarray(measurement, dtype=np.float64), np.asarray(covariance), robust_scale)

    def _add_factor(self, kind, i, j, measurement, covariance, robust_scale) -> None:
        self.factor_rows.append((self._batch, kind, i, j, measurement, covariance, robust_scale))
        self._new_factors.add(_factor(kind, i, j, measurement, covariance, robust_scale))

    def update(self, extra_iterations: int = 0) -> OptimizationInfo:
        """Optimise with the factors and nodes added since the last update."""
        t0 = time.perf_counter()
        try:
            if self._batch == self._qr_from:  # a restored graph switches where the original did
                self._refactor_by_qr()
            else:
                self._isam.update(self._new_factors, self._new_values)
            for _ in range(extra_iterations):
                self._isam.update()
        except RuntimeError as err:  # gtsam's IndeterminateLinearSystemException
            if "Indeterminate linear system" not in str(err) or self._isam.params().getFactorization() == "QR":
                raise
            why = " ".join(str(err).strip().split("\n\n")[0].split()).rstrip(".")
            log.warning("pose graph: %s; solving by QR from now on", why)
            self._qr_from = self._batch
            self._refactor_by_qr()
            for _ in range(extra_iterations):
                self._isam.update()
        if extra_iterations:
            self.extra_iterations[self._batch] = extra_iterations
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._batch += 1
        self._covariances = {}
        previous = self.poses
        self.poses = gtsam.utilities.extractPose2(self._isam.calculateEstimate())
        moved = np.linalg.norm(self.poses[: len(previous), :2] - previous[:, :2], axis=1)
        return OptimizationInfo(
            iterations=1 + extra_iterations,
            time_ms=(time.perf_counter() - t0) * 1e3,
            max_correction_m=float(moved.max()) if len(moved) else 0.0,
        )

    def covariance(self, index: int) -> np.ndarray:
        """Marginal covariance (x, y, theta) of node `index` in the map frame, as of the last
        update: how far the graph's evidence leaves it free relative to the first keyframe."""
        if index not in self._covariances:
            # gtsam's Pose2 tangent space is the node's own frame
            self._covariances[index] = rotated_covariance(self._isam.marginalCovariance(index), self.poses[index, 2])
        return self._covariances[index]

    def _refactor_by_qr(self) -> None:
        """Cholesky found the graph too poorly conditioned to solve: a long chain of loose links
        (no odometry, few matches) pins its far end some 10^12 times less than the prior pins the
        first node. QR, on the Jacobian instead of its square, holds; it costs a little more per
        update, so it takes over only here: the recorded batches so far, this one's included,
        are fed to a new ISAM2 that factorises by QR. The saved graph records where, so a
        restored one switches there whatever its machine's Cholesky makes of it."""
        factors = [gtsam.NonlinearFactorGraph() for _ in range(self._batch + 1)]
        values = [gtsam.Values() for _ in range(self._batch + 1)]
        for batch, kind, i, j, measurement, covariance, robust_scale in self.factor_rows:
            factors[batch].add(_factor(kind, i, j, measurement, covariance, robust_scale))
        for index, (batch, initial) in enumerate(zip(self.node_batch, self.node_initial)):
            values[batch].insert(index, gtsam.Pose2(*initial))
        self._isam = _isam2("QR")
        for b in range(self._batch + 1):
            self._isam.update(factors[b], values[b])
            for _ in range(self.extra_iterations.get(b, 0)):
                self._isam.update()

    # --- persistence -------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        rows = self.factor_rows
        return {
            "graph_node_batch": np.array(self.node_batch, dtype=np.int64),
            "graph_node_initial": np.array(self.node_initial, dtype=np.float64).reshape(-1, 3),
            "graph_factor_ints": np.array([(r[0], r[1], r[2], r[3]) for r in rows], dtype=np.int64).reshape(-1, 4),
            "graph_factor_measurement": np.array([r[4] for r in rows], dtype=np.float64).reshape(-1, 3),
            "graph_factor_covariance": np.array([r[5] for r in rows], dtype=np.float64).reshape(-1, 3, 3),
            "graph_factor_robust": np.array([r[6] for r in rows], dtype=np.float64),
            "graph_extra_iterations": np.array(sorted(self.extra_iterations.items()), dtype=np.int64).reshape(-1, 2),
            "graph_qr_from": np.array(-1 if self._qr_from is None else self._qr_from, dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> "PoseGraph":
        graph = cls()
        qr_from = int(a.get("graph_qr_from", -1))  # none before session 25
        graph._qr_from = None if qr_from < 0 else qr_from
        extra = dict(a["graph_extra_iterations"].tolist())
        n_batches = int(max(a["graph_node_batch"].max(initial=-1), a["graph_factor_ints"][:, 0].max(initial=-1)) + 1)
        nodes = np.searchsorted(a["graph_node_batch"], np.arange(n_batches + 1))
        factors = np.searchsorted(a["graph_factor_ints"][:, 0], np.arange(n_batches + 1))
        for b in range(n_batches):
            for initial in a["graph_node_initial"][nodes[b] : nodes[b + 1]]:
                graph.add_node(initial)
            for f in range(factors[b], factors[b + 1]):
                _, kind, i, j = a["graph_factor_ints"][f]
                if kind != PRIOR:  # the prior is re-created by add_node(0)
                    graph.add_between(int(kind), int(i), int(j), a["graph_factor_measurement"][f],
                                      a["graph_factor_covariance"][f], float(a["graph_factor_robust"][f]))
            graph.update(extra.get(b, 0))
        return graph


def _isam2(factorization: str) -> gtsam.ISAM2:
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(0.01)
    params.relinearizeSkip = 1
    params.setFactorization(factorization)
    return gtsam.ISAM2(params)


def _factor(kind: int, i: int, j: int, measurement, covariance, robust_scale: float):
    noise = gtsam.noiseModel.Gaussian.Covariance(covariance)
    if robust_scale > 0.0:
        noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(robust_scale), noise)
    if kind == PRIOR:
        return gtsam.PriorFactorPose2(i, gtsam.Pose2(*measurement), noise)
    return gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(*measurement), noise)
