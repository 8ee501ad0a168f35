"""Strapdown mechanisation in the local-level geodetic frame (no Kalman code).

Navigation frame
    ``ned``: local level North-East-Down at the *current* position (it moves
    with the probe and rotates with the Earth), as in thesis Section 4.7 and
    Groves (2013) Section 5.4. Position is geodetic latitude, longitude [rad] and
    ellipsoidal height [m]; attitude is ``R_ned_b`` (NED <- FRD body), velocity
    ``v_ned_m_per_s`` is the velocity of the body relative to the Earth, resolved
    in NED. Conversion to the run's Earth-fixed ENU ``LocalFrame`` happens only at
    output (``graphmap.ekf.filters``).

Equations (thesis Eq. 4.16-4.32; the extraction lost the symbols, these are
Groves' Eq. 5.44-5.56 which the thesis follows)
    omega_ie_ned = w_ie [cos L, 0, -sin L]                              (4.17)
    omega_en_ned = [v_E / (R_E + h), -v_N / (R_N + h), -v_E tan L / (R_E + h)] (4.18)
    dR_ned_b/dt = R_ned_b [omega_ib_b x] - [(omega_ie + omega_en) x] R_ned_b   (4.19-4.23)
    dv_ned/dt = R_ned_b f_b + g_ned - (2 omega_ie + omega_en) x v_ned        (4.28)
    dL/dt = v_N / (R_N + h), dlambda/dt = v_E / ((R_E + h) cos L), dh/dt = -v_D (4.30-4.32)
with R_N, R_E the meridian and transverse radii of curvature and g_ned = [0, 0, g]
WGS84 normal gravity (gravitation plus centrifugal, ``graphmap.geodesy``).

Discretisation
    The IMU samples are taken as instantaneous readings; the interval between
    samples j and j+1 uses their mean (trapezoid). Within one call (a block of at
    most a few seconds) the frame rate omega_in = omega_ie + omega_en and gravity
    are held at the block's start (they change by < 1e-7 relative over the 0.3 m a
    pipe probe moves in a second). The body increments are exact rotation vectors,
    chained by a parallel prefix product; then
    ``R_k = exp(-[omega_in x] tau_k) R_0 B_k`` is exact for a constant frame rate.
    Velocity uses the mean attitude over the sample interval; the Coriolis term is
    evaluated on a first pass of the velocity (its size is 2 w_ie v ~ 5e-5 m/s^2).
    Position is integrated by the trapezoid in metres and converted with the radii
    at the block start. Everything is vectorised over the block: no per-sample
    Python loop.

Time reversal (the backward filter)
    Integrating backwards in time is the same mechanisation fed with negated
    gyro readings, an Earth rate of ``-w_ie`` and the velocity negated (see
    ``EarthModel.reversed``): with tau = -t and u = -v, dR/dtau = R[(-omega_ib) x]
    - [(-omega_ie + omega_en(u)) x] R and du/dtau = R f + g - (2(-omega_ie) +
    omega_en(u)) x u, while the centrifugal part of g is even in w_ie.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphmap.geodesy import EARTH_RATE_RAD_PER_S, WGS84_A_M, WGS84_E2, normal_gravity_m_per_s2


@dataclass(frozen=True)
class EarthModel:
    """The Earth's rotation as the mechanisation sees it (sign -1 for reversed time)."""

    earth_rate_rad_per_s: float = EARTH_RATE_RAD_PER_S

    def reversed(self) -> "EarthModel":
        return EarthModel(-self.earth_rate_rad_per_s)


@dataclass(frozen=True)
class NavState:
    """Nominal navigation state at one epoch."""

    t_s: float
    lat_rad: float
    lon_rad: float
    h_m: float
    v_ned_m_per_s: np.ndarray  # (3,)
    R_ned_b: np.ndarray  # (3, 3) NED <- FRD body


@dataclass(frozen=True)
class NavBlock:
    """The nominal states at the end of each sample interval of one block (K samples)."""

    t_s: np.ndarray  # (K,)
    lat_rad: np.ndarray  # (K,)
    lon_rad: np.ndarray  # (K,)
    h_m: np.ndarray  # (K,)
    v_ned_m_per_s: np.ndarray  # (K, 3)
    R_ned_b: np.ndarray  # (K, 3, 3)
    f_ned_m_per_s2: np.ndarray  # (K, 3) specific force resolved in NED over each interval
    omega_ib_b_rad_per_s: np.ndarray  # (K, 3) mean corrected angular rate over each interval
    omega_in_ned_rad_per_s: np.ndarray  # (3,) frame rate used for the block

    def state(self, k: int = -1) -> NavState:
        return NavState(float(self.t_s[k]), float(self.lat_rad[k]), float(self.lon_rad[k]),
                        float(self.h_m[k]), self.v_ned_m_per_s[k].copy(), self.R_ned_b[k].copy())


# --- Earth geometry and fields -------------------------------------------------
def radii_of_curvature_m(lat_rad: float) -> tuple[float, float]:
    """Meridian (R_N) and transverse (R_E) radii of curvature of the WGS84 ellipsoid."""
    s2 = np.sin(lat_rad) ** 2
    d = 1.0 - WGS84_E2 * s2
    return WGS84_A_M * (1.0 - WGS84_E2) / d**1.5, WGS84_A_M / np.sqrt(d)


def earth_rate_ned(lat_rad: float, earth: EarthModel) -> np.ndarray:
    """omega_ie resolved in NED (Eq. 4.17)."""
    return earth.earth_rate_rad_per_s * np.array([np.cos(lat_rad), 0.0, -np.sin(lat_rad)])


