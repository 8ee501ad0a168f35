"""Error-state model of the EKF family: pure functions, no state, no I/O.

Error state (Groves 2013, Section 14.2; thesis Eq. 5.26 and 5.52, here in the
local-level NED frame rather than the thesis' ECEF)::

    x = [psi (3), dv (3), dp (3), b_a (3), b_g (3) | mount_pitch, mount_heading | dk | dq]
         0:3      3:6     6:9     9:12     12:15     15           16              17   18

``psi``  attitude error, estimate minus truth: ``R_true = exp(-[psi x]) R_est``
         (to first order ``(I - [psi x]) R_est``, the thesis listing's correction);
``dv``   velocity error, estimate minus truth, NED [m/s];
``dp``   position error, estimate minus truth, NED metres (north, east, down);
``b_a``, ``b_g``  residual accelerometer and gyro biases, truth minus estimate:
         the corrected readings are ``f_est = f_true + b_a`` and
         ``omega_est = omega_true + b_g``; after an update the estimate is
         increased by them (as in the listing: ``est_IMU_bias += x(10:15)``);
mount    odometer mount pitch and heading [rad], truth minus estimate
         (``R_bo = Rz(mount_heading) Ry(mount_pitch)``,
         ``graphmap.geodesy.R_bo_from_mount``).
``dk``   odometer scale error, truth minus estimate (measured = (1 + k) true;
         ``k_true = k_est + dk``). The tightly coupled variants carry it (18 states);
         the odometer speed is corrected by the nominal k, ``z = z_raw / (1 + k_est)``,
         and ``dk`` models what that correction leaves (``odometer_model``).
``dq``   pulse quantisation: the wheel distance turned but not yet counted at the
         latest odometer update, ``q = s_wheel - count x metres_per_pulse`` in
         [0, mpp), truth minus estimate (prior mean mpp/2, sigma mpp / sqrt(12)).
         An interval's counted distance is ``ds_wheel + q_start - q_end``; with
         q_start a state, the counted distances of a pass sum to the wheel's
         distance within one pulse instead of a random walk of independent speed
         errors, which is what lets the end fixes determine k (the factor graph's
         quantisation states, ``GraphOptions.odometer_quantisation``). At each
         odometer update q_end joins the state, the update is made and q_start is
         marginalised out (``graphmap.ekf.filters``).

Measurement convention: a measurement z of the true state is modelled as
``z = h(nominal) + H x + noise``; the Kalman correction x then restores the truth
with ``inject``. ``H`` is therefore d h(inject(nominal, x)) / dx at x = 0, which
the tests check by finite differences.

System model (thesis Eq. 4.33-4.35 and 5.27-5.39; reconstructed from Groves
Eq. 14.64-14.72 for the local navigation frame)::

    psi'  = -[omega_in x] psi + F12 dv + R_ned_b b_g
    dv'   = -[f_ned x] psi - [(2 omega_ie + omega_en) x] dv + F23 dp + R_ned_b b_a
    dp'   = dv
    b'    = -b / tau + w_b          (first-order Gauss-Markov)
    mount' = 0, dk' = 0             (random constants)

F12 is the transport-rate sensitivity to velocity (Groves Eq. 14.65, rows
divided by the radii). F23 only keeps the vertical gravity gradient
2 g / r_geocentric (Groves Eq. 14.71) acting on dp_down; the position
sensitivities of Earth and transport rates (< 1e-11 1/(m s)) are neglected.
"""

from __future__ import annotations

import numpy as np

from graphmap.ekf.mechanisation import (EarthModel, earth_rate_ned, radii_of_curvature_m,
                                        rotvec_to_matrix, skew, transport_rate_ned)

ATT = slice(0, 3)
VEL = slice(3, 6)
POS = slice(6, 9)
BA = slice(9, 12)
BG = slice(12, 15)
MOUNT = slice(15, 17)
SCALE = 17
QUANT = 18
N_NAV = 15
N_MOUNT = 17
N_SCALE = 18
N_QUANT = 19


