"""What every estimator needs before it starts: the navigation frame, the still
periods, the GNSS points in that frame, and a coarse initial attitude.

Initial alignment (thesis Section 4.6): roll and pitch by levelling the mean
specific force of the first still period (Eq. 4.10-4.11); the gyro bias as the
mean angular rate of that period less the Earth rate. A MEMS gyro cannot
gyrocompass (its noise over 30 s, ~20 deg/h, exceeds the 13 deg/h horizontal
Earth rate here), and a pipe gives no magnetometer heading, so the heading comes
from geometry: dead-reckon the pass with heading 0 (gyro attitude, odometer
distance along body x), then rotate it so that its entry->exit chord points
along the bearing between the two GNSS fixes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from graphmap.geodesy import LocalFrame, R_nb_from_euler, euler_from_R_nb
from graphmap.rundata import ImuData, OdometerData, Run
from graphmap.units import DEG_TO_RAD

log = logging.getLogger(__name__)

# Stillness detection (IMU only: an odometer reading zero does not mean still, it
# may be slipping). A window is still when the spread of both sensors is within a
# few times their white noise.
STILL_WINDOW_S = 1.0
STILL_NOISE_FACTOR = 4.0
STILL_MIN_DURATION_S = 3.0
STILL_GYRO_FLOOR_RAD_PER_S = 0.002
STILL_ACCEL_FLOOR_M_PER_S2 = 0.01

HEADING_SIGMA_RAD = 5.0 * DEG_TO_RAD  # deliberately wide prior: the fixes at both ends decide
LEVEL_SIGMA_FLOOR_RAD = 0.2 * DEG_TO_RAD
DEAD_RECKONING_BLOCK = 10  # IMU samples per dead-reckoning step


@dataclass(frozen=True)
class Alignment:
    """Coarse initial state at ``t_s`` (the end of the first still period)."""

    t_s: float
    R_nb: np.ndarray  # ENU <- FRD
    gyro_bias_b_rad_per_s: np.ndarray  # from the still period (a measurement; use for priors)
    level_sigma_rad: float
    heading_sigma_rad: float


def run_frame(run: Run) -> LocalFrame:
    """The run's local ENU frame: run.yaml's site, else the entry fix."""
    site = run.config.site
    if site is not None:
        return LocalFrame(site.origin_lat_deg, site.origin_lon_deg, site.origin_h_m)
    entry = run.fix("entry")
    return LocalFrame(entry.lat_deg, entry.lon_deg, entry.h_m)


def gnss_point_n(run: Run, frame: LocalFrame, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Position in n of the GNSS point of fix ``name`` and its sigma (e, n, u)."""
    fix = run.fix(name)
    return frame.geodetic_to_enu(fix.lat_deg, fix.lon_deg, fix.h_m), np.asarray(fix.sigma_enu_m, float)


