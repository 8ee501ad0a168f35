"""Evaluation of a trajectory estimate: the output centreline, errors against truth,
and the comparison table (thesis Table 6.2). No plotting, no file I/O.

Frames and signs
----------------
The estimate and every truth source are put in the estimate's local ENU frame
(``est.frame``). Errors are **signed, estimate - truth**; the N/E/H error of a
point is the n/e/u component of that difference (H is height, i.e. up).

Statistics (``AxisStats``) follow thesis Table 6.2: ``rms``, and ``min``/``max``
of the *absolute* error (the thesis lists only non-negative Min/Max values);
the signed extremes and the mean (bias) are kept beside them.

Horizontal RMS
    ``horizontal_rms_m`` is the RMS of the 2-D (radial) error
    ``sqrt(dN^2 + dE^2)``; ``horizontal_rms_per_axis_m`` is
    ``sqrt((N_rms^2 + E_rms^2) / 2)``, the figure the thesis quotes as "the
    horizontal error" (0.45 m for the loosely coupled EKF from N 0.49, E 0.41).
    The two differ by a factor sqrt(2); improvement percentages are the same
    with either.

Chainage and resampling of the centreline (``centreline``)
    Chainage is the cumulative 3-D arc length of the estimated IMU track from
    the first epoch. The estimate's epochs are kept in time order (t strictly
    increasing), except that an epoch is dropped when it lies less than
    ``MIN_STEP_M`` (2 cm) from the last kept point: this removes the repeated
    points while the probe stands still, so position jitter during a still
    period adds neither rows nor chainage, and epoch-to-epoch noise of a rough
    (filtered) track inflates the chainage far less than at the IMU rate (arc
    length is measured over chords of at least 2 cm; on the thesis's
    0.3 m/s pull at 100 Hz that keeps about every seventh epoch, and cuts a
    bend of 1 m radius by under 1 µm per chord). Where two kept points are more than
    ``MAX_STEP_M`` (0.1 m) apart, points are inserted by linear interpolation
    (position, time, sigma), so the output has a point at least every 0.1 m.
    A run that goes out and back (A -> B -> A) therefore has a chainage of
    about twice the pipe length; chainage never decreases.

Pipe length (for "% of length")
    The span of truth.csv's chainage when truth.csv exists, else the arc length
    of the estimated centreline.
"""

from __future__ import annotations

import io as _stdio
import logging
import math
from dataclasses import asdict, dataclass, fields, is_dataclass

import numpy as np

from graphmap.alignment import occupation_time_s
from graphmap.geodesy import LocalFrame, project
from graphmap.results import TrajectoryEstimate
from graphmap.rundata import Run

log = logging.getLogger(__name__)

MIN_STEP_M = 0.02  # centreline: drop epochs closer than this to the last kept point
MAX_STEP_M = 0.1  # centreline: insert points so consecutive ones are at most this far apart
SLIP_WEIGHT_THRESHOLD = 0.5  # robust weight below which an odometer measurement counts as rejected
REFERENCE_METHOD = "ekf-lc"  # improvements are reported against the loosely coupled EKF

CENTRELINE_COLS = ("chainage", "t", "e", "n", "u", "lat", "lon", "h")
SIGMA_COLS = ("sigma_e", "sigma_n", "sigma_u")
PROJECTED_COLS = ("easting", "northing")


# --- centreline ---------------------------------------------------------------
@dataclass(frozen=True)
class Centreline:
    """The estimated pipe centreline, resampled for output (see module docstring)."""

    method: str
    frame: LocalFrame
    chainage_m: np.ndarray  # (K,) cumulative 3-D arc length from the first epoch
    t_s: np.ndarray  # (K,) strictly increasing
    p_n_m: np.ndarray  # (K, 3) ENU in ``frame``
    lat_deg: np.ndarray  # (K,)
    lon_deg: np.ndarray  # (K,)
    h_m: np.ndarray  # (K,) ellipsoidal
    sigma_p_n_m: np.ndarray | None = None  # (K, 3) 1-sigma e, n, u
    crs: str | None = None  # projected CRS of easting/northing
    easting_m: np.ndarray | None = None
    northing_m: np.ndarray | None = None

    @property
    def length_m(self) -> float:
        return float(self.chainage_m[-1]) if len(self.chainage_m) else 0.0

    def columns(self) -> dict[str, np.ndarray]:
        """The centreline.csv columns, in order (sigma and easting/northing when present)."""
        cols = {"chainage": self.chainage_m, "t": self.t_s,
                "e": self.p_n_m[:, 0], "n": self.p_n_m[:, 1], "u": self.p_n_m[:, 2],
                "lat": self.lat_deg, "lon": self.lon_deg, "h": self.h_m}
        if self.sigma_p_n_m is not None:
            for i, c in enumerate(SIGMA_COLS):
                cols[c] = self.sigma_p_n_m[:, i]
        if self.easting_m is not None and self.northing_m is not None:
            cols["easting"] = self.easting_m
            cols["northing"] = self.northing_m
        return cols