# --- system model ---------------------------------------------------------------
def system_matrix(R_ned_b: np.ndarray, f_ned: np.ndarray, v_ned: np.ndarray, lat_rad: float,
                  h_m: float, gravity_m_per_s2: float, bias_tau_s: float, n_states: int,
                  earth: EarthModel = EarthModel()) -> np.ndarray:
    """Continuous-time error dynamics F (n_states x n_states), x' = F x + G w."""
    r_n, r_e = radii_of_curvature_m(lat_rad)
    omega_ie = earth_rate_ned(lat_rad, earth)
    omega_en = transport_rate_ned(lat_rad, h_m, v_ned)
    F = np.zeros((n_states, n_states))
    F[ATT, ATT] = -skew(omega_ie + omega_en)
    # psi' = -omega_in x psi - d(omega_en) + R b_g; d(omega_en)/dv (Groves Eq. 14.64)
    F[ATT, VEL] = np.array([[0.0, -1.0 / (r_e + h_m), 0.0],
                            [1.0 / (r_n + h_m), 0.0, 0.0],
                            [0.0, np.tan(lat_rad) / (r_e + h_m), 0.0]])
    F[ATT, BG] = R_ned_b
    F[VEL, ATT] = -skew(f_ned)
    F[VEL, VEL] = -skew(2.0 * omega_ie + omega_en)
    r_geocentric = np.sqrt(r_n * r_e)
    F[5, 8] = 2.0 * gravity_m_per_s2 / r_geocentric
    F[VEL, BA] = R_ned_b
    F[POS, VEL] = np.eye(3)
    F[BA, BA] = -np.eye(3) / bias_tau_s
    F[BG, BG] = -np.eye(3) / bias_tau_s
    return F


def process_noise_psd(gyro_noise_rad_per_s_rthz: float, accel_noise_m_per_s2_rthz: float,
                      gyro_bias_sigma_rad_per_s: float, accel_bias_sigma_m_per_s2: float,
                      bias_tau_s: float, n_states: int) -> np.ndarray:
    """Diagonal of the continuous process-noise PSD, already mapped through G.

    Angle and velocity random walk are isotropic, so R_ned_b S R_ned_b^T = S. The
    Gauss-Markov driving PSD is 2 sigma^2 / tau, which keeps the stationary sigma at
    the bias instability (the thesis listing uses sigma^2 / tau, half of it)."""
    q = np.zeros(n_states)
    q[ATT] = gyro_noise_rad_per_s_rthz**2
    q[VEL] = accel_noise_m_per_s2_rthz**2
    q[BA] = 2.0 * accel_bias_sigma_m_per_s2**2 / bias_tau_s
    q[BG] = 2.0 * gyro_bias_sigma_rad_per_s**2 / bias_tau_s
    return q