def detect_stationary(imu: ImuData, gyro_noise_rad_per_s_rthz: float, accel_noise_m_per_s2_rthz: float,
                      odometer: OdometerData | None = None) -> tuple[tuple[float, float], ...]:
    """Still windows from the IMU: sliding-window spread of gyro and accelerometer
    below a few times their white noise, for at least STILL_MIN_DURATION_S. An
    odometer that counts vetoes a window (never the other way round)."""
    t = imu.t_s
    rate = 1.0 / np.median(np.diff(t))
    n = max(int(round(STILL_WINDOW_S * rate)), 3)
    thr_g = max(STILL_NOISE_FACTOR * gyro_noise_rad_per_s_rthz * np.sqrt(rate), STILL_GYRO_FLOOR_RAD_PER_S)
    thr_a = max(STILL_NOISE_FACTOR * accel_noise_m_per_s2_rthz * np.sqrt(rate), STILL_ACCEL_FLOOR_M_PER_S2)
    spread_g = _moving_std(imu.omega_b_rad_per_s, n)
    spread_a = _moving_std(imu.f_b_m_per_s2, n)
    still = (spread_g < thr_g) & (spread_a < thr_a)
    if odometer is not None and len(odometer.t_s) > 1:
        counts = np.interp(t, odometer.t_s, odometer.count.astype(float))
        moved = np.abs(counts[np.minimum(np.arange(len(t)) + n // 2, len(t) - 1)]
                       - counts[np.maximum(np.arange(len(t)) - n // 2, 0)]) > 0
        still &= ~moved
    windows = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        t0, t1 = t[a], t[b - 1]
        if t1 - t0 >= STILL_MIN_DURATION_S:
            windows.append((float(t0), float(t1)))
    return tuple(windows)


def _moving_std(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving standard deviation (largest over the axes), length preserved."""
    c1 = np.cumsum(np.vstack([np.zeros((1, 3)), x]), axis=0)
    c2 = np.cumsum(np.vstack([np.zeros((1, 3)), x**2]), axis=0)
    half = n // 2
    i = np.arange(len(x))
    lo, hi = np.maximum(i - half, 0), np.minimum(i + half + 1, len(x))
    cnt = (hi - lo)[:, None]
    mean = (c1[hi] - c1[lo]) / cnt
    var = np.maximum((c2[hi] - c2[lo]) / cnt - mean**2, 0.0)
    return np.sqrt(var).max(axis=1)


def occupation_time_s(name: str, stationary_s) -> float | None:
    """When a GNSS fix named entry or exit without a time of its own was occupied: the
    middle of the first (entry) or last (exit) still window; None without still windows
    or for any other name (the callers choose their fallbacks)."""
    if not stationary_s or name not in ("entry", "exit"):
        return None
    a, b = stationary_s[0] if name == "entry" else stationary_s[-1]
    return 0.5 * (a + b)


def stationary_windows(run: Run) -> tuple[tuple[float, float], ...]:
    """Still windows: run.yaml's when given, else detected from the IMU."""
    if run.config.stationary_s is not None:
        return run.config.stationary_s
    m = run.config.imu
    windows = detect_stationary(run.imu, m.gyro_noise_rad_per_s_rthz, m.accel_noise_m_per_s2_rthz, run.odometer)
    log.info("detected still windows: %s", ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in windows) or "none")
    return windows


def level(imu: ImuData, window: tuple[float, float]) -> tuple[float, float, np.ndarray, np.ndarray]:
    """Roll and pitch from the mean specific force of a still window (FRD:
    f = [g sin(pitch), -g sin(roll) cos(pitch), -g cos(roll) cos(pitch)]),
    and the window's mean angular rate and specific force."""
    sel = (imu.t_s >= window[0]) & (imu.t_s <= window[1])
    f = imu.f_b_m_per_s2[sel].mean(axis=0)
    w = imu.omega_b_rad_per_s[sel].mean(axis=0)
    roll = float(np.arctan2(-f[1], -f[2]))
    pitch = float(np.arctan2(f[0], np.hypot(f[1], f[2])))
    return roll, pitch, w, f


def dead_reckon(run: Run, frame: LocalFrame, t0_s: float, R_nb0: np.ndarray,
                gyro_bias_b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gyro attitude + odometer distance along body x from t0 (calibrated scale,
    no lever arm): (t_s, p_n_m, R_nb) at the dead-reckoning step rate. Coarse by
    design: it seeds the heading and the estimators' initial values."""
    imu = run.imu
    k0 = int(np.searchsorted(imu.t_s, t0_s))
    t = imu.t_s[k0:]
    dt = np.diff(t)
    omega_ie_n = frame.earth_rate_n_rad_per_s
    w = imu.omega_b_rad_per_s[k0:-1] - gyro_bias_b
    distance = np.interp(t, run.odometer.t_s, run.odometer.count.astype(float))
    distance = distance * run.config.odometer.metres_per_pulse / (1.0 + run.config.odometer.scale_error)
    idx = np.arange(0, len(t), DEAD_RECKONING_BLOCK)
    if idx[-1] != len(t) - 1:
        idx = np.append(idx, len(t) - 1)
    # body increments per block (the Earth rate, constant in n, is applied on the left:
    # dR/dt = R [omega_ib_b x] - [omega_ie_n x] R)
    cw = np.vstack([np.zeros((1, 3)), np.cumsum(w * dt[:, None], axis=0)])
    phi = cw[idx[1:]] - cw[idx[:-1]]
    Phi, Half = _exp_so3_batch(phi), _exp_so3_batch(0.5 * phi)
    Rs = np.empty((len(idx), 3, 3))
    R = np.array(R_nb0, float)
    Rs[0] = R
    for k in range(len(phi)):
        R = R @ Phi[k]
        Rs[k + 1] = R
    Rs = _exp_so3_batch(-np.outer(t[idx] - t[0], omega_ie_n)) @ Rs
    heading_x = (Rs[:-1] @ Half)[:, :, 0]  # body x at mid-block
    ps = np.vstack([np.zeros(3), np.cumsum(heading_x * np.diff(distance[idx])[:, None], axis=0)])
    return t[idx], ps, Rs


def _exp_so3_batch(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for (N, 3) rotation vectors -> (N, 3, 3)."""
    a = np.linalg.norm(phi, axis=1)
    K = np.zeros((len(phi), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    K = K - np.swapaxes(K, 1, 2)
    small = a < 1e-9
    a_safe = np.where(small, 1.0, a)
    s1 = np.where(small, 1.0, np.sin(a_safe) / a_safe)
    s2 = np.where(small, 0.5, (1 - np.cos(a_safe)) / a_safe**2)
    return np.eye(3) + s1[:, None, None] * K + s2[:, None, None] * (K @ K)


def coarse_alignment(run: Run, frame: LocalFrame) -> Alignment:
    """Levelling + gyro bias from the first still window, heading from the
    entry->exit geometry (see the module docstring)."""
    windows = stationary_windows(run)
    if not windows:
        raise ValueError(f"run {run.config.name!r}: no still period found; the first still period is needed "
                         "for levelling (give stationary_s in run.yaml)")
    first = windows[0]
    roll, pitch, w_mean, f_mean = level(run.imu, first)
    p_entry, _ = gnss_point_n(run, frame, "entry")
    p_exit, _ = gnss_point_n(run, frame, "exit")
    lever_b = run.config.gnss.lever_arm_b_m
    omega_ie_n = frame.earth_rate_n_rad_per_s
    end_window = windows[-1] if len(windows) > 1 and windows[-1][0] > first[1] else None

    def misclosure(heading: float) -> np.ndarray:
        """Horizontal (e, n) miss of the dead-reckoned exit point from the exit fix."""
        R0 = R_nb_from_euler(roll, pitch, heading)
        bias = w_mean - R0.T @ omega_ie_n
        t, p_dr, R_dr = dead_reckon(run, frame, first[1], R0, bias)
        k_end = min(int(np.searchsorted(t, end_window[0])) if end_window else len(t) - 1, len(t) - 1)
        exit_dr = p_entry + (p_dr[k_end] + R_dr[k_end] @ lever_b) - (p_dr[0] + R0 @ lever_b)
        return (exit_dr - p_exit)[:2]

    # rotate the chord onto the fixes' bearing; iterate for the heading-dependent
    # Earth-rate and lever-arm terms. (Only the bearing is used: the chord's length
    # carries the odometer's scale error and any slip.)
    heading = 0.0
    chord_gnss = p_exit - p_entry
    for _ in range(3):
        chord_dr = misclosure(heading) + chord_gnss[:2]
        heading = float(np.mod(heading + np.arctan2(chord_gnss[0], chord_gnss[1])
                               - np.arctan2(chord_dr[0], chord_dr[1]), 2 * np.pi))
    R0 = R_nb_from_euler(roll, pitch, heading)
    bias = w_mean - R0.T @ omega_ie_n
    g = float(np.linalg.norm(f_mean))
    n_still = max(int(np.sum((run.imu.t_s >= first[0]) & (run.imu.t_s <= first[1]))), 1)
    rate = 1.0 / float(np.median(np.diff(run.imu.t_s)))
    imu = run.config.imu
    level_sigma = float(np.hypot(imu.accel_bias_instability_m_per_s2 / g,
                                 imu.accel_noise_m_per_s2_rthz * np.sqrt(rate / n_still) / g))
    log.info("coarse alignment: roll %.2f deg, pitch %.2f deg, heading %.2f deg",
             *np.degrees(euler_from_R_nb(R0)))
    return Alignment(float(first[1]), R0, bias, max(level_sigma, LEVEL_SIGMA_FLOOR_RAD), HEADING_SIGMA_RAD)