def arc_length(p_m: np.ndarray) -> np.ndarray:
    """Cumulative 3-D arc length of a polyline (K, 3) -> (K,), starting at 0."""
    p = np.asarray(p_m, float)
    if len(p) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def _decimate_still(p: np.ndarray, min_step_m: float) -> np.ndarray:
    """Indices of the epochs kept: each at least ``min_step_m`` from the previous kept one
    (the last epoch is always kept if it moved at all).

    The test is ``np.linalg.norm(p[i] - last) >= min_step_m``, taken exactly as written only
    where it is close: the squared distance in Python floats (the same differences, summed
    perhaps in another order: a few ulps apart) decides every epoch more than a relative
    1e-9 away from the threshold, ~50x faster than a numpy call per epoch (2 million
    epochs of a 10 km pass at the IMU rate took ~15 s)."""
    keep = [0]
    rows = np.asarray(p, float).tolist()
    lx, ly, lz = rows[0]
    below, above = (min_step_m * (1.0 - 1e-9)) ** 2, (min_step_m * (1.0 + 1e-9)) ** 2
    for i in range(1, len(rows)):
        x, y, z = rows[i]
        dx, dy, dz = x - lx, y - ly, z - lz
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < below:
            continue
        if d2 > above or np.linalg.norm(p[i] - np.array([lx, ly, lz])) >= min_step_m:
            keep.append(i)
            lx, ly, lz = x, y, z
    return np.asarray(keep, dtype=int)


def _densify(s: np.ndarray, max_step_m: float) -> np.ndarray:
    """Parameter values (in index units, fractional) so that consecutive chainage steps
    of ``s`` are at most ``max_step_m``: 0, then for each interval i split in n_i equal
    steps ``i + (1..n_i) / n_i`` (vectorised; the same arithmetic as a loop per interval)."""
    s = np.asarray(s, float)
    if len(s) < 2:
        return np.array([0.0])
    n = np.maximum(1, np.ceil(np.diff(s) / max_step_m - 1e-9)).astype(np.int64)
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    i = np.repeat(np.arange(len(n)), n)
    j = np.arange(int(n.sum())) - np.repeat(start, n) + 1
    return np.concatenate([[0.0], i + j / np.repeat(n, n)])


def centreline(est: TrajectoryEstimate, crs: str | None = None) -> Centreline:
    """Resample an estimate into the output centreline (see module docstring)."""
    t = np.asarray(est.t_s, float)
    p = np.asarray(est.p_n_m, float)
    if len(t) == 0:
        raise ValueError(f"estimate {est.method!r} has no epochs")
    keep = _decimate_still(p, MIN_STEP_M)
    t_k, p_k = t[keep], p[keep]
    sig_k = None if est.sigma_p_n_m is None else np.asarray(est.sigma_p_n_m, float)[keep]
    s_k = arc_length(p_k)
    u = _densify(s_k, MAX_STEP_M)
    idx = np.arange(len(t_k), dtype=float)

    def interp(a: np.ndarray) -> np.ndarray:
        if a.ndim == 1:
            return np.interp(u, idx, a)
        return np.column_stack([np.interp(u, idx, a[:, j]) for j in range(a.shape[1])])

    t_out, p_out = interp(t_k), interp(p_k)
    s_out = interp(s_k)  # linear segments: interpolated arc length is exact
    sig_out = None if sig_k is None else interp(sig_k)
    lat, lon, h = est.frame.enu_to_geodetic(p_out)
    lat, lon, h = np.atleast_1d(lat), np.atleast_1d(lon), np.atleast_1d(h)
    easting = northing = None
    if crs:
        easting, northing = project(lat, lon, crs)
    return Centreline(method=est.method, frame=est.frame, chainage_m=s_out, t_s=t_out,
                      p_n_m=p_out, lat_deg=lat, lon_deg=lon, h_m=h, sigma_p_n_m=sig_out,
                      crs=crs or None, easting_m=easting, northing_m=northing)


