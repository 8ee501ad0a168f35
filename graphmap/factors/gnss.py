"""GNSS position prior on a point offset from the IMU by a lever arm.

``gtsam.GPSFactor`` constrains the IMU position itself; the fix at a pipe end is
of a point at ``lever_b`` (IMU -> GNSS point, body FRD) from the IMU::

    e = p_n + R_nb lever_b - p_meas_n          (3,)

Jacobians for the Pose3 tangent [rotation, translation], right perturbation
(``R -> R Exp(dtheta)``, ``p -> p + R dt``)::

    e_H_pose = [ -R_nb [lever_b]x ,  R_nb ]
"""

from __future__ import annotations

import gtsam
import numpy as np

from graphmap.factors._so3 import skew


def gnss_error_and_jacobians(R_nb: np.ndarray, p_n_m: np.ndarray, lever_b_m: np.ndarray,
                             p_meas_n_m: np.ndarray):
    """e (3,) and e_H_pose (3x6)."""
    lever = np.asarray(lever_b_m, float)
    e = p_n_m + R_nb @ lever - p_meas_n_m
    e_H_pose = np.hstack([-R_nb @ skew(lever), R_nb])
    return e, e_H_pose


def gnss_factor(pose_key: int, p_meas_n_m: np.ndarray, lever_b_m: np.ndarray,
                sigma_enu_m: np.ndarray) -> gtsam.NonlinearFactor:
    """Position prior with lever arm; ``sigma_enu_m`` the fix's 1-sigma (e, n, u) in ``n``.

    With a zero lever arm this is exactly ``gtsam.GPSFactor`` (used then: no Python callback)."""
    lever = np.asarray(lever_b_m, float)
    p_meas = np.asarray(p_meas_n_m, float)
    sig = np.asarray(sigma_enu_m, float)
    noise = gtsam.noiseModel.Diagonal.Sigmas(sig)
    if not np.any(lever):
        return gtsam.GPSFactor(pose_key, p_meas, noise)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H):
        pose = values.atPose3(pose_key)
        e, e_H_pose = gnss_error_and_jacobians(pose.rotation().matrix(), pose.translation(), lever, p_meas)
        if H is not None:
            H[0] = e_H_pose
        return e

    return gtsam.CustomFactor(noise, [pose_key], error)
