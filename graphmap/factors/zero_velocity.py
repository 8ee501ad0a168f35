"""Factors for periods when the probe stands still (windows detected from the IMU or
given in run.yaml; never from "the odometer reads zero", which is also what a slip
looks like).

Zero velocity, on V_k (Vector3, in the Earth-fixed frame ``n``)::

    e = v_n,   e_H_v = I

No motion between two still keyframes i, j, on X_i, X_j (Pose3)::

    e = Log(T_i^-1 T_j)   (rotation and translation unchanged)

``n`` is fixed to the Earth, so a still probe keeps ``R_nb`` and ``p_n`` exactly;
this re-observes the gyro bias (the IMU factor then sees only the Earth rate).
Both are gtsam built-ins (``PriorFactorVector``, ``BetweenFactorPose3``), so no
Python callback is paid; the functions below state their error model.
"""

from __future__ import annotations

import gtsam
import numpy as np


def zero_velocity_error_and_jacobians(v_n_m_per_s: np.ndarray):
    """e (3,) = v_n and e_H_v = I."""
    return np.asarray(v_n_m_per_s, float).copy(), np.eye(3)


def zero_velocity_factor(vel_key: int, sigma_m_per_s: float) -> gtsam.NonlinearFactor:
    return gtsam.PriorFactorVector(vel_key, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, sigma_m_per_s))


def no_motion_error(T_i: gtsam.Pose3, T_j: gtsam.Pose3) -> np.ndarray:
    """e (6,) = Log(T_i^-1 T_j), tangent [rotation, translation]."""
    return gtsam.Pose3.Logmap(T_i.between(T_j))


def no_motion_factor(pose_key_i: int, pose_key_j: int, sigma_rot_rad: float,
                     sigma_pos_m: float) -> gtsam.NonlinearFactor:
    sig = np.array([sigma_rot_rad] * 3 + [sigma_pos_m] * 3)
    return gtsam.BetweenFactorPose3(pose_key_i, pose_key_j, gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(sig))
