"""Initial values for the batch smoother, from the raw data alone (no truth).

Attitude: the coarse alignment's ``R_nb`` (levelled, heading from the entry -> exit
geometry) propagated with the preintegrated gyro increments of each keyframe
interval. Position: odometer dead reckoning, each interval's pulses (divided by
``1 + k`` of the known calibration) laid along the mean body x axis of that
interval, started at the entry fix; the misclosure at the exit fix is spread in
proportion to the distance travelled (a slip thus shows up as a stretch). Velocity:
central differences of those positions (zero in still windows). Biases: gyro from
the alignment, accelerometer zero. Calibration: the odometer scale error k from the
pass itself (``initial_scale_error``: the dead-reckoned entry -> exit distance against
the fixes' distance), so that no robust stage starts from a stale run.yaml value and
takes the calibration error for slip; mount angles zero.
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


def _steps_n(R_nb: np.ndarray, mean_x_b: np.ndarray, distance_m: np.ndarray, scale_error: float) -> np.ndarray:
    """(K-1, 3) dead-reckoning steps in n: each interval's odometer distance, k removed,
    laid along the interval's mean body x axis."""
    return np.einsum("kij,kj->ki", R_nb[:-1], mean_x_b) * (np.asarray(distance_m, float) / (1.0 + scale_error))[:, None]


MIN_CHORD_M = 10.0
"""initial_scale_error: entry and exit closer than this say too little about k."""
MIN_STRAIGHTNESS = 0.7
"""... nor do passes whose dead-reckoned entry -> exit distance is below this fraction of
the distance travelled (loops, where the gyro's heading error shortens the chord)."""


def initial_scale_error(R_nb: np.ndarray, mean_x_b: np.ndarray, distance_m: np.ndarray, stated_k: float,
                        stated_sigma: float, still: np.ndarray, p_start_n_m: np.ndarray,
                        p_end_n_m: np.ndarray | None, start: int, end: int) -> float:
    """A start value of k from the pass: measured = (1 + k) true, so with the odometer
    dead reckoning D (laid along the gyro-propagated attitudes, run.yaml's k removed) and
    the fixes' chord C, ``1 + k = (1 + stated_k) |D| / |C|``. A rotation of the dead
    reckoning (initial heading) does not change |D|; the gyro's heading drift changes it
    only to second order on a straight-ish pass, hence the straightness guard.

    Intervals with no pulses outside the still windows (a slip: the wheel stopped while
    the probe moved) are filled with the distance of their neighbours, else a 6 s slip on
    30 m would start k 6 % low. The result is kept within 3 sigma of run.yaml's value, so
    a calibration stated as tight (run.yaml odometer.scale_error_sigma) is respected.
    Falls back to ``stated_k`` without both fixes, on short or loopy passes."""
    if p_end_n_m is None or end <= start:
        return float(stated_k)
    chord = float(np.linalg.norm(np.asarray(p_end_n_m) - np.asarray(p_start_n_m)))
    d = np.asarray(distance_m, float).copy()
    moving = ~(np.asarray(still[:-1], bool) & np.asarray(still[1:], bool))
    gap = moving & (d == 0.0)
    ok = moving & (d != 0.0)
    if gap.any() and ok.sum() >= 2:
        idx = np.arange(len(d))
        d[gap] = np.interp(idx[gap], idx[ok], d[ok])
    dr = _steps_n(R_nb, mean_x_b, d, stated_k)[start:end].sum(axis=0)
    travelled = float(np.sum(np.abs(d[start:end]))) / (1.0 + stated_k)
    if chord < MIN_CHORD_M or float(np.linalg.norm(dr)) < MIN_STRAIGHTNESS * travelled:
        return float(stated_k)
    k = (1.0 + stated_k) * float(np.linalg.norm(dr)) / chord - 1.0
    return float(np.clip(k, stated_k - 3.0 * stated_sigma, stated_k + 3.0 * stated_sigma))


def dead_reckoning(t_kf_s: np.ndarray, R_nb: np.ndarray, mean_x_b: np.ndarray, distance_m: np.ndarray,
                   scale_error: float, still: np.ndarray, p_start_n_m: np.ndarray,
                   p_end_n_m: np.ndarray | None, start: int, end: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities at K keyframes.

    mean_x_b: (K-1, 3) mean direction of body x over each interval, in the body frame
    of the interval's first keyframe; distance_m: (K-1,) odometer distance of each
    interval; keyframe ``start`` is put at ``p_start_n_m`` and, when given, the
    track is bent so keyframe ``end`` lands on ``p_end_n_m``."""
    p = np.vstack([np.zeros(3), np.cumsum(_steps_n(R_nb, mean_x_b, distance_m, scale_error), axis=0)])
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
