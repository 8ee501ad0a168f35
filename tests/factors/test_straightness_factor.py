"""Point-on-line and arc-length factors: closed forms, analytic Jacobians against
numerical ones (through gtsam's Pose3 retraction), and robust rejection."""

import gtsam
import numpy as np
import pytest

from graphmap.factors._so3 import exp_so3
from graphmap.factors.straightness import (
    arc_length_error_and_jacobians,
    arc_length_factor,
    perpendicular_basis,
    point_on_line_error,
    point_on_line_error_and_jacobians,
    point_on_line_factor,
    axis_on_line_error_and_jacobians,
    axis_on_line_factor,
    odometer_axis_b,
)
from graphmap.geodesy import R_bo_from_mount


def _numerical_pose_jacobian(factor, values, key, eps=1e-6):
    """d whitened-free error / d pose tangent, by central differences with Pose3.retract."""
    base = values.atPose3(key)
    cols = []
    for i in range(6):
        d = np.zeros(6)
        d[i] = eps
        vp, vm = gtsam.Values(values), gtsam.Values(values)
        vp.update(key, base.retract(d))
        vm.update(key, base.retract(-d))
        cols.append((factor.unwhitenedError(vp) - factor.unwhitenedError(vm)) / (2 * eps))
    return np.column_stack(cols)


def _random_poses(rng, positions):
    values = gtsam.Values()
    for k, p in enumerate(positions):
        values.insert(k, gtsam.Pose3(gtsam.Rot3(exp_so3(rng.standard_normal(3))), np.asarray(p, float)))
    return values


def test_basis_is_orthonormal_and_perpendicular():
    for u in (np.array([1.0, 2.0, 0.3]), np.array([0.0, 0.0, 1.0]), np.array([0.0, -1.0, 0.0])):
        E = perpendicular_basis(u)
        np.testing.assert_allclose(E.T @ E, np.eye(2), atol=1e-12)
        np.testing.assert_allclose(E.T @ u, 0.0, atol=1e-12)


def test_point_on_line_closed_form():
    a, c = np.array([0.0, 0.0, 0.0]), np.array([6.0, 0.0, 0.0])
    E = perpendicular_basis(c - a)
    # on the line, also beyond its ends: zero
    for s in (-1.0, 0.5, 3.0, 7.0):
        np.testing.assert_allclose(point_on_line_error(a, c, np.array([s, 0, 0]), E), 0.0, atol=1e-15)
    # 2 cm up and 1 cm sideways: both rows, whatever the along-line position
    off = np.array([0.0, 0.01, 0.02])
    e = point_on_line_error(a, c, np.array([2.0, 0.0, 0.0]) + off, E)
    np.testing.assert_allclose(E @ e, off, atol=1e-15)
    assert np.linalg.norm(e) == pytest.approx(np.linalg.norm(off))


@pytest.mark.parametrize("seed", range(5))
def test_point_on_line_jacobians_match_numerical(seed):
    rng = np.random.default_rng(seed)
    a, c = rng.standard_normal(3), rng.standard_normal(3) * 4
    b = a + 0.4 * (c - a) + 0.3 * rng.standard_normal(3)
    E = perpendicular_basis(c - a + 0.1 * rng.standard_normal(3))
    e, H_a, H_c, H_b = point_on_line_error_and_jacobians(a, c, b, E)
    np.testing.assert_allclose(e, point_on_line_error(a, c, b, E), atol=1e-14)
    eps = 1e-6
    for x, H in ((0, H_a), (1, H_c), (2, H_b)):
        cols = []
        for i in range(3):
            pts_p, pts_m = [a.copy(), c.copy(), b.copy()], [a.copy(), c.copy(), b.copy()]
            pts_p[x][i] += eps
            pts_m[x][i] -= eps
            cols.append((point_on_line_error(*pts_p, E) - point_on_line_error(*pts_m, E)) / (2 * eps))
        np.testing.assert_allclose(H, np.column_stack(cols), atol=1e-8)


