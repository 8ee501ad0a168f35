"""The Rauch-Tung-Striebel option of ekf-tc-robust-fb: exact on a linear-Gaussian toy,
and on the simulated reference W no worse than the two-filter smoother it is the
textbook alternative to (issue 17)."""

import dataclasses

import numpy as np
import pytest

from graphmap import ekf
from graphmap.ekf import filters, model
from graphmap.ekf.mechanisation import matrix_to_rotvec
from graphmap.ekf.options import EkfOptions
from graphmap.errors import InputError
from graphmap.evaluate import metrics, truth_trajectory_enu


# --- the recursion against the exact smoother ----------------------------------------------
def _closed_loop_toy(rng, n=15, U=6, m=4):
    """A linear-Gaussian system run through a closed-loop error-state filter as
    filters.run_filter does (the error e = nominal - truth, its estimate fed back and
    reset after every update, the correction recorded as an _Event), and the record
    rts_smooth needs. Returns (output, nominal after each epoch, the measurements,
    Phi, Q, H, R, P0)."""
    A = rng.normal(size=(n, n))
    phi = np.eye(n) + 0.1 * A / np.linalg.norm(A, 2)
    Q = np.diag(rng.uniform(0.01, 0.1, n))
    H = rng.normal(size=(m, n))
    R = rng.uniform(0.05, 0.2, m)
    P0 = np.diag(rng.uniform(0.5, 2.0, n))
    z = rng.normal(size=(U, m))
    nominal, P = np.zeros(n), P0.copy()
    P_plus, P_minus, phis, events, noms = [P0.copy()], [], [], [], [nominal.copy()]
    for k in range(U):
        nominal, P = phi @ nominal, phi @ P @ phi.T + Q  # mechanise; propagate
        phis.append(phi)
        P_minus.append(P.copy())
        He = -H  # z = H x + v = H (nominal - e) + v: residual z - H nominal = -H e + v
        S = He @ P @ He.T + np.diag(R)
        K = np.linalg.solve(S, He @ P).T
        dx = K @ (z[k] - H @ nominal)
        IKH = np.eye(n) - K @ He
        P = IKH @ P @ IKH.T + (K * R) @ K.T
        nominal = nominal - dx  # feed back: the new nominal's error is e - dx
        events.append([filters._Event(dx)])
        P_plus.append(P.copy())
        noms.append(nominal.copy())
    K1 = U + 1
    t = np.arange(K1, dtype=float)
    rec = filters.SmootherRecord(t, np.arange(K1), P_plus, phis, P_minus, events)
    out = filters.FilterOutput(
        t, np.full(K1, 0.5), np.full(K1, 2.1), np.full(K1, 30.0), np.zeros((K1, 3)), np.tile(np.eye(3), (K1, 1, 1)),
        t, np.array(P_plus), np.zeros((K1, 2)), t[1:], np.ones(U), np.zeros((U, 3)), np.zeros(2), np.zeros(2),
        np.zeros(3), np.zeros(3), np.zeros(K1), 0.0, 0.0, smoother=rec)
    return out, np.array(noms), z, phi, Q, H, R, P0


def _exact_smoother(z, phi, Q, H, R, P0):
    """E[x_k | all z] and Cov[x_k | all z] from the joint Gaussian of the states and the
    measurements (prior x_0 ~ N(0, P0), x_{k+1} = Phi x_k + w, z_k = H x_k + v, k >= 1)."""
    n, U = len(P0), len(z)
    cov = [P0]
    for _ in range(U):
        cov.append(phi @ cov[-1] @ phi.T + Q)
    Sxx = np.zeros(((U + 1) * n, (U + 1) * n))
    for i in range(U + 1):
        for j in range(i + 1):
            C = np.linalg.matrix_power(phi, i - j) @ cov[j]  # Cov(x_i, x_j), i >= j
            Sxx[i * n:(i + 1) * n, j * n:(j + 1) * n] = C
            Sxx[j * n:(j + 1) * n, i * n:(i + 1) * n] = C.T
    Hz = np.zeros((U * len(R), (U + 1) * n))
    for k in range(U):
        Hz[k * len(R):(k + 1) * len(R), (k + 1) * n:(k + 2) * n] = H
    Szz = Hz @ Sxx @ Hz.T + np.diag(np.tile(R, U))
    G = np.linalg.solve(Szz, Hz @ Sxx).T
    mean = (G @ z.ravel()).reshape(U + 1, n)
    post = Sxx - G @ Hz @ Sxx
    return mean, np.array([post[k * n:(k + 1) * n, k * n:(k + 1) * n] for k in range(U + 1)])


