"""Joint posterior of neighbouring keyframe positions, for bend radius and strain.

Curvature over a span is a difference of neighbouring positions; their errors are
strongly correlated (the IMU ties them together), so the independent per-point
sigmas overstate its noise many times. What the curvature needs is the covariance of
the positions *relative to each other* within a span: millimetres, where each position's
own sigma is metres after a kilometre. This module returns it from the final graph as a
``RelativePositionCovariance``: for windows of ``2 x band`` keyframes starting every
``band`` keyframes, the joint covariance of ``u_k = p_k - p_s`` (``s`` the window's first
keyframe) in ``n``, with ``band`` chosen so that the curvature span
(``run.yaml pipe.curvature_span_m``) plus a keyframe either side fits: every set of
keyframes at most ``band`` apart lies in one window.

How, without subtracting metres^2 numbers
    The absolute-frame route (``gtsam.Marginals.jointMarginalCovariance`` of each window,
    then g^T C g) cancelled: on the 1 km pipe the positions' sigmas are 27 m median, a 3 m
    span's relative one millimetres, and the dense inverse of a window's absolute
    information (condition ~1e13) is not accurate to 1e-9 of its entries: 538 of 3993
    stations came out with g^T C g < 0 on seed 0, and gtsam's Cholesky failed outright on
    seed 1 ("indeterminate"; the Python Marginals has no QR). Here nothing is inverted in
    the absolute frame:

    1. The graph is linearised once at the solution (after ``prepare``: no CustomFactor
       callback copies the Values, GTSAM_NOTES).
    2. Every variable gets the range of keyframe indices ``[lo, hi]`` its factors reach
       (a keyframe's pose: its own index; the calibration: the whole pass). Two sweeps in
       chunks of ``band`` keyframes eliminate, in time order, the variables whose factors
       all lie before a chunk boundary (forward messages) and, backwards, those whose
       factors all lie after one (backward messages): a two-filter smoother in
       information form, linear in the pass (gtsam's partial elimination; Cholesky, QR
       where Cholesky reports an indeterminate system or does not resolve the absolute
       direction: ``relative_position_covariance``).
    3. A window's system is its forward message, its backward message and the factors in
       neither (each factor once; a factor reaching from before a window to after it
       widens the window's context by chunks until none does). Everything but the
       window's poses is eliminated from it: their marginal information ``I``, still in
       information form (no inverse yet). Its square-root rows (``eigh``; QR's own rows
       in the QR case) get their position columns rotated to ``n`` (Pose3's translation
       tangent is body frame: ``dp = R dt``) and the change of variables ``p_k = p_s + u_k`` (``p_s``'s column:
       the sum of the window's position columns); one Householder QR with the columns
       ordered rotations, ``p_s``, then the ``u`` leaves in its trailing block ``R_uu``,
       the square-root information of the marginal of the ``u`` alone. Stored is
       ``S = R_uu^-1``: ``Cov(u) = S S^T``, and the variance of any combination whose
       weights sum to zero (a curvature's linearisation) is ``|S^T g|^2 >= 0`` by
       construction. The absolute direction (metres) is marginalised as ``p_s``, never
       subtracted.

Cost: 0.6-0.9 s on the W and the curved bore, 3-6 s on the 1 km pipe (2061 keyframes, band
20, 103 windows; gtsam.Marginals took 11-13 s there), on the shared 2-core machine.
"""

from __future__ import annotations

import logging
from collections import defaultdict
from contextlib import contextmanager
from typing import Callable

import gtsam
import numpy as np

from graphmap.results import RelativePositionCovariance

log = logging.getLogger(__name__)


@contextmanager
def _blas_one_thread():
    """numpy's OpenBLAS on one thread for the windows' small dense algebra (240 x 240): on
    the shared 2-core machine under load its threads made a 400 x 264 QR take 0.7-1.5 s
    instead of 0.015 s. A no-op where the library or its setter is not found."""
    lib = get = set_ = None
    try:
        import ctypes
        import glob
        import os

        libs = glob.glob(os.path.join(os.path.dirname(np.__file__) + ".libs", "libscipy_openblas*.so*"))
        if libs:
            lib = ctypes.CDLL(libs[0])
            get, set_ = lib.scipy_openblas_get_num_threads64_, lib.scipy_openblas_set_num_threads64_
    except (OSError, AttributeError):
        get = set_ = None
    if get is None:
        yield
        return
    n = int(get())
    set_(1)
    try:
        yield
    finally:
        set_(n)