# --- still periods and slips --------------------------------------------------
def slip_intervals(est: TrajectoryEstimate,
                   threshold: float = SLIP_WEIGHT_THRESHOLD) -> tuple[tuple[float, float], ...]:
    """Time intervals [t_first, t_last] of consecutive odometer measurements whose final
    robust weight is below ``threshold`` (the detected slips). Empty without weights."""
    rw = est.robust_weights
    if rw is None or len(rw.t_s) == 0:
        return ()
    t = np.asarray(rw.t_s, float)
    low = np.asarray(rw.weight, float) < threshold
    out = []
    i = 0
    while i < len(t):
        if low[i]:
            j = i
            while j + 1 < len(t) and low[j + 1]:
                j += 1
            out.append((float(t[i]), float(t[j])))
            i = j + 1
        else:
            i += 1
    return tuple(out)


# --- metrics ------------------------------------------------------------------
@dataclass(frozen=True)
class AxisStats:
    """Error statistics of one axis [m]; min/max of |error| as in thesis Table 6.2."""

    rms_m: float
    min_m: float  # min |error|
    max_m: float  # max |error|
    mean_m: float  # signed mean (bias)
    min_signed_m: float
    max_signed_m: float

    @staticmethod
    def of(err: np.ndarray) -> AxisStats:
        e = np.asarray(err, float)
        a = np.abs(e)
        return AxisStats(rms_m=float(np.sqrt(np.mean(e**2))), min_m=float(a.min()),
                         max_m=float(a.max()), mean_m=float(e.mean()),
                         min_signed_m=float(e.min()), max_signed_m=float(e.max()))


@dataclass(frozen=True)
class Consistency:
    """RMS of error / sigma per axis (about 1 for a consistent estimator)."""

    basis: str  # "trajectory" or "markers"
    east: float
    north: float
    up: float
    count: int


@dataclass(frozen=True)
class ErrorSet:
    """Signed errors (estimate - truth, ENU) at a set of evaluation points and their statistics."""

    basis: str  # "markers" (rope marks) or "trajectory" (every truth-trajectory epoch)
    t_s: np.ndarray  # (K,)
    chainage_m: np.ndarray  # (K,) marker chainage, or arc length of the truth trajectory
    err_n_m: np.ndarray  # (K, 3) e, n, u
    sigma_n_m: np.ndarray | None  # (K, 3) the estimate's 1-sigma at those times
    north: AxisStats
    east: AxisStats
    height: AxisStats
    horizontal_rms_m: float  # RMS of sqrt(dN^2 + dE^2)
    horizontal_rms_per_axis_m: float  # sqrt((N_rms^2 + E_rms^2) / 2), the thesis's figure
    max_horizontal_m: float
    max_height_m: float
    max_horizontal_pct: float  # of the pipe length
    max_height_pct: float

    @property
    def count(self) -> int:
        return int(len(self.t_s))

    @property
    def horizontal_m(self) -> np.ndarray:
        return np.hypot(self.err_n_m[:, 0], self.err_n_m[:, 1])


@dataclass(frozen=True)
class CrossTrack:
    """Distance of each surveyed centreline point (truth.csv) to the estimated centreline.

    For each truth point the nearest point of the estimated 3-D polyline is found; the
    offset (estimate - truth) is split into its horizontal length and its vertical
    (up) component, signed."""

    chainage_m: np.ndarray  # (K,) truth.csv chainage
    horizontal_m: np.ndarray  # (K,) >= 0
    vertical_m: np.ndarray  # (K,) signed, estimate - truth
    horizontal_rms_m: float
    horizontal_max_m: float
    vertical: AxisStats


@dataclass(frozen=True)
class CalibrationCheck:
    """One recovered calibration parameter against the simulator's truth, when known."""

    name: str  # "odometer_scale_error" (k, dimensionless), "mount_pitch_rad", "mount_heading_rad"
    estimate: float
    sigma: float | None
    truth: float | None
    error: float | None  # estimate - truth


@dataclass(frozen=True)
class Metrics:
    method: str
    pipe_length_m: float
    pipe_length_source: str  # "truth.csv" or "centreline"
    markers: ErrorSet | None  # at the rope-mark times (markers.csv)
    trajectory: ErrorSet | None  # along the whole truth trajectory (simulated runs)
    cross_track: CrossTrack | None  # truth.csv points to the estimated centreline
    calibration: tuple[CalibrationCheck, ...]
    consistency: Consistency | None
    runtime_s: float
    slips_s: tuple[tuple[float, float], ...]  # robust weight < 0.5
    until_s: float | None = None  # evaluation restricted to t <= until_s, when set

    @property
    def primary(self) -> ErrorSet | None:
        """The error set that tables quote: at the markers (as the thesis), else the trajectory."""
        return self.markers if self.markers is not None else self.trajectory


