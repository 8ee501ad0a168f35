"""As-built quantities of a centreline: curvature, bend radius and bending strain along
chainage with their sigma, depth of cover under a ground surface, and the limits check
of run.yaml's ``pipe`` block. Pure numpy; consumes results only (``Centreline``,
``TrajectoryEstimate.joint_position_cov``, ``Run.surface``).

Curvature over a span
    At chainage s the curvature is that of the circle through the centreline at
    s - span/2, s and s + span/2 (Menger curvature, 2 |a x b| / (|a| |b| |c|) of the
    chords a, b and c = a + b): exactly 1/R on an arc of radius R, the chord method of
    HDD and in-line inspection practice. Stations every ``CURVATURE_STEP_M`` from span/2
    to the length - span/2. Bend radius R = 1/curvature, bending strain = D/2 x curvature
    (D = ``pipe.outer_diameter_m``).

Its sigma
    Linearised from the smoother's *joint* posterior of the neighbouring keyframe
    positions (``graphmap.graph.joint``): each of the three points is the linear
    interpolation (in time) of its two keyframes, as the output sigma is, so
    var(kappa) = g^T C g over the six keyframes with their cross-covariances. The
    independent per-point sigmas would overstate it many times (neighbouring errors are
    almost the same). Methods without a joint posterior (the EKFs) get the values with
    sigma "not available". sigma_R = sigma_kappa / kappa^2 (linearised; meaningless where
    kappa is within a few sigma of 0, i.e. on a straight stretch, where R is huge anyway).

Limits (``pipe.min_bend_radius_m``, ``max_bending_strain``, ``min_cover_m``)
    A violating stretch is a run of consecutive stations beyond the limit; it is
    reported with its chainage, the worst value +- sigma and whether it is significant
    at 95 %: (value - limit) / sigma > 1.645 at its worst station (one-sided; for the
    radius tested on the curvature). Without sigma the significance is None.

Depth of cover (``surface.csv``)
    Each ground point is placed on the route by the nearest centreline vertex in plan
    (its chainage and horizontal offset); points more than ``SURFACE_MAX_OFFSET_M`` off
    the route are not used. The ground under the centreline is interpolated linearly
    along chainage between the points used; outside the first..last point and across a
    gap of more than ``SURFACE_MAX_GAP_M`` between two it is not known (null): never
    extrapolated. depth = ground h - (centreline h + D/2) (the crown; the centreline
    when D is not given); sigma = sqrt(sigma_u(centreline)^2 + sigma_u(ground)^2), the
    ground's interpolated from surface.csv's sigma_u (taken as 0 when absent, said in
    ``DepthProfile.notes``). On a cross-slope the height of an offset point is taken as
    the ground above the pipe (error slope x offset): walk over the route.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphmap.config import PipeConfig
from graphmap.evaluate import Centreline
from graphmap.geodesy import LocalFrame
from graphmap.results import RelativePositionCovariance, TrajectoryEstimate
from graphmap.rundata import GroundSurface, Run

CURVATURE_STEP_M = 0.25  # spacing of the curvature stations along chainage
Z95_ONE_SIDED = 1.645  # a violation is significant when (value - limit) / sigma exceeds this
STILL_SPEED_M_PER_S = 0.01  # a centreline segment slower than this spans a still period (chainage_times)
SURFACE_MAX_OFFSET_M = 2.0  # ground points further than this from the route in plan are not used
SURFACE_MAX_GAP_M = 10.0  # no ground is interpolated across a larger gap between two points
NOT_AVAILABLE = ("not available: {method} has no joint posterior of neighbouring positions (the per-point "
                 "sigma would overstate the curvature noise)")


@dataclass(frozen=True)
class BendProfile:
    span_m: float
    chainage_m: np.ndarray  # (M,) stations
    curvature_per_m: np.ndarray  # (M,)
    sigma_curvature_per_m: np.ndarray | None  # (M,) NaN where the span exceeds the joint band; None: not available
    outer_diameter_m: float | None
    sigma_source: str  # "joint posterior" or why not

    @property
    def radius_m(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return 1.0 / self.curvature_per_m

    @property
    def sigma_radius_m(self) -> np.ndarray | None:
        if self.sigma_curvature_per_m is None:
            return None
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.sigma_curvature_per_m / self.curvature_per_m ** 2

    @property
    def strain(self) -> np.ndarray | None:
        return None if self.outer_diameter_m is None else 0.5 * self.outer_diameter_m * self.curvature_per_m

    @property
    def sigma_strain(self) -> np.ndarray | None:
        if self.outer_diameter_m is None or self.sigma_curvature_per_m is None:
            return None
        return 0.5 * self.outer_diameter_m * self.sigma_curvature_per_m


@dataclass(frozen=True)
class DepthProfile:
    chainage_m: np.ndarray  # (K,) the centreline's points
    ground_h_m: np.ndarray  # (K,) NaN where the surface does not cover
    depth_m: np.ndarray  # (K,) cover over the crown, NaN where not covered
    sigma_m: np.ndarray | None  # (K,) None when the centreline has no sigma
    crown_offset_m: float  # D/2, or 0 without a diameter
    points_used: int
    points_total: int
    uncovered_m: tuple[tuple[float, float], ...]  # chainage stretches without ground
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class Violation:
    quantity: str  # "bend radius", "bending strain", "depth of cover"
    start_m: float
    end_m: float
    worst_chainage_m: float
    value: float  # the worst value (radius [m], strain [-], depth [m])
    sigma: float | None
    limit: float
    significant: bool | None  # at 95 % one-sided; None without sigma


@dataclass(frozen=True)
class AsBuilt:
    pipe: PipeConfig
    bends: BendProfile
    depth: DepthProfile | None
    violations: tuple[Violation, ...]
    notes: tuple[str, ...] = ()


# --- curvature --------------------------------------------------------------------
def menger_curvature(p1: np.ndarray, p2: np.ndarray, p3: np.ndarray) -> np.ndarray:
    """Curvature of the circle through three points (..., 3) -> (...): 2|a x b|/(|a||b||c|)."""
    a, b = p2 - p1, p3 - p2
    c = p3 - p1
    den = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) * np.linalg.norm(c, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = 2.0 * np.linalg.norm(np.cross(a, b), axis=-1) / den
    return np.where(den > 0, k, np.nan)


def _menger_gradient(P: np.ndarray, h: float = 1e-5) -> np.ndarray:
    """d kappa / d P for P (M, 3 points, 3) -> (M, 3, 3), central differences."""
    g = np.empty_like(P)
    for i in range(3):
        for j in range(3):
            Pp, Pm = P.copy(), P.copy()
            Pp[:, i, j] += h
            Pm[:, i, j] -= h
            g[:, i, j] = (menger_curvature(*np.moveaxis(Pp, 1, 0)) - menger_curvature(*np.moveaxis(Pm, 1, 0))) / (2 * h)
    return g


def span_points(chainage_m: np.ndarray, p_n_m: np.ndarray, stations_m: np.ndarray, span_m: float) -> np.ndarray:
    """(M, 3, 3): the points at s - span/2, s, s + span/2 of a polyline given by chainage."""
    h = 0.5 * span_m
    out = np.empty((len(stations_m), 3, 3))
    for i, d in enumerate((-h, 0.0, h)):
        for ax in range(3):
            out[:, i, ax] = np.interp(stations_m + d, chainage_m, p_n_m[:, ax])
    return out


def curvature_stations(length_m: float, span_m: float, step_m: float = CURVATURE_STEP_M) -> np.ndarray:
    if length_m < span_m:
        return np.zeros(0)
    return np.arange(0.5 * span_m, length_m - 0.5 * span_m + 1e-9, step_m)


def _curvature_sigma(joint: RelativePositionCovariance, t_pts: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """sigma of kappa from the joint keyframe covariance; t_pts (M, 3) the points' times,
    grad (M, 3, 3) d kappa / d point. Each point is the time-linear interpolation of its two
    keyframes, so kappa's gradient on the six keyframe terms sums to zero (a common shift
    of the points leaves the curvature unchanged); var = |S^T g|^2, never negative."""
    tk = joint.t_s
    K = len(tk)
    i = np.clip(np.searchsorted(tk, t_pts, side="right") - 1, 0, max(K - 2, 0))
    f = np.clip((t_pts - tk[i]) / np.maximum(tk[np.minimum(i + 1, K - 1)] - tk[i], 1e-12), 0.0, 1.0)
    kf = np.concatenate([i, np.minimum(i + 1, K - 1)], axis=1)  # (M, 6)
    w = np.concatenate([1.0 - f, f], axis=1)  # (M, 6)
    g = np.concatenate([grad, grad], axis=1) * w[..., None]  # (M, 6, 3) gradient on each keyframe term
    return np.sqrt(joint.combination_variance(kf, g))


def chainage_times(cl: Centreline, s_m: np.ndarray) -> np.ndarray:
    """The time the centreline passed chainage ``s_m``, for the keyframes of its sigma.

    A still period is one segment of the decimated centreline, from the instant the probe
    stopped to the one it had moved ``evaluate.MIN_STEP_M`` on; a point on it takes the
    segment's end, when the probe left, not the time-linear instant inside the stop. The
    position is the same either way; the keyframes are not: the entry's 30 s still start
    put the first station's first point 30 keyframes before the others, past the joint
    covariance's band (no sigma there). ``graph.joint.band_for_span`` already brackets a
    still chainage by the last still keyframe."""
    c, t = cl.chainage_m, cl.t_s
    out = np.interp(s_m, c, t)
    if len(c) < 2:
        return out
    slow = np.diff(c) < STILL_SPEED_M_PER_S * np.diff(t)
    j = np.clip(np.searchsorted(c, s_m, side="left") - 1, 0, len(c) - 2)
    return np.where(slow[j], t[j + 1], out)


def span_times(cl: Centreline, stations_m: np.ndarray, span_m: float) -> np.ndarray:
    """(M, 3) the times of each station's three span points (start, middle, end;
    ``chainage_times``): the instants whose keyframes the curvature sigma is for."""
    if not len(stations_m):
        return np.zeros((0, 3))
    return np.column_stack([chainage_times(cl, stations_m + d) for d in (-0.5 * span_m, 0.0, 0.5 * span_m)])


def bend_profile(cl: Centreline, est: TrajectoryEstimate, pipe: PipeConfig) -> BendProfile:
    span = pipe.curvature_span_m
    s = curvature_stations(cl.length_m, span)
    P = span_points(cl.chainage_m, cl.p_n_m, s, span)
    kappa = menger_curvature(P[:, 0], P[:, 1], P[:, 2]) if len(s) else np.zeros(0)
    joint = est.joint_position_cov
    if joint is None:
        return BendProfile(span, s, kappa, None, pipe.outer_diameter_m, NOT_AVAILABLE.format(method=est.method))
    sig = _curvature_sigma(joint, span_times(cl, s, span), _menger_gradient(P)) if len(s) else np.zeros(0)
    return BendProfile(span, s, kappa, sig, pipe.outer_diameter_m, "joint posterior")


# --- limits -----------------------------------------------------------------------
def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(first, last)] index runs where mask is True."""
    if not len(mask):
        return []
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def _stretches(quantity: str, s: np.ndarray, excess: np.ndarray, sigma_excess: np.ndarray | None,
               value, sigma_value, limit: float) -> list[Violation]:
    """Stretches where ``excess`` (> 0 beyond the limit) is positive; ``value``/``sigma_value``
    functions of the station index give the reported worst value."""
    out = []
    for a, b in _runs(np.nan_to_num(excess, nan=-1.0) > 0):
        w = a + int(np.argmax(excess[a:b + 1]))
        sig = None if sigma_excess is None or not np.isfinite(sigma_excess[w]) else float(sigma_excess[w])
        out.append(Violation(quantity, float(s[a]), float(s[b]), float(s[w]), float(value(w)),
                             None if sig is None else float(sigma_value(w)), float(limit),
                             None if sig is None else bool(excess[w] / sig > Z95_ONE_SIDED)))
    return out


