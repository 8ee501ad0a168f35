"""Error-state model: measurement Jacobians against finite differences, and the
system matrix against the difference of two mechanisations."""

import numpy as np

from graphmap.ekf import model
from graphmap.ekf.mechanisation import (NavState, gravity_ned, matrix_to_rotvec, propagate,
                                        radii_of_curvature_m)
from graphmap.ekf.model import ATT, BA, BG, POS, VEL
from graphmap.geodesy import R_bo_from_mount, R_ned_b_from_euler

LAT = np.radians(29.8030475)
LON = np.radians(121.5567167)
H_M = 35.05
RNG = np.random.default_rng(7)
R_NB = R_ned_b_from_euler(0.05, -0.2, 2.1)
V_NED = R_NB @ np.array([0.32, 0.01, -0.005])
OMEGA_B = np.array([0.03, -0.2, 0.4])
OMEGA_IN = np.array([6.3e-5, 1e-8, -3.6e-5])
LEVER_B = np.array([0.25, 0.05, 0.03])
MOUNT_RAD = (0.012, -0.017)


def _numerical_jacobian(fn, n, eps=1e-6):
    cols = []
    for i in range(n):
        dx = np.zeros(n)
        dx[i] = eps
        cols.append((fn(dx) - fn(-dx)) / (2 * eps))
    return np.array(cols).T


def _odometer_at_truth(x, n_states, at_wheel=False):
    mount = (MOUNT_RAD[0] + x[15], MOUNT_RAD[1] + x[16]) if n_states > 15 else (0.0, 0.0)
    h, _ = model.odometer_model(model.inject_attitude(R_NB, x[ATT]), V_NED - x[VEL],
                                OMEGA_B - x[BG], OMEGA_IN, LEVER_B, min(n_states, 17), mount, at_wheel)
    return h


def test_mount_rotation_matches_geodesy_convention():
    R_bo, dp, dh = model.mount_rotation(*MOUNT_RAD)
    np.testing.assert_allclose(R_bo, R_bo_from_mount(*MOUNT_RAD), atol=1e-15)
    eps = 1e-7
    np.testing.assert_allclose(dp, (R_bo_from_mount(MOUNT_RAD[0] + eps, MOUNT_RAD[1])
                                    - R_bo_from_mount(MOUNT_RAD[0] - eps, MOUNT_RAD[1])) / (2 * eps), atol=1e-8)
    np.testing.assert_allclose(dh, (R_bo_from_mount(MOUNT_RAD[0], MOUNT_RAD[1] + eps)
                                    - R_bo_from_mount(MOUNT_RAD[0], MOUNT_RAD[1] - eps)) / (2 * eps), atol=1e-8)


def test_odometer_jacobian_loosely_coupled():
    for at_wheel in (False, True):
        h, H = model.odometer_model(R_NB, V_NED, OMEGA_B, OMEGA_IN, LEVER_B, 15, nhc_at_wheel=at_wheel)
        np.testing.assert_allclose(h, _odometer_at_truth(np.zeros(15), 15, at_wheel))
        H_num = _numerical_jacobian(lambda dx: _odometer_at_truth(dx, 15, at_wheel), 15)
        np.testing.assert_allclose(H, H_num, atol=1e-8)
        assert np.abs(H[:, ATT]).max() > 0.1 and np.abs(H[0, BG]).max() > 0.01  # not vacuous


def test_odometer_jacobian_with_mount_states():
    for at_wheel in (False, True):
        h, H = model.odometer_model(R_NB, V_NED, OMEGA_B, OMEGA_IN, LEVER_B, 17, MOUNT_RAD, at_wheel)
        H_num = _numerical_jacobian(lambda dx: _odometer_at_truth(dx, 17, at_wheel), 17)
        np.testing.assert_allclose(H, H_num, atol=1e-8)
    # either model: a mount heading error shows up as a sideways velocity of about v * angle
    for at_wheel in (False, True):
        _, H = model.odometer_model(R_NB, V_NED, OMEGA_B, OMEGA_IN, LEVER_B, 17, MOUNT_RAD, at_wheel)
        assert abs(H[1, 16]) > 0.25


def test_odometer_jacobian_of_the_scale_error_and_quantisation_states():
    """Row 0 is the measured speed corrected by the nominal k, counted distance over T:
    ((1 + k_true) v T + q_start - q_end) / (T (1 + k_est)); the states are dk = k_true - k_est
    (17) and dq = q_start,true - q_start,est (18); h leaves the nominal q terms to the caller."""
    k_est, T = 0.031, 0.8
    for n_states in (18, 19):
        for at_wheel in (False, True):
            def measured(x):
                h = _odometer_at_truth(x, n_states, at_wheel)
                speed = h[0] * (1.0 + k_est + x[17]) / (1.0 + k_est)
                if n_states > 18:
                    speed += x[18] / (T * (1.0 + k_est))
                return np.concatenate([[speed], h[1:]])
            h, H = model.odometer_model(R_NB, V_NED, OMEGA_B, OMEGA_IN, LEVER_B, n_states, MOUNT_RAD, at_wheel,
                                        k_est, T)
            np.testing.assert_allclose(h, measured(np.zeros(n_states)), atol=1e-15)
            H_num = _numerical_jacobian(measured, n_states)
            np.testing.assert_allclose(H, H_num, atol=1e-8)
            assert abs(H[0, 17]) > 0.25 and np.all(H[1:, 17] == 0.0)  # not vacuous; NHC rows blind to k
            if n_states > 18:
                assert H[0, 18] == 1.0 / (T * (1.0 + k_est)) and np.all(H[1:, 18] == 0.0)