def test_rts_recursion_is_the_exact_smoother_on_a_linear_gaussian_toy():
    """The closed-loop error-state RTS (smoothed error before epoch k+1's corrections =
    after them + the epoch's dx; e_s(k) = P+ Phi^T (P-)^-1 e_s^-(k+1)) reproduces the
    exact fixed-interval smoother's means and covariances at every epoch."""
    out, nominal, z, phi, Q, H, R, P0 = _closed_loop_toy(np.random.default_rng(17))
    sm = filters.rts_smooth(out)
    mean, cov = _exact_smoother(z, phi, Q, H, R, P0)
    e_exact = nominal - mean  # the smoothed error of each epoch's nominal
    # read the smoothed error back from the corrected nominal (filters._corrected's signs)
    np.testing.assert_allclose(out.h_m - sm.h_m, -e_exact[:, 8], atol=1e-9)
    np.testing.assert_allclose(out.v_ned_m_per_s - sm.v_ned_m_per_s, e_exact[:, model.VEL], atol=1e-9)
    psi = -matrix_to_rotvec(sm.R_ned_b @ np.swapaxes(out.R_ned_b, -1, -2))
    np.testing.assert_allclose(psi, e_exact[:, model.ATT], atol=1e-6)
    np.testing.assert_allclose(sm.P, cov, atol=1e-9)
    # and the last epoch is the filter's own estimate (nothing after it)
    np.testing.assert_allclose(e_exact[-1], 0.0, atol=1e-9)


# --- the simulated reference W ---------------------------------------------------------------
def _max_height_m(run, options):
    est = ekf.estimate(run, "ekf-tc-robust-fb", options)
    return metrics(est, run).markers.height.max_m, est


def test_rts_height_is_no_worse_than_the_two_filter_smoothers(run):
    """The defect of issue 17's RTS option: 0.273 m max height against the two-filter's
    0.042 m (reference W seed 1, no slip). Cause: the accelerometer-bias states' process
    noise was the in-run instability alone (0.0004 m/s^2), while the bias they must carry
    changes by mg as the rolling probe turns its scale-factor and misalignment errors
    under gravity (``EkfOptions.accel_attitude_error_m_per_s2``); the RTS pass trusts
    that model and carried the ~3 mg learnt by the exit back over the pull. Measured
    with the fix: RTS 0.049 m, two-filter 0.036 m."""
    h_rts, _ = _max_height_m(run, EkfOptions(smoother="rts"))
    h_fb, _ = _max_height_m(run, EkfOptions())
    assert h_rts < 0.08, h_rts
    assert h_rts < 1.5 * h_fb, (h_rts, h_fb)


def test_with_the_thesis_bias_process_noise_the_rts_gap_is_back(run):
    """The same pass with the thesis' Accel_bias_PSD (accel_attitude_error 0): the RTS
    height is 6x the two-filter's (measured 0.273 / 0.042 m)."""
    opts = EkfOptions(smoother="rts", accel_attitude_error_m_per_s2=0.0)
    h_rts, _ = _max_height_m(run, opts)
    h_fb, _ = _max_height_m(run, dataclasses.replace(opts, smoother="two-filter"))
    assert h_rts > 0.2 and h_rts > 3 * h_fb, (h_rts, h_fb)


def test_rts_height_error_is_consistent_with_its_sigma(run):
    """With the fix the smoothed height error is within its own sigma on the pull
    (measured: error / sigma RMS 0.43, max 1.05; with the thesis' bias process noise
    RMS 2.29, max 3.45: the model was over-confident)."""
    est = ekf.estimate(run, "ekf-tc-robust-fb", EkfOptions(smoother="rts"))
    tt, pt = truth_trajectory_enu(run, est.frame)
    moving = (est.t_s > 32.0) & (est.t_s < est.t_s[-1] - 32.0)
    err = est.p_n_m[moving, 2] - np.interp(est.t_s[moving], tt, pt[:, 2])
    ratio = err / est.sigma_p_n_m[moving, 2]
    assert np.sqrt(np.mean(ratio**2)) < 1.0, np.sqrt(np.mean(ratio**2))
    assert np.abs(ratio).max() < 2.0, np.abs(ratio).max()


def test_accel_attitude_error_option():
    o = EkfOptions.from_dict({"accel_attitude_error_m_per_s2": 0.0})
    assert o.accel_attitude_error_m_per_s2 == 0.0
    assert ekf.accel_bias_process_sigma(0.0004, o) == pytest.approx(0.0004)  # the thesis' process noise
    assert ekf.accel_bias_process_sigma(0.0004, EkfOptions()) == pytest.approx(np.hypot(0.0004, 0.003))
    with pytest.raises(InputError):
        EkfOptions.from_dict({"accel_attitude_error_m_per_s2": -0.001})
