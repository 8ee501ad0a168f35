"""Straight sections, bends and joints of a pipe, detected from a trajectory estimate.

Pure functions on arrays (times, IMU positions and attitudes in ``n``), typed results.
The estimator runs them on its own first solution (``graphmap.graph.pipe``): the
tangent of a smoothed estimate is far less noisy than the raw gyro, and its
chainage has the odometer scale the GNSS ends calibrated.

Method
------
1. Chainage ``s`` = arc length of the estimated IMU track; the track's tangent
   ``x(s)`` is the probe's axis of travel (the odometer axis, ``R_nb R_bo e_x``),
   resampled on a grid of ``grid_step_m``.
2. Curvature ``kappa(s)`` = angle between ``x(s - w/2)`` and ``x(s + w/2)`` over
   ``w = curvature_window_m`` (pitch and yaw together; roll about the axis does not
   count).
3. Straight candidates: maximal runs with ``kappa < straight_max_curvature``, trimmed
   by ``trim_m`` at both ends (a bend's smooth tails), kept if at least
   ``min_length_m`` long, the tangent turns by less than ``max_turn`` between the
   first and last metre, and a line fits the positions within ``max_line_rms_m``.
   A continuously curving bore has runs of low curvature only where its
   curvature changes sign or passes through zero, shorter than ``min_length_m``.
4. Bends: runs with ``kappa > bend_min_curvature`` whose total rotation is at least
   ``bend_min_angle``; a bend's chainage is the rotation-weighted centroid of the
   tangent's turning, its time the instant the IMU passed it.
5. Joints (``joint_checkpoints``): with a known pipe length ``L`` (run.yaml
   ``pipe_section_m``), consecutive bends whose chainages differ by a whole number of
   lengths (within ``joint_tolerance`` x L) are joints ``n x L`` apart along the pipe:
   a chainage checkpoint independent of the odometer and the GNSS ends. Where the
   wheels jolt at the joints (``graphmap.shocks``), the shocks give the joints on
   straight runs too (``shock_checkpoints``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from graphmap.shocks import Shock

DEG = math.pi / 180.0


@dataclass(frozen=True)
class SectionSettings:
    """Thresholds of the detection (SI units; see the module docstring)."""

    grid_step_m: float = 0.05
    curvature_window_m: float = 0.4
    straight_max_curvature_rad_per_m: float = 0.3 * DEG
    trim_m: float = 0.1
    min_length_m: float = 3.0
    max_turn_rad: float = 0.5 * DEG
    max_line_rms_m: float = 0.01
    bend_min_curvature_rad_per_m: float = 2.0 * DEG
    bend_min_angle_rad: float = 2.0 * DEG
    joint_tolerance: float = 0.03


@dataclass(frozen=True)
class StraightSection:
    s_start_m: float  # chainage along the estimate
    s_end_m: float
    t_start_s: float  # when the IMU passed them
    t_end_s: float
    direction_n: np.ndarray  # (3,) unit, the fitted line's direction (along the pass)
    turn_rad: float  # tangent change between the first and last metre
    line_rms_m: float  # RMS distance of the track from the fitted line

    @property
    def length_m(self) -> float:
        return self.s_end_m - self.s_start_m


@dataclass(frozen=True)
class Bend:
    s_m: float  # centroid of the turning
    t_s: float
    angle_rad: float  # total tangent change across the bend
    s_start_m: float
    s_end_m: float


@dataclass(frozen=True)
class JointCheckpoint:
    """Two bends, or two shocks (``graphmap.shocks``), taken as joints ``n_sections``
    pipe lengths apart."""

    first: Bend | Shock
    second: Bend | Shock
    n_sections: int
    length_m: float  # n_sections x pipe length: the true arc between them
    estimated_length_m: float  # their chainage difference in the estimate


@dataclass(frozen=True)
class SectionDetection:
    s_m: np.ndarray  # (G,) chainage grid
    curvature_rad_per_m: np.ndarray  # (G,)
    sections: tuple[StraightSection, ...]
    bends: tuple[Bend, ...]
    rejected: tuple[tuple[float, float, str], ...]  # (s_start, s_end, reason) of dropped candidates


def chainage(p_n_m: np.ndarray) -> np.ndarray:
    """Cumulative arc length of a track (N,)."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_n_m, axis=0), axis=1))])


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between rows of unit vectors (robust near 0)."""
    return 2.0 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end] index pairs (inclusive) of the True runs of a boolean array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def detect_sections(t_s: np.ndarray, p_n_m: np.ndarray, R_nb: np.ndarray,
                    settings: SectionSettings | None = None,
                    axis_b: np.ndarray | None = None) -> SectionDetection:
    """Straight sections and bends along one pass (see the module docstring). ``axis_b``:
    the body-frame direction of the probe's travel (default body x; the estimator gives
    the odometer axis ``R_bo e_x`` with its estimated mount angles)."""
    st = settings or SectionSettings()
    axis = np.array([1.0, 0.0, 0.0]) if axis_b is None else np.asarray(axis_b, float) / np.linalg.norm(axis_b)
    t_s = np.asarray(t_s, float)
    p = np.asarray(p_n_m, float)
    s_all = chainage(p)
    keep = np.concatenate([[True], np.diff(s_all) > 1e-9])
    s_k, t_k, p_k = s_all[keep], t_s[keep], p[keep]
    x_k = np.asarray(R_nb, float)[keep] @ axis
    length = float(s_k[-1])
    n = int(np.floor(length / st.grid_step_m)) + 1
    if n < 3:
        return SectionDetection(np.zeros(0), np.zeros(0), (), (), ())
    g = np.arange(n) * st.grid_step_m
    x = np.column_stack([np.interp(g, s_k, x_k[:, i]) for i in range(3)])
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    pg = np.column_stack([np.interp(g, s_k, p_k[:, i]) for i in range(3)])
    tg = np.interp(g, s_k, t_k)

    half = max(1, int(round(0.5 * st.curvature_window_m / st.grid_step_m)))
    lo = np.clip(np.arange(n) - half, 0, n - 1)
    hi = np.clip(np.arange(n) + half, 0, n - 1)
    span = np.maximum((hi - lo) * st.grid_step_m, st.grid_step_m)
    kappa = _angle(x[lo], x[hi]) / span

    sections, rejected = [], []
    trim = int(round(st.trim_m / st.grid_step_m))
    metre = max(1, int(round(1.0 / st.grid_step_m)))
    for a, b in _runs(kappa < st.straight_max_curvature_rad_per_m):
        # the pipe's ends are ends, not bend tails: no trim there
        a2 = a + (trim if a > 0 else 0)
        b2 = b - (trim if b < n - 1 else 0)
        if b2 <= a2 or g[b2] - g[a2] < st.min_length_m:
            if b > a:
                rejected.append((float(g[a]), float(g[b]), "short"))
            continue
        x0 = x[a2:a2 + metre].mean(axis=0)
        x1 = x[b2 - metre + 1:b2 + 1].mean(axis=0)
        turn = float(_angle(x0 / np.linalg.norm(x0), x1 / np.linalg.norm(x1)))
        seg = pg[a2:b2 + 1]
        centred = seg - seg.mean(axis=0)
        _, sv, vt = np.linalg.svd(centred, full_matrices=False)
        direction = vt[0] if vt[0] @ (seg[-1] - seg[0]) > 0 else -vt[0]
        rms = float(np.sqrt(np.sum(sv[1:] ** 2) / len(seg)))
        if turn > st.max_turn_rad:
            rejected.append((float(g[a2]), float(g[b2]), f"turns {turn / DEG:.2f} deg"))
            continue
        if rms > st.max_line_rms_m:
            rejected.append((float(g[a2]), float(g[b2]), f"line RMS {rms:.3f} m"))
            continue
        sections.append(StraightSection(float(g[a2]), float(g[b2]), float(tg[a2]), float(tg[b2]), direction,
                                        turn, rms))

    bends = []
    dtheta = np.append(_angle(x[:-1], x[1:]), 0.0)
    for a, b in _runs(kappa > st.bend_min_curvature_rad_per_m):
        lo_i, hi_i = max(a - half, 0), min(b + half, n - 1)
        angle = float(_angle(x[lo_i], x[hi_i]))
        if angle < st.bend_min_angle_rad:
            continue
        w = dtheta[lo_i:hi_i]
        s_c = float(np.sum(w * (g[lo_i:hi_i] + 0.5 * st.grid_step_m)) / max(np.sum(w), 1e-12))
        bends.append(Bend(s_c, float(np.interp(s_c, s_k, t_k)), angle, float(g[lo_i]), float(g[hi_i])))
    return SectionDetection(g, kappa, tuple(sections), tuple(bends), tuple(rejected))


def joint_checkpoints(bends: tuple[Bend, ...], pipe_section_m: float | None,
                      settings: SectionSettings | None = None) -> tuple[JointCheckpoint, ...]:
    """Consecutive bends a whole number of pipe lengths apart (see the module docstring).
    None or no bends: no checkpoints."""
    st = settings or SectionSettings()
    if not pipe_section_m or len(bends) < 2:
        return ()
    L = float(pipe_section_m)
    out = []
    for b0, b1 in zip(bends[:-1], bends[1:]):
        ds = b1.s_m - b0.s_m
        n = int(round(ds / L))
        if n >= 1 and abs(ds - n * L) <= st.joint_tolerance * L:
            out.append(JointCheckpoint(b0, b1, n, n * L, ds))
    return tuple(out)


def shock_checkpoints(shocks: tuple[Shock, ...], pipe_section_m: float | None,
                      settings: SectionSettings | None = None) -> tuple[JointCheckpoint, ...]:
    """Joints from shocks placed on a track (``graphmap.shocks.at_chainage``): each
    shock with the nearest later one a whole number of pipe lengths away (within
    ``joint_tolerance`` x L). Each wheel set jolts at every joint, so the front set's
    shocks pair with each other and the rear set's with each other (the wheelbase is
    not a pipe length); a missed shock leaves a checkpoint over two lengths."""
    st = settings or SectionSettings()
    if not pipe_section_m or len(shocks) < 2:
        return ()
    L = float(pipe_section_m)
    ordered = sorted(shocks, key=lambda sh: sh.s_m)
    out = []
    for i, a in enumerate(ordered):
        for b in ordered[i + 1:]:
            ds = b.s_m - a.s_m
            n = int(round(ds / L))
            if n >= 1 and abs(ds - n * L) <= st.joint_tolerance * L:
                out.append(JointCheckpoint(a, b, n, n * L, ds))
                break
    return tuple(out)