def bend_violations(b: BendProfile, pipe: PipeConfig) -> list[Violation]:
    out = []
    k, sk = b.curvature_per_m, b.sigma_curvature_per_m
    if pipe.min_bend_radius_m is not None:
        k_lim = 1.0 / pipe.min_bend_radius_m
        sr = b.sigma_radius_m
        out += _stretches("bend radius", b.chainage_m, k - k_lim, sk, lambda w: b.radius_m[w],
                          lambda w: sr[w], pipe.min_bend_radius_m)
    if pipe.max_bending_strain is not None and b.strain is not None:
        se = b.sigma_strain
        out += _stretches("bending strain", b.chainage_m, b.strain - pipe.max_bending_strain, se,
                          lambda w: b.strain[w], lambda w: se[w], pipe.max_bending_strain)
    return out


# --- depth of cover -----------------------------------------------------------------
def _on_route(cl: Centreline, e_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chainage and plan offset of points (N, 2): nearest centreline vertex (<= 0.1 m apart)."""
    v = cl.p_n_m[:, :2]
    ch = np.empty(len(e_n))
    off = np.empty(len(e_n))
    for a in range(0, len(e_n), 256):
        d = np.linalg.norm(e_n[a:a + 256, None, :] - v[None], axis=-1)
        j = np.argmin(d, axis=1)
        ch[a:a + 256] = cl.chainage_m[j]
        off[a:a + 256] = d[np.arange(len(j)), j]
    return ch, off


def depth_of_cover(cl: Centreline, surface: GroundSurface, frame: LocalFrame,
                   outer_diameter_m: float | None = None) -> DepthProfile:
    p = np.asarray(frame.geodetic_to_enu(surface.lat_deg, surface.lon_deg, surface.h_m), float).reshape(-1, 3)
    ch, off = _on_route(cl, p[:, :2])
    use = off <= SURFACE_MAX_OFFSET_M
    notes = []
    if not use.all():
        notes.append(f"{int((~use).sum())} of {len(use)} surface.csv points are more than "
                     f"{SURFACE_MAX_OFFSET_M:g} m off the route in plan: not used")
    order = np.argsort(ch[use], kind="stable")
    gs, gh = ch[use][order], np.asarray(surface.h_m, float)[use][order]
    gsig = None if surface.sigma_u_m is None else np.asarray(surface.sigma_u_m, float)[use][order]
    if surface.sigma_u_m is None:
        notes.append("surface.csv has no sigma_u: the ground is taken as exact in the depth sigma")
    s = cl.chainage_m
    crown = 0.5 * outer_diameter_m if outer_diameter_m is not None else 0.0
    if outer_diameter_m is None:
        notes.append("no pipe.outer_diameter_m: cover is measured to the centreline, not the crown")
    covered = np.zeros(len(s), bool)
    if len(gs) >= 2:
        j = np.searchsorted(gs, s, side="right")
        inside = (s >= gs[0]) & (s <= gs[-1])
        jj = np.clip(j, 1, len(gs) - 1)
        gap = gs[jj] - gs[jj - 1]
        covered = inside & (gap <= SURFACE_MAX_GAP_M)
    ground = np.full(len(s), np.nan)
    if covered.any():
        ground[covered] = np.interp(s[covered], gs, gh)
    depth = ground - (cl.h_m + crown)
    sigma = None
    if cl.sigma_p_n_m is not None:
        sg = np.interp(s, gs, gsig) if gsig is not None and len(gs) else np.zeros(len(s))
        sigma = np.where(covered, np.sqrt(cl.sigma_p_n_m[:, 2] ** 2 + sg ** 2), np.nan)
    unc = tuple((float(s[a]), float(s[b])) for a, b in _runs(~covered))
    if unc:
        notes.append("the surface does not cover " + ", ".join(f"{a:.1f}–{b:.1f} m" for a, b in unc)
                     + " of chainage: no depth there (never extrapolated)")
    return DepthProfile(s, ground, depth, sigma, crown, int(use.sum()), len(use), unc, tuple(notes))


def depth_violations(dp: DepthProfile, min_cover_m: float | None) -> list[Violation]:
    if min_cover_m is None:
        return []
    short = min_cover_m - dp.depth_m
    return _stretches("depth of cover", dp.chainage_m, short, dp.sigma_m, lambda w: dp.depth_m[w],
                      lambda w: dp.sigma_m[w], min_cover_m)


# --- everything -------------------------------------------------------------------
def as_built(cl: Centreline, est: TrajectoryEstimate, run: Run) -> AsBuilt:
    pipe = run.config.pipe
    b = bend_profile(cl, est, pipe)
    notes = []
    if b.sigma_curvature_per_m is not None and len(b.chainage_m) and np.isnan(b.sigma_curvature_per_m).any():
        notes.append(f"{int(np.isnan(b.sigma_curvature_per_m).sum())} curvature stations span more keyframes "
                     "than the joint covariance holds (a long stop): no sigma there")
    if pipe.max_bending_strain is not None and pipe.outer_diameter_m is None:
        notes.append("pipe.max_bending_strain needs pipe.outer_diameter_m: strain not checked")
    dp = depth_of_cover(cl, run.surface, cl.frame, pipe.outer_diameter_m) if run.surface is not None else None
    if dp is None and pipe.min_cover_m is not None:
        notes.append("pipe.min_cover_m given but the run has no surface.csv: cover not checked")
    v = bend_violations(b, pipe) + (depth_violations(dp, pipe.min_cover_m) if dp is not None else [])
    return AsBuilt(pipe, b, dp, tuple(v), tuple(notes))


def _fin(x, d: int = 6):
    x = float(x)
    return round(x, d) if np.isfinite(x) else None


def max_with_sigma(b: BendProfile):
    """Index of the largest curvature (None if no station)."""
    if not len(b.curvature_per_m) or not np.isfinite(b.curvature_per_m).any():
        return None
    return int(np.nanargmax(b.curvature_per_m))


def as_built_to_dict(a: AsBuilt) -> dict:
    """metrics.json ``asbuilt``: the limits, the tightest bend, the shallowest cover and
    every violating stretch."""
    b = a.bends
    i = max_with_sigma(b)
    tight = None
    if i is not None:
        sk = None if b.sigma_curvature_per_m is None else _fin(b.sigma_curvature_per_m[i], 8)
        tight = {"chainage_m": _fin(b.chainage_m[i], 3), "curvature_per_m": _fin(b.curvature_per_m[i], 8),
                 "sigma_curvature_per_m": sk, "radius_m": _fin(b.radius_m[i], 3),
                 "sigma_radius_m": None if b.sigma_radius_m is None else _fin(b.sigma_radius_m[i], 3),
                 "strain": None if b.strain is None else _fin(b.strain[i], 8),
                 "sigma_strain": None if b.sigma_strain is None else _fin(b.sigma_strain[i], 8)}
    depth = None
    if a.depth is not None:
        d = a.depth
        j = int(np.nanargmin(d.depth_m)) if np.isfinite(d.depth_m).any() else None
        depth = {"points_used": d.points_used, "points_total": d.points_total,
                 "covered_fraction": _fin(np.mean(np.isfinite(d.depth_m)), 4),
                 "uncovered_m": [list(u) for u in d.uncovered_m],
                 "min_depth_m": None if j is None else _fin(d.depth_m[j], 4),
                 "min_depth_sigma_m": None if j is None or d.sigma_m is None else _fin(d.sigma_m[j], 4),
                 "min_depth_chainage_m": None if j is None else _fin(d.chainage_m[j], 3),
                 "to": "crown" if d.crown_offset_m else "centreline", "notes": list(d.notes)}
    p = a.pipe
    return {"pipe": {"outer_diameter_m": p.outer_diameter_m, "min_bend_radius_m": p.min_bend_radius_m,
                     "max_bending_strain": p.max_bending_strain, "min_cover_m": p.min_cover_m,
                     "curvature_span_m": p.curvature_span_m},
            "sigma_source": b.sigma_source, "tightest_bend": tight, "depth_of_cover": depth,
            "violations": [{"quantity": v.quantity, "start_m": _fin(v.start_m, 3), "end_m": _fin(v.end_m, 3),
                            "worst_chainage_m": _fin(v.worst_chainage_m, 3), "value": _fin(v.value, 8),
                            "sigma": None if v.sigma is None else _fin(v.sigma, 8), "limit": v.limit,
                            "significant_95": v.significant} for v in a.violations],
            "notes": list(a.notes)}


def station_label(chainage_m: float) -> str:
    """HDD-style metric station: km + metres, e.g. 1+234.500."""
    km = int(chainage_m // 1000.0)
    return f"{km}+{chainage_m - 1000.0 * km:07.3f}"
