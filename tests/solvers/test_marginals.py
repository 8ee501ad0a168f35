"""position_marginals: positions rotated to n; the QR fallback (taken when gtsam's
Cholesky-based Marginals reports an indeterminate system) gives the same covariances."""

import gtsam
import numpy as np
import pytest

from graphmap.solvers import marginals as mg


def _chain():
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    rng = np.random.default_rng(3)
    g.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 0.1))))
    pose = gtsam.Pose3()
    for k in range(5):
        step = gtsam.Pose3(gtsam.Rot3.Ypr(*(0.2 * rng.standard_normal(3))), rng.standard_normal(3))
        g.add(gtsam.BetweenFactorPose3(k, k + 1, step, gtsam.noiseModel.Diagonal.Sigmas(
            np.array([0.01, 0.02, 0.03, 0.1, 0.2, 0.3]))))
        v.insert(k, pose)
        pose = pose.compose(step)
    v.insert(5, pose)
    g.add(gtsam.PriorFactorVector(9, np.zeros(2), gtsam.noiseModel.Diagonal.Sigmas(np.array([0.5, 2.0]))))
    v.insert(9, np.zeros(2))
    return g, v


def test_qr_fallback_matches_cholesky(monkeypatch):
    g, v = _chain()
    ref = mg.position_marginals(g, v, list(range(6)), [9])

    def failing(*args):
        raise RuntimeError("Indeterminate linear system detected while working near variable 3")

    monkeypatch.setattr(mg.gtsam, "Marginals", failing)
    qr = mg.position_marginals(g, v, list(range(6)), [9])
    np.testing.assert_allclose(qr.cov_p_n_m2, ref.cov_p_n_m2, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(qr.cov_other[9], np.diag([0.25, 4.0]), rtol=1e-9)
    # the prior's position covariance is body-frame 0.01 I at the identity pose
    assert ref.cov_p_n_m2[0] == pytest.approx(0.01 * np.eye(3))