def _interp_rows(t_query: np.ndarray, t: np.ndarray, a: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t_query, t, a[:, j]) for j in range(a.shape[1])])


def _error_set(basis: str, t: np.ndarray, chain: np.ndarray, truth_n: np.ndarray,
               est: TrajectoryEstimate, pipe_length_m: float) -> ErrorSet | None:
    t_est = np.asarray(est.t_s, float)
    inside = (t >= t_est[0]) & (t <= t_est[-1])
    if not np.any(inside):
        log.warning("%s: no %s evaluation point inside the estimate's time span", est.method, basis)
        return None
    t, chain, truth_n = t[inside], chain[inside], truth_n[inside]
    est_n = _interp_rows(t, t_est, np.asarray(est.p_n_m, float))
    err = est_n - truth_n
    sig = None
    if est.sigma_p_n_m is not None:
        sig = _interp_rows(t, t_est, np.asarray(est.sigma_p_n_m, float))
    north, east, height = AxisStats.of(err[:, 1]), AxisStats.of(err[:, 0]), AxisStats.of(err[:, 2])
    hor = np.hypot(err[:, 0], err[:, 1])
    max_h, max_v = float(hor.max()), height.max_m
    return ErrorSet(basis=basis, t_s=t, chainage_m=chain, err_n_m=err, sigma_n_m=sig,
                    north=north, east=east, height=height,
                    horizontal_rms_m=float(np.sqrt(np.mean(hor**2))),
                    horizontal_rms_per_axis_m=float(np.sqrt((north.rms_m**2 + east.rms_m**2) / 2)),
                    max_horizontal_m=max_h, max_height_m=max_v,
                    max_horizontal_pct=100.0 * max_h / pipe_length_m if pipe_length_m > 0 else math.nan,
                    max_height_pct=100.0 * max_v / pipe_length_m if pipe_length_m > 0 else math.nan)


def _consistency(es: ErrorSet | None) -> Consistency | None:
    if es is None or es.sigma_n_m is None:
        return None
    ok = np.all(es.sigma_n_m > 0, axis=1)
    if not np.any(ok):
        return None
    z = es.err_n_m[ok] / es.sigma_n_m[ok]
    r = np.sqrt(np.mean(z**2, axis=0))
    return Consistency(basis=es.basis, east=float(r[0]), north=float(r[1]), up=float(r[2]),
                       count=int(ok.sum()))


def _nearest_on_segments(p: np.ndarray, a: np.ndarray, ab: np.ndarray, ab2: np.ndarray):
    """Nearest points q (K, 3) and squared distances (K,) of points p (K, 3) on segments
    a + u ab, u in [0, 1], given per point: a, ab (K, S, 3), ab2 (K, S)."""
    u = np.clip(np.einsum("ksi,ksi->ks", p[:, None, :] - a, ab) / ab2, 0.0, 1.0)
    q = a + u[..., None] * ab
    d2 = np.einsum("ksi,ksi->ks", q - p[:, None, :], q - p[:, None, :])
    k = np.argmin(d2, axis=1)
    rows = np.arange(len(p))
    return q[rows, k], d2[rows, k]


