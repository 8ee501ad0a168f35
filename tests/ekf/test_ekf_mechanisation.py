"""Closed-form checks of the strapdown mechanisation."""

import numpy as np

from graphmap.ekf.mechanisation import (EarthModel, NavState, gravity_ned, ideal_imu,
                                        matrix_to_rotvec, prefix_product, propagate,
                                        rotvec_to_matrix)
from graphmap.geodesy import R_ned_b_from_euler

LAT = np.radians(29.8030475)
LON = np.radians(121.5567167)
H = 35.05
RATE_HZ = 100.0


def _run(state, omega_fn, f_fn, duration_s, block_s=1.0, earth=EarthModel()):
    """Mechanise in blocks of block_s with readings given as functions of (t, state)."""
    n_per_block = int(round(block_s * RATE_HZ))
    for _ in range(int(round(duration_s / block_s))):
        t = state.t_s + np.arange(n_per_block + 1) / RATE_HZ
        omega = np.array([omega_fn(tk) for tk in t])
        f = np.array([f_fn(tk) for tk in t])
        state = propagate(state, t, omega, f, earth).state()
    return state


def test_rodrigues_round_trip_and_prefix_product():
    rng = np.random.default_rng(1)
    phi = rng.normal(scale=0.3, size=(17, 3))
    R = rotvec_to_matrix(phi)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    np.testing.assert_allclose(matrix_to_rotvec(R), phi, atol=1e-12)
    running = np.eye(3)
    expected = []
    for Rk in R:
        running = running @ Rk
        expected.append(running)
    np.testing.assert_allclose(prefix_product(R), np.array(expected), atol=1e-13)


def test_still_imu_with_ideal_readings_stays_still_for_60_s():
    R0 = R_ned_b_from_euler(0.02, -0.05, 1.2)
    omega_b, f_b = ideal_imu(R0, LAT, H)
    np.testing.assert_allclose(np.linalg.norm(f_b), gravity_ned(LAT, H)[2])
    start = NavState(0.0, LAT, LON, H, np.zeros(3), R0)
    end = _run(start, lambda t: omega_b, lambda t: f_b, 60.0)
    r_n = 6.35e6
    assert abs(end.lat_rad - LAT) * r_n < 1e-3
    assert abs(end.lon_rad - LON) * r_n * np.cos(LAT) < 1e-3
    assert abs(end.h_m - H) < 1e-3
    assert np.linalg.norm(end.v_ned_m_per_s) < 1e-5
    assert np.linalg.norm(matrix_to_rotvec(end.R_ned_b @ R0.T)) < 1e-9


def test_still_imu_without_earth_rate_compensation_drifts_like_theory():
    """Ignoring Earth rate (feeding zero gyro readings) tilts the platform at the
    horizontal Earth rate: a check that the mechanisation does model Earth rotation.
    One second, so that the transport rate of the east velocity the tilt induces
    stays below the tolerance."""
    R0 = np.eye(3)
    _, f_b = ideal_imu(R0, LAT, H)
    start = NavState(0.0, LAT, LON, H, np.zeros(3), R0)
    end = _run(start, lambda t: np.zeros(3), lambda t: f_b, 1.0)
    tilt = matrix_to_rotvec(end.R_ned_b @ R0.T)
    np.testing.assert_allclose(tilt, -7.292115e-5 * np.array([np.cos(LAT), 0.0, -np.sin(LAT)]),
                               rtol=1e-6, atol=1e-12)


def test_constant_rotation_rate_about_the_vertical():
    """A level IMU turning at 10 deg/s about its down axis on the rotating Earth."""
    rate = np.radians(10.0)
    earth = EarthModel()
    omega_ie_ned = earth.earth_rate_rad_per_s * np.array([np.cos(LAT), 0.0, -np.sin(LAT)])
    g_ned = gravity_ned(LAT, H)

    def R_true(t):
        return R_ned_b_from_euler(0.0, 0.0, 0.3 + rate * t)

    start = NavState(0.0, LAT, LON, H, np.zeros(3), R_true(0.0))
    end = _run(start, lambda t: R_true(t).T @ omega_ie_ned + np.array([0.0, 0.0, rate]),
               lambda t: -R_true(t).T @ g_ned, 30.0)
    err = matrix_to_rotvec(end.R_ned_b @ R_true(30.0).T)
    assert np.linalg.norm(err) < 1e-8
    assert np.linalg.norm(end.v_ned_m_per_s) < 1e-6


def test_constant_acceleration_north():
    """0.1 m/s^2 north for 10 s from rest: v = a t, s = a t^2 / 2 (Coriolis and
    transport rate compensated in the ideal readings to first order)."""
    a = 0.1
    R0 = R_ned_b_from_euler(0.0, 0.0, 0.0)
    earth = EarthModel(0.0)
    g_ned = gravity_ned(LAT, H)
    start = NavState(0.0, LAT, LON, H, np.zeros(3), R0)
    end = _run(start, lambda t: np.zeros(3), lambda t: np.array([a, 0.0, 0.0]) - g_ned, 10.0, earth=earth)
    np.testing.assert_allclose(end.v_ned_m_per_s, [a * 10.0, 0.0, 0.0], atol=1e-4)
    r_n = 6378137.0 * (1 - 6.69437999014e-3) / (1 - 6.69437999014e-3 * np.sin(LAT) ** 2) ** 1.5
    north_m = (end.lat_rad - LAT) * (r_n + H)
    assert abs(north_m - 0.5 * a * 100.0) < 1e-3
