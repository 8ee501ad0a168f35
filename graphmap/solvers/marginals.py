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
                       other_keys=(), prepare: Callable[[gtsam.Values], None] | None = None) -> PositionMarginals:
    """Marginal position covariances (in n) of ``pose_keys`` and full marginals of ``other_keys``,
    from the graph linearised at ``values`` (robust factors with their final weights).
    ``prepare``: as for ``graphmap.solvers.lm.optimize``."""
    if prepare is not None:
        prepare(values)
    lin = graph.linearize(values)
    try:
        marginal_cov = gtsam.Marginals(lin, values).marginalCovariance
    except RuntimeError as exc:  # Cholesky: "indeterminate" on a poorly conditioned clique
        # (measured on a 1 km run: near a quantisation state); QR elimination is robust to it
        log.warning("marginals: Cholesky failed (%s); using QR elimination", str(exc).strip().splitlines()[0])
        tree = lin.eliminateMultifrontal(gtsam.Ordering.Colamd(gtsam.VariableIndex(lin)), gtsam.EliminateQR)

        def marginal_cov(key):
            return np.linalg.inv(tree.marginalFactor(key, gtsam.EliminateQR).information())
    cov = np.empty((len(pose_keys), 3, 3))
    for i, key in enumerate(pose_keys):
        R = values.atPose3(key).rotation().matrix()
        cov[i] = R @ marginal_cov(key)[3:, 3:] @ R.T
    return PositionMarginals(cov, {k: marginal_cov(k) for k in other_keys})
