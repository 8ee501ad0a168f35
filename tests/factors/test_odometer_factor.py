"""Odometer distance and non-holonomic factors: analytic Jacobians against central
differences, the wheel preintegration against closed-form motion, and the gtsam
wrappers against the pure functions."""

import gtsam
import numpy as np
import pytest

from graphmap.factors._so3 import exp_so3
from graphmap.factors.odometer import (
    WheelBatch,
    WheelPreintegration,
    distance_error_and_jacobians,
    distance_factor,
    nonholonomic_error_and_jacobians,
    nonholonomic_factor,
    preintegrate_wheel,
)

G_N = np.array([0.0, 0.0, -9.79])


def _random_pre(rng) -> WheelPreintegration:
    return WheelPreintegration(1.0, np.eye(3) + 0.05 * rng.standard_normal((3, 3)),
                               0.5 * np.eye(3) + 0.02 * rng.standard_normal((3, 3)),
                               0.1 * rng.standard_normal(3), -0.5 * np.eye(3) + 0.01 * rng.standard_normal((3, 3)),
                               1e-3 * rng.standard_normal(3), 0.01 * rng.standard_normal(3),
                               exp_so3(0.1 * rng.standard_normal(3)))


def _state(rng):
    R = exp_so3(rng.standard_normal(3))
    p = rng.standard_normal(3)
    v = 0.5 * rng.standard_normal(3)
    b_a = 1e-3 * rng.standard_normal(3)
    cal = np.array([0.013, 0.01, -0.02]) + 0.01 * rng.standard_normal(3)
    return R, p, v, b_a, cal


def _numerical(fun, R, v, b_a, cal, eps=1e-6):
    """Central differences: rotation R Exp(d), velocity, accelerometer bias, calibration."""
    cols_pose, cols_v, cols_b, cols_c = [], [], [], []
    for i in range(3):
        d = np.zeros(3)
        d[i] = eps
        cols_pose.append((fun(R @ exp_so3(d), v, b_a, cal) - fun(R @ exp_so3(-d), v, b_a, cal)) / (2 * eps))
        cols_v.append((fun(R, v + d, b_a, cal) - fun(R, v - d, b_a, cal)) / (2 * eps))
        cols_b.append((fun(R, v, b_a + d, cal) - fun(R, v, b_a - d, cal)) / (2 * eps))
        cols_c.append((fun(R, v, b_a, cal + d) - fun(R, v, b_a, cal - d)) / (2 * eps))
    m = len(cols_v[0])
    H_pose = np.hstack([np.column_stack(cols_pose), np.zeros((m, 3))])  # no dependence on position
    H_bias = np.hstack([np.column_stack(cols_b), np.zeros((m, 3))])
    return H_pose, np.column_stack(cols_v), H_bias, np.column_stack(cols_c)


@pytest.mark.parametrize("seed", range(5))
def test_distance_jacobians_match_numerical(seed):
    rng = np.random.default_rng(seed)
    pre = _random_pre(rng)
    R, _, v, b_a, cal = _state(rng)
    z = 0.3

    def fun(R_, v_, b_, c_):
        return distance_error_and_jacobians(R_, v_, b_, c_, pre, G_N, z)[0]

    _, *H = distance_error_and_jacobians(R, v, b_a, cal, pre, G_N, z)
    for analytic, numeric in zip(H, _numerical(fun, R, v, b_a, cal)):
        np.testing.assert_allclose(analytic, numeric, atol=1e-7, rtol=1e-6)


