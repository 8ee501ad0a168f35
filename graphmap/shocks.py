"""Shocks in the accelerometer: the jolts a probe's wheel sets make crossing pipe
joints (the socket's step), used as chainage checkpoints (``graphmap.graph.sections``).

Pure functions on the IMU samples. Method: the lateral and vertical specific force
(body y, z: the pull's tugs are along x) minus its moving average over
``window_s`` (gravity, bends and the hand pull's oscillation are slower); its
magnitude above max(``min_peak``, ``noise_factor`` x the robust noise level) is a
shock, samples closer than ``min_separation_s`` are one, its time that of the
largest sample. Still windows are left out (placing the probe jolts it too).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class ShockSettings:
    window_s: float = 0.25  # moving-average window of the slow part removed [s]
    min_peak_m_per_s2: float = 1.0  # a shock's high-passed magnitude is at least this ...
    noise_factor: float = 10.0  # ... and this many times the robust noise level (MAD)
    min_separation_s: float = 0.3  # samples above threshold closer than this are one shock


@dataclass(frozen=True)
class Shock:
    t_s: float  # time of the largest sample
    peak_m_per_s2: float  # its high-passed lateral/vertical magnitude
    s_m: float = float("nan")  # chainage on a track, once placed there (``at_chainage``)


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over n samples (the ends use the samples there are)."""
    n = max(1, int(n))
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)])
    i = np.arange(len(x))
    lo = np.clip(i - n // 2, 0, len(x))
    hi = np.clip(i + n - n // 2, 0, len(x))
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def detect_shocks(t_s: np.ndarray, f_b_m_per_s2: np.ndarray, stationary_s=(),
                  settings: ShockSettings | None = None) -> tuple[Shock, ...]:
    """Shocks in the specific force f_b (N, 3) sampled at t_s (N,), outside the still
    windows ``stationary_s`` [(t0, t1), ...]."""
    st = settings or ShockSettings()
    t = np.asarray(t_s, float)
    f = np.asarray(f_b_m_per_s2, float)
    if len(t) < 3:
        return ()
    dt = float(np.median(np.diff(t)))
    yz = f[:, 1:]
    hp = yz - _moving_average(yz, int(round(st.window_s / dt)))
    mag = np.hypot(hp[:, 0], hp[:, 1])
    moving = np.ones(len(t), bool)
    for a, b in stationary_s:
        moving &= ~((t >= a) & (t <= b))
    if not np.any(moving):
        return ()
    level = _MAD_TO_SIGMA * float(np.median(np.abs(mag[moving] - np.median(mag[moving]))))
    threshold = max(st.min_peak_m_per_s2, st.noise_factor * level)
    idx = np.flatnonzero(moving & (mag > threshold))
    if len(idx) == 0:
        return ()
    groups = np.split(idx, np.flatnonzero(np.diff(t[idx]) > st.min_separation_s) + 1)
    out = []
    for g in groups:
        k = g[np.argmax(mag[g])]
        out.append(Shock(float(t[k]), float(mag[k])))
    return tuple(out)


def at_chainage(shocks, t_track_s: np.ndarray, s_track_m: np.ndarray) -> tuple[Shock, ...]:
    """The shocks with the chainage a track (times, chainages) had at their times."""
    return tuple(Shock(sh.t_s, sh.peak_m_per_s2, float(np.interp(sh.t_s, t_track_s, s_track_m))) for sh in shocks)
