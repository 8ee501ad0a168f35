"""True kinematics of the IMU and exact inertial measurements.

The navigation frame ``n`` is the Earth-fixed ENU tangent plane at the site. In
it the IMU's motion obeys exactly (Groves 2013, Eq. 5.36 with n Earth-fixed):

    d v_n / dt = R_nb f_b + g_n(p_n) - 2 omega_ie_n x v_n
    d R_nb / dt = R_nb [omega_nb_b x],  omega_ib_b = omega_nb_b + R_nb^T omega_ie_n

where ``g_n(p_n)`` is normal gravity (gravitation plus centrifugal) at the point
itself, direction along its own ellipsoid normal.

The probe (the odometer frame ``o``: its wheels roll along the pipe) has x along
the pipe tangent and rolls about it as a function of time. The IMU is fixed in
the probe with the mount misalignment (thesis Section 5.4, Eq. 5.53):
``R_nb = R_no R_bo^T`` with ``R_bo = R_bo_from_mount(pitch, heading)``, so the IMU's
own x axis is tilted from the direction of travel by the mount angles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphmap.geodesy import LocalFrame, R_ENU_FROM_NED, R_bo_from_mount, euler_from_R_nb
from graphmap.sim.motion import Motion
from graphmap.sim.pipe import PipeGeometry


@dataclass(frozen=True)
class TrueStates:
    t_s: np.ndarray
    chainage_m: np.ndarray
    p_n_m: np.ndarray
    v_n_m_per_s: np.ndarray
    a_n_m_per_s2: np.ndarray
    R_nb: np.ndarray  # (N, 3, 3) IMU body
    rph_rad: np.ndarray  # roll, pitch, heading of the IMU body (FRD w.r.t. NED of n)
    omega_nb_b_rad_per_s: np.ndarray


def true_states(pipe: PipeGeometry, motion: Motion, t_s: np.ndarray, mount_pitch_rad: float = 0.0,
                mount_heading_rad: float = 0.0) -> TrueStates:
    s, sdot, sddot = motion.chainage(t_s)
    heading, pitch, dheading, dpitch = pipe.angles(s)
    roll, roll_rate = motion.roll(t_s)
    d, dd = pipe.tangent_and_derivative(s)
    p = pipe.position(s)
    v = d * sdot[:, None]
    a = d * sddot[:, None] + dd * (sdot**2)[:, None]
    R_no = R_nb_from_rph(roll, pitch, heading)  # the probe (odometer) frame
    # Euler-rate kinematics for z-y-x angles (Titterton & Weston Eq. 3.53)
    hdot, pdot = dheading * sdot, dpitch * sdot
    omega_no_o = np.stack([
        roll_rate - hdot * np.sin(pitch),
        pdot * np.cos(roll) + hdot * np.sin(roll) * np.cos(pitch),
        -pdot * np.sin(roll) + hdot * np.cos(roll) * np.cos(pitch),
    ], axis=-1)
    R_bo = R_bo_from_mount(mount_pitch_rad, mount_heading_rad)
    R = R_no @ R_bo.T
    omega = omega_no_o @ R_bo.T  # omega_nb_b = R_bo omega_no_o (R_bo is constant; v_b = R_bo v_o)
    return TrueStates(np.asarray(t_s, float), s, p, v, a, R, euler_from_R_nb(R), omega)


def R_nb_from_rph(roll, pitch, heading) -> np.ndarray:
    """Vectorised ENU <- FRD from roll, pitch, heading arrays (N,) -> (N, 3, 3)."""
    cr, sr, cp, sp, ch, sh = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(heading), np.sin(heading)
    R_ned = np.empty(np.shape(roll) + (3, 3))
    R_ned[..., 0, 0] = cp * ch
    R_ned[..., 0, 1] = sr * sp * ch - cr * sh
    R_ned[..., 0, 2] = cr * sp * ch + sr * sh
    R_ned[..., 1, 0] = cp * sh
    R_ned[..., 1, 1] = sr * sp * sh + cr * ch
    R_ned[..., 1, 2] = cr * sp * sh - sr * ch
    R_ned[..., 2, 0] = -sp
    R_ned[..., 2, 1] = sr * cp
    R_ned[..., 2, 2] = cr * cp
    return R_ENU_FROM_NED @ R_ned


def exact_imu(states: TrueStates, frame: LocalFrame) -> tuple[np.ndarray, np.ndarray]:
    """Error-free (omega_ib_b, f_b) at each epoch."""
    omega_ie_n = frame.earth_rate_n_rad_per_s
    g_n = frame.gravity_at_n(states.p_n_m)
    f_n = states.a_n_m_per_s2 - g_n + 2.0 * np.cross(omega_ie_n, states.v_n_m_per_s)
    R_T = np.swapaxes(states.R_nb, -1, -2)
    f_b = np.einsum("nij,nj->ni", R_T, f_n)
    omega_ib_b = states.omega_nb_b_rad_per_s + R_T @ omega_ie_n
    return omega_ib_b, f_b