MAX_BAND = 120  # keyframes; a longer still period inside a span leaves that span without sigma
SPAN_MARGIN = 1.25  # the band covers this many curvature spans (chainage of the keyframe track)
RESOLUTION = 1e3  # Cholesky's window information must resolve its weakest direction to this x eps (else QR)


def band_for_span(p_kf_n_m: np.ndarray, span_m: float, max_band: int = MAX_BAND) -> int:
    """Keyframes needed so that every window of ``SPAN_MARGIN x span_m`` of the track's arc
    length, plus the keyframe either side, lies within ``band`` keyframes (at most
    ``max_band``)."""
    p = np.asarray(p_kf_n_m, float)
    if len(p) < 2:
        return 0
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    # a chainage is bracketed by the keyframes either side of it: inside a still period only
    # the last still keyframe can be a lower bracket, so the others do not widen the band
    # (the 30 s still start made it 47 instead of ~15 on the reference run)
    lower = np.flatnonzero(np.diff(s) > 0.01)  # moving: > 1 cm per keyframe (still jitter is < 4 mm)
    if not len(lower):
        return 1
    j = np.searchsorted(s, s[lower] + SPAN_MARGIN * span_m, side="right")  # first keyframe beyond the window
    end = int(np.searchsorted(s, s[-1] - 0.01, side="left"))  # the first keyframe at the end's chainage
    need = int(np.max(np.minimum(j, end) - lower)) + 2
    return int(min(max(need, 1), max_band, len(p) - 1))


# --- elimination -----------------------------------------------------------------------
def _factors(lin: gtsam.GaussianFactorGraph) -> tuple[list, list[list[int]]]:
    facs, keys = [], []
    for i in range(lin.size()):
        f = lin.at(i)
        if f is None:
            continue
        facs.append(f)
        keys.append([int(k) for k in f.keys()])
    return facs, keys


def _marginalise(factors: list, elim: list[int], ordered: bool = True, qr: bool = False) -> list:
    """The factors left after eliminating ``elim`` from ``factors``: the marginal of the
    other variables, as gtsam factors. Eliminated in the order given (``ordered``; a
    chain's time order) or by constrained COLAMD; Cholesky (gtsam's default; QR where it
    reports an indeterminate system, as it did on a 1 km run) or QR throughout (``qr``)."""
    if not elim:
        return list(factors)
    g = gtsam.GaussianFactorGraph()
    for f in factors:
        g.push_back(f)
    order = list(elim)
    if ordered:
        order = gtsam.Ordering()
        for k in elim:
            order.push_back(k)
    if qr:
        _, rest = g.eliminatePartialMultifrontal(order, gtsam.EliminateQR)
    else:
        try:
            _, rest = g.eliminatePartialMultifrontal(order)
        except RuntimeError:
            _, rest = g.eliminatePartialMultifrontal(order, gtsam.EliminateQR)
    return [rest.at(i) for i in range(rest.size()) if rest.at(i) is not None]


class _Unresolved(Exception):
    """A window's information is not resolved in double precision after Cholesky."""


def _ranges(keys: list[list[int]], pose_keys: list[int]) -> dict[int, tuple[int, int]]:
    """Keyframe-index range (lo, hi) of each variable: a pose its own index, any other the
    keyframes its factors reach (the whole pass if they reach none)."""
    K = len(pose_keys)
    kf_of = {k: i for i, k in enumerate(pose_keys)}
    rng: dict[int, tuple[int, int]] = {}
    for ks in keys:
        idx = [kf_of[k] for k in ks if k in kf_of]
        for k in ks:
            if k in kf_of:
                rng[k] = (kf_of[k], kf_of[k])
            elif idx:
                lo, hi = rng.get(k, (K, -1))
                rng[k] = (min(lo, min(idx)), max(hi, max(idx)))
            else:
                rng.setdefault(k, (K, -1))
    return {k: (lo, hi) if hi >= 0 else (0, K - 1) for k, (lo, hi) in rng.items()}


