"""Odometer factors: the wheel's distance increment and the non-holonomic constraint.

Model
-----
The wheel contact point sits at ``lever_b`` (IMU -> wheel, body FRD). Its
velocity relative to the Earth-fixed frame ``n``, resolved in the body, is
``v_w_b = R_nb^T v_n + omega_nb_b x lever_b``. The odometer counts pulses for
the wheel's motion along the odometer axis ``x_o = R_bo e_x`` with
``R_bo = Rz(mount_heading) Ry(mount_pitch)`` (``graphmap.geodesy.R_bo_from_mount``);
the other two odometer axes ``y_o, z_o`` see no motion (non-holonomic constraint).

Between keyframes i and j the body-frame wheel displacement
``w = integral of v_w_b dtau`` follows from the state at i and the IMU samples
in between (preintegration with the accelerometer bias estimate ``b_a_hat``)::

    w = A R_i^T v_i + B R_i^T g_n + c + c_H_ba (b_a - b_a_hat)

    A = int dR(tau)^T dtau          B = int dR(tau)^T tau dtau
    c = int dR(tau)^T dv(tau) dtau + (int omega_nb_b dtau) x lever_b
    dR, dv: rotation and velocity increments preintegrated from i.

The gyro-bias sensitivity of ``A, B, c`` is neglected (an 18 deg/h bias tilts a
1 s increment by 1e-4 rad: a second-order effect on the distance), as is Coriolis
(2 omega_ie x v ~ 4e-5 m/s^2); the change of gravity across the pipe enters through
the corrected specific force (``GraphBuilder``). Measured at the true states of a
noiseless simulated run (tests/graph/test_factors_at_truth.py): distance residual
< 6e-5 m and IMU-point non-holonomic residual < 3e-5 m per 1 s interval.

Factors (calibration variable ``cal = [k, mount_pitch, mount_heading]``)::

    distance:       e = (1 + k) x_o(cal)^T w - z          z = pulses * metres_per_pulse
    non-holonomic:  e = [y_o(cal)^T u, z_o(cal)^T u]      sideways / vertical displacement in the
                                                           odometer frame of the point
                    u = w - lever_term                    the IMU point (default): the probe moves
                                                           along x_o and the IMU sits on its axis
                                                           (graphmap.sim, thesis Eq. 5.53; the EKF's
                                                           default), so in a bend the wheel contact
                                                           has the sideways motion omega x lever
                    u = w                                 the wheel contact (the thesis' Eq. 5.41
                                                           vehicle-frame model, ``at_wheel=True``)

Keys of both: pose X_i (Pose3), velocity V_i (Vector3), bias B_i
(imuBias.ConstantBias, [accelerometer, gyro]), calibration (Vector3).
Tangent orders follow GTSAM: Pose3 [rotation, translation] with a right
perturbation ``R -> R Exp(dtheta)``, ``p -> p + R dt``.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from graphmap.factors._so3 import exp_so3, skew

_E_X = np.array([1.0, 0.0, 0.0])


@dataclass(frozen=True)
class WheelPreintegration:
    """Preintegrated wheel displacement between two keyframes (see module docstring)."""

    dt_s: float
    A: np.ndarray  # (3, 3)
    B: np.ndarray  # (3, 3)
    c: np.ndarray  # (3,)
    c_H_ba: np.ndarray  # (3, 3)
    accel_bias_hat_m_per_s2: np.ndarray  # (3,)
    lever_term: np.ndarray  # (3,) (int omega_nb_b dtau) x lever_b, the part of c due to the lever arm
    dR_end: np.ndarray  # (3, 3) rotation increment over the whole interval (R_i^T R_j)


@dataclass(frozen=True)
class DeltaTrack:
    """Per-sample preintegrated increments from the start of each interval, batched over
    K intervals of up to n samples (row 0 = the keyframe itself; padded rows repeat the end).

    ``R_i dR``, ``v_i + g tau + R_i dv``, ``p_i + v_i tau + g tau^2 / 2 + R_i dp`` give the
    state at ``tau`` after keyframe i (no Coriolis), as ``PreintegratedImuMeasurements.predict``."""

    tau_s: np.ndarray  # (K, n + 1)
    dR: np.ndarray  # (K, n + 1, 3, 3)
    dv: np.ndarray  # (K, n + 1, 3)
    dp: np.ndarray  # (K, n + 1, 3)


def preintegrate_wheel(omega_nb_b_rad_per_s: np.ndarray, f_b_m_per_s2: np.ndarray, dt_s: np.ndarray,
                       lever_b_m: np.ndarray, accel_bias_hat_m_per_s2: np.ndarray,
                       keep_track: bool = False) -> tuple[list[WheelPreintegration], DeltaTrack | None]:
    """Preintegrate K intervals at once.

    omega_nb_b_rad_per_s, f_b_m_per_s2: (K, n, 3) bias-corrected angular rate relative to
    ``n`` (gyro minus gyro bias minus Earth rate in the body) and raw specific force;
    sample m is held over dt_s[:, m] (K, n; zero pads shorter intervals).
    accel_bias_hat_m_per_s2: (K, 3), subtracted from the specific force.
    Integrals of the track use the trapezoid rule (exact for the piecewise-linear dv).
    """
    omega = np.asarray(omega_nb_b_rad_per_s, float)
    f = np.asarray(f_b_m_per_s2, float) - np.asarray(accel_bias_hat_m_per_s2, float)[:, None, :]
    dt = np.asarray(dt_s, float)
    K, n, _ = omega.shape
    dR = np.broadcast_to(np.eye(3), (K, 3, 3)).copy()
    dv = np.zeros((K, 3))
    dp = np.zeros((K, 3))
    dv_H_ba = np.zeros((K, 3, 3))
    A = np.zeros((K, 3, 3))
    B = np.zeros((K, 3, 3))
    c = np.zeros((K, 3))
    c_H_ba = np.zeros((K, 3, 3))
    theta = np.zeros((K, 3))
    tau = np.zeros(K)
    if keep_track:
        tr_tau = np.zeros((K, n + 1))
        tr_R = np.zeros((K, n + 1, 3, 3))
        tr_v = np.zeros((K, n + 1, 3))
        tr_p = np.zeros((K, n + 1, 3))
        tr_R[:, 0] = dR
    step = exp_so3(omega * dt[..., None])  # (K, n, 3, 3): each sample's rotation, all at once
    for m in range(n):
        h = dt[:, m]
        h1 = h[:, None]
        h2 = h[:, None, None]
        dRt0 = np.swapaxes(dR, 1, 2)
        a_n = np.einsum("kij,kj->ki", dR, f[:, m])
        dv1 = dv + a_n * h1
        dp = dp + dv * h1 + 0.5 * a_n * h1 * h1
        dv_H_ba1 = dv_H_ba - dR * h2
        dR1 = dR @ step[:, m]
        dRt1 = np.swapaxes(dR1, 1, 2)
        A += 0.5 * (dRt0 + dRt1) * h2
        B += 0.5 * (dRt0 * tau[:, None, None] + dRt1 * (tau + h)[:, None, None]) * h2
        c += 0.5 * (np.einsum("kij,kj->ki", dRt0, dv) + np.einsum("kij,kj->ki", dRt1, dv1)) * h1
        c_H_ba += 0.5 * (dRt0 @ dv_H_ba + dRt1 @ dv_H_ba1) * h2
        theta += omega[:, m] * h1
        dR, dv, dv_H_ba = dR1, dv1, dv_H_ba1
        tau = tau + h
        if keep_track:
            tr_tau[:, m + 1] = tau
            tr_R[:, m + 1] = dR
            tr_v[:, m + 1] = dv
            tr_p[:, m + 1] = dp
    lever_term = np.cross(theta, np.asarray(lever_b_m, float))
    c = c + lever_term
    ba = np.asarray(accel_bias_hat_m_per_s2, float)
    pre = [WheelPreintegration(float(tau[k]), A[k], B[k], c[k], c_H_ba[k], ba[k].copy(), lever_term[k], dR[k])
           for k in range(K)]
    track = DeltaTrack(tr_tau, tr_R, tr_v, tr_p) if keep_track else None
    return pre, track


# --- the wheel displacement ---------------------------------------------------------
def wheel_displacement(R_nb: np.ndarray, v_n: np.ndarray, b_a: np.ndarray, pre: WheelPreintegration,
                       g_n: np.ndarray):
    """w (3,) and its Jacobians w_H_rot (3x3, body-frame rotation perturbation),
    w_H_v (3x3), w_H_ba (3x3)."""
    v_b = R_nb.T @ v_n
    g_b = R_nb.T @ g_n
    w = pre.A @ v_b + pre.B @ g_b + pre.c + pre.c_H_ba @ (b_a - pre.accel_bias_hat_m_per_s2)
    w_H_rot = pre.A @ skew(v_b) + pre.B @ skew(g_b)
    w_H_v = pre.A @ R_nb.T
    return w, w_H_rot, w_H_v, pre.c_H_ba


def odometer_axes_b(mount_pitch_rad: float, mount_heading_rad: float):
    """Odometer axes x_o, y_o, z_o in the body and their derivatives w.r.t. pitch and heading."""
    sp, cp = np.sin(mount_pitch_rad), np.cos(mount_pitch_rad)
    sh, ch = np.sin(mount_heading_rad), np.cos(mount_heading_rad)
    x_o = np.array([ch * cp, sh * cp, -sp])
    y_o = np.array([-sh, ch, 0.0])
    z_o = np.array([ch * sp, sh * sp, cp])
    x_o_H_p = np.array([-ch * sp, -sh * sp, -cp])
    x_o_H_h = np.array([-sh * cp, ch * cp, 0.0])
    y_o_H_p = np.zeros(3)
    y_o_H_h = np.array([-ch, -sh, 0.0])
    z_o_H_p = np.array([ch * cp, sh * cp, -sp])
    z_o_H_h = np.array([-sh * sp, ch * sp, 0.0])
    return (x_o, y_o, z_o), (x_o_H_p, y_o_H_p, z_o_H_p), (x_o_H_h, y_o_H_h, z_o_H_h)


def _w_only(R_nb, v_n, b_a, pre: WheelPreintegration, g_n):
    """w alone (error-only evaluations: no Jacobians)."""
    return (pre.A @ (R_nb.T @ v_n) + pre.B @ (R_nb.T @ g_n) + pre.c
            + pre.c_H_ba @ (b_a - pre.accel_bias_hat_m_per_s2))


def _x_o(cal):
    sp, cp = np.sin(cal[1]), np.cos(cal[1])
    sh, ch = np.sin(cal[2]), np.cos(cal[2])
    return np.array([ch * cp, sh * cp, -sp])


# --- distance-increment factor --------------------------------------------------------
def distance_error_and_jacobians(R_nb: np.ndarray, v_n: np.ndarray, b_a: np.ndarray, cal: np.ndarray,
                                 pre: WheelPreintegration, g_n: np.ndarray, z_m: float):
    """e (1,) = (1 + k) x_o^T w - z, and e_H_pose (1x6), e_H_v (1x3), e_H_bias (1x6), e_H_cal (1x3)."""
    k, pitch, heading = float(cal[0]), float(cal[1]), float(cal[2])
    w, w_H_rot, w_H_v, w_H_ba = wheel_displacement(R_nb, v_n, b_a, pre, g_n)
    (x_o, _, _), (x_o_H_p, _, _), (x_o_H_h, _, _) = odometer_axes_b(pitch, heading)
    s = 1.0 + k
    d = float(x_o @ w)
    e = np.array([s * d - z_m])
    row = s * x_o
    e_H_pose = np.zeros((1, 6))
    e_H_pose[0, :3] = row @ w_H_rot
    e_H_v = (row @ w_H_v)[None, :]
    e_H_bias = np.zeros((1, 6))
    e_H_bias[0, :3] = row @ w_H_ba
    e_H_cal = np.array([[d, s * float(x_o_H_p @ w), s * float(x_o_H_h @ w)]])
    return e, e_H_pose, e_H_v, e_H_bias, e_H_cal


# --- non-holonomic factor ----------------------------------------------------------------
def nonholonomic_error_and_jacobians(R_nb: np.ndarray, v_n: np.ndarray, b_a: np.ndarray, cal: np.ndarray,
                                     pre: WheelPreintegration, g_n: np.ndarray, at_wheel: bool = False):
    """e (2,) = [y_o^T u, z_o^T u]: the sideways and vertical displacement in the odometer
    frame of the IMU point (u = w - lever_term; default) or of the wheel contact
    (u = w; ``at_wheel``), zero in a pipe; and e_H_pose (2x6), e_H_v (2x3), e_H_bias (2x6),
    e_H_cal (2x3). lever_term is a constant of the preintegration (no state enters it)."""
    pitch, heading = float(cal[1]), float(cal[2])
    w, w_H_rot, w_H_v, w_H_ba = wheel_displacement(R_nb, v_n, b_a, pre, g_n)
    if not at_wheel:
        w = w - pre.lever_term
    (_, y_o, z_o), (_, y_o_H_p, z_o_H_p), (_, y_o_H_h, z_o_H_h) = odometer_axes_b(pitch, heading)
    E = np.vstack([y_o, z_o])
    e = E @ w
    e_H_pose = np.zeros((2, 6))
    e_H_pose[:, :3] = E @ w_H_rot
    e_H_v = E @ w_H_v
    e_H_bias = np.zeros((2, 6))
    e_H_bias[:, :3] = E @ w_H_ba
    e_H_cal = np.column_stack([np.zeros(2), [y_o_H_p @ w, z_o_H_p @ w], [y_o_H_h @ w, z_o_H_h @ w]])
    return e, e_H_pose, e_H_v, e_H_bias, e_H_cal


def _yz_o(cal):
    sp, cp = np.sin(cal[1]), np.cos(cal[1])
    sh, ch = np.sin(cal[2]), np.cos(cal[2])
    return np.array([[-sh, ch, 0.0], [ch * sp, sh * sp, cp]])


# --- many intervals at once (the batch solver) ------------------------------------------
class WheelBatch:
    """The distance and non-holonomic errors and Jacobians of many intervals, evaluated
    in one vectorised numpy pass at one ``gtsam.Values`` (the formulas of
    ``distance_error_and_jacobians`` and ``nonholonomic_error_and_jacobians``; tested
    equal to them).

    A CustomFactor callback costs ~45 us of numpy on its own and ~5 us when it only
    hands out rows computed here. ``prepare(values)`` evaluates every interval; factors
    built with ``batch=`` and ``index=`` then answer from those rows when linearised or
    evaluated at that very object (``values is batch.values``) and compute alone
    otherwise (another solver, another Values). The caller (``graphmap.solvers.lm``)
    prepares each Values right before ``graph.linearize``/``graph.error`` on it; a Values
    changed in place after ``prepare`` must be prepared again.

    ``pose_keys, vel_keys, bias_keys``: keys of keyframe i of interval i (its start)."""

    def __init__(self, pre: list[WheelPreintegration], g_n: np.ndarray, pose_keys, vel_keys, bias_keys,
                 cal_key: int, at_wheel: bool = False):
        self.pose_keys, self.vel_keys, self.bias_keys = list(pose_keys), list(vel_keys), list(bias_keys)
        self.cal_key = cal_key
        self.g_n = np.asarray(g_n, float)
        self.A = np.array([p.A for p in pre]).reshape(-1, 3, 3)
        self.B = np.array([p.B for p in pre]).reshape(-1, 3, 3)
        self.c = np.array([p.c for p in pre]).reshape(-1, 3)
        self.c_H_ba = np.array([p.c_H_ba for p in pre]).reshape(-1, 3, 3)
        self.ba_hat = np.array([p.accel_bias_hat_m_per_s2 for p in pre]).reshape(-1, 3)
        self.offset = np.zeros_like(self.c) if at_wheel else np.array([p.lever_term for p in pre]).reshape(-1, 3)
        self.values: gtsam.Values | None = None

    def __len__(self) -> int:
        return len(self.A)

    def prepare(self, values: gtsam.Values) -> None:
        """Evaluate every interval at ``values`` (kept by reference for the identity check)."""
        poses = [values.atPose3(k) for k in self.pose_keys]
        R = np.array([p.rotation().matrix() for p in poses]).reshape(-1, 3, 3)
        v = np.array([values.atVector(k) for k in self.vel_keys]).reshape(-1, 3)
        b_a = np.array([values.atConstantBias(k).accelerometer() for k in self.bias_keys]).reshape(-1, 3)
        self.distance, self.nonholonomic = self.evaluate(R, v, b_a, values.atVector(self.cal_key))
        self.values = values

    def evaluate(self, R_nb: np.ndarray, v_n: np.ndarray, b_a: np.ndarray, cal: np.ndarray):
        """((predicted distance (K,1), e_H_pose (K,1,6), e_H_v (K,1,3), e_H_bias (K,1,6),
        e_H_cal (K,1,3)), (e_nhc (K,2), e_H_pose (K,2,6), e_H_v (K,2,3), e_H_bias (K,2,6),
        e_H_cal (K,2,3))) at keyframe states R_nb (K,3,3), v_n (K,3), b_a (K,3) and the
        calibration. The distance error is the prediction minus the increment counted."""
        K = len(self.A)
        v_b = np.einsum("kji,kj->ki", R_nb, v_n)
        g_b = np.einsum("kji,j->ki", R_nb, self.g_n)
        w = (np.einsum("kij,kj->ki", self.A, v_b) + np.einsum("kij,kj->ki", self.B, g_b) + self.c
             + np.einsum("kij,kj->ki", self.c_H_ba, b_a - self.ba_hat))
        w_H_rot = self.A @ skew(v_b) + self.B @ skew(g_b)
        w_H_v = self.A @ np.swapaxes(R_nb, 1, 2)
        (x_o, y_o, z_o), (x_o_H_p, y_o_H_p, z_o_H_p), (x_o_H_h, y_o_H_h, z_o_H_h) = odometer_axes_b(cal[1], cal[2])

        s = 1.0 + float(cal[0])
        d = w @ x_o
        row = s * x_o
        d_H_pose = np.zeros((K, 1, 6))
        d_H_pose[:, 0, :3] = np.einsum("i,kij->kj", row, w_H_rot)
        d_H_v = np.einsum("i,kij->kj", row, w_H_v)[:, None, :]
        d_H_bias = np.zeros((K, 1, 6))
        d_H_bias[:, 0, :3] = np.einsum("i,kij->kj", row, self.c_H_ba)
        d_H_cal = np.stack([d, s * (w @ x_o_H_p), s * (w @ x_o_H_h)], axis=-1)[:, None, :]

        u = w - self.offset
        E = np.vstack([y_o, z_o])
        n_H_pose = np.zeros((K, 2, 6))
        n_H_pose[:, :, :3] = np.einsum("ai,kij->kaj", E, w_H_rot)
        n_H_v = np.einsum("ai,kij->kaj", E, w_H_v)
        n_H_bias = np.zeros((K, 2, 6))
        n_H_bias[:, :, :3] = np.einsum("ai,kij->kaj", E, self.c_H_ba)
        n_H_cal = np.zeros((K, 2, 3))
        n_H_cal[:, 0, 1], n_H_cal[:, 1, 1] = u @ y_o_H_p, u @ z_o_H_p
        n_H_cal[:, 0, 2], n_H_cal[:, 1, 2] = u @ y_o_H_h, u @ z_o_H_h
        return ((s * d)[:, None], d_H_pose, d_H_v, d_H_bias, d_H_cal), (u @ E.T, n_H_pose, n_H_v, n_H_bias, n_H_cal)


# --- gtsam wrappers --------------------------------------------------------------------
def _unpack(values: gtsam.Values, keys):
    pose = values.atPose3(keys[0])
    v = values.atVector(keys[1])
    b_a = values.atConstantBias(keys[2]).accelerometer()
    cal = values.atVector(keys[3])
    return pose.rotation().matrix(), v, b_a, cal


def _from_batch(rows, index: int, z: float, H) -> np.ndarray:
    """Error (prediction minus ``z``) and Jacobians of row ``index`` of a WheelBatch result."""
    if H is not None:
        for i in range(4):
            H[i] = rows[i + 1][index]
    return rows[0][index] - z


def distance_factor(pose_key: int, vel_key: int, bias_key: int, cal_key: int, pre: WheelPreintegration,
                    g_n: np.ndarray, z_m: float, noise: gtsam.noiseModel.Base,
                    quantisation_keys: tuple[int, int] | None = None, batch: WheelBatch | None = None,
                    index: int = -1) -> gtsam.CustomFactor:
    """CustomFactor for the distance increment ``z_m`` (pulses x metres per pulse) over ``pre``.

    With ``quantisation_keys`` (q_i, q_j), Vector1 variables holding the fraction of a
    pulse [m] the wheel had travelled beyond the last whole pulse counted at each
    keyframe, the increment is ``z + q_j - q_i`` (``e -= q_j - q_i``): consecutive
    increments then share the read-out error as they do in reality, and the pulses
    over a whole run are exact to one pulse instead of sqrt(K) x mpp / sqrt(6).

    ``batch``, ``index``: this interval's row in a ``WheelBatch`` (same keys and
    preintegration), used when the factor is evaluated at the Values the batch was
    prepared at."""
    keys = [pose_key, vel_key, bias_key, cal_key]
    g_n = np.asarray(g_n, float)
    if quantisation_keys is None:
        def error(this: gtsam.CustomFactor, values: gtsam.Values, H):
            if batch is not None and values is batch.values:
                return _from_batch(batch.distance, index, z_m, H)
            R, v, b_a, cal = _unpack(values, keys)
            if H is None:
                return np.array([(1.0 + cal[0]) * (_x_o(cal) @ _w_only(R, v, b_a, pre, g_n)) - z_m])
            e, *J = distance_error_and_jacobians(R, v, b_a, cal, pre, g_n, z_m)
            if H is not None:
                for i in range(4):
                    H[i] = J[i]
            return e

        return gtsam.CustomFactor(noise, keys, error)

    qi, qj = quantisation_keys
    H_qi, H_qj = np.ones((1, 1)), -np.ones((1, 1))

    def error_q(this: gtsam.CustomFactor, values: gtsam.Values, H):
        z = z_m + values.atVector(qj)[0] - values.atVector(qi)[0]
        if batch is not None and values is batch.values:
            e = _from_batch(batch.distance, index, z, H)
            if H is not None:
                H[4] = H_qi
                H[5] = H_qj
            return e
        R, v, b_a, cal = _unpack(values, keys)
        if H is None:
            return np.array([(1.0 + cal[0]) * (_x_o(cal) @ _w_only(R, v, b_a, pre, g_n)) - z])
        e, *J = distance_error_and_jacobians(R, v, b_a, cal, pre, g_n, z)
        if H is not None:
            for i in range(4):
                H[i] = J[i]
            H[4] = H_qi
            H[5] = H_qj
        return e

    return gtsam.CustomFactor(noise, keys + [qi, qj], error_q)


def nonholonomic_factor(pose_key: int, vel_key: int, bias_key: int, cal_key: int, pre: WheelPreintegration,
                        g_n: np.ndarray, noise: gtsam.noiseModel.Base, at_wheel: bool = False,
                        batch: WheelBatch | None = None, index: int = -1) -> gtsam.CustomFactor:
    """CustomFactor constraining the sideways/vertical displacement in the odometer frame over
    ``pre`` to zero: of the IMU point (default) or of the wheel contact (``at_wheel``).
    ``batch``, ``index``: as for ``distance_factor`` (the batch built with the same
    ``at_wheel``)."""
    keys = [pose_key, vel_key, bias_key, cal_key]
    g_n = np.asarray(g_n, float)
    offset = np.zeros(3) if at_wheel else pre.lever_term

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H):
        if batch is not None and values is batch.values:
            return _from_batch(batch.nonholonomic, index, 0.0, H)
        R, v, b_a, cal = _unpack(values, keys)
        if H is None:
            return _yz_o(cal) @ (_w_only(R, v, b_a, pre, g_n) - offset)
        e, *J = nonholonomic_error_and_jacobians(R, v, b_a, cal, pre, g_n, at_wheel)
        for i in range(4):
            H[i] = J[i]
        return e

    return gtsam.CustomFactor(noise, keys, error)
