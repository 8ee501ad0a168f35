"""Sensor models of the simulator: MEMS IMU errors, the wheel odometer's pulse
counts, and GNSS fixes of the pipe ends. Pure functions of the true states and a
seeded ``numpy.random.Generator``."""

from __future__ import annotations

from dataclasses import dataclass
from itertools import accumulate

import numpy as np

from graphmap.geodesy import R_bo_from_mount
from graphmap.sim.config import SimImuErrors
from graphmap.sim.kinematics import TrueStates


@dataclass(frozen=True)
class ImuErrorDraw:
    """The constant part of one IMU's errors (turn-on biases, scale, misalignment)."""

    gyro_turn_on_rad_per_s: np.ndarray
    accel_turn_on_m_per_s2: np.ndarray
    gyro_matrix: np.ndarray  # (I + scale)(I + misalignment)
    accel_matrix: np.ndarray


def draw_imu_errors(model: SimImuErrors, rng: np.random.Generator) -> ImuErrorDraw:
    def matrix(scale_sigma: float) -> np.ndarray:
        mis = rng.normal(0.0, model.misalignment_sigma_rad, (3, 3))
        np.fill_diagonal(mis, 0.0)
        return np.diag(1.0 + rng.normal(0.0, scale_sigma, 3)) @ (np.eye(3) + mis)

    return ImuErrorDraw(rng.normal(0.0, model.gyro_turn_on_bias_rad_per_s, 3),
                        rng.normal(0.0, model.accel_turn_on_bias_m_per_s2, 3),
                        matrix(model.gyro_scale_factor_sigma), matrix(model.accel_scale_factor_sigma))


def gauss_markov(n: int, dt_s: float, sigma: float, tau_s: float, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) first-order Gauss-Markov process, stationary sigma, correlation time tau."""
    phi = np.exp(-dt_s / tau_s)
    w = rng.normal(0.0, sigma * np.sqrt(1.0 - phi**2), (n, 3))
    w[0] = rng.normal(0.0, sigma, 3)
    out = np.empty((n, 3))
    phi_f = float(phi)  # a Python float: the same IEEE product as numpy's, without numpy's scalar overhead
    for j in range(3):  # the linear recursion x_k = phi x_(k-1) + w_k, in order (exact, no scan)
        out[:, j] = np.fromiter(accumulate(w[:, j].tolist(), lambda acc, x: phi_f * acc + x, initial=0.0),
                                float, n + 1)[1:]
    return out


def corrupt_imu(omega_b: np.ndarray, f_b: np.ndarray, rate_hz: float, model: SimImuErrors,
                draw: ImuErrorDraw, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Measured = M @ true + turn-on bias + Gauss-Markov bias + white noise."""
    n = len(omega_b)
    dt = 1.0 / rate_hz
    gyro = (omega_b @ draw.gyro_matrix.T + draw.gyro_turn_on_rad_per_s
            + gauss_markov(n, dt, model.gyro_bias_instability_rad_per_s, model.bias_correlation_time_s, rng)
            + rng.normal(0.0, model.gyro_noise_rad_per_s_rthz * np.sqrt(rate_hz), (n, 3)))
    accel = (f_b @ draw.accel_matrix.T + draw.accel_turn_on_m_per_s2
             + gauss_markov(n, dt, model.accel_bias_instability_m_per_s2, model.bias_correlation_time_s, rng)
             + rng.normal(0.0, model.accel_noise_m_per_s2_rthz * np.sqrt(rate_hz), (n, 3)))
    return gyro, accel


def wheel_speed_o(states: TrueStates, lever_b_m: np.ndarray, mount_pitch_rad: float,
                  mount_heading_rad: float) -> np.ndarray:
    """True speed of the wheel contact point along the odometer's x axis."""
    R_T = np.swapaxes(states.R_nb, -1, -2)
    v_b = np.einsum("nij,nj->ni", R_T, states.v_n_m_per_s)
    v_wheel_b = v_b + np.cross(states.omega_nb_b_rad_per_s, lever_b_m)
    R_bo = R_bo_from_mount(mount_pitch_rad, mount_heading_rad)
    return v_wheel_b @ R_bo[:, 0]


def odometer_counts(t_s: np.ndarray, speed_o_m_per_s: np.ndarray, metres_per_pulse: float,
                    scale_error: float, velocity_noise_m_per_s: float,
                    slips_s: tuple[tuple[float, float], ...], rng: np.random.Generator,
                    run_on_at_s: tuple[float, ...] = (), run_on_m: float = 0.0, run_on_s: float = 1.0) -> np.ndarray:
    """Cumulative pulses. The wheel turns (1 + k) times the true distance, plus wheel
    jitter (white velocity noise while moving); during a slip it does not turn. At each
    time in ``run_on_at_s`` (the probe has just come to rest) the wheel runs on: it turns
    ``run_on_m`` more, at a constant rate over ``run_on_s``, while the probe stands."""
    dt = np.diff(t_s)
    increments = (1.0 + scale_error) * 0.5 * (speed_o_m_per_s[1:] + speed_o_m_per_s[:-1]) * dt
    moving = np.abs(speed_o_m_per_s[1:]) > 1e-3
    increments += moving * rng.normal(0.0, velocity_noise_m_per_s, len(dt)) * dt
    t_mid = 0.5 * (t_s[1:] + t_s[:-1])
    for t0, t1 in slips_s:
        increments[(t_mid >= t0) & (t_mid < t1)] = 0.0
    if run_on_m > 0.0:
        for ta in run_on_at_s:
            lo, hi = np.clip(t_s[:-1], ta, ta + run_on_s), np.clip(t_s[1:], ta, ta + run_on_s)
            increments += run_on_m * (hi - lo) / run_on_s
    distance = np.concatenate([[0.0], np.cumsum(increments)])
    distance = np.maximum.accumulate(distance)  # a wheel only rolls forward
    return np.floor(distance / metres_per_pulse + 1e-9).astype(np.int64)
