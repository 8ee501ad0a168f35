"""Output trajectory between keyframes, predicted with the IMU.

Each interval is re-preintegrated with the solved bias of its first keyframe and
the Earth rate resolved in its solved attitude; the state at sample tau after
keyframe i is ``PreintegratedImuMeasurements.predict`` without Coriolis::

    R = R_i dR(tau),  v = v_i + g tau + R_i dv(tau),  p = p_i + v_i tau + g tau^2/2 + R_i dp(tau)

(``graphmap.factors.odometer.DeltaTrack``; tested against gtsam's predict). The
small mismatch of the prediction at the next keyframe (Coriolis, the solver's
own residual) is spread linearly over the interval, so the output passes through
every keyframe. Position sigmas between keyframes are interpolated linearly.
"""

from __future__ import annotations

import numpy as np

from graphmap.factors._so3 import exp_so3


def _log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of (..., 3, 3) rotations (angles well below pi)."""
    c = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(c)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.where(th < 1e-8, 0.5, th / (2.0 * np.sin(np.maximum(th, 1e-8))))
    return v * s[..., None]


def densify(builder, R_kf: np.ndarray, p_kf: np.ndarray, v_kf: np.ndarray, accel_bias: np.ndarray,
            gyro_bias: np.ndarray, sigma_kf: np.ndarray | None, step: int = 1):
    """States at every ``step``-th IMU sample (and at every keyframe).

    Returns t_s (N,), p (N, 3), v (N, 3), R (N, 3, 3), sigma (N, 3) or None."""
    K = len(R_kf)
    _, track = builder._preintegrate(R_kf[:-1], gyro_bias[:-1], accel_bias[:-1], keep_track=True)
    g = builder.g_n
    tau = track.tau_s  # (K-1, n+1)
    Ri = R_kf[:-1]
    R_pred = Ri[:, None] @ track.dR
    v_pred = v_kf[:-1, None] + g * tau[..., None] + np.einsum("kij,kmj->kmi", Ri, track.dv)
    p_pred = (p_kf[:-1, None] + v_kf[:-1, None] * tau[..., None] + 0.5 * g * tau[..., None] ** 2
              + np.einsum("kij,kmj->kmi", Ri, track.dp))
    T = tau[:, -1]
    frac = tau / np.maximum(T, 1e-12)[:, None]
    dp_end = p_kf[1:] - p_pred[:, -1]
    dv_end = v_kf[1:] - v_pred[:, -1]
    drot_end = _log_so3(np.swapaxes(R_pred[:, -1], -1, -2) @ R_kf[1:])
    p_out = p_pred + frac[..., None] * dp_end[:, None]
    v_out = v_pred + frac[..., None] * dv_end[:, None]
    R_out = R_pred @ exp_so3(frac[..., None] * drot_end[:, None])

    rows, valid, _, n, _ = builder._blocks
    t_imu = builder.run.imu.t_s
    t_list, p_list, v_list, R_list, s_list = [], [], [], [], []
    for i in range(K - 1):
        m = np.arange(0, int(valid[i].sum()), step)  # sample offsets from keyframe i (the last excluded)
        t_list.append(t_imu[builder.kf_index[i] + m])
        p_list.append(p_out[i, m])
        v_list.append(v_out[i, m])
        R_list.append(R_out[i, m])
        if sigma_kf is not None:
            f = frac[i, m][:, None]
            s_list.append((1.0 - f) * sigma_kf[i] + f * sigma_kf[i + 1])
    t_list.append(t_imu[builder.kf_index[-1:]])
    p_list.append(p_kf[-1:])
    v_list.append(v_kf[-1:])
    R_list.append(R_kf[-1:])
    if sigma_kf is not None:
        s_list.append(sigma_kf[-1:])
    sigma = np.concatenate(s_list) if sigma_kf is not None else None
    return (np.concatenate(t_list), np.concatenate(p_list), np.concatenate(v_list), np.concatenate(R_list), sigma)