@pytest.mark.parametrize("seed", range(3))
def test_point_on_line_factor_pose_jacobians(seed):
    rng = np.random.default_rng(10 + seed)
    a, c = rng.standard_normal(3), 5 * rng.standard_normal(3)
    b = a + 0.6 * (c - a) + 0.05 * rng.standard_normal(3)
    values = _random_poses(rng, [a, c, b])
    E = perpendicular_basis(c - a)
    sigma = 0.005
    f = point_on_line_factor(0, 1, 2, E, gtsam.noiseModel.Isotropic.Sigma(2, sigma))
    e = point_on_line_error(a, c, b, E)
    np.testing.assert_allclose(f.unwhitenedError(values), e, atol=1e-14)
    assert f.error(values) == pytest.approx(0.5 * np.sum((e / sigma) ** 2))
    lin = f.linearize(values)
    A, _ = lin.jacobian()
    for j, key in enumerate((0, 1, 2)):
        np.testing.assert_allclose(A[:, 6 * j:6 * j + 6] * sigma, _numerical_pose_jacobian(f, values, key),
                                   atol=1e-7)


def test_odometer_axis_matches_geodesy_and_its_jacobian():
    cal = np.array([0.013, 0.004, -0.009])
    a, H = odometer_axis_b(cal)
    np.testing.assert_allclose(a, R_bo_from_mount(cal[1], cal[2]) @ np.array([1.0, 0.0, 0.0]), atol=1e-15)
    eps = 1e-7
    num = np.column_stack([(odometer_axis_b(cal + eps * np.eye(3)[i])[0] - odometer_axis_b(cal - eps * np.eye(3)[i])[0])
                           / (2 * eps) for i in range(3)])
    np.testing.assert_allclose(H, num, atol=1e-9)


def test_axis_on_line_closed_form():
    cal = np.array([0.0, 0.0, 0.0])
    p_a, p_c = np.zeros(3), np.array([3.0, 4.0, 0.0])
    u = (p_c - p_a) / 5.0
    E = perpendicular_basis(u)
    # body x along u, any roll about it: zero
    yaw = np.arctan2(u[1], u[0])
    for roll in (0.0, 0.4, -1.2):
        R = exp_so3(np.array([0.0, 0.0, yaw])) @ exp_so3(np.array([roll, 0.0, 0.0]))
        e, *_ = axis_on_line_error_and_jacobians(p_a, p_c, R, cal, E)
        np.testing.assert_allclose(e, 0.0, atol=1e-14)
    # a 0.01 rad mount heading: the axis leaves the line sideways by 0.01 (horizontal row)
    R = exp_so3(np.array([0.0, 0.0, yaw]))
    e, *_ = axis_on_line_error_and_jacobians(p_a, p_c, R, np.array([0.0, 0.0, 0.01]), E)
    assert np.hypot(*e) == pytest.approx(0.01, rel=1e-4)
    assert abs(e[1]) < 1e-12  # E's first column is horizontal, the second has no horizontal part here


@pytest.mark.parametrize("seed", range(3))
def test_axis_on_line_factor_jacobians(seed):
    rng = np.random.default_rng(20 + seed)
    p_a, p_c, p_k = rng.standard_normal(3), 5 * rng.standard_normal(3), rng.standard_normal(3)
    values = _random_poses(rng, [p_a, p_c, p_k])
    cal = np.array([0.01, 0.02, -0.03])
    values.insert(9, cal)
    E = perpendicular_basis(p_c - p_a)
    sigma = 1e-3
    for keys in ((0, 1, 2), (0, 1, 0), (0, 1, 1)):  # a separate point, and the line's own ends
        f = axis_on_line_factor(*keys, 9, E, gtsam.noiseModel.Isotropic.Sigma(2, sigma))
        Rk = values.atPose3(keys[2]).rotation().matrix()
        e, *_ = axis_on_line_error_and_jacobians(p_a, p_c, Rk, cal, E)
        np.testing.assert_allclose(f.unwhitenedError(values), e, atol=1e-14)
        A, _ = f.linearize(values).jacobian()
        fkeys = list(f.keys())
        for j, key in enumerate(fkeys[:-1]):
            np.testing.assert_allclose(A[:, 6 * j:6 * j + 6] * sigma, _numerical_pose_jacobian(f, values, key),
                                       atol=1e-7)
        eps = 1e-7
        num = []
        for i in range(3):
            vp, vm = gtsam.Values(values), gtsam.Values(values)
            vp.update(9, cal + eps * np.eye(3)[i])
            vm.update(9, cal - eps * np.eye(3)[i])
            num.append((f.unwhitenedError(vp) - f.unwhitenedError(vm)) / (2 * eps))
        np.testing.assert_allclose(A[:, -3:] * sigma, np.column_stack(num), atol=1e-7)


