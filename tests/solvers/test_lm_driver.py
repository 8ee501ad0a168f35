"""The Python-driven Levenberg-Marquardt against gtsam's own optimizer on small
nonlinear graphs, and the position marginals' body -> n rotation."""

import gtsam
import numpy as np
import pytest

from graphmap.solvers.lm import LMSettings, optimize
from graphmap.solvers.marginals import position_marginals


def _pose2_loop(seed):
    rng = np.random.default_rng(seed)
    graph = gtsam.NonlinearFactorGraph()
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.2, 0.2, 0.1]))
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(0, 0, 0), gtsam.noiseModel.Diagonal.Sigmas(np.full(3, 0.01))))
    steps = [gtsam.Pose2(2, 0, np.pi / 2)] * 4
    for i, s in enumerate(steps):
        graph.add(gtsam.BetweenFactorPose2(i, (i + 1) % 4 if i < 3 else 0, s, noise))
    initial = gtsam.Values()
    truth = [gtsam.Pose2(0, 0, 0), gtsam.Pose2(2, 0, np.pi / 2), gtsam.Pose2(2, 2, np.pi), gtsam.Pose2(0, 2, -np.pi / 2)]
    for i, t in enumerate(truth):
        initial.insert(i, gtsam.Pose2(t.x() + rng.normal(0, 0.5), t.y() + rng.normal(0, 0.5),
                                      t.theta() + rng.normal(0, 0.3)))
    return graph, initial


@pytest.mark.parametrize("seed", range(3))
def test_matches_gtsam_levenberg_marquardt(seed):
    graph, initial = _pose2_loop(seed)
    ref = gtsam.LevenbergMarquardtOptimizer(graph, initial, gtsam.LevenbergMarquardtParams()).optimize()
    res = optimize(graph, initial, LMSettings(relative_error_tol=1e-10, absolute_error_tol=1e-12))
    assert res.converged
    assert res.final_error < res.initial_error
    assert res.final_error == pytest.approx(graph.error(ref), abs=1e-9)
    for i in range(4):
        assert res.values.atPose2(i).equals(ref.atPose2(i), 1e-6)


def test_custom_factor_rosenbrock_like_problem():
    """A badly scaled nonlinear least-squares problem in a CustomFactor: r = [10 (y - x^2), 1 - x]."""
    def err(this, values, H):
        x, y = values.atVector(0)
        if H is not None:
            H[0] = np.array([[-20 * x, 10.0], [-1.0, 0.0]])
        return np.array([10 * (y - x * x), 1 - x])

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2), [0], err))
    initial = gtsam.Values()
    initial.insert(0, np.array([-1.2, 1.0]))
    res = optimize(graph, initial, LMSettings(max_iterations=200, relative_error_tol=0.0, absolute_error_tol=1e-20,
                                             error_tol=1e-16))
    np.testing.assert_allclose(res.values.atVector(0), [1.0, 1.0], atol=1e-6)
    assert all(b <= a for a, b in zip(res.error_history, res.error_history[1:]))  # monotone


def test_position_marginals_are_rotated_to_n():
    R = gtsam.Rot3.Ypr(0.9, 0.1, -0.2)
    pose = gtsam.Pose3(R, np.array([1.0, 2.0, 3.0]))
    sig_body = np.array([0.01, 0.02, 0.03, 0.1, 0.2, 0.3])  # prior in the body-frame tangent
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(7, pose, gtsam.noiseModel.Diagonal.Sigmas(sig_body)))
    values = gtsam.Values()
    values.insert(7, pose)
    m = position_marginals(graph, values, [7])
    expected = R.matrix() @ np.diag(sig_body[3:] ** 2) @ R.matrix().T
    np.testing.assert_allclose(m.cov_p_n_m2[0], expected, atol=1e-10)
