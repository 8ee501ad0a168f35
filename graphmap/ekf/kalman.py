"""Kalman-filter primitives: covariance prediction, Joseph-form update, IGG weights.

Closed-loop error-state filter: after every update the error state is fed back
into the nominal state and reset to zero, so the prior error state is always
zero and ``update`` returns the correction ``dx = K r`` directly (thesis
Eq. 5.14-5.18, 5.19-5.20).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def predict_covariance(P: np.ndarray, phi: np.ndarray, Qd: np.ndarray) -> np.ndarray:
    """P <- Phi P Phi^T + Q_d (thesis Eq. 5.15)."""
    return phi @ P @ phi.T + Qd


@dataclass(frozen=True)
class Update:
    """Result of one measurement update."""

    dx: np.ndarray  # (n,) correction of the error state
    P: np.ndarray  # (n, n) posterior covariance
    standardised_residual: np.ndarray  # (m,) r_i / sqrt(S_ii) with the unweighted R
    weight: np.ndarray  # (m,) robust weight applied to each component (1: none)


def standardised_residuals(P: np.ndarray, H: np.ndarray, residual: np.ndarray,
                           R_diag: np.ndarray) -> np.ndarray:
    """Residual over its predicted sigma, r_i / sqrt((H P H^T + R)_ii)."""
    S_diag = np.einsum("ij,jk,ik->i", H, P, H) + R_diag
    return residual / np.sqrt(S_diag)


def update(P: np.ndarray, H: np.ndarray, residual: np.ndarray, R_diag: np.ndarray,
           weight: np.ndarray | None = None) -> Update:
    """Kalman update with independent measurement noise ``R_diag`` (variances).

    ``weight`` (robust equivalent weights, thesis Eq. 5.20) divides each variance:
    the equivalent weight matrix is diag(w_i / R_ii). Components with zero weight
    are dropped. The covariance uses the Joseph form
    (I - K H) P (I - K H)^T + K R K^T, which stays symmetric and positive
    definite whatever the gain."""
    residual = np.asarray(residual, float)
    R_diag = np.asarray(R_diag, float)
    z_std = standardised_residuals(P, H, residual, R_diag)
    w = np.ones_like(residual) if weight is None else np.asarray(weight, float)
    keep = w > 0.0
    n = len(P)
    if not np.any(keep):
        return Update(np.zeros(n), P, z_std, w)
    Hk, rk, Rk = H[keep], residual[keep], R_diag[keep] / w[keep]
    PHt = P @ Hk.T
    S = Hk @ PHt + np.diag(Rk)
    K = np.linalg.solve(S, PHt.T).T
    IKH = np.eye(n) - K @ Hk
    P_new = IKH @ P @ IKH.T + (K * Rk) @ K.T
    return Update(K @ rk, 0.5 * (P_new + P_new.T), z_std, w)


def igg_weight(standardised_residual, k0: float = 3.5, k1: float = 8.0,
               exponent: float = 2.0) -> np.ndarray:
    """IGG equivalent weight of each standardised residual (thesis Eq. 5.21; the
    extraction lost the formula, this is Yang et al. 2001's IGG III it cites):

        w = 1                                     |v| <= k0
        w = k0 / |v| * ((k1 - |v|) / (k1 - k0))^e  k0 < |v| <= k1
        w = 0                                     |v| > k1

    with e = 2 (IGG III); the thesis listing uses e = 1."""
    v = np.abs(np.asarray(standardised_residual, float))
    mid = k0 / np.maximum(v, k0) * (np.clip(k1 - v, 0.0, None) / (k1 - k0)) ** exponent
    return np.where(v <= k0, 1.0, np.where(v <= k1, mid, 0.0))
