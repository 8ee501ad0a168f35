"""Wheel preintegration of one keyframe interval, vectorised over its samples.

``graphmap.factors.odometer.preintegrate_wheel`` integrates many intervals at once,
stepping through the samples in Python: right for a batch (one call for the whole
run), ~10 ms for a single interval online. The same recursion in closed form over
one interval - the rotation chain is the only sequential part (a loop of 3x3
products), every sum is a cumulative sum - gives the identical
``WheelPreintegration`` (tested to 1e-12 against preintegrate_wheel) in ~0.5 ms.
"""

from __future__ import annotations

import numpy as np

from graphmap.factors._so3 import exp_so3
from graphmap.factors.odometer import WheelPreintegration


def rotation_chain(omega_nb_b_rad_per_s: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
    """(n+1, 3, 3) rotation increments dR_m from the interval's start (dR_0 = I)."""
    E = exp_so3(np.asarray(omega_nb_b_rad_per_s, float) * np.asarray(dt_s, float)[:, None])
    R = np.empty((len(E) + 1, 3, 3))
    R[0] = np.eye(3)
    for m in range(len(E)):
        R[m + 1] = R[m] @ E[m]
    return R


def preintegrate_interval(omega_nb_b_rad_per_s: np.ndarray, f_b_m_per_s2: np.ndarray, dt_s: np.ndarray,
                          lever_b_m: np.ndarray, accel_bias_hat_m_per_s2: np.ndarray) -> WheelPreintegration:
    """As ``preintegrate_wheel`` for one interval: omega (n, 3) bias-corrected rate relative
    to n, f (n, 3) raw specific force, dt (n,) the time each sample is held."""
    omega = np.asarray(omega_nb_b_rad_per_s, float)
    ba = np.asarray(accel_bias_hat_m_per_s2, float)
    f = np.asarray(f_b_m_per_s2, float) - ba
    h = np.asarray(dt_s, float)
    R = rotation_chain(omega, h)  # (n+1, 3, 3)
    Rt = np.swapaxes(R, 1, 2)
    a = np.einsum("mij,mj->mi", R[:-1], f)  # (n, 3)
    dv = np.vstack([np.zeros((1, 3)), np.cumsum(a * h[:, None], axis=0)])  # (n+1, 3)
    dvH = np.concatenate([np.zeros((1, 3, 3)), -np.cumsum(R[:-1] * h[:, None, None], axis=0)])  # (n+1, 3, 3)
    tau = np.concatenate([[0.0], np.cumsum(h)])
    hw = 0.5 * h
    A = np.einsum("m,mij->ij", hw, Rt[:-1] + Rt[1:])
    B = np.einsum("m,mij->ij", hw, Rt[:-1] * tau[:-1, None, None] + Rt[1:] * tau[1:, None, None])
    Rt_dv = np.einsum("mij,mj->mi", Rt, dv)
    c = np.einsum("m,mi->i", hw, Rt_dv[:-1] + Rt_dv[1:])
    Rt_dvH = Rt @ dvH
    c_H_ba = np.einsum("m,mij->ij", hw, Rt_dvH[:-1] + Rt_dvH[1:])
    theta = (omega * h[:, None]).sum(axis=0)
    lever_term = np.cross(theta, np.asarray(lever_b_m, float))
    return WheelPreintegration(float(tau[-1]), A, B, c + lever_term, c_H_ba, ba.copy(), lever_term, R[-1])
