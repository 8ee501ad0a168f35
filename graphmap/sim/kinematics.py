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

A probe is shorter than the pipe is wide is round: within the clearance its axis
pitches and yaws against the pipe's while it moves along the pipe (``ProbeTilt``,
a function of chainage). Then ``R_no = R_pipe R_tilt`` and the probe's velocity has a
small sideways / vertical component in its own frame: what a non-holonomic constraint
that assumes none gets wrong in the field.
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


@dataclass(frozen=True)
class ProbeTilt:
    """The probe's axis against the pipe's, pitch and yaw (about the probe's y and z),
    each a sum of sinusoids in chainage: ``a(s) = sum_i amp_i sin(2 pi s / lambda_i + phase_i)``.
    ``draw`` gives each angle a 1-sigma of ``sigma_rad`` over wavelengths spread
    log-uniformly about ``wavelength_m`` (x0.5 to x2): smooth, bounded, and varying along
    the pass, so a constant mount misalignment cannot absorb it."""

    amp_rad: np.ndarray  # (2, n) pitch, yaw
    wavelength_m: np.ndarray  # (2, n)
    phase_rad: np.ndarray  # (2, n)

    @staticmethod
    def draw(sigma_rad: float, wavelength_m: float, rng: np.random.Generator, n: int = 6) -> "ProbeTilt":
        lam = wavelength_m * np.exp(rng.uniform(np.log(0.5), np.log(2.0), (2, n)))
        return ProbeTilt(np.full((2, n), sigma_rad * np.sqrt(2.0 / n)), lam, rng.uniform(0, 2 * np.pi, (2, n)))

    def angles(self, s_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(angles (N, 2) [pitch, yaw], their derivatives d/ds (N, 2)) at chainages s."""
        k = 2 * np.pi / self.wavelength_m  # (2, n)
        arg = np.asarray(s_m, float)[:, None, None] * k + self.phase_rad  # (N, 2, n)
        return np.sum(self.amp_rad * np.sin(arg), axis=2), np.sum(self.amp_rad * k * np.cos(arg), axis=2)


def _tilt_rotation(pitch: np.ndarray, yaw: np.ndarray, pitch_rate: np.ndarray,
                   yaw_rate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R_tilt = Rz(yaw) Ry(pitch) (probe from pipe frame, FRD axes) and its body rate
    R_tilt^T d/dt R_tilt = Ry(pitch)^T [0, 0, yaw_rate] + [0, pitch_rate, 0]."""
    cp, sp, cy, sy = np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    R = np.empty(np.shape(pitch) + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = -sy
    R[..., 0, 2] = cy * sp
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = cy
    R[..., 1, 2] = sy * sp
    R[..., 2, 0] = -sp
    R[..., 2, 1] = 0.0
    R[..., 2, 2] = cp
    omega = np.stack([-sp * yaw_rate, pitch_rate, cp * yaw_rate], axis=-1)
    return R, omega


def true_states(pipe: PipeGeometry, motion: Motion, t_s: np.ndarray, mount_pitch_rad: float = 0.0,
                mount_heading_rad: float = 0.0, tilt: ProbeTilt | None = None) -> TrueStates:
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
    if tilt is not None:  # the probe's axis against the pipe's (ProbeTilt)
        ang, dang = tilt.angles(s)
        R_t, omega_t = _tilt_rotation(ang[:, 0], ang[:, 1], dang[:, 0] * sdot, dang[:, 1] * sdot)
        R_no = R_no @ R_t
        omega_no_o = np.einsum("nji,nj->ni", R_t, omega_no_o) + omega_t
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
