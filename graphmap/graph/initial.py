"""Initial values for the batch smoother, from the raw data alone (no truth).

Attitude: the coarse alignment's ``R_nb`` (levelled, heading from the entry -> exit
geometry) propagated with the preintegrated gyro increments of each keyframe
interval. Position: odometer dead reckoning, each interval's pulses (divided by
``1 + k`` of the known calibration) laid along the mean body x axis of that
interval, started at the entry fix; the misclosure at the exit fix is spread in
proportion to the distance travelled (a slip thus shows up as a stretch). Velocity:
central differences of those positions (zero in still windows). Biases: gyro from
the alignment, accelerometer zero. Calibration: the run.yaml prior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class InitialGuess:
    R_nb: np.ndarray  # (K, 3, 3)
    p_n_m: np.ndarray  # (K, 3)
    v_n_m_per_s: np.ndarray  # (K, 3)
    accel_bias_b_m_per_s2: np.ndarray  # (K, 3)
    gyro_bias_b_rad_per_s: np.ndarray  # (K, 3)
    calibration: np.ndarray  # (3,) k, mount pitch, mount heading


def chain_attitudes(R_anchor: np.ndarray, anchor: int, dR: np.ndarray) -> np.ndarray:
    """Keyframe attitudes from per-interval rotation increments dR (K-1, 3, 3), with
    keyframe ``anchor`` at ``R_anchor``: R_{k+1} = R_k dR_k, forwards and backwards."""
    K = len(dR) + 1
    R = np.empty((K, 3, 3))
    R[anchor] = R_anchor
    for k in range(anchor, K - 1):
        R[k + 1] = R[k] @ dR[k]
    for k in range(anchor - 1, -1, -1):
        R[k] = R[k + 1] @ dR[k].T
    return R


def dead_reckoning(t_kf_s: np.ndarray, R_nb: np.ndarray, mean_x_b: np.ndarray, distance_m: np.ndarray,
                   scale_error: float, still: np.ndarray, p_start_n_m: np.ndarray,
                   p_end_n_m: np.ndarray | None, start: int, end: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities at K keyframes.

    mean_x_b: (K-1, 3) mean direction of body x over each interval, in the body frame
    of the interval's first keyframe; distance_m: (K-1,) odometer distance of each
    interval; keyframe ``start`` is put at ``p_start_n_m`` and, when given, the
    track is bent so keyframe ``end`` lands on ``p_end_n_m``."""
    steps = np.einsum("kij,kj->ki", R_nb[:-1], mean_x_b) * (distance_m / (1.0 + scale_error))[:, None]
    p = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
    p += p_start_n_m - p[start]
    if p_end_n_m is not None and end > start:
        travelled = np.concatenate([[0.0], np.cumsum(np.abs(distance_m))])
        span = travelled[end] - travelled[start]
        if span > 0:
            frac = np.clip((travelled - travelled[start]) / span, 0.0, 1.0)
            p += frac[:, None] * (p_end_n_m - p[end])[None, :]
    v = np.zeros_like(p)
    if len(p) > 2:
        dt = np.diff(t_kf_s)
        v[1:-1] = (p[2:] - p[:-2]) / (dt[1:] + dt[:-1])[:, None]
        v[0] = (p[1] - p[0]) / dt[0]
        v[-1] = (p[-1] - p[-2]) / dt[-1]
    v[still] = 0.0
    return p, v
