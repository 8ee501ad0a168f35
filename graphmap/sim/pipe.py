"""Pipe centreline geometry for the simulator.

A pipe is a chain of pieces. Along each piece the heading and the pitch change by
the piece's ``turn`` and ``climb`` with a C2 "smootherstep" profile, so curvature
(and hence the probe's angular rate and lateral acceleration) is continuous: a
straight length is a piece with no change, a joint or bend a short piece with a
change, a continuously curving bore a chain of long turning pieces.

Heading is clockwise from north, pitch positive up; the unit tangent in ENU is
``d = [cos(pitch) sin(heading), cos(pitch) cos(heading), sin(pitch)]``.
Positions are the integral of ``d`` over arc length ``s``, computed once on a
fine grid and evaluated by cubic Hermite interpolation (the tangent is known
exactly), which keeps them consistent with the analytic derivatives to ~1e-9 m.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_GRID_STEP_M = 0.002


def smootherstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """S(x) = 10x^3 - 15x^4 + 6x^5 on [0, 1] (clamped outside) and dS/dx."""
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x**2), 30.0 * x**2 * (1.0 - x) ** 2


@dataclass(frozen=True)
class PipePiece:
    length_m: float
    turn_rad: float = 0.0  # heading change over the piece (positive: to the right)
    climb_rad: float = 0.0  # pitch change over the piece (positive: nose up)


@dataclass(frozen=True)
class PipeGeometry:
    start_n_m: np.ndarray  # (3,) position of chainage 0 in the local ENU frame
    initial_heading_rad: float
    initial_pitch_rad: float
    pieces: tuple[PipePiece, ...]
    _s_knots: np.ndarray = field(init=False, repr=False, compare=False)
    _grid_s: np.ndarray = field(init=False, repr=False, compare=False)
    _grid_p: np.ndarray = field(init=False, repr=False, compare=False)
    _grid_d: np.ndarray = field(init=False, repr=False, compare=False)  # tangents at _grid_s

    def __post_init__(self) -> None:
        lengths = np.array([p.length_m for p in self.pieces], float)
        if len(lengths) == 0 or np.any(lengths <= 0):
            raise ValueError("a pipe needs at least one piece, each of positive length")
        object.__setattr__(self, "_s_knots", np.concatenate([[0.0], np.cumsum(lengths)]))
        n = max(int(np.ceil(self.length_m / _GRID_STEP_M)), 2)
        s = np.linspace(0.0, self.length_m, n + 1)
        d = self.tangent(s)
        ds = np.diff(s)[:, None]
        # Simpson on each interval with the exact midpoint tangent
        mid = self.tangent(0.5 * (s[1:] + s[:-1]))
        inc = ds / 6.0 * (d[1:] + 4.0 * mid + d[:-1])
        p = np.vstack([np.zeros(3), np.cumsum(inc, axis=0)]) + np.asarray(self.start_n_m, float)
        object.__setattr__(self, "_grid_s", s)
        object.__setattr__(self, "_grid_p", p)
        object.__setattr__(self, "_grid_d", d)

    @property
    def length_m(self) -> float:
        return float(sum(p.length_m for p in self.pieces))

    def angles(self, s_m) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(heading, pitch, d heading/ds, d pitch/ds) at chainages s.

        Each sample is evaluated on its own piece only (O(samples), not O(samples x
        pieces)); the angles at the start of each piece are the running sums of the
        earlier pieces' changes, accumulated in piece order."""
        s = np.clip(np.asarray(s_m, float), 0.0, self.length_m)
        n = len(self.pieces)
        turn = np.array([q.turn_rad for q in self.pieces])
        climb = np.array([q.climb_rad for q in self.pieces])
        length = np.array([q.length_m for q in self.pieces])
        h0 = np.empty(n)
        p0 = np.empty(n)
        h, p = float(self.initial_heading_rad), float(self.initial_pitch_rad)
        for k in range(n):
            h0[k], p0[k] = h, p
            h, p = h + turn[k], p + climb[k]
        k = np.clip(np.searchsorted(self._s_knots, s, side="right") - 1, 0, n - 1)
        S, dS = smootherstep((s - self._s_knots[k]) / length[k])
        heading = h0[k] + turn[k] * S
        pitch = p0[k] + climb[k] * S
        return heading, pitch, turn[k] * dS / length[k], climb[k] * dS / length[k]

    def tangent(self, s_m) -> np.ndarray:
        heading, pitch, _, _ = self.angles(s_m)
        return _tangent(heading, pitch)

    def tangent_and_derivative(self, s_m) -> tuple[np.ndarray, np.ndarray]:
        """Unit tangent d(s) and dd/ds, each (N, 3) in ENU."""
        h, p, dh, dp = self.angles(s_m)
        d = _tangent(h, p)
        d_H_h = np.stack([np.cos(p) * np.cos(h), -np.cos(p) * np.sin(h), np.zeros_like(h)], axis=-1)
        d_H_p = np.stack([-np.sin(p) * np.sin(h), -np.sin(p) * np.cos(h), np.cos(p)], axis=-1)
        return d, d_H_h * dh[..., None] + d_H_p * dp[..., None]

    def position(self, s_m) -> np.ndarray:
        """Centreline position p_n(s), (N, 3), by cubic Hermite on the fine grid."""
        s = np.clip(np.atleast_1d(np.asarray(s_m, float)), 0.0, self.length_m)
        gs, gp = self._grid_s, self._grid_p
        i = np.clip(np.searchsorted(gs, s, side="right") - 1, 0, len(gs) - 2)
        h = gs[i + 1] - gs[i]
        x = ((s - gs[i]) / h)[:, None]
        d0, d1 = self._grid_d[i], self._grid_d[i + 1]
        h = h[:, None]
        h00 = 2 * x**3 - 3 * x**2 + 1
        h10 = x**3 - 2 * x**2 + x
        h01 = -2 * x**3 + 3 * x**2
        h11 = x**3 - x**2
        return h00 * gp[i] + h10 * h * d0 + h01 * gp[i + 1] + h11 * h * d1

    def reversed(self) -> "PipeGeometry":
        """The same pipe traversed from its far end back to chainage 0."""
        end = self.position([self.length_m])[0]
        h, p, _, _ = self.angles(np.array([self.length_m]))
        pieces = tuple(PipePiece(q.length_m, -q.turn_rad, q.climb_rad) for q in reversed(self.pieces))
        return PipeGeometry(end, float(h[0] + np.pi), float(-p[0]), pieces)


def _tangent(heading: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(pitch) * np.sin(heading), np.cos(pitch) * np.cos(heading), np.sin(pitch)], axis=-1)
