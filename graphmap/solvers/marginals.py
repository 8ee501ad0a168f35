"""Marginal covariances at a solution.

Pose3 marginals are in the body frame (right perturbation, tangent [rot, trans]):
the translation block is rotated to ``n`` with ``R_nb Sigma_tt R_nb^T``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PositionMarginals:
    cov_p_n_m2: np.ndarray  # (K, 3, 3) covariance of each pose's position in n
    cov_other: dict[int, np.ndarray]  # key -> marginal covariance of the extra keys asked for


def position_marginals(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, pose_keys,
                       other_keys=(), prepare: Callable[[gtsam.Values], None] | None = None,
                       ordering: gtsam.Ordering | None = None) -> PositionMarginals:
    """Marginal position covariances (in n) of ``pose_keys`` and full marginals of ``other_keys``,
    from the graph linearised at ``values`` (robust factors with their final weights).
    ``prepare``: as for ``graphmap.solvers.lm.optimize``. ``ordering``: of the Bayes tree
    (default COLAMD; a pass's chronological ordering, ``graphmap.graph.ordering``, costs
    nothing to compute where COLAMD grows quadratically with a global calibration key).

    The marginals are asked for from the last key to the first: gtsam caches each
    clique's separator marginal, computed recursively from the root, so on a chain the
    first request near the leaves would recurse through the whole tree."""
    if prepare is not None:
        prepare(values)
    lin = graph.linearize(values)
    if ordering is None:
        ordering = gtsam.Ordering.Colamd(gtsam.VariableIndex(lin))
    try:
        tree = lin.eliminateMultifrontal(ordering)
        function = None
        tree.marginalFactor(int(ordering.at(ordering.size() - 1)))  # fails here if indeterminate
    except RuntimeError as exc:  # Cholesky: "indeterminate" on a poorly conditioned clique
        # (measured on a 1 km run: near a quantisation state); QR elimination is robust to it
        log.warning("marginals: Cholesky failed (%s); using QR elimination", str(exc).strip().splitlines()[0])
        tree = lin.eliminateMultifrontal(ordering, gtsam.EliminateQR)
        function = gtsam.EliminateQR

    def marginal_cov(key):
        f = tree.marginalFactor(key) if function is None else tree.marginalFactor(key, function)
        return np.linalg.inv(f.information())

    other = {k: marginal_cov(k) for k in other_keys}
    cov = np.empty((len(pose_keys), 3, 3))
    for i in range(len(pose_keys) - 1, -1, -1):
        key = pose_keys[i]
        R = values.atPose3(key).rotation().matrix()
        cov[i] = R @ marginal_cov(key)[3:, 3:] @ R.T
    return PositionMarginals(cov, other)