def test_odometer_prediction_conventions():
    """Speed: wheel-contact velocity along x_o (as graphmap.sim generates it); NHC of the
    IMU point across x_o, or (thesis) the whole wheel velocity in the o frame."""
    R_bo = R_bo_from_mount(*MOUNT_RAD)
    v_b = R_NB.T @ V_NED
    u_b = v_b + np.cross(OMEGA_B - R_NB.T @ OMEGA_IN, LEVER_B)
    h, _ = model.odometer_model(R_NB, V_NED, OMEGA_B, OMEGA_IN, LEVER_B, 17, MOUNT_RAD)
    np.testing.assert_allclose(h, [u_b @ R_bo[:, 0], v_b @ R_bo[:, 1], v_b @ R_bo[:, 2]], atol=1e-15)
    h_wheel, _ = model.odometer_model(R_NB, V_NED, OMEGA_B, OMEGA_IN, LEVER_B, 17, MOUNT_RAD, True)
    np.testing.assert_allclose(h_wheel, R_bo.T @ u_b, atol=1e-15)
    for at_wheel, expected in ((False, h), (True, h_wheel)):
        batched = model.odometer_prediction(R_NB[None].repeat(2, 0), V_NED[None].repeat(2, 0),
                                            OMEGA_B[None].repeat(2, 0), OMEGA_IN, LEVER_B, MOUNT_RAD, at_wheel)
        np.testing.assert_allclose(batched, [expected, expected], atol=1e-15)


def test_gnss_and_zupt_jacobians():
    lever = np.array([-0.3, 0.01, 0.05])

    def gnss_at_truth(x):  # GNSS point relative to the nominal IMU position
        return -x[POS] + model.inject_attitude(R_NB, x[ATT]) @ lever

    h, H = model.gnss_position_model(R_NB, lever, 17)
    np.testing.assert_allclose(h, gnss_at_truth(np.zeros(17)))
    np.testing.assert_allclose(H, _numerical_jacobian(gnss_at_truth, 17), atol=1e-9)

    h, H = model.zupt_model(V_NED, 15)
    np.testing.assert_allclose(H, _numerical_jacobian(lambda x: V_NED - x[VEL], 15), atol=1e-9)


def _scenario_readings(t):
    """A probe accelerating along a curving, climbing path (true readings)."""
    omega = np.stack([0.02 * np.sin(t), 0.05 + 0.0 * t, 0.15 * np.cos(0.7 * t)], axis=1)
    f = np.stack([0.3 * np.cos(2 * t), 0.05 * np.sin(t), 0.0 * t], axis=1)
    return omega, f - (R_NB.T @ gravity_ned(LAT, H_M))


def test_system_matrix_predicts_the_difference_of_two_mechanisations():
    """Linearised error propagation (Phi from F) against the difference between an
    'estimate' and a 'truth' mechanisation that start apart and read the IMU with
    different residual biases (held constant: no Gauss-Markov decay in this check)."""
    x0 = np.zeros(15)
    x0[ATT] = [1e-3, -2e-3, 3e-3]
    x0[VEL] = [0.01, -0.02, 0.005]
    x0[POS] = [0.05, -0.03, 0.02]
    x0[BA] = [2e-3, -1e-3, 1.5e-3]
    x0[BG] = [1e-4, 2e-4, -1e-4]
    x0 *= 0.2  # small enough for the second-order terms (psi^2 ~ 4e-7) to stay below tol
    t = np.arange(0.0, 2.0 + 1e-9, 0.01)
    omega_t, f_t = _scenario_readings(t)
    est0 = NavState(0.0, LAT, LON, H_M, np.array([0.2, 0.1, -0.01]), R_NB)
    r_n, r_e = radii_of_curvature_m(LAT)
    true0 = NavState(0.0, LAT - x0[6] / (r_n + H_M), LON - x0[7] / ((r_e + H_M) * np.cos(LAT)),
                     H_M + x0[8], est0.v_ned_m_per_s - x0[VEL], model.inject_attitude(R_NB, x0[ATT]))
    est = propagate(est0, t, omega_t + x0[BG], f_t + x0[BA])
    true = propagate(true0, t, omega_t, f_t)

    phi_total = np.eye(15)
    g = gravity_ned(LAT, H_M)[2]
    step = 10
    for k in range(0, len(t) - 1, step):
        sl = slice(k, k + step)
        F = model.system_matrix(est.R_ned_b[k + step // 2], est.f_ned_m_per_s2[sl].mean(axis=0),
                                est.v_ned_m_per_s[sl].mean(axis=0), LAT, H_M, g, 1e12, 15)
        phi, _ = model.discretise(F, np.zeros(15), 0.1)
        phi_total = phi @ phi_total
    x_lin = phi_total @ x0

    x_num = np.zeros(15)
    x_num[ATT] = matrix_to_rotvec(est.R_ned_b[-1] @ true.R_ned_b[-1].T)
    x_num[VEL] = est.v_ned_m_per_s[-1] - true.v_ned_m_per_s[-1]
    x_num[POS] = model.ned_offset_m(est.lat_rad[-1], est.lon_rad[-1], est.h_m[-1],
                                    true.lat_rad[-1], true.lon_rad[-1], true.h_m[-1])
    x_num[BA], x_num[BG] = x0[BA], x0[BG]  # constant here: tau = 1e12 s in F
    # the errors grew (the check is not vacuous) ...
    assert np.linalg.norm(x_num[VEL] - x0[VEL]) > 4e-3
    assert np.linalg.norm(x_num[ATT] - x0[ATT]) > 5e-5
    # ... and the linear model follows them to 0.1 % of the growth (second-order terms psi^2 ~ 1e-7)
    for block, tol in ((ATT, 5e-7), (VEL, 1e-5), (POS, 1e-5)):
        np.testing.assert_allclose(x_lin[block], x_num[block], atol=tol)
