"""The probe's motion along the pipe: chainage s(t) and roll(t), smooth (C2) so
the synthesised IMU is exact physics that a strapdown integration reproduces.

Pulled by hand: a mean speed with hand-over-hand oscillation and a few jerks
(short speed surges), started and stopped with C2 ramps; still before and after,
and still during any intermediate stops.

The speed is the product of a window and the hand-pull profile. The window is
``up * down`` (the C2 smootherstep ramps at the start and end of the pull) times a
notch ``1 - D_i U_i`` per intermediate stop, where ``D_i`` rises from 0 to 1 over
the ramp before the stop and ``U_i`` falls from 1 to 0 over the ramp after it: the
speed is exactly zero while the probe stands, and C2 everywhere; the acceleration is
its exact derivative (product rule). The oscillation, the roll drift and the roll
wobble run on the moving time ``tau(t) = integral of (1 - sum_i D_i U_i)``
(closed form), so they pause during a stop: the roll rate is exactly zero there
and a still IMU reads only the Earth's rate (plus its errors).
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
    # intermediate stops: (t_begin, t_end) on the run clock of the probe at rest; the
    # speed ramps down over ramp_s before t_begin and up over ramp_s after t_end.
    # ``duration_s`` is the moving time; the pull ends at t_start_s + duration_s + the stops.
    stops_s: tuple[tuple[float, float], ...] = ()

    @property
    def stopped_s(self) -> float:
        """Total time of the intermediate stops."""
        return float(sum(b - a for a, b in self.stops_s))

    @property
    def end_s(self) -> float:
        """When the pull ends (the probe comes to rest at the exit)."""
        return self.t_start_s + self.duration_s + self.stopped_s

    def __post_init__(self) -> None:
        r = self.ramp_s
        prev = self.t_start_s + r  # end of the start ramp
        for a, b in self.stops_s:
            if not b >= a:
                raise ValueError(f"a stop ends before it begins: {a} .. {b} s")
            if a - r < prev - 1e-9:
                raise ValueError(f"the stop at {a:.2f} s overlaps the ramps of the pull start or of "
                                 f"the previous stop (ramps {r:g} s): move it")
            prev = b + r
        if self.stops_s and prev > self.end_s - r + 1e-9:
            raise ValueError(f"the stop ending at {self.stops_s[-1][1]:.2f} s overlaps the end of the pull: move it")


def stop_windows(t_start_s: float, moving_duration_s: float,
                 stops: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
    """Run-clock still windows of intermediate stops given as (fraction, duration): stop i
    begins when the pull has moved for ``fraction`` of its moving time, i.e. at
    t_start + fraction * moving_duration + the durations of the stops before it."""
    out, waited = [], 0.0
    for frac, dur in stops:
        a = t_start_s + frac * moving_duration_s + waited
        out.append((a, a + dur))
        waited += dur
    return tuple(out)


def shift_past_stops(t_s: np.ndarray, t_start_s: float, moving_duration_s: float,
                     stops: tuple[tuple[float, float], ...]) -> np.ndarray:
    """Times on a pull without stops mapped to the same moving time on the pull with them."""
    t = np.asarray(t_s, float)
    out = t.copy()
    for frac, dur in stops:
        out = out + np.where(t >= t_start_s + frac * moving_duration_s, dur, 0.0)
    return out


def _integral_smootherstep(x: np.ndarray) -> np.ndarray:
    """Integral of the smootherstep from 0 to x (clamped to [0, 1]): 2.5x^4 - 3x^5 + x^6."""
    x = np.clip(x, 0.0, 1.0)
    return x**4 * (2.5 - 3.0 * x + x**2)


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
        self._fine_v = v  # unscaled speed on the fine grid (the Hermite slopes)
        self._fine_s = travelled * self._scale

    def _window(self, t):
        """Speed window (ramps at the ends, a notch per stop) and its time derivative."""
        p = self.pull
        r = p.ramp_s
        tau = t - p.t_start_s
        up, dup = smootherstep(tau / r)
        down, ddown = smootherstep((p.duration_s + p.stopped_s - tau) / r)
        w, dw = up * down, (dup * down - up * ddown) / r
        for a, b in p.stops_s:
            D, dD = smootherstep((t - (a - r)) / r)
            U, dU = smootherstep((b + r - t) / r)
            notch, dnotch = 1.0 - D * U, -(dD * U - D * dU) / r
            w, dw = w * notch, dw * notch + w * dnotch
        return w, dw

    def moving_time(self, t):
        """tau(t): time spent moving since the pull start (stops excluded), and d tau/dt
        (0 while stopped, 1 away from the stops)."""
        p = self.pull
        r = p.ramp_s
        t = np.asarray(t, float)
        tau = t - p.t_start_s
        rate = 1.0
        for a, b in p.stops_s:
            D, _ = smootherstep((t - (a - r)) / r)
            U, _ = smootherstep((b + r - t) / r)
            lost = (r * _integral_smootherstep((t - (a - r)) / r) + np.clip(t - a, 0.0, b - a)
                    + r * (0.5 - _integral_smootherstep((b + r - t) / r)))
            tau = tau - lost
            rate = rate - D * U
        return tau, rate

    def _raw_speed(self, t):
        """Unscaled speed and acceleration."""
        p = self.pull
        w, dw = self._window(t)
        tau, dtau = self.moving_time(t)
        om = 2 * np.pi * p.oscillation_hz
        arg = om * tau + p.oscillation_phase_rad
        m = 1.0 + p.oscillation_amplitude * np.sin(arg)
        dm = p.oscillation_amplitude * om * dtau * np.cos(arg)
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
        v0, v1 = self._fine_v[i], self._fine_v[i + 1]
        s = ((2 * x**3 - 3 * x**2 + 1) * fs[i] + (x**3 - 2 * x**2 + x) * h * v0 * self._scale
             + (-2 * x**3 + 3 * x**2) * fs[i + 1] + (x**3 - x**2) * h * v1 * self._scale)
        return s, v, a

    def times_at_chainage(self, s_m: np.ndarray) -> np.ndarray:
        """First time at which each chainage is reached (during the pull)."""
        moving = np.flatnonzero(np.diff(self._fine_s) > 0) + 1
        return np.interp(s_m, self._fine_s[moving], self._fine_t[moving])

    def roll(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Roll angle and its rate (both on the moving time: constant during a stop)."""
        p = self.pull
        t = np.asarray(t_s, float)
        tau, dtau = self.moving_time(t)
        S, dS = smootherstep(tau / p.duration_s)
        w, dw = self._window(t)
        om = 2 * np.pi * p.roll_wobble_hz
        arg = om * tau
        roll = p.roll_start_rad + p.roll_drift_rad * S + p.roll_wobble_rad * w * np.sin(arg)
        rate = (p.roll_drift_rad * dS * dtau / p.duration_s
                + p.roll_wobble_rad * (dw * np.sin(arg) + w * om * dtau * np.cos(arg)))
        return roll, rate

    def still_windows(self) -> tuple[tuple[float, float], ...]:
        """Where the probe stands still: before the pull, each stop, after the pull."""
        p = self.pull
        return ((0.0, p.t_start_s),) + tuple(p.stops_s) + ((p.end_s, self.t_end_s),)

    def min_pull_speed_m_per_s(self) -> float:
        """Smallest speed away from the start/stop ramps and the stops (checks the
        profile never reverses or nearly stops while it should move)."""
        p = self.pull
        t = np.arange(p.t_start_s + p.ramp_s, p.end_s - p.ramp_s, 0.01)
        for a, b in p.stops_s:
            t = t[(t < a - p.ramp_s) | (t > b + p.ramp_s)]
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