def transport_rate_ned(lat_rad: float, h_m: float, v_ned: np.ndarray) -> np.ndarray:
    """omega_en resolved in NED (Eq. 4.18)."""
    r_n, r_e = radii_of_curvature_m(lat_rad)
    return np.array([v_ned[1] / (r_e + h_m), -v_ned[0] / (r_n + h_m),
                     -v_ned[1] * np.tan(lat_rad) / (r_e + h_m)])


def gravity_ned(lat_rad: float, h_m: float) -> np.ndarray:
    """Normal gravity vector [0, 0, g] in NED (down positive)."""
    return np.array([0.0, 0.0, float(normal_gravity_m_per_s2(np.degrees(lat_rad), h_m))])


# --- rotations -------------------------------------------------------------------
def skew(v: np.ndarray) -> np.ndarray:
    """[v x]: skew(v) @ w == cross(v, w)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rotvec_to_matrix(phi: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, batched: phi (..., 3) -> exp([phi x]) (..., 3, 3)."""
    phi = np.asarray(phi, float)
    theta2 = np.sum(phi * phi, axis=-1)
    theta = np.sqrt(theta2)
    small = theta2 < 1e-12
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    x, y, z = phi[..., 0], phi[..., 1], phi[..., 2]
    K = np.zeros(phi.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -z, y, -x
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = z, -y, x
    eye = np.broadcast_to(np.eye(3), K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Inverse of ``rotvec_to_matrix`` for rotations by less than pi, batched."""
    R = np.asarray(R, float)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], axis=-1) / 2.0
    s = np.linalg.norm(w, axis=-1)
    c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arctan2(s, c)
    scale = np.where(s < 1e-12, 1.0 + theta**2 / 6.0, theta / np.where(s < 1e-12, 1.0, s))
    return w * scale[..., None]


def prefix_product(mats: np.ndarray) -> np.ndarray:
    """Running products M_0, M_0 M_1, ..., M_0 ... M_{K-1} of (K, 3, 3) matrices by a
    Hillis-Steele scan: log2(K) batched matrix products instead of K Python steps."""
    out = np.array(mats, float, copy=True)
    step = 1
    while step < len(out):
        out[step:] = out[:-step] @ out[step:]
        step *= 2
    return out


# --- the mechanisation -----------------------------------------------------------
def propagate(state: NavState, t_s: np.ndarray, omega_ib_b: np.ndarray, f_b: np.ndarray,
              earth: EarthModel = EarthModel()) -> NavBlock:
    """Integrate from ``state`` (at ``t_s[0]``) over the IMU samples ``t_s[0..K]``.

    ``omega_ib_b`` [rad/s] and ``f_b`` [m/s^2] are (K+1, 3) bias-corrected readings at
    ``t_s`` (K+1,). Returns the K states at ``t_s[1:]``.
    """
    t_s = np.asarray(t_s, float)
    dt = np.diff(t_s)
    omega_mean = 0.5 * (omega_ib_b[1:] + omega_ib_b[:-1])
    f_mean = 0.5 * (f_b[1:] + f_b[:-1])
    tau = np.cumsum(dt)

    lat0, h0, v0, R0 = state.lat_rad, state.h_m, state.v_ned_m_per_s, state.R_ned_b
    omega_ie = earth_rate_ned(lat0, earth)
    omega_en = transport_rate_ned(lat0, h0, v0)
    omega_in = omega_ie + omega_en

    # attitude: R_k = exp(-[omega_in x] tau_k) R_0 B_k
    B = prefix_product(rotvec_to_matrix(omega_mean * dt[:, None]))
    frame_rot = rotvec_to_matrix(-tau[:, None] * omega_in)
    R = frame_rot @ (R0 @ B)

    # velocity: specific force with the mean attitude of each interval, gravity, Coriolis
    R_prev = np.concatenate([R0[None], R[:-1]])
    f_ned = np.einsum("kij,kj->ki", 0.5 * (R_prev + R), f_mean)
    accel = f_ned + gravity_ned(lat0, h0)
    v_first = v0 + np.cumsum(accel * dt[:, None], axis=0)
    v_mid = 0.5 * (np.concatenate([v0[None], v_first[:-1]]) + v_first)
    coriolis = -np.cross(2.0 * omega_ie + omega_en, v_mid)
    v = v0 + np.cumsum((accel + coriolis) * dt[:, None], axis=0)

    # position: trapezoid in metres, then to geodetic with the radii at the block start
    v_prev = np.concatenate([v0[None], v[:-1]])
    dp = np.cumsum(0.5 * (v_prev + v) * dt[:, None], axis=0)
    r_n, r_e = radii_of_curvature_m(lat0)
    lat = lat0 + dp[:, 0] / (r_n + h0)
    lon = state.lon_rad + dp[:, 1] / ((r_e + h0) * np.cos(lat0))
    h = h0 - dp[:, 2]
    return NavBlock(t_s[1:], lat, lon, h, v, R, f_ned, omega_mean, omega_in)


def ideal_imu(R_ned_b: np.ndarray, lat_rad: float, h_m: float,
              earth: EarthModel = EarthModel()) -> tuple[np.ndarray, np.ndarray]:
    """Readings of a perfect IMU standing still with attitude R_ned_b:
    omega_ib_b = R_ned_b^T omega_ie_ned and f_b = -R_ned_b^T g_ned."""
    return R_ned_b.T @ earth_rate_ned(lat_rad, earth), -R_ned_b.T @ gravity_ned(lat_rad, h_m)
