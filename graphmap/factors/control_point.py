"""Position fix of the GNSS point at an instant between keyframes (control points).

A control point is surveyed where the probe passed it at time ``t``, generally
between keyframes i and i+1. With ``tau = t - t_i`` and the IMU increments
``dR, dp`` preintegrated from keyframe i to ``t`` (``ImuDelta``; nominal biases,
no Coriolis: tau is under one keyframe interval), the GNSS point at ``t`` is::

    p(t) = p_i + v_i tau + g tau^2 / 2 + R_i (dp + dR lever_b)
    e = p(t) - p_meas                                           (3,)

    e_H_pose = [ -R_i [dp + dR lever_b]x ,  R_i ]     e_H_vel = tau I

(Pose3 tangent [rotation, translation], right perturbation.) Snapping the fix to
the nearest keyframe instead would misplace it by up to half an interval of travel
(0.15 m at 0.3 m/s with 1 s keyframes).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from graphmap.factors._so3 import exp_so3, skew


@dataclass(frozen=True)
class ImuDelta:
    """Rotation and position increments from a keyframe over ``tau_s``."""

    tau_s: float
    dR: np.ndarray  # (3, 3)
    dp: np.ndarray  # (3,)


def imu_delta(omega_b_rad_per_s: np.ndarray, f_b_m_per_s2: np.ndarray, dt_s: np.ndarray) -> ImuDelta:
    """Increments over held samples (rows: angular rate and specific force already bias-
    corrected, each held for its dt), integrated as gtsam does (first order)."""
    dR = np.eye(3)
    dv = np.zeros(3)
    dp = np.zeros(3)
    for w, f, dt in zip(omega_b_rad_per_s, f_b_m_per_s2, dt_s):
        a = dR @ f
        dp = dp + dv * dt + 0.5 * a * dt * dt
        dv = dv + a * dt
        dR = dR @ exp_so3(w * dt)
    return ImuDelta(float(np.sum(dt_s)), dR, dp)


def control_point_error_and_jacobians(R_nb: np.ndarray, p_n_m: np.ndarray, v_n_m_per_s: np.ndarray,
                                      delta: ImuDelta, g_n: np.ndarray, lever_b_m: np.ndarray,
                                      p_meas_n_m: np.ndarray):
    """e (3,), e_H_pose (3x6), e_H_vel (3x3)."""
    tau = delta.tau_s
    r = delta.dp + delta.dR @ np.asarray(lever_b_m, float)
    e = p_n_m + v_n_m_per_s * tau + 0.5 * np.asarray(g_n, float) * tau * tau + R_nb @ r - p_meas_n_m
    return e, np.hstack([-R_nb @ skew(r), R_nb]), tau * np.eye(3)


def control_point_factor(pose_key: int, vel_key: int, delta: ImuDelta, g_n: np.ndarray, lever_b_m: np.ndarray,
                         p_meas_n_m: np.ndarray, noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """CustomFactor on keyframe i's pose and velocity for a fix ``delta.tau_s`` after it."""
    g_n = np.asarray(g_n, float)
    lever = np.asarray(lever_b_m, float)
    p_meas = np.asarray(p_meas_n_m, float)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H):
        pose = values.atPose3(pose_key)
        e, H_pose, H_vel = control_point_error_and_jacobians(pose.rotation().matrix(), pose.translation(),
                                                             values.atVector(vel_key), delta, g_n, lever, p_meas)
        if H is not None:
            H[0] = H_pose
            H[1] = H_vel
        return e

    return gtsam.CustomFactor(noise, [pose_key, vel_key], error)


def imu_delta_between(t_imu_s: np.ndarray, omega_hold_b: np.ndarray, f_hold_b: np.ndarray,
                      gyro_bias_b: np.ndarray, accel_bias_b: np.ndarray, i0: int, t_s: float) -> ImuDelta:
    """Increments from IMU sample ``i0`` (a keyframe) to the instant ``t_s`` >= its time,
    over the held samples (``graphmap.graph.builder.hold_samples``), the last one partly."""
    t = np.asarray(t_imu_s, float)
    m1 = int(np.clip(np.searchsorted(t, t_s, side="right") - 1, i0, len(t) - 1))
    dts = np.append(np.diff(t[i0:m1 + 1]), max(float(t_s) - t[m1], 0.0))
    rows = np.arange(i0, m1 + 1)
    return imu_delta(omega_hold_b[rows] - gyro_bias_b, f_hold_b[rows] - accel_bias_b, dts)