def test_arc_length_closed_form_and_jacobians():
    rng = np.random.default_rng(3)
    # a right angle of two 3 m legs: 6 m of polyline
    p = np.array([[0.0, 0, 0], [3.0, 0, 0], [3.0, 3.0, 0]])
    e, _ = arc_length_error_and_jacobians(p, 6.0)
    assert e[0] == pytest.approx(0.0, abs=1e-14)
    p = np.cumsum(0.3 + 0.1 * rng.standard_normal((8, 3)), axis=0)
    e, J = arc_length_error_and_jacobians(p, 2.0)
    eps = 1e-6
    for k in range(len(p)):
        for i in range(3):
            pp, pm = p.copy(), p.copy()
            pp[k, i] += eps
            pm[k, i] -= eps
            num = (arc_length_error_and_jacobians(pp, 2.0)[0] - arc_length_error_and_jacobians(pm, 2.0)[0]) / (2 * eps)
            assert J[k, 0, i] == pytest.approx(num[0], abs=1e-8)
    values = _random_poses(rng, p)
    f = arc_length_factor(list(range(len(p))), 2.0, gtsam.noiseModel.Isotropic.Sigma(1, 0.01))
    np.testing.assert_allclose(f.unwhitenedError(values), e, atol=1e-12)
    A, _ = f.linearize(values).jacobian()
    for k in range(len(p)):
        np.testing.assert_allclose(A[:, 6 * k:6 * k + 6] * 0.01, _numerical_pose_jacobian(f, values, k), atol=1e-7)


def _line_graph(bogus: bool, kernel: bool):
    """Poses along a bent line (a 20 deg bend at x = 3), tied weakly (1 cm priors) to
    their true positions; straightness factors over 0..6 m when ``bogus`` (a
    misdetected section spanning the bend)."""
    x = np.linspace(0.0, 6.0, 13)
    bend = np.radians(20.0)
    y = np.where(x > 3.0, (x - 3.0) * np.tan(bend), 0.0)
    truth = np.column_stack([x, y, np.zeros_like(x)])
    g = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    prior = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3] * 3 + [0.01] * 3))
    for k, p in enumerate(truth):
        pose = gtsam.Pose3(gtsam.Rot3(), p)
        g.add(gtsam.PriorFactorPose3(k, pose, prior))
        values.insert(k, pose)
    if bogus:
        base = gtsam.noiseModel.Isotropic.Sigma(2, 0.003)
        noise = base
        if kernel:
            noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Tukey.Create(4.685), base)
        E = perpendicular_basis(truth[-1] - truth[0])
        for k in range(1, len(x) - 1):
            g.add(point_on_line_factor(0, len(x) - 1, k, E, noise))
    res = gtsam.LevenbergMarquardtOptimizer(g, values).optimize()
    est = np.array([res.atPose3(k).translation() for k in range(len(x))])
    return float(np.max(np.linalg.norm(est - truth, axis=1)))


def test_robust_kernel_bounds_a_misdetected_section():
    """A straight-section constraint laid over a bend: Gaussian, it drags the poses
    centimetres off; with Tukey the far-off rows are rejected and the error stays at
    the scale of the priors."""
    assert _line_graph(bogus=False, kernel=False) < 1e-9
    gaussian = _line_graph(bogus=True, kernel=False)
    robust = _line_graph(bogus=True, kernel=True)
    assert gaussian > 0.1
    assert robust < 0.02
    assert robust < 0.2 * gaussian
