"""Wheel preintegration of keyframe intervals, vectorised over their samples.

``graphmap.factors.odometer.preintegrate_wheel`` integrates many intervals at once,
stepping through the samples in Python: right for a batch (one call for the whole
run), ~10 ms for a single interval online. The same recursion in closed form - the
rotation chain is the only sequential part (a loop of 3x3 products, batched over the
intervals), every sum is a cumulative sum - gives the identical ``WheelPreintegration``
(tested to 1e-12 against preintegrate_wheel) in ~0.5 ms for one interval, and in a few
ms for a hundred intervals of equal length at once (``preintegrate_intervals``: the
re-made builder after a heading rotation).
"""

from __future__ import annotations

import numpy as np

from graphmap.factors._so3 import exp_so3
from graphmap.factors.odometer import WheelPreintegration


def rotation_chains(omega_nb_b_rad_per_s: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
    """(K, n+1, 3, 3) rotation increments dR_m from each interval's start (dR_0 = I), for
    omega (K, n, 3) held over dt (K, n)."""
    omega = np.asarray(omega_nb_b_rad_per_s, float)
    E = exp_so3(omega * np.asarray(dt_s, float)[..., None])
    K, n = E.shape[:2]
    R = np.empty((K, n + 1, 3, 3))
    R[:, 0] = np.eye(3)
    for m in range(n):
        np.matmul(R[:, m], E[:, m], out=R[:, m + 1])
    return R


def rotation_chain(omega_nb_b_rad_per_s: np.ndarray, dt_s: np.ndarray) -> np.ndarray:
    """(n+1, 3, 3) rotation increments dR_m from the interval's start (dR_0 = I)."""
    return rotation_chains(np.asarray(omega_nb_b_rad_per_s, float)[None], np.asarray(dt_s, float)[None])[0]


def preintegrate_intervals(omega_nb_b_rad_per_s: np.ndarray, f_b_m_per_s2: np.ndarray, dt_s: np.ndarray,
                           lever_b_m: np.ndarray, accel_bias_hat_m_per_s2: np.ndarray,
                           R: np.ndarray | None = None) -> list[WheelPreintegration]:
    """``preintegrate_interval`` for K intervals of n samples each: omega, f (K, n, 3), dt
    (K, n); ``R`` the intervals' ``rotation_chains`` if already computed."""
    omega = np.asarray(omega_nb_b_rad_per_s, float)
    ba = np.asarray(accel_bias_hat_m_per_s2, float)
    f = np.asarray(f_b_m_per_s2, float) - ba
    h = np.asarray(dt_s, float)
    if R is None:
        R = rotation_chains(omega, h)  # (K, n+1, 3, 3)
    K = len(R)
    Rt = np.swapaxes(R, -1, -2)
    a = np.einsum("kmij,kmj->kmi", R[:, :-1], f)  # (K, n, 3)
    dv = np.concatenate([np.zeros((K, 1, 3)), np.cumsum(a * h[..., None], axis=1)], axis=1)  # (K, n+1, 3)
    dvH = np.concatenate([np.zeros((K, 1, 3, 3)), -np.cumsum(R[:, :-1] * h[..., None, None], axis=1)], axis=1)
    tau = np.concatenate([np.zeros((K, 1)), np.cumsum(h, axis=1)], axis=1)  # (K, n+1)
    hw = 0.5 * h
    A = np.einsum("km,kmij->kij", hw, Rt[:, :-1] + Rt[:, 1:])
    B = np.einsum("km,kmij->kij", hw, Rt[:, :-1] * tau[:, :-1, None, None] + Rt[:, 1:] * tau[:, 1:, None, None])
    Rt_dv = np.einsum("kmij,kmj->kmi", Rt, dv)
    c = np.einsum("km,kmi->ki", hw, Rt_dv[:, :-1] + Rt_dv[:, 1:])
    Rt_dvH = Rt @ dvH
    c_H_ba = np.einsum("km,kmij->kij", hw, Rt_dvH[:, :-1] + Rt_dvH[:, 1:])
    theta = (omega * h[..., None]).sum(axis=1)
    lever_term = np.cross(theta, np.asarray(lever_b_m, float))
    c = c + lever_term
    return [WheelPreintegration(float(tau[k, -1]), A[k], B[k], c[k], c_H_ba[k], ba.copy(), lever_term[k],
                                R[k, -1].copy()) for k in range(K)]


def preintegrate_interval(omega_nb_b_rad_per_s: np.ndarray, f_b_m_per_s2: np.ndarray, dt_s: np.ndarray,
                          lever_b_m: np.ndarray, accel_bias_hat_m_per_s2: np.ndarray,
                          R: np.ndarray | None = None) -> WheelPreintegration:
    """As ``preintegrate_wheel`` for one interval: omega (n, 3) bias-corrected rate relative
    to n, f (n, 3) raw specific force, dt (n,) the time each sample is held; ``R`` its
    ``rotation_chain`` if already computed."""
    return preintegrate_intervals(np.asarray(omega_nb_b_rad_per_s, float)[None], np.asarray(f_b_m_per_s2, float)[None],
                                  np.asarray(dt_s, float)[None], lever_b_m, accel_bias_hat_m_per_s2,
                                  None if R is None else np.asarray(R)[None])[0]