def nearest_on_polyline(points: np.ndarray, line: np.ndarray, block: int = 64, chunk: int = 256) -> np.ndarray:
    """For each point (K, 3), the nearest point (K, 3) on the polyline ``line`` (M, 3).

    Exact, without testing every point against every segment (1e4 x 1e4 on a 1 km pipe
    took 45 s): the segments are grouped in blocks of ``block`` with bounding boxes; each
    point is first measured against the block whose box is nearest, then only against
    blocks whose box is closer than the best distance found so far.

    Linear in K + M for points that follow the line (a truth centreline against its
    estimate): the points are taken ``chunk`` at a time, and a chunk is compared only
    with the blocks whose box can hold a nearest point of one of its points, i.e. is no
    farther from the chunk's box than the smallest farthest-corner distance between the
    two boxes (an upper bound of every point's nearest distance). Comparing every point
    with every block's box took O(K x M / block) time and memory: 5 GB on a 10 km pipe."""
    pts = np.asarray(points, float)
    line = np.asarray(line, float)
    if len(line) == 1:
        return np.repeat(line, len(pts), axis=0)
    a_all, b_all = line[:-1], line[1:]
    n_seg = len(a_all)
    n_blk = -(-n_seg // block)
    pad = n_blk * block - n_seg  # repeat the last segment to fill the last block
    a = np.concatenate([a_all, np.repeat(a_all[-1:], pad, axis=0)]).reshape(n_blk, block, 3)
    b = np.concatenate([b_all, np.repeat(b_all[-1:], pad, axis=0)]).reshape(n_blk, block, 3)
    ab = b - a
    ab2 = np.maximum(np.einsum("jsi,jsi->js", ab, ab), 1e-18)
    lo = np.minimum(a, b).min(axis=1)  # (n_blk, 3) boxes
    hi = np.maximum(a, b).max(axis=1)
    best_q = np.empty_like(pts)
    for c0 in range(0, len(pts), chunk):
        P = pts[c0:c0 + chunk]
        c_lo, c_hi = P.min(axis=0), P.max(axis=0)
        far2 = np.sum(np.maximum(np.abs(hi - c_lo), np.abs(c_hi - lo)) ** 2, axis=1)  # box to box, farthest
        near2 = np.sum(np.maximum(np.maximum(lo - c_hi, c_lo - hi), 0.0) ** 2, axis=1)  # box to box, nearest
        cand = np.flatnonzero(near2 <= far2.min() * (1.0 + 1e-9) + 1e-12)
        best_q[c0:c0 + chunk] = _nearest_in_blocks(P, a[cand], ab[cand], ab2[cand], lo[cand], hi[cand])
    return best_q


def _nearest_in_blocks(pts: np.ndarray, a: np.ndarray, ab: np.ndarray, ab2: np.ndarray, lo: np.ndarray,
                       hi: np.ndarray) -> np.ndarray:
    """Nearest points of ``pts`` on the segments of the given blocks (n_blk, block, 3), with
    the blocks' boxes ``lo``, ``hi`` (n_blk, 3): the nearest box first, then every block
    whose box is closer than the best distance so far."""
    n_blk, block = ab2.shape
    gap = np.maximum(np.maximum(lo[None] - pts[:, None], pts[:, None] - hi[None]), 0.0)
    lb2 = np.einsum("kji,kji->kj", gap, gap)  # (K, n_blk) lower bounds of the squared distance
    first = np.argmin(lb2, axis=1)
    best_q, best_d2 = _nearest_on_segments(pts, a[first], ab[first], ab2[first])
    for j in range(n_blk):
        idx = np.flatnonzero((lb2[:, j] < best_d2) & (first != j))
        if len(idx) == 0:
            continue
        n = len(idx)
        q, d2 = _nearest_on_segments(pts[idx], np.broadcast_to(a[j], (n, block, 3)),
                                     np.broadcast_to(ab[j], (n, block, 3)), np.broadcast_to(ab2[j], (n, block)))
        better = d2 < best_d2[idx]
        best_q[idx[better]] = q[better]
        best_d2[idx[better]] = d2[better]
    return best_q


def _cross_track(run: Run, cl: Centreline) -> CrossTrack | None:
    tr = run.truth
    if tr is None or len(tr.chainage_m) == 0:
        return None
    truth_n = np.atleast_2d(cl.frame.geodetic_to_enu(tr.lat_deg, tr.lon_deg, tr.h_m))
    near = nearest_on_polyline(truth_n, cl.p_n_m)
    d = near - truth_n
    hor = np.hypot(d[:, 0], d[:, 1])
    return CrossTrack(chainage_m=np.asarray(tr.chainage_m, float), horizontal_m=hor,
                      vertical_m=d[:, 2], horizontal_rms_m=float(np.sqrt(np.mean(hor**2))),
                      horizontal_max_m=float(hor.max()), vertical=AxisStats.of(d[:, 2]))


def _calibration(est: TrajectoryEstimate, run: Run) -> tuple[CalibrationCheck, ...]:
    c = est.calibration
    if c is None:
        return ()
    st = run.sim_truth
    rows = [("odometer_scale_error", c.scale_error, c.scale_error_sigma,
             None if st is None else st.odometer_scale_error),
            ("mount_pitch_rad", c.mount_pitch_rad, c.mount_pitch_sigma_rad,
             None if st is None else st.mount_pitch_rad),
            ("mount_heading_rad", c.mount_heading_rad, c.mount_heading_sigma_rad,
             None if st is None else st.mount_heading_rad)]
    return tuple(CalibrationCheck(name=n, estimate=float(e), sigma=None if s is None else float(s),
                                  truth=None if tv is None else float(tv),
                                  error=None if tv is None else float(e) - float(tv))
                 for n, e, s, tv in rows)


def truth_trajectory_enu(run: Run, frame: LocalFrame) -> tuple[np.ndarray, np.ndarray] | None:
    """(t_s, p_n_m) of the run's truth trajectory in ``frame``, or None."""
    tt = run.truth_trajectory
    if tt is None or len(tt.t_s) == 0:
        return None
    return np.asarray(tt.t_s, float), np.atleast_2d(frame.geodetic_to_enu(tt.lat_deg, tt.lon_deg, tt.h_m))


def truth_centreline_enu(run: Run, frame: LocalFrame) -> tuple[np.ndarray, np.ndarray] | None:
    """(chainage_m, p_n_m) of the run's surveyed centreline (truth.csv) in ``frame``, or None."""
    tr = run.truth
    if tr is None or len(tr.chainage_m) == 0:
        return None
    return np.asarray(tr.chainage_m, float), np.atleast_2d(frame.geodetic_to_enu(tr.lat_deg, tr.lon_deg, tr.h_m))


def metrics(est: TrajectoryEstimate, run: Run, *, until_s: float | None = None,
            cl: Centreline | None = None) -> Metrics | None:
    """Errors of ``est`` against the run's truth; None when the run has no truth
    (neither truth.csv nor truth_trajectory.csv).

    ``until_s`` restricts the marker and trajectory errors to t <= until_s (the thesis
    evaluates "before the wheel slip"). ``cl`` may pass a centreline already computed."""
    if run.truth is None and run.truth_trajectory is None:
        return None
    frame = est.frame
    if cl is None:
        cl = centreline(est, None)
    truth_cl = truth_centreline_enu(run, frame)
    truth_tr = truth_trajectory_enu(run, frame)
    if truth_cl is not None:
        pipe_length, source = float(truth_cl[0].max() - truth_cl[0].min()), "truth.csv"
    else:
        pipe_length, source = cl.length_m, "centreline"

    def limit(t: np.ndarray) -> np.ndarray:
        return np.ones(len(t), bool) if until_s is None else t <= until_s

    markers = None
    mk = run.markers
    if mk is not None and len(mk.t_s) > 0:
        t_m = np.asarray(mk.t_s, float)
        c_m = np.asarray(mk.chainage_m, float)
        if truth_tr is not None:
            truth_m = _interp_rows(t_m, *truth_tr)
        elif truth_cl is not None:
            truth_m = _interp_rows(c_m, *truth_cl)
        else:
            truth_m = None
        if truth_m is not None:
            sel = limit(t_m)
            if np.any(sel):
                markers = _error_set("markers", t_m[sel], c_m[sel], truth_m[sel], est, pipe_length)

    trajectory = None
    if truth_tr is not None:
        t_tr, p_tr = truth_tr
        s_tr = arc_length(p_tr)
        sel = limit(t_tr)
        if np.any(sel):
            trajectory = _error_set("trajectory", t_tr[sel], s_tr[sel], p_tr[sel], est, pipe_length)

    consistency = _consistency(trajectory) or _consistency(markers)
    return Metrics(method=est.method, pipe_length_m=pipe_length, pipe_length_source=source,
                   markers=markers, trajectory=trajectory, cross_track=_cross_track(run, cl),
                   calibration=_calibration(est, run), consistency=consistency,
                   runtime_s=float(est.runtime_s), slips_s=slip_intervals(est), until_s=until_s)


# --- JSON form ------------------------------------------------------------------
_ARRAYS_IN_JSON = {"markers"}  # per-point arrays are written for the (few) markers only


def _plain(x):
    if is_dataclass(x):
        return {f.name: _plain(getattr(x, f.name)) for f in fields(x)}
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def _error_set_dict(es: ErrorSet | None, with_points: bool) -> dict | None:
    if es is None:
        return None
    d = {"basis": es.basis, "count": es.count,
         "north": _plain(es.north), "east": _plain(es.east), "height": _plain(es.height),
         "horizontal_rms_m": es.horizontal_rms_m,
         "horizontal_rms_per_axis_m": es.horizontal_rms_per_axis_m,
         "max_horizontal_m": es.max_horizontal_m, "max_height_m": es.max_height_m,
         "max_horizontal_pct_of_length": es.max_horizontal_pct,
         "max_height_pct_of_length": es.max_height_pct}
    if with_points:
        pts = []
        for i in range(es.count):
            p = {"t_s": es.t_s[i], "chainage_m": es.chainage_m[i],
                 "err_e_m": es.err_n_m[i, 0], "err_n_m": es.err_n_m[i, 1], "err_u_m": es.err_n_m[i, 2]}
            if es.sigma_n_m is not None:
                p.update(sigma_e_m=es.sigma_n_m[i, 0], sigma_n_m=es.sigma_n_m[i, 1],
                         sigma_u_m=es.sigma_n_m[i, 2])
            pts.append(p)
        d["points"] = pts
    return _plain(d)


def metrics_to_dict(m: Metrics) -> dict:
    """JSON-ready form of ``m`` (NaN -> None). Per-point errors are included for the
    markers; the trajectory and cross-track sets are summarised only."""
    ct = None
    if m.cross_track is not None:
        c = m.cross_track
        ct = {"count": int(len(c.chainage_m)), "horizontal_rms_m": c.horizontal_rms_m,
              "horizontal_max_m": c.horizontal_max_m, "vertical": _plain(c.vertical)}
    return _plain({
        "method": m.method,
        "pipe_length_m": m.pipe_length_m,
        "pipe_length_source": m.pipe_length_source,
        "until_s": m.until_s,
        "sign_convention": "estimate - truth, local ENU; min/max are of |error| (thesis Table 6.2)",
        "markers": _error_set_dict(m.markers, True),
        "trajectory": _error_set_dict(m.trajectory, False),
        "cross_track": ct,
        "calibration": [asdict(c) for c in m.calibration],
        "consistency": None if m.consistency is None else asdict(m.consistency),
        "runtime_s": m.runtime_s,
        "slips_s": [list(s) for s in m.slips_s],
    })


# --- comparison table (thesis Table 6.2) -------------------------------------------
COMPARISON_CSV_COLS = (
    "method", "basis", "count",
    "n_rms_m", "n_min_m", "n_max_m", "e_rms_m", "e_min_m", "e_max_m",
    "h_rms_m", "h_min_m", "h_max_m",
    "horizontal_rms_per_axis_m", "max_horizontal_m", "max_height_m",
    "max_horizontal_pct", "max_height_pct",
    "horizontal_improvement_pct", "height_improvement_pct", "runtime_s",
)


def improvement_pct(value: float, reference: float) -> float:
    """Improvement of an RMS over the reference's, in percent (positive = better)."""
    if not (reference > 0) or not math.isfinite(value):
        return math.nan
    return 100.0 * (reference - value) / reference


def _fmt(x: float, digits: int = 2) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def comparison_table(rows: list[tuple[str, Metrics]],
                     reference: str = REFERENCE_METHOD) -> tuple[str, str]:
    """(markdown, csv) comparing methods as thesis Table 6.2: N, E, H RMS/min/max [m],
    max horizontal and height error (m and % of length), and the improvement of the
    horizontal and height RMS over ``reference`` (the loosely coupled EKF) as the thesis
    reports it. Rows whose metrics have no error set are listed with blanks."""
    ref = dict(rows).get(reference)
    ref_es = ref.primary if ref is not None else None
    records = []
    for label, m in rows:
        es = m.primary if m is not None else None
        r: dict = {"method": label}
        if es is None:
            records.append(r)
            continue
        r.update(basis=es.basis, count=es.count,
                 n_rms_m=es.north.rms_m, n_min_m=es.north.min_m, n_max_m=es.north.max_m,
                 e_rms_m=es.east.rms_m, e_min_m=es.east.min_m, e_max_m=es.east.max_m,
                 h_rms_m=es.height.rms_m, h_min_m=es.height.min_m, h_max_m=es.height.max_m,
                 horizontal_rms_per_axis_m=es.horizontal_rms_per_axis_m,
                 max_horizontal_m=es.max_horizontal_m, max_height_m=es.max_height_m,
                 max_horizontal_pct=es.max_horizontal_pct, max_height_pct=es.max_height_pct,
                 runtime_s=m.runtime_s)
        if ref_es is not None:
            r["horizontal_improvement_pct"] = improvement_pct(es.horizontal_rms_per_axis_m,
                                                              ref_es.horizontal_rms_per_axis_m)
            r["height_improvement_pct"] = improvement_pct(es.height.rms_m, ref_es.height.rms_m)
        records.append(r)

    # CSV: one row per method
    buf = _stdio.StringIO()
    buf.write(",".join(COMPARISON_CSV_COLS) + "\n")
    for r in records:
        cells = []
        for c in COMPARISON_CSV_COLS:
            v = r.get(c)
            if v is None or (isinstance(v, float) and not math.isfinite(v)):
                cells.append("")
            elif isinstance(v, float):
                cells.append(f"{v:.6g}")
            else:
                s = str(v)
                cells.append('"' + s.replace('"', '""') + '"' if ("," in s or '"' in s) else s)
        buf.write(",".join(cells) + "\n")

    # Markdown: Table 6.2 layout (method, then RMS / Min / Max rows; N, E, H columns)
    lines = ["| Integration method | | N (m) | E (m) | H (m) |", "|---|---|---:|---:|---:|"]
    for r in records:
        name = r["method"].replace("|", "\\|")
        if "n_rms_m" not in r:
            lines.append(f"| {name} | (no truth) | — | — | — |")
            continue
        for i, (stat, key) in enumerate((("RMS", "rms"), ("Min", "min"), ("Max", "max"))):
            lines.append(f"| {name if i == 0 else ''} | {stat} | {_fmt(r[f'n_{key}_m'])} | "
                         f"{_fmt(r[f'e_{key}_m'])} | {_fmt(r[f'h_{key}_m'])} |")
    lines += ["", f"| Integration method | horizontal RMS (m) | max horizontal (m) | max height (m) | "
                  f"max horizontal (% length) | max height (% length) | horizontal RMS improvement "
                  f"vs {reference} (%) | height RMS improvement vs {reference} (%) |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in records:
        if "n_rms_m" not in r:
            continue
        lines.append(f"| {r['method'].replace('|', chr(92) + '|')} | {_fmt(r['horizontal_rms_per_axis_m'])} | "
                     f"{_fmt(r['max_horizontal_m'])} | {_fmt(r['max_height_m'])} | "
                     f"{_fmt(r['max_horizontal_pct'])} | {_fmt(r['max_height_pct'])} | "
                     f"{_fmt(r.get('horizontal_improvement_pct', math.nan), 0)} | "
                     f"{_fmt(r.get('height_improvement_pct', math.nan), 0)} |")
    bases = sorted({r["basis"] for r in records if "basis" in r})
    lines += ["", "Errors are estimate − truth in the local ENU frame; Min/Max are of |error| "
                  "(as thesis Table 6.2); horizontal RMS is sqrt((N_rms² + E_rms²)/2) as the thesis "
                  f"quotes it. Evaluated at: {', '.join(bases) or '—'}."]
    if ref_es is None:
        lines.append(f"No improvement column: reference method {reference!r} has no errors in this comparison.")
    return "\n".join(lines) + "\n", buf.getvalue()


# --- GNSS fixes against the estimate (no truth needed) ---------------------------------------
@dataclass(frozen=True)
class GnssResidual:
    """A GNSS fix against the estimate at the GNSS point (IMU position + R_nb lever arm)
    at the fix's time: a fix far outside its sigma (a wrong antenna height, a fix of the
    wrong point) shows here."""

    name: str
    t_s: float  # the fix's time, or the middle of its still period (entry, exit)
    residual_enu_m: np.ndarray  # (3,) estimate - fix
    sigma_enu_m: np.ndarray  # (3,) the fix's own sigma

    @property
    def normalised(self) -> float:
        """Largest |residual / sigma| over e, n, u."""
        return float(np.max(np.abs(self.residual_enu_m) / self.sigma_enu_m))


def gnss_residuals(est: TrajectoryEstimate, run: Run) -> tuple[GnssResidual, ...]:
    """Every fix of the run with a time (entry/exit: the middle of the first/last still
    period; fixes by chainage only are left out) against the estimate there."""
    out = []
    lever = np.asarray(run.config.gnss.lever_arm_b_m, float)
    still = est.stationary_s
    for fix in run.gnss:
        if fix.t_s is not None:
            t = float(fix.t_s)
        elif occupation_time_s(fix.name, still) is not None:
            t = occupation_time_s(fix.name, still)
        elif fix.name in ("entry", "exit"):
            t = float(est.t_s[0] if fix.name == "entry" else est.t_s[-1])
        else:
            continue
        if not est.t_s[0] - 1e-9 <= t <= est.t_s[-1] + 1e-9:
            continue
        i = int(np.clip(np.searchsorted(est.t_s, t), 1, len(est.t_s) - 1))
        w = (t - est.t_s[i - 1]) / max(est.t_s[i] - est.t_s[i - 1], 1e-12)
        p = (1 - w) * est.p_n_m[i - 1] + w * est.p_n_m[i]
        R = est.R_nb[i if w >= 0.5 else i - 1]
        fix_n = np.asarray(est.frame.geodetic_to_enu(fix.lat_deg, fix.lon_deg, fix.h_m), float).reshape(3)
        out.append(GnssResidual(fix.name, t, p + R @ lever - fix_n, np.asarray(fix.sigma_enu_m, float)))
    return tuple(out)