def discretise(F: np.ndarray, q_psd: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition matrix to second order, Phi = I + F dt + (F dt)^2 / 2, and the
    trapezoidal discrete noise Q_d = (Phi Q Phi^T + Q) dt / 2 with Q = diag(q_psd)
    (the thesis listing's P = Phi (P + Q/2) Phi^T + Q/2, Groves Eq. 3.46)."""
    Fdt = F * dt_s
    phi = np.eye(len(F)) + Fdt + 0.5 * (Fdt @ Fdt)
    q = q_psd * dt_s
    Qd = 0.5 * ((phi * q) @ phi.T + np.diag(q))
    return phi, Qd


# --- injecting an error state (defines the meaning of x) ------------------------------
def inject_attitude(R_ned_b: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Truth from an estimate and its attitude error: exp(-[psi x]) R_est."""
    return rotvec_to_matrix(-np.asarray(psi, float)) @ R_ned_b


def mount_rotation(mount_pitch_rad: float, mount_heading_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R_bo = Rz(heading) Ry(pitch) and its derivatives w.r.t. pitch and heading."""
    cp, sp = np.cos(mount_pitch_rad), np.sin(mount_pitch_rad)
    ch, sh = np.cos(mount_heading_rad), np.sin(mount_heading_rad)
    Rz = np.array([[ch, -sh, 0.0], [sh, ch, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    dRz = np.array([[-sh, -ch, 0.0], [ch, -sh, 0.0], [0.0, 0.0, 0.0]])
    dRy = np.array([[-sp, 0.0, cp], [0.0, 0.0, 0.0], [-cp, 0.0, -sp]])
    return Rz @ Ry, Rz @ dRy, dRz @ Ry


# --- odometer --------------------------------------------------------------------
def wheel_velocity_b(R_ned_b: np.ndarray, v_ned: np.ndarray, omega_ib_b: np.ndarray,
                     omega_in_ned: np.ndarray, lever_b: np.ndarray) -> np.ndarray:
    """Velocity of the wheel contact resolved in the body frame (thesis Eq. 5.44, 5.24):
    R_ned_b^T v_ned + omega_nb_b x lever_b with omega_nb_b = omega_ib_b - R^T omega_in."""
    omega_nb = omega_ib_b - R_ned_b.T @ omega_in_ned
    return R_ned_b.T @ v_ned + np.cross(omega_nb, lever_b)


def odometer_model(R_ned_b: np.ndarray, v_ned: np.ndarray, omega_ib_b: np.ndarray,
                   omega_in_ned: np.ndarray, lever_b: np.ndarray, n_states: int,
                   mount_rad: tuple[float, float] = (0.0, 0.0),
                   nhc_at_wheel: bool = False, scale_error: float = 0.0,
                   interval_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Predicted odometer measurement ``[v_odo, 0, 0]`` and its H (3 x n_states).

    Row 0, the odometer speed: the wheel-contact velocity (lever-arm compensated,
    Eq. 5.44) along the odometer axis ``x_o = R_bo e_x`` (graphmap's convention,
    ``R_bo = Rz(mount_heading) Ry(mount_pitch)``; thesis Eq. 5.49-5.54). Rows 1-2,
    the non-holonomic constraints (zero sideways and vertical velocity):

    * ``nhc_at_wheel=False`` (default): of the IMU point, across the odometer
      frame's x axis: ``y_o . v_b = z_o . v_b = 0``. The probe (whose axes the
      odometer frame is) moves along the pipe and the IMU point is on its axis, so
      the IMU track is the centreline (``graphmap.results``); the IMU's own x axis
      is tilted from the direction of travel by the mount angles (thesis Eq. 5.49-5.53,
      graphmap.sim). In a bend the wheel contact then has the sideways velocity
      omega x lever, which this form allows.
    * ``nhc_at_wheel=True``: of the wheel contact, in the odometer frame, i.e. the
      whole wheel velocity is ``R_bo [v_odo, 0, 0]`` as in thesis Eq. 5.41-5.53.

    With ``n_states = 15`` (loosely coupled) the mount is fixed at ``mount_rad``
    (zero: the body axes); with 17 the mount pitch and heading are states.

    With 18 states the odometer scale error is one too (``SCALE``). The measured speed
    is ``(1 + k_true)`` times the wheel's forward speed; the filter divides it by
    ``1 + scale_error`` (the nominal k), so the corrected speed is
    ``h_0 (1 + k_true) / (1 + k_est) = h_0 (1 + dk / (1 + k_est))``: row 0's column is
    ``h_0 / (1 + k_est)``, exact (the correction is linear in dk). The
    non-holonomic rows do not see k (a zero velocity scaled is still zero).

    With 19 states the pulse quantisation q at the start of the interval is one too
    (``QUANT``): the speed is the counted distance over ``interval_s``, which holds
    ``+q_start``, so row 0's column is ``1 / (interval_s (1 + k_est))`` (h excludes the
    quantisation terms; the caller adds them, and q_end's column, the negative of it)."""
    R_bo, dR_dpitch, dR_dheading = mount_rotation(*mount_rad)
    u_b = wheel_velocity_b(R_ned_b, v_ned, omega_ib_b, omega_in_ned, lever_b)
    Ct = R_ned_b.T
    # truth: R^T -> R^T (I + [psi x]); v -> v - dv; omega_ib -> omega_ib - b_g
    u_H_psi = -Ct @ skew(v_ned) - skew(lever_b) @ Ct @ skew(omega_in_ned)
    u_H_v = -Ct
    u_H_bg = skew(lever_b)
    H = np.zeros((3, n_states))
    if nhc_at_wheel:
        rows, h = R_bo.T, R_bo.T @ u_b
        H[:, ATT], H[:, VEL], H[:, BG] = rows @ u_H_psi, rows @ u_H_v, rows @ u_H_bg
        if n_states > N_NAV:
            H[:, 15] = dR_dpitch.T @ u_b
            H[:, 16] = dR_dheading.T @ u_b
        if n_states > N_MOUNT:
            H[0, SCALE] = h[0] / (1.0 + scale_error)
        if n_states > N_SCALE:
            H[0, QUANT] = 1.0 / (interval_s * (1.0 + scale_error))
        return h, H
    x_o = R_bo[:, 0]
    v_b = Ct @ v_ned
    h = np.concatenate([[x_o @ u_b], R_bo[:, 1:].T @ v_b])
    H[0, ATT], H[0, VEL], H[0, BG] = x_o @ u_H_psi, x_o @ u_H_v, x_o @ u_H_bg
    H[1:, ATT] = R_bo[:, 1:].T @ (-Ct @ skew(v_ned))
    H[1:, VEL] = -R_bo[:, 1:].T @ Ct
    if n_states > N_NAV:
        H[:, 15] = np.concatenate([[dR_dpitch[:, 0] @ u_b], dR_dpitch[:, 1:].T @ v_b])
        H[:, 16] = np.concatenate([[dR_dheading[:, 0] @ u_b], dR_dheading[:, 1:].T @ v_b])
    if n_states > N_MOUNT:
        H[0, SCALE] = h[0] / (1.0 + scale_error)
    if n_states > N_SCALE:
        H[0, QUANT] = 1.0 / (interval_s * (1.0 + scale_error))
    return h, H


def odometer_prediction(R_ned_b: np.ndarray, v_ned: np.ndarray, omega_ib_b: np.ndarray,
                        omega_in_ned: np.ndarray, lever_b: np.ndarray, mount_rad: tuple[float, float],
                        nhc_at_wheel: bool = False) -> np.ndarray:
    """``odometer_model``'s prediction h, batched over K epochs: (K, 3, 3), (K, 3),
    (K, 3) -> (K, 3)."""
    R_bo = mount_rotation(*mount_rad)[0]
    R_T = np.swapaxes(R_ned_b, -1, -2)
    v_b = np.einsum("kij,kj->ki", R_T, v_ned)
    u_b = v_b + np.cross(omega_ib_b - R_T @ omega_in_ned, lever_b)
    if nhc_at_wheel:
        return u_b @ R_bo
    return np.column_stack([u_b @ R_bo[:, 0], v_b @ R_bo[:, 1:]])


def zupt_model(v_ned: np.ndarray, n_states: int) -> tuple[np.ndarray, np.ndarray]:
    """Zero-velocity update: h = v_ned, H = -I on dv."""
    H = np.zeros((3, n_states))
    H[:, VEL] = -np.eye(3)
    return np.asarray(v_ned, float).copy(), H


def gnss_position_model(R_ned_b: np.ndarray, lever_b: np.ndarray, n_states: int) -> tuple[np.ndarray, np.ndarray]:
    """Position of the GNSS point relative to the nominal IMU position, NED metres:
    h = R_ned_b lever_b; H = [[(R lever) x], 0, -I, 0 ...]. The caller forms the
    residual as (fix - nominal IMU position, in NED metres) - h."""
    arm = R_ned_b @ np.asarray(lever_b, float)
    H = np.zeros((3, n_states))
    H[:, ATT] = skew(arm)
    H[:, POS] = -np.eye(3)
    return arm, H


def ned_offset_m(lat_rad: float, lon_rad: float, h_m: float,
                 lat_ref_rad: float, lon_ref_rad: float, h_ref_m: float) -> np.ndarray:
    """NED metres of a point relative to a nearby reference (curvilinear, first order)."""
    r_n, r_e = radii_of_curvature_m(lat_ref_rad)
    return np.array([(lat_rad - lat_ref_rad) * (r_n + h_ref_m),
                     (lon_rad - lon_ref_rad) * (r_e + h_ref_m) * np.cos(lat_ref_rad),
                     -(h_m - h_ref_m)])