def relative_position_covariance(lin: gtsam.GaussianFactorGraph, values: gtsam.Values, pose_keys, t_kf_s,
                                 band: int) -> RelativePositionCovariance:
    """The windowed relative position covariance (module docstring) of the linearised
    graph ``lin`` at ``values``, for ``pose_keys`` (Pose3, in time order), windows of
    ``2 x band`` keyframes every ``band``.

    Eliminated with Cholesky (fast) unless a window's marginal information does not
    resolve its weakest direction (the absolute position: 1e-4 m^-2 against a largest
    eigenvalue of 4e8 on a 1 km run, 1.5e-12, 7x above ``RESOLUTION`` x eps): then
    everything again with QR, which works on the square root (its condition the square
    root of the information's), 3-7x slower. Where Cholesky misses that direction, the
    eigenvalues' errors (eps x the largest) swamp it and the marginalisation of p_s
    removes real relative information (the unit test's 10 km / 0.1 mm chain)."""
    try:
        return _relative(lin, values, pose_keys, t_kf_s, band, qr=False)
    except _Unresolved as exc:
        log.info("joint covariance: %s; again with QR", exc)
        return _relative(lin, values, pose_keys, t_kf_s, band, qr=True)


def _relative(lin, values, pose_keys, t_kf_s, band: int, qr: bool) -> RelativePositionCovariance:
    pose_keys = [int(k) for k in pose_keys]
    K = len(pose_keys)
    band = max(int(band), 1)
    R_nb = np.array([values.atPose3(k).rotation().matrix() for k in pose_keys])
    p = np.array([values.atPose3(k).translation() for k in pose_keys])
    facs, keys = _factors(lin)
    rng = _ranges(keys, pose_keys)
    missing = [k for k in pose_keys if k not in rng]
    if missing:
        raise RuntimeError(f"{len(missing)} keyframe poses are in no factor")
    f_hi = np.array([min(rng[k][1] for k in ks) for ks in keys])  # before boundary b if f_hi < b
    f_lo = np.array([max(rng[k][0] for k in ks) for ks in keys])  # after keyframe b - 1 if f_lo >= b
    n_chunks = -(-K // band)
    by_hi, by_lo = defaultdict(list), defaultdict(list)
    for i in range(len(facs)):
        by_hi[min(int(f_hi[i]) // band, n_chunks - 1)].append(facs[i])
        by_lo[min(int(f_lo[i]) // band, n_chunks - 1)].append(facs[i])
    # time order within a chunk (the keys' own order otherwise): a chain's elimination
    order_key = {k: (rng[k][1], rng[k][0], k) for k in rng}

    def elim_where(factors, test):  # the factors' variables that pass test(key), in time order
        present = {int(k) for f in factors for k in f.keys()}
        return sorted((k for k in present if test(k)), key=order_key.get)

    # forward messages: fwd[j] = the factors reaching below keyframe j*band, variables with hi < j*band out
    fwd: list[list] = [[] for _ in range(n_chunks + 1)]
    for j in range(n_chunks):
        fs = fwd[j] + by_hi[j]
        fwd[j + 1] = _marginalise(fs, elim_where(fs, lambda k: rng[k][1] // band == j), qr=qr)
    # backward messages: bwd[j] = the factors reaching keyframe j*band or above, variables with lo >= j*band out
    bwd: list[list] = [[] for _ in range(n_chunks + 1)]
    for j in range(n_chunks - 1, -1, -1):
        fs = bwd[j + 1] + by_lo[j]
        bwd[j] = _marginalise(fs, elim_where(fs, lambda k: min(rng[k][0] // band, n_chunks - 1) == j)[::-1],
                             qr=qr)

    starts = np.arange(0, K, band)
    starts = starts[(starts == 0) | (starts + band < K)]  # the last window runs to the end of the pass
    lengths = np.minimum(starts + 2 * band, K) - starts
    lengths[-1] = K - starts[-1]
    L = int(lengths.max())
    S = np.zeros((len(starts), 3 * L, 3 * L))
    for w, s in enumerate(starts):
        e = s + int(lengths[w])  # window keyframes s .. e - 1
        ja, jb = int(s // band), int(-(-e // band))  # context: chunks ja .. jb - 1
        while True:  # widen the context until no factor reaches from before it to after it
            straddle = (f_hi < ja * band) & (f_lo >= jb * band)
            if not straddle.any():
                break
            ja = min(ja, int(f_hi[straddle].min()) // band)
            jb = max(jb, int(f_lo[straddle].max()) // band + 1)
        direct = np.flatnonzero((f_hi >= ja * band) & (f_lo < jb * band))
        fs = fwd[ja] + bwd[jb] + [facs[i] for i in direct]
        win = pose_keys[s:e]
        winset = set(win)
        marg = _marginalise(fs, elim_where(fs, lambda k: k not in winset), ordered=False, qr=qr)
        with _blas_one_thread():
            S[w, :3 * (e - s), :3 * (e - s)] = _window_sqrt_cov(marg, win, R_nb[s:e], qr)
    return RelativePositionCovariance(t_s=np.asarray(t_kf_s, float), p_n_m=p, band=band, start=starts,
                                      length=lengths, sqrt_cov_m=S, elimination="qr" if qr else "cholesky")


def _window_sqrt_cov(factors: list, win: list[int], R_nb: np.ndarray, qr: bool) -> np.ndarray:
    """S (3n x 3n) with Cov(u) = S S^T, u_a = p_a - p_0 for the window's n poses (rows of
    a = 0 zero), from the marginal factors on the window's poses: position columns rotated
    to n, the change of variables p_a = p_0 + u_a, one QR with rotations and p_0 first."""
    n = len(win)
    g = gtsam.GaussianFactorGraph()
    for f in factors:
        g.push_back(f)
    order = gtsam.Ordering()
    for k in win:
        order.push_back(k)
    if qr:
        M = np.asarray(g.jacobian(order)[0], float)  # whitened square-root rows, [rot, trans] per pose
    else:
        info = np.asarray(g.hessian(order)[0], float)  # the poses' marginal information
        lam, U = np.linalg.eigh(0.5 * (info + info.T))
        if lam[0] < RESOLUTION * np.finfo(float).eps * lam[-1]:
            raise _Unresolved(f"weakest direction of a window's information {lam[0]:.3g}, largest {lam[-1]:.3g}")
        M = np.sqrt(lam)[:, None] * U.T  # square-root rows
    P = M.reshape(len(M), n, 6)
    rot = P[:, :, :3].reshape(len(M), 3 * n)
    pos = np.einsum("rab,aib->rai", P[:, :, 3:], R_nb)  # columns of dp_n = R dt: A_t R^T
    ref = pos.sum(axis=1)  # the common translation p_0's column
    nu = 3 * (n - 1)
    M2 = np.concatenate([rot, ref, pos[:, 1:, :].reshape(len(M), nu)], axis=1)
    if len(M2) < M2.shape[1]:
        raise RuntimeError(f"a joint-covariance window has fewer rows ({len(M2)}) than unknowns ({M2.shape[1]})")
    out = np.zeros((3 * n, 3 * n))
    if not nu:
        return out
    Ruu = np.linalg.qr(M2, mode="r")[-nu:, -nu:]
    d = np.abs(np.diag(Ruu))
    if not (np.all(np.isfinite(Ruu)) and d.min() > 1e-12 * d.max()):
        raise RuntimeError("the relative positions of a joint-covariance window are not determined")
    out[3:, 3:] = np.linalg.solve(Ruu, np.eye(nu))  # R_uu^-1: Cov(u) = R^-1 R^-T
    return out


def joint_position_covariance(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, pose_keys, t_kf_s,
                              span_m: float, prepare: Callable[[gtsam.Values], None] | None = None,
                              max_band: int = MAX_BAND) -> RelativePositionCovariance:
    """Relative joint covariance of the positions of ``pose_keys`` (in time order) at the
    solution ``values`` of ``graph`` (robust factors at their final weights), windows
    sized for ``span_m`` (``band_for_span``)."""
    p = np.array([values.atPose3(k).translation() for k in pose_keys])
    band = band_for_span(p, span_m, max_band)
    if prepare is not None:
        prepare(values)
    return relative_position_covariance(graph.linearize(values), values, pose_keys, t_kf_s, band)


def keyframe_joint(graph, values, pose_keys, builder, prepare, notes: list[str]) -> RelativePositionCovariance | None:
    """The hook of ``graphmap.graph.trajectory_from_solution``: the joint covariance over
    the run's ``pipe.curvature_span_m``, or None (with a note) when it fails."""
    try:
        return joint_position_covariance(graph, values, pose_keys, builder.t_kf_s,
                                         builder.run.config.pipe.curvature_span_m,
                                         prepare=prepare or builder.prepare)
    except (RuntimeError, np.linalg.LinAlgError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        notes.append(f"joint position covariance failed ({msg}): bend radius without sigma")
        return None
