"""The probe's motion along the pipe: chainage s(t) and roll(t), smooth (C2) so
the synthesised IMU is exact physics that a strapdown integration reproduces.

Pulled by hand: a mean speed with hand-over-hand oscillation and a few jerks
(short speed surges), started and stopped with C2 ramps; still before and after.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphmap.sim.pipe import smootherstep

_FINE_STEP_S = 0.001


@dataclass(frozen=True)
class PullProfile:
    """Parameters of one pull (all times on the run clock)."""

    t_start_s: float
    duration_s: float
    length_m: float
    ramp_s: float = 2.0
    oscillation_amplitude: float = 0.3  # fraction of the mean speed
    oscillation_hz: float = 0.5
    oscillation_phase_rad: float = 0.0
    jerk_times_s: tuple[float, ...] = ()
    jerk_speed_m_per_s: float = 0.15
    jerk_width_s: float = 0.15
    roll_start_rad: float = 0.0
    roll_drift_rad: float = 0.0  # total roll change over the pull
    roll_wobble_rad: float = 0.0  # amplitude of a slow roll oscillation during the pull
    roll_wobble_hz: float = 0.05


class Motion:
    """Chainage s(t) with its first two derivatives, and roll(t) with its rate."""

    def __init__(self, pull: PullProfile, t_end_s: float):
        self.pull = pull
        self.t_end_s = t_end_s
        self._scale = 1.0
        t = np.arange(0.0, t_end_s + 2 * _FINE_STEP_S, _FINE_STEP_S)
        v, _ = self._raw_speed(t)
        travelled = _cumulative_simpson(t, v)
        self._scale = pull.length_m / travelled[-1]
        self._fine_t = t
        self._fine_s = travelled * self._scale

    def _window(self, t):
        p = self.pull
        tau = t - p.t_start_s
        up, dup = smootherstep(tau / p.ramp_s)
        down, ddown = smootherstep((p.duration_s - tau) / p.ramp_s)
        return up * down, (dup * down - up * ddown) / p.ramp_s

    def _raw_speed(self, t):
        """Unscaled speed and acceleration."""
        p = self.pull
        w, dw = self._window(t)
        om = 2 * np.pi * p.oscillation_hz
        arg = om * (t - p.t_start_s) + p.oscillation_phase_rad
        m = 1.0 + p.oscillation_amplitude * np.sin(arg)
        dm = p.oscillation_amplitude * om * np.cos(arg)
        base = p.length_m / p.duration_s
        v = base * w * m
        a = base * (dw * m + w * dm)
        flat = t.ravel()
        ordered = flat.size < 2 or bool(np.all(np.diff(flat) >= 0))
        v, a = v.ravel(), a.ravel()
        w_f, dw_f = np.broadcast_to(w, t.shape).ravel(), np.broadcast_to(dw, t.shape).ravel()
        reach = 8.0 * p.jerk_width_s  # the Gaussian is < 1e-13 beyond
        for tj in p.jerk_times_s:
            if ordered:
                sel = slice(np.searchsorted(flat, tj - reach), np.searchsorted(flat, tj + reach))
            else:
                sel = np.abs(flat - tj) < reach
            x = (flat[sel] - tj) / p.jerk_width_s
            g = np.exp(-0.5 * x**2)
            v[sel] += p.jerk_speed_m_per_s * w_f[sel] * g
            a[sel] += p.jerk_speed_m_per_s * (dw_f[sel] * g - w_f[sel] * g * x / p.jerk_width_s)
        return v.reshape(t.shape), a.reshape(t.shape)

    def chainage(self, t_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """s, ds/dt, d2s/dt2 at times t (Hermite interpolation of the fine integral)."""
        t = np.clip(np.asarray(t_s, float), 0.0, self.t_end_s)
        v, a = self._raw_speed(t)
        v, a = v * self._scale, a * self._scale
        ft, fs = self._fine_t, self._fine_s
        i = np.clip(np.searchsorted(ft, t, side="right") - 1, 0, len(ft) - 2)
        h = ft[i + 1] - ft[i]
        x = (t - ft[i]) / h
        v0, _ = self._raw_speed(ft[i])
        v1, _ = self._raw_speed(ft[i + 1])
        s = ((2 * x**3 - 3 * x**2 + 1) * fs[i] + (x**3 - 2 * x**2 + x) * h * v0 * self._scale
             + (-2 * x**3 + 3 * x**2) * fs[i + 1] + (x**3 - x**2) * h * v1 * self._scale)
        return s, v, a

    def times_at_chainage(self, s_m: np.ndarray) -> np.ndarray:
        """First time at which each chainage is reached (during the pull)."""
        moving = np.flatnonzero(np.diff(self._fine_s) > 0) + 1
        return np.interp(s_m, self._fine_s[moving], self._fine_t[moving])

    def roll(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Roll angle and its rate."""
        p = self.pull
        t = np.asarray(t_s, float)
        S, dS = smootherstep((t - p.t_start_s) / p.duration_s)
        w, dw = self._window(t)
        om = 2 * np.pi * p.roll_wobble_hz
        arg = om * (t - p.t_start_s)
        roll = p.roll_start_rad + p.roll_drift_rad * S + p.roll_wobble_rad * w * np.sin(arg)
        rate = (p.roll_drift_rad * dS / p.duration_s
                + p.roll_wobble_rad * (dw * np.sin(arg) + w * om * np.cos(arg)))
        return roll, rate

    def min_pull_speed_m_per_s(self) -> float:
        """Smallest speed away from the start/stop ramps (checks the profile never reverses)."""
        p = self.pull
        t = np.arange(p.t_start_s + p.ramp_s, p.t_start_s + p.duration_s - p.ramp_s, 0.01)
        return float(np.min(self.chainage(t)[1])) if len(t) else 0.0


def _cumulative_simpson(t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cumulative integral of v on a uniform grid t, Simpson on each interval
    (the midpoint by cubic interpolation of the neighbours)."""
    dt = t[1] - t[0]
    out = np.empty_like(v)
    out[0] = 0.0
    # trapezoid plus the end correction of second order: exact for cubics on uniform grids
    trap = 0.5 * dt * (v[1:] + v[:-1])
    dv = np.gradient(v, dt)
    corr = dt**2 / 12.0 * (dv[:-1] - dv[1:])
    out[1:] = np.cumsum(trap + corr)
    return out