@pytest.mark.parametrize("at_wheel", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_nonholonomic_jacobians_match_numerical(seed, at_wheel):
    rng = np.random.default_rng(100 + seed)
    pre = _random_pre(rng)
    R, _, v, b_a, cal = _state(rng)

    def fun(R_, v_, b_, c_):
        return nonholonomic_error_and_jacobians(R_, v_, b_, c_, pre, G_N, at_wheel)[0]

    _, *H = nonholonomic_error_and_jacobians(R, v, b_a, cal, pre, G_N, at_wheel)
    for analytic, numeric in zip(H, _numerical(fun, R, v, b_a, cal)):
        np.testing.assert_allclose(analytic, numeric, atol=1e-7, rtol=1e-6)


def test_nonholonomic_points_differ_by_the_lever_term():
    """The IMU-point form removes the wheel's rotation-induced motion (omega x lever)."""
    rng = np.random.default_rng(5)
    pre = _random_pre(rng)
    R, _, v, b_a, cal = _state(rng)
    e_imu = nonholonomic_error_and_jacobians(R, v, b_a, cal, pre, G_N)[0]
    e_wheel = nonholonomic_error_and_jacobians(R, v, b_a, cal, pre, G_N, at_wheel=True)[0]
    from graphmap.factors.odometer import odometer_axes_b
    (_, y_o, z_o), _, _ = odometer_axes_b(cal[1], cal[2])
    np.testing.assert_allclose(e_wheel - e_imu, [y_o @ pre.lever_term, z_o @ pre.lever_term], atol=1e-14)
    assert np.linalg.norm(e_wheel - e_imu) > 1e-4


def _constant_turn(n=200, dt=0.005):
    """Closed-form motion in a level plane: constant yaw rate about body z, constant
    body-frame velocity u_b (so the body sees centripetal specific force), gravity g_n."""
    w_z = 0.3
    u_b = np.array([0.4, 0.0, 0.0])
    omega_b = np.array([0.0, 0.0, w_z])
    # R_nb(t) = R0 Rz(w t); v_n = R_nb u_b; a_n = R_nb (omega x u_b); f_b = R_bn(a_n - g_n)
    R0 = exp_so3(np.array([0.0, 0.0, 0.7])) @ np.diag([1.0, -1.0, -1.0])  # FRD body, level
    t = np.arange(n) * dt
    f_b = np.array([np.cross(omega_b, u_b) - (R0 @ exp_so3(omega_b * ti)).T @ G_N for ti in t])
    return R0, u_b, omega_b, f_b, t, dt


def test_preintegration_matches_closed_form_wheel_displacement():
    """The wheel moves at u_b + omega x lever, constant in the body: w = T (u_b + omega x lever).
    Sample-and-hold integration is first order in dt: the error halves with dt."""
    lever = np.array([0.25, 0.05, 0.03])
    errors = []
    for n, dt in [(200, 0.005), (400, 0.0025)]:
        R0, u_b, omega_b, f_b, t, dt = _constant_turn(n, dt)
        pre, _ = preintegrate_wheel(np.tile(omega_b, (1, n, 1)), f_b[None], np.full((1, n), dt), lever,
                                    np.zeros((1, 3)))
        pre = pre[0]
        v0_n = R0 @ u_b
        w = pre.A @ (R0.T @ v0_n) + pre.B @ (R0.T @ G_N) + pre.c
        errors.append(np.linalg.norm(w - n * dt * (u_b + np.cross(omega_b, lever))))
    assert errors[0] < 5e-5  # 0.385 m travelled: 1e-4 relative at 200 Hz in a 17 deg/s turn
    assert errors[1] == pytest.approx(errors[0] / 2, rel=0.05)


def test_delta_track_matches_gtsam_predict():
    R0, u_b, omega_b, f_b, t, dt = _constant_turn(n=100, dt=0.01)
    n = len(t)
    b_a = np.array([1e-3, -2e-3, 5e-4])
    _, track = preintegrate_wheel(np.tile(omega_b, (1, n, 1)), f_b[None], np.full((1, n), dt), np.zeros(3),
                                  b_a[None], keep_track=True)
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(-G_N[2])
    params.setAccelerometerCovariance(np.eye(3) * 1e-6)
    params.setGyroscopeCovariance(np.eye(3) * 1e-8)
    params.setIntegrationCovariance(np.eye(3) * 1e-10)
    bias = gtsam.imuBias.ConstantBias(b_a, np.zeros(3))
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    v0_n = R0 @ u_b
    p0 = np.array([1.0, 2.0, 3.0])
    x0 = gtsam.NavState(gtsam.Rot3(R0), p0, v0_n)
    for m in range(n):
        pim.integrateMeasurement(f_b[m], omega_b, dt)
        pred = pim.predict(x0, bias)
        tau = track.tau_s[0, m + 1]
        p = p0 + v0_n * tau + 0.5 * G_N * tau**2 + R0 @ track.dp[0, m + 1]
        v = v0_n + G_N * tau + R0 @ track.dv[0, m + 1]
        np.testing.assert_allclose(p, pred.position(), atol=1e-9)
        np.testing.assert_allclose(v, pred.velocity(), atol=1e-9)
        np.testing.assert_allclose(R0 @ track.dR[0, m + 1], pred.attitude().matrix(), atol=1e-9)


def test_accel_bias_jacobian_of_preintegration():
    R0, u_b, omega_b, f_b, t, dt = _constant_turn(n=100, dt=0.01)
    n = len(t)

    def c_of(b):
        pre, _ = preintegrate_wheel(np.tile(omega_b, (1, n, 1)), f_b[None], np.full((1, n), dt), np.zeros(3),
                                    b[None])
        return pre[0].c

    b0 = np.zeros(3)
    pre0, _ = preintegrate_wheel(np.tile(omega_b, (1, n, 1)), f_b[None], np.full((1, n), dt), np.zeros(3),
                                 b0[None])
    eps = 1e-4
    num = np.column_stack([(c_of(b0 + eps * np.eye(3)[i]) - c_of(b0 - eps * np.eye(3)[i])) / (2 * eps)
                           for i in range(3)])
    np.testing.assert_allclose(pre0[0].c_H_ba, num, atol=1e-9)


def test_custom_factors_linearize_to_the_pure_functions():
    rng = np.random.default_rng(7)
    pre = _random_pre(rng)
    R, p, v, b_a, cal = _state(rng)
    values = gtsam.Values()
    values.insert(1, gtsam.Pose3(gtsam.Rot3(R), p))
    values.insert(2, v)
    values.insert(3, gtsam.imuBias.ConstantBias(b_a, np.zeros(3)))
    values.insert(4, cal)
    unit1 = gtsam.noiseModel.Unit.Create(1)
    unit2 = gtsam.noiseModel.Unit.Create(2)
    for factor, fun in [
        (distance_factor(1, 2, 3, 4, pre, G_N, 0.3, unit1),
         lambda: distance_error_and_jacobians(R, v, b_a, cal, pre, G_N, 0.3)),
        (nonholonomic_factor(1, 2, 3, 4, pre, G_N, unit2),
         lambda: nonholonomic_error_and_jacobians(R, v, b_a, cal, pre, G_N)),
        (nonholonomic_factor(1, 2, 3, 4, pre, G_N, unit2, at_wheel=True),
         lambda: nonholonomic_error_and_jacobians(R, v, b_a, cal, pre, G_N, True)),
    ]:
        e, *H = fun()
        lin = factor.linearize(values)
        A, b = lin.jacobian()
        np.testing.assert_allclose(A, np.hstack(H), atol=1e-12)
        np.testing.assert_allclose(b, -e, atol=1e-12)
        assert factor.error(values) == pytest.approx(0.5 * float(e @ e))


def test_error_only_path_equals_full_evaluation():
    """graph.error takes a Jacobian-free shortcut; it must agree with the full path."""
    rng = np.random.default_rng(11)
    pre = _random_pre(rng)
    R, p, v, b_a, cal = _state(rng)
    values = gtsam.Values()
    values.insert(1, gtsam.Pose3(gtsam.Rot3(R), p))
    values.insert(2, v)
    values.insert(3, gtsam.imuBias.ConstantBias(b_a, np.zeros(3)))
    values.insert(4, cal)
    values.insert(5, np.array([0.01]))
    values.insert(6, np.array([0.03]))
    unit1, unit2 = gtsam.noiseModel.Unit.Create(1), gtsam.noiseModel.Unit.Create(2)
    e = distance_error_and_jacobians(R, v, b_a, cal, pre, G_N, 0.3)[0]
    assert distance_factor(1, 2, 3, 4, pre, G_N, 0.3, unit1).error(values) == pytest.approx(0.5 * e @ e)
    eq = distance_error_and_jacobians(R, v, b_a, cal, pre, G_N, 0.3 + 0.03 - 0.01)[0]
    assert distance_factor(1, 2, 3, 4, pre, G_N, 0.3, unit1, (5, 6)).error(values) == pytest.approx(0.5 * eq @ eq)
    for at_wheel in (False, True):
        en = nonholonomic_error_and_jacobians(R, v, b_a, cal, pre, G_N, at_wheel)[0]
        f = nonholonomic_factor(1, 2, 3, 4, pre, G_N, unit2, at_wheel)
        assert f.error(values) == pytest.approx(0.5 * en @ en)


@pytest.mark.parametrize("at_wheel", [False, True])
def test_wheel_batch_equals_the_single_interval_functions(at_wheel):
    """WheelBatch evaluates many intervals in one pass: the same errors and Jacobians as
    distance_/nonholonomic_error_and_jacobians, interval by interval."""
    rng = np.random.default_rng(7)
    K = 6
    pres = [_random_pre(rng) for _ in range(K)]
    states = [_state(rng) for _ in range(K)]
    cal = states[0][4]
    batch = WheelBatch(pres, G_N, range(K), range(K, 2 * K), range(2 * K, 3 * K), 99, at_wheel=at_wheel)
    dist, nhc = batch.evaluate(np.array([s[0] for s in states]), np.array([s[2] for s in states]),
                               np.array([s[3] for s in states]), cal)
    for i, (R, _, v, b_a, _) in enumerate(states):
        z = 0.3
        e_d, *H_d = distance_error_and_jacobians(R, v, b_a, cal, pres[i], G_N, z)
        np.testing.assert_allclose(dist[0][i] - z, e_d, atol=1e-14)
        for j in range(4):
            np.testing.assert_allclose(dist[j + 1][i], H_d[j], atol=1e-13)
        e_n, *H_n = nonholonomic_error_and_jacobians(R, v, b_a, cal, pres[i], G_N, at_wheel)
        np.testing.assert_allclose(nhc[0][i], e_n, atol=1e-14)
        for j in range(4):
            np.testing.assert_allclose(nhc[j + 1][i], H_n[j], atol=1e-13)


def test_factors_answer_from_a_prepared_batch_and_alone_elsewhere():
    """Factors built with a batch linearise identically whether the batch was prepared at
    the Values (rows from the batch) or not (computed alone); a batch prepared at another
    Values is not used."""
    rng = np.random.default_rng(11)
    K = 4
    pres = [_random_pre(rng) for _ in range(K)]
    X = gtsam.symbol_shorthand.X
    V = gtsam.symbol_shorthand.V
    Bk = gtsam.symbol_shorthand.B
    Qk = gtsam.symbol_shorthand.Q
    cal_key = gtsam.symbol_shorthand.C(0)
    batch = WheelBatch(pres, G_N, [X(i) for i in range(K)], [V(i) for i in range(K)], [Bk(i) for i in range(K)],
                       cal_key)

    def values_at(seed):
        r = np.random.default_rng(seed)
        vals = gtsam.Values()
        for i in range(K + 1):
            R, p, v, b_a, cal = _state(r)
            vals.insert(X(i), gtsam.Pose3(gtsam.Rot3(R), p))
            vals.insert(V(i), v)
            vals.insert(Bk(i), gtsam.imuBias.ConstantBias(b_a, 1e-4 * r.standard_normal(3)))
            vals.insert(Qk(i), np.array([0.01 * r.random()]))
        vals.insert(cal_key, cal)
        return vals

    def graph(with_batch):
        g = gtsam.NonlinearFactorGraph()
        b = batch if with_batch else None
        for i in range(K):
            args = (X(i), V(i), Bk(i), cal_key, pres[i], G_N)
            g.add(distance_factor(*args, 0.3, gtsam.noiseModel.Isotropic.Sigma(1, 0.01), batch=b, index=i))
            g.add(distance_factor(*args, 0.3, gtsam.noiseModel.Isotropic.Sigma(1, 0.01), (Qk(i), Qk(i + 1)),
                                  batch=b, index=i))
            g.add(nonholonomic_factor(*args, gtsam.noiseModel.Isotropic.Sigma(2, 0.01), batch=b, index=i))
        return g

    vals, other = values_at(1), values_at(2)
    plain, batched = graph(False), graph(True)
    for prepared_at in (vals, other):  # rows from the batch; then the batch is stale for vals
        batch.prepare(prepared_at)
        assert batch.values is prepared_at
        np.testing.assert_allclose(batched.error(vals), plain.error(vals), rtol=1e-13)
        A_p, b_p = plain.linearize(vals).jacobian()
        A_b, b_b = batched.linearize(vals).jacobian()
        np.testing.assert_allclose(A_b, A_p, atol=1e-12)
        np.testing.assert_allclose(b_b, b_p, atol=1e-12)
    assert abs(batched.error(other) - plain.error(vals)) > 1e-6  # the states do differ
    batch.prepare(vals)
    batch.distance[0][:] += 1.0  # proof that the prepared rows are what the factors read
    assert abs(batched.error(vals) - plain.error(vals)) > 1e3
