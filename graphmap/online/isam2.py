"""``OnlineSmoother``: the factor graph of ``graphmap.graph`` solved with iSAM2 while
the run streams in (method ``fg-isam2``).

Feed measurements in time order - ``add_imu``, ``add_odometer``, ``add_gnss`` - and
read ``current()``. Keyframes lie on the batch's grid (every
``GraphOptions.keyframe_interval_s`` of IMU samples); keyframe k is complete once a
measurement later than its time has arrived (the stream is time-ordered, so nothing
at or before it is still to come). Until the end of the first still period
(levelling, gyro bias) nothing is estimated; then keyframes 0..anchor enter in one
update, and every later keyframe in one iSAM2 update of its own:

- factors and their noise come from ``graphmap.graph.builder.GraphBuilder``
  (``StreamingBuilder``: the batch's graph, keyframe by keyframe);
- new values are the IMU prediction from the current estimate (``pim.predict``);
- GNSS priors enter when the fix arrives (the exit fix when the probe reaches the exit);
  the update that takes a fix is followed by ``fix_iterations`` relinearising updates;
- keyframes behind the relinearisation window are marginalised out of iSAM2
  (``marginalize_frozen``; their factors and estimates kept here), so an update costs the
  same at any chainage; the exit fix and the final estimate rebuild iSAM2 from every factor;
- ``finish()`` ends the stream; ``final_estimate()`` iterates Gauss-Newton through
  iSAM2 with every variable relinearised (``final_relinearisation``) and returns a
  ``TrajectoryEstimate`` densified at the IMU rate like fg-batch's.

iSAM2 keeps its linearisation point ``theta`` in C++; a CustomFactor callback gets
it without a copy only while a Python wrapper of that very object exists, so the
smoother holds ``isam.getLinearizationPoint()`` for its whole life (GTSAM_NOTES.md:
about 5x faster updates).
"""

from __future__ import annotations

import heapq
import logging
import time
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, C, Q, V, X

from graphmap.alignment import HEADING_SIGMA_RAD, LEVEL_SIGMA_FLOOR_RAD, Alignment, level, occupation_time_s
from graphmap.config import RunConfig
from graphmap.factors import control_point as cp_factors
from graphmap.factors import gnss as gnss_factors
from graphmap.factors import odometer as odo
from graphmap.geodesy import LocalFrame, R_nb_from_euler
from graphmap.graph.builder import CAL_KEY, GnssPrior, OdometerStage, kernel_weight
from graphmap.graph.densify import densify
from graphmap.graph.options import GraphOptions
from graphmap.online.builder import StreamingBuilder
from graphmap.online.options import OnlineOptions
from graphmap.results import OdometerCalibration, RobustWeights, TrajectoryEstimate
from graphmap.rundata import GnssFix, ImuData, OdometerData
from graphmap.solvers.marginals import position_marginals
from graphmap.units import DEG_TO_RAD

log = logging.getLogger(__name__)

METHOD = "fg-isam2"
_EPS_T = 1e-9
MIN_CHORD_M = 2.0  # GNSS points closer than this (horizontally) do not fix the heading


def _pipe_module():
    """graphmap.graph.pipefactors (fg-batch's post-solve pipe factors), if this checkout has it."""
    try:
        from graphmap.graph import pipefactors
    except ImportError:
        return None
    return pipefactors if hasattr(pipefactors, "pipe_factors") and hasattr(pipefactors, "wanted") else None


def _merge(base: gtsam.Values, extra: gtsam.Values) -> gtsam.Values:
    """``base`` with the keys of ``extra`` it lacks."""
    out = gtsam.Values(base)
    missing = gtsam.Values()
    for key in extra.keys():
        if not out.exists(key):
            missing.insert(key, extra.atPose3(key) if gtsam.Symbol(key).chr() == ord("x") else
                           extra.atConstantBias(key) if gtsam.Symbol(key).chr() == ord("b") else extra.atVector(key))
    out.insert(missing)
    return out


_KF_LETTERS = frozenset(ord(c) for c in "xvbqc")


def _oldest_keyframe(f) -> int:
    """The oldest keyframe index among a factor's variables (chained C(i) count as keyframe i)."""
    idx = [gtsam.Symbol(k).index() for k in f.keys() if gtsam.Symbol(k).chr() in _KF_LETTERS]
    return min(idx) if idx else 1 << 60


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class LiveEstimate:
    """The estimate of the newest keyframe right after its iSAM2 update."""

    t_s: float  # keyframe time
    keyframe: int
    chainage_m: float  # path length of the live estimates from the first keyframe
    p_n_m: np.ndarray  # (3,) IMU position, ENU
    sigma_p_n_m: np.ndarray  # (3,) marginal 1-sigma (e, n, u)
    v_n_m_per_s: np.ndarray  # (3,)
    update_time_s: float  # wall time of this keyframe: preprocessing, iSAM2 update(s), estimate, sigma
    robust_weight: float  # odometer weight of the newest increment (1 full .. 0 rejected), nan at the start
    robust_weight_min: float  # lowest weight over the last OnlineOptions.weight_window_s
    relinearized: int  # variables iSAM2 relinearised in this update
    gnss: tuple[str, ...]  # names of the GNSS fixes in the graph so far


def align_from_still(imu: ImuData, window: tuple[float, float], config: RunConfig, frame: LocalFrame,
                     heading_rad: float, heading_sigma_rad: float) -> Alignment:
    """Levelling and gyro bias from the first still window (as graphmap.alignment's coarse
    alignment) with a given heading: what is known before the pull starts."""
    roll, pitch, w_mean, f_mean = level(imu, window)
    R0 = R_nb_from_euler(roll, pitch, heading_rad)
    bias = w_mean - R0.T @ np.asarray(frame.earth_rate_n_rad_per_s, float)
    g = float(np.linalg.norm(f_mean))
    n_still = max(int(np.sum((imu.t_s >= window[0]) & (imu.t_s <= window[1]))), 1)
    rate = 1.0 / float(np.median(np.diff(imu.t_s)))
    m = config.imu
    level_sigma = float(np.hypot(m.accel_bias_instability_m_per_s2 / g,
                                 m.accel_noise_m_per_s2_rthz * np.sqrt(rate / n_still) / g))
    return Alignment(float(window[1]), R0, bias, max(level_sigma, LEVEL_SIGMA_FLOOR_RAD), heading_sigma_rad)


class OnlineSmoother:
    """Incremental smoother of one pass (see the module docstring).

    ``config``: the run's RunConfig; ``frame``: its local ENU frame
    (``graphmap.alignment.run_frame``); ``stationary_s``: the still windows (the first
    one ends before the pull: alignment; the last is where the exit fix belongs);
    ``gnss_points``: name -> (p_n_m, sigma_enu_m) of the fixes as they will arrive, in
    ``n`` - or pass ``frame`` and let ``add_gnss`` convert; ``alignment``: an
    ``Alignment`` to use instead of levelling the first still window with
    ``OnlineOptions.initial_heading_deg``."""

    def __init__(self, config: RunConfig, frame: LocalFrame, stationary_s, options: OnlineOptions | None = None,
                 graph_options: GraphOptions | None = None, alignment: Alignment | None = None):
        if not stationary_s:
            raise ValueError("the online smoother needs the first still period (levelling, gyro bias): "
                             "give stationary_s")
        self.config = config
        self.frame = frame
        self.stationary_s = tuple((float(a), float(b)) for a, b in stationary_s)
        self.options = options or OnlineOptions()
        self._batch_graph_options = graph_options or GraphOptions()
        self.graph_options = self._batch_graph_options.with_(
            attitude_prior_sigma_scale=self.options.attitude_prior_sigma_scale)
        self._given_alignment = alignment
        # measurement buffers
        self._t: list[float] = []
        self._omega: list[np.ndarray] = []
        self._f: list[np.ndarray] = []
        self._od_t: list[float] = []
        self._od_count: list[int] = []
        self._od_cursor = 0
        self._fixes: dict[str, tuple[float, np.ndarray, np.ndarray]] = {}  # name -> (t_target, p, sigma)
        self._pending: list[str] = []
        self._fix_objects: dict[str, GnssFix] = {}
        self._in_graph: list[str] = []
        self._gnss_priors: list[GnssPrior] = []
        self._fix_deltas: dict = {}  # name -> ImuDelta of a fix tied to an instant between keyframes
        # solver state
        self.builder: StreamingBuilder | None = None
        self._isam: gtsam.ISAM2 | None = None
        self._theta = None
        self._factors: list = []  # the factors in iSAM2, at their iSAM2 index (None: removed)
        self._index: dict[int, int] = {}  # id(factor) -> iSAM2 index
        self._factorization = self.options.factorization
        self._prior = None  # the attitude prior factor in the graph
        self._snapped = False
        self._frozen = gtsam.KeyList()  # keys held at their linearisation point (old keyframes)
        self._n_frozen = 0
        # marginalised keyframes (OnlineOptions.marginalize_frozen): 0.._n_marg-1 are out of iSAM2;
        # their factors and their estimate at marginalisation are kept here for the rebuilds
        self._marg_on = (self.options.marginalize_frozen and self.options.chronological_ordering
                         and self.options.calibration_chain)
        self._n_marg = 0
        self._marg_factors: list = []
        self._marg_values = gtsam.Values()
        self._marg_heap: list = []  # (oldest keyframe of a factor in iSAM2, iSAM2 index)
        self._reanchored: float | None = None
        self._records: list[tuple[int, float, int]] = []  # (IMU index, time, count) per keyframe
        self._p_start = np.zeros(3)
        self._w_still = np.zeros(3)
        self._next_index = 0  # IMU sample index of the next keyframe
        self._live: list[LiveEstimate] = []
        self._chainage = 0.0
        self._finished = False
        self._final: TrajectoryEstimate | None = None
        self._update_count = 0
        self._misfit: list[float] = []
        self._runtime_s = 0.0

    # --- measurements --------------------------------------------------------------------
    def add_imu(self, t_s: float, omega_b_rad_per_s, f_b_m_per_s2) -> LiveEstimate | None:
        """One IMU sample (FRD body). Returns the new live estimate if a keyframe completed."""
        out = self._advance(t_s)
        if self._t and t_s <= self._t[-1]:
            raise ValueError(f"IMU sample at {t_s} s is not after the previous one ({self._t[-1]} s)")
        self._t.append(float(t_s))
        self._omega.append(np.asarray(omega_b_rad_per_s, float))
        self._f.append(np.asarray(f_b_m_per_s2, float))
        return out

    def add_odometer(self, t_s: float, count: int) -> LiveEstimate | None:
        """One cumulative pulse count."""
        out = self._advance(t_s)
        self._od_t.append(float(t_s))
        self._od_count.append(int(count))
        return out

    def add_gnss(self, fix: GnssFix, t_s: float | None = None) -> LiveEstimate | None:
        """A GNSS fix, at stream time ``t_s`` (default: the fix's own time, else now). It is
        tied to the keyframe nearest its time (entry/exit without a time: the middle of
        the first/last still window); if that keyframe exists already, at once."""
        now = t_s if t_s is not None else (fix.t_s if fix.t_s is not None else (self._t[-1] if self._t else 0.0))
        out = self._advance(now)
        if fix.t_s is None and fix.name not in ("entry", "exit"):
            log.warning("GNSS fix %r has neither a time nor is it entry/exit: not used", fix.name)
            return out
        p = self.frame.geodetic_to_enu(fix.lat_deg, fix.lon_deg, fix.h_m)
        if fix.t_s is not None:
            t_target = float(fix.t_s)
        elif fix.name == "exit" and len(self.stationary_s) < 2:
            t_target = float("inf")  # the last still window, where the exit was occupied, is still to come
        else:
            t_target = occupation_time_s(fix.name, self.stationary_s)
        self._fix_objects[fix.name] = fix
        self._fixes[fix.name] = (t_target, np.asarray(p, float), np.asarray(fix.sigma_enu_m, float))
        self._pending.append(fix.name)
        if self._isam is not None:
            return self._late_fix() or out
        return out

    # --- results ---------------------------------------------------------------------------
    def current(self) -> LiveEstimate | None:
        """The newest keyframe's estimate (None before the first still period ended)."""
        return self._live[-1] if self._live else None

    @property
    def history(self) -> tuple[LiveEstimate, ...]:
        """Every live estimate so far, one per keyframe update."""
        return tuple(self._live)

    def finish(self) -> LiveEstimate | None:
        """End of the stream: the last keyframe (the last IMU sample, if at least half a
        keyframe interval after the previous one, as the batch's grid)."""
        if self._finished:
            return self.current()
        out = self._advance(float("inf"))
        n = len(self._t)
        if self.builder is not None and n - 1 > self.builder.kf_index[-1]:
            rest = n - 1 - self.builder.kf_index[-1]
            if rest >= self.builder.step / 2:
                out = self._process(n - 1) or out
            else:
                log.info("last %d IMU sample(s) after the last keyframe not used", rest)
        self._finished = True
        return out

    def final_estimate(self) -> TrajectoryEstimate:
        """The whole trajectory after the stream (calls ``finish`` if needed)."""
        if self._final is not None:
            return self._final
        self.finish()
        if self._isam is None:
            raise ValueError("the stream ended before the first still period did: nothing estimated")
        t_start = time.perf_counter()
        o = self.options
        notes = [f"iSAM2: {self._update_count} updates, {self.builder.n_keyframes} keyframes"]
        b = self.builder
        b.materialise(ImuData(np.asarray(self._t), np.asarray(self._omega), np.asarray(self._f)),
                      OdometerData(np.asarray(self._od_t), np.asarray(self._od_count, np.int64)),
                      tuple(self._fix_objects.values()))
        b.gnss_priors = list(self._gnss_priors)
        self._unmarginalise()
        if o.final_relinearisation:
            factors, est = None, None
            if b.calibration_chain:
                factors, est = self._batch_graph()
            notes.append(self._relinearise_all("final relinearisation", factors, est))
        pipe = _pipe_module()
        if pipe is not None and pipe.wanted(self.graph_options):
            # fg-batch's pipe factors (straight sections, joints, chainage control points),
            # found on the solution as fg-batch finds them and in its stages (Huber, then
            # Tukey in their place), each one more iSAM2 update and relinearisation
            stages = pipe.staged_pipe_factors(b, self._isam.calculateBestEstimate(), self.graph_options, CAL_KEY)
            notes.extend(stages[-1].notes)
            previous: list = []
            for i, pf in enumerate(stages):
                if not pf.graph.size():
                    continue
                added = [pf.graph.at(j) for j in range(pf.graph.size())]
                self._isam_update(pf.graph, gtsam.Values(), remove=previous)
                previous = added
                what = "warm start" if i < len(stages) - 1 else "final"
                notes.append(f"pipe factors ({pf.graph.size()}, {what}) added; "
                             + self._relinearise_all("relinearisation"))
        sol = self._isam.calculateBestEstimate()  # full back-substitution (no wildfire)
        K = b.n_keyframes
        R_kf = np.array([sol.atPose3(X(k)).rotation().matrix() for k in range(K)])
        p_kf = np.array([sol.atPose3(X(k)).translation() for k in range(K)])
        v_kf = np.array([sol.atVector(V(k)) for k in range(K)])
        biases = [sol.atConstantBias(B(k)) for k in range(K)]
        ba = np.array([x.accelerometer() for x in biases])
        bg = np.array([x.gyroscope() for x in biases])
        cal = sol.atVector(CAL_KEY)
        sigma_kf, cal_sigma = None, (None, None, None)
        if o.final_marginals:
            graph = gtsam.NonlinearFactorGraph()
            for f in self._live_factors():
                graph.add(f)
            m = position_marginals(graph, sol, [X(k) for k in range(K)], [CAL_KEY])
            sigma_kf = np.sqrt(np.maximum(np.diagonal(m.cov_p_n_m2, axis1=1, axis2=2), 0.0))
            cal_sigma = tuple(float(s) for s in np.sqrt(np.diag(m.cov_other[CAL_KEY])))
        go = self.graph_options
        r = b.distance_residuals(sol)
        w = kernel_weight(go.odometer_kernel, go.odometer_kernel_threshold, r)
        t_mid = 0.5 * (b.t_kf_s[:-1] + b.t_kf_s[1:])
        rejected = int(np.sum(w < 0.5))
        if rejected:
            notes.append(f"{rejected} odometer increment(s) down-weighted below 0.5 (slip?)")
        missing = [name for name in ("entry", "exit") if name not in self._in_graph]
        if missing:
            notes.append(f"no {' or '.join(missing)} fix in the graph")
        step_out = max(1, int(round(go.output_interval_s / b.imu_dt_s)))
        t_out, p_out, v_out, R_out, s_out = densify(b, R_kf, p_kf, v_kf, ba, bg, sigma_kf, step_out)
        self._runtime_s += time.perf_counter() - t_start
        self._final = TrajectoryEstimate(
            method=METHOD, frame=self.frame, t_s=t_out, p_n_m=p_out, v_n_m_per_s=v_out, R_nb=R_out,
            sigma_p_n_m=s_out,
            calibration=OdometerCalibration(float(cal[0]), float(cal[1]), float(cal[2]), *cal_sigma,
                                        stated_scale_error=float(self.builder.calibration_prior[0]),
                                        stated_scale_error_sigma=float(self.builder.calibration_prior_sigma[0])),
            robust_weights=RobustWeights(t_mid, w), stationary_s=self.stationary_s, runtime_s=self._runtime_s,
            notes=tuple(notes))
        return self._final

    def _batch_graph(self) -> tuple[list, gtsam.Values]:
        """fg-batch's factors for the live ones (one calibration C: the chain C(i) = C(i+1)
        dropped, every odometer factor back on C) and the current estimate with C's."""
        b = self.builder
        factors = [g for g in (b.batch_factor(f) for f in self._live_factors()) if g is not None]
        est = self._isam.calculateBestEstimate()
        out = gtsam.Values()
        for key in est.keys():
            s = gtsam.Symbol(key)
            c = chr(s.chr())
            if c == "c" and key != CAL_KEY:
                continue
            out.insert(key, est.atPose3(key) if c == "x" else est.atConstantBias(key) if c == "b"
                       else est.atVector(key))
        b.calibration_chain = False
        return factors, out

    def _relinearise_all(self, what: str, factors: list | None = None, est: gtsam.Values | None = None) -> str:
        """Gauss-Newton iterations over the whole graph through iSAM2: each rebuilds iSAM2 at
        the current estimate (every factor relinearised there, robust weights included; one
        batch elimination) until the keyframe positions move less than final_tolerance_m;
        a note. (iSAM2's own force_relinearize only touches variables whose delta exceeds
        its threshold, and leaves a nonlinear factor added last - fg-batch's pipe factors -
        short of convergence: measured 1.7 cm.)"""
        o = self.options
        K = self.builder.n_keyframes
        if est is None:
            est = self._isam.calculateBestEstimate()
        it, move = 0, float("inf")
        while it < o.final_max_iterations and move > o.final_tolerance_m:
            self._rebuild(factors if factors is not None and it == 0 else self._live_factors(), est,
                          self._factorization)
            self._after_update()
            new = self._isam.calculateBestEstimate()
            move = max(float(np.linalg.norm(new.atPose3(X(k)).translation() - est.atPose3(X(k)).translation()))
                       for k in range(K))
            est = new
            it += 1
        return (f"{what}: {it} Gauss-Newton iteration(s) (iSAM2 rebuilt at the estimate), last step "
                f"{1e3 * move:.3f} mm{'' if move <= o.final_tolerance_m else ' (not converged)'}")

    # --- the stream -----------------------------------------------------------------------------
    def _imu_dt(self) -> float:
        return float(np.median(np.diff(self._t[: min(len(self._t), 1001)])))

    def _advance(self, t_now: float) -> LiveEstimate | None:
        """Process every keyframe whose time is before ``t_now``."""
        out = None
        while True:
            if self._finished:
                return out
            if len(self._t) < 2:
                return out
            if self.builder is None and self._step is None:
                self._step = max(1, int(round(self.graph_options.keyframe_interval_s / self._imu_dt())))
            idx = self._next_index
            if idx >= len(self._t) or not (t_now > self._t[idx] + _EPS_T):
                return out
            out = self._process(idx) or out

    _step: int | None = None

    def _count_at(self, t: float) -> int:
        """The last count at or before t (the first one if none is): as the batch's lookup,
        walking forward from the last keyframe's (times only grow)."""
        if not self._od_count:
            return 0
        i = self._od_cursor
        while i + 1 < len(self._od_t) and self._od_t[i + 1] <= t + _EPS_T:
            i += 1
        self._od_cursor = i
        return self._od_count[i]

    def _process(self, idx: int) -> LiveEstimate | None:
        """Keyframe at IMU sample ``idx`` (its time has passed)."""
        t0 = time.perf_counter()
        t_kf = self._t[idx]
        count = self._count_at(t_kf)
        self._next_index = idx + self._step
        self._records.append((idx, t_kf, count))
        if self.builder is None:
            if t_kf < self._alignment_time() - 0.5 * self._step * self._imu_dt() + _EPS_T:
                return None
            return self._start(t0)
        b = self.builder
        prev = self._estimate_at(b.n_keyframes - 1)
        i0 = b.kf_index[-1]
        k = b.extend(idx, t_kf, self._block(i0, idx), count, prev.atPose3(X(b.n_keyframes - 1)).translation())
        graph = b.keyframe_factors(k)
        cov_v = self._marginal(V(k - 1))
        values, misfit = b.predicted_values(k, prev, cov_v, self.options.slip_gate_sigma,
                                            self.options.slip_gate_speed_sigma_m_per_s)
        self._misfit.append(misfit)
        fixed = self._attach_due_fixes(graph)
        if fixed and self._heading_fixed():
            return self._snap(graph, values, k, t0)
        return self._update(graph, values, k, t0, fixed)

    def _alignment_time(self) -> float:
        if self._given_alignment is not None:
            return self._given_alignment.t_s
        return self.stationary_s[0][1]

    # --- the builder, from the stored samples ----------------------------------------------
    def _make_builder(self, al: Alignment, graph_options: GraphOptions, p_n_m=None) -> StreamingBuilder:
        """A StreamingBuilder over every keyframe so far (``_records``), from the raw samples.
        ``p_n_m``: per keyframe, the position the gravity correction uses (default: the
        entry for the prelude, and the keyframe before's for later ones is then needed)."""
        b = StreamingBuilder(self.config, graph_options, self.frame, al, self.stationary_s, self._imu_dt(),
                             self._t[0])
        b.calibration_chain = self.options.calibration_chain
        t_kf = np.array([r[1] for r in self._records])
        n_pre = int(np.argmin(np.abs(t_kf - al.t_s))) + 1
        prelude = self._records[:n_pre]
        # every interval's block from one holding of the samples (per sample, as b.hold of each block)
        i_first, i_last = self._records[0][0], self._records[-1][0]
        t_all, om_all, f_all = b.hold(*self._raw(i_first, i_last))

        def block(i0: int, i1: int):
            a, c = i0 - i_first, i1 - i_first
            return t_all[a:c + 1], om_all[a:c], f_all[a:c]

        blocks = [block(a[0], c[0]) for a, c in zip(prelude[:-1], prelude[1:])]
        lever = np.asarray(self.config.gnss.lever_arm_b_m, float)
        entry = self._fixes.get("entry")
        p_start = entry[1] - np.asarray(al.R_nb, float) @ lever if entry else np.zeros(3)
        b.start(prelude, blocks, p_start if p_n_m is None else p_n_m[0])
        p0 = entry[1] - b.initial.R_nb[0] @ lever if entry else np.zeros(3)
        b.set_anchor_position(p0)
        self._p_start = p0
        later = range(n_pre, len(self._records))
        if len(later):
            b.extend_many([self._records[j] for j in later],
                          [block(self._records[j - 1][0], self._records[j][0]) for j in later],
                          [p_n_m[j - 1] for j in later])
        return b

    def _raw(self, i0: int, i1: int):
        return np.asarray(self._t[i0:i1 + 1]), np.asarray(self._omega[i0:i1 + 1]), np.asarray(self._f[i0:i1 + 1])

    def _block(self, i0: int, i1: int):
        return self.builder.hold(*self._raw(i0, i1))

    def _start(self, t0: float) -> LiveEstimate:
        """Keyframes 0..anchor: alignment, preprocessing, first iSAM2 update."""
        o = self.options
        imu = ImuData(np.asarray(self._t), np.asarray(self._omega), np.asarray(self._f))
        _, _, self._w_still, _ = level(imu, self.stationary_s[0])
        al = self._given_alignment
        if al is None:
            s = self.graph_options.attitude_prior_sigma_scale
            al = align_from_still(imu, self.stationary_s[0], self.config, self.frame,
                                  o.initial_heading_deg * DEG_TO_RAD,
                                  o.heading_sigma_deg * DEG_TO_RAD / (s if s > 0 else 1.0))
        self.alignment = al
        b = self.builder = self._make_builder(al, self.graph_options)
        graph = gtsam.NonlinearFactorGraph()
        for k in range(b.n_keyframes):
            graph.push_back(b.keyframe_factors(k))
        self._prior = self._find_attitude_prior(graph)
        values = b.start_values(self._p_start)
        fixed = self._attach_due_fixes(graph)
        self._isam = self._new_isam(o.factorization)
        return self._update(graph, values, b.n_keyframes - 1, t0, fixed)

    def _find_attitude_prior(self, graph):
        for i in range(graph.size()):
            f = graph.at(i)
            if isinstance(f, gtsam.PriorFactorPose3):
                return f
        return None

    def _new_isam(self, factorization: str) -> gtsam.ISAM2:
        o = self.options
        p = gtsam.ISAM2Params()
        th = gtsam.ISAM2ThresholdMap()
        th.insert(("x", np.array([o.relinearize_rot_rad] * 3 + [o.relinearize_pos_m] * 3)))
        th.insert(("v", np.full(3, o.relinearize_vel_m_per_s)))
        th.insert(("b", np.full(6, o.relinearize_bias)))
        th.insert(("c", np.full(3, o.relinearize_calibration)))
        th.insert(("q", np.full(1, o.relinearize_pulse_fraction_m)))
        p.setRelinearizeThreshold(th)
        p.relinearizeSkip = o.relinearize_skip
        p.setFactorization(factorization)
        p.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(o.wildfire_threshold))
        self._factorization = factorization
        isam = gtsam.ISAM2(p)
        # the linearisation point is a member of the ISAM2 object: holding its Python wrapper from
        # the start makes the CustomFactor callbacks of the first update (a rebuild's batch
        # elimination) receive it by reference too, not a copy of every variable per callback
        self._theta = isam.getLinearizationPoint()
        return isam

    # --- iSAM2 updates ------------------------------------------------------------------------
    def _isam_update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
                     remove: list[gtsam.NonlinearFactor] = (), freeze: bool = True) -> int:
        """One iSAM2 update (new factors, new values, factors to remove); returns the number
        of variables relinearised. If iSAM2 finds the system indeterminate (Cholesky on a
        nearly unobservable heading), it is rebuilt from its linearisation point with QR
        factorisation and the update repeated - once; a second failure is raised.

        ``freeze``: hold the keyframes older than OnlineOptions.relinearize_window_s at their
        linearisation point (noRelinKeys). Until the exit fix the plan's heading drifts
        with every update by a few mrad, which crosses the rotation threshold at every
        keyframe at once and relinearises the whole pass (measured on 1 km: 200-350 ms
        updates, growing); the factors are heading-invariant (relative IMU rotations,
        body-frame odometer), so the old linearisation stays valid and the delta carries
        the change."""
        new = [graph.at(i) for i in range(graph.size())]
        idx = [self._index[id(f)] for f in remove]
        try:
            if freeze:
                self._age_out()
                if self._marg_on and self._touches_marginalised(new):
                    self._unmarginalise()  # e.g. a late GNSS fix on an old keyframe
                self._marginalise()
            up = self._update_params(values, full=not freeze)
            if idx:
                up.removeFactorIndices = idx
            frozen = self._frozen_keys() if self._marg_on else self._frozen
            if freeze and frozen.size():
                up.noRelinKeys = frozen
            res = self._isam.update(graph, values, up)
        except RuntimeError as exc:
            if self._factorization == "QR":
                raise
            log.warning("iSAM2 update failed (%s); rebuilding it with QR factorisation",
                        str(exc).strip().splitlines()[0])
            theta = gtsam.Values(self._theta) if self._theta is not None else gtsam.Values()
            theta = _merge(theta, values)  # a failed update may have inserted some of them
            theta = _merge(theta, self._marg_values)
            self._rebuild([f for f in self._live_factors() if id(f) not in {id(r) for r in remove}] + new, theta,
                          "QR")
            self._after_update()
            return -1
        self._update_count += 1
        for f in remove:
            self._factors[self._index.pop(id(f))] = None
        for i, j in zip(range(len(new)), res.getNewFactorsIndices()):
            self._store(new[i], int(j))
        self._after_update()
        return res.getVariablesRelinearized()

    def _update_params(self, values: gtsam.Values | None = None, full: bool = True) -> gtsam.ISAM2UpdateParams:
        """ISAM2UpdateParams giving iSAM2 the elimination order of a keyframe's update
        (OnlineOptions.chronological_ordering): keyframes in time order, C last.

        gtsam hands the groups to CCOLAMD, which needs each group number below the number of
        variables it orders - the re-eliminated ones, not known in advance. So the groups count
        from a keyframe j0 two before the oldest that may relinearise
        (OnlineOptions.relinearize_window_s), whose variables, and every later one's, are
        marked for re-elimination (extraReelimKeys): k keyframes from j0 give at least 3 k
        variables to order and at most k + 1 groups; older keyframes are in group 0.
        ``full`` (an update that relinearises everything: a GNSS fix, a rebuild): gtsam's
        own ordering (COLAMD; measured: the chronological groups over a whole 30 m pass made
        a rebuild 2.6 s instead of 0.1 s)."""
        up = gtsam.ISAM2UpdateParams()
        if full or not self.options.chronological_ordering or self.builder is None:
            return up
        K = self.builder.n_keyframes
        # marginalising: every keyframe still in iSAM2 (a bounded window) is re-eliminated in time
        # order, so the oldest are always leaves (marginalizeLeaves needs the keys it removes
        # eliminated before those it keeps in each clique)
        j0 = self._n_marg if self._marg_on else max(0, min(self._n_frozen - 2, K - 2))
        theta = self._theta
        new = values if values is not None else gtsam.Values()
        groups = gtsam.KeyGroupMap()
        marked = gtsam.KeyList()
        for j in range(j0, K):
            for key in (X(j), V(j), B(j), Q(j), C(j)):
                old = theta is not None and theta.exists(key)
                if old or new.exists(key):
                    groups.insert2(key, j - j0)
                    if old:
                        marked.push_back(key)
        if not self.builder.calibration_chain:
            groups.insert2(CAL_KEY, K - j0)
            if theta is not None and theta.exists(CAL_KEY):
                marked.push_back(CAL_KEY)
        up.constrainedKeys = groups
        if marked.size():
            up.extraReelimKeys = marked
        return up

    def _age_out(self) -> None:
        """Append to the frozen keys the keyframes that left the relinearisation window."""
        b = self.builder
        t = b.t_kf_list
        limit = t[-1] - self.options.relinearize_window_s
        q = b.final_stage().quantisation == "state"
        while self._n_frozen < len(t) and t[self._n_frozen] < limit:
            j = self._n_frozen
            for key in (X(j), V(j), B(j)) + ((Q(j),) if q else ()) + ((C(j),) if b.calibration_chain else ()):
                self._frozen.push_back(key)
            self._n_frozen += 1

    def _kf_keys(self, j: int) -> tuple:
        q = self.builder.final_stage().quantisation == "state"
        return (X(j), V(j), B(j)) + ((Q(j),) if q else ()) + (C(j),)

    def _frozen_keys(self) -> gtsam.KeyList:
        """The frozen keys still in iSAM2 (marginalised ones are gone)."""
        out = gtsam.KeyList()
        for j in range(self._n_marg, self._n_frozen):
            for key in self._kf_keys(j):
                out.push_back(key)
        return out

    def _touches_marginalised(self, factors: list) -> bool:
        if not self._n_marg:
            return False
        return any(_oldest_keyframe(f) < self._n_marg for f in factors)

    def _marginalise(self) -> None:
        """Marginalise out of iSAM2 the frozen keyframes but the newest frozen one
        (OnlineOptions.marginalize_frozen), keeping their factors and estimate in Python."""
        if not self._marg_on:
            return
        m = self._n_frozen - 1
        if m <= self._n_marg:
            return
        keys = [key for j in range(self._n_marg, m) for key in self._kf_keys(j)]
        keys = [key for key in keys if self._theta.exists(key)]
        if not keys:  # the first update: nothing in iSAM2 yet
            return
        est = self._isam.calculateEstimate(keys)
        kl = gtsam.KeyList()
        for key in keys:
            kl.push_back(key)
        try:
            self._isam.marginalizeLeaves(kl)
        except RuntimeError as exc:  # not leaves (a tree not in time order): stop marginalising
            log.warning("marginalising keyframes %d..%d failed (%s): marginalisation off",
                        self._n_marg, m - 1, str(exc).strip().splitlines()[0] if str(exc).strip() else exc)
            self._marg_on = False
            return
        if self._isam.valueExists(keys[0]) or self._isam.valueExists(keys[-1]):
            raise RuntimeError("ISAM2.marginalizeLeaves left marginalised keys in the tree")
        self._marg_values.insert(est)
        h = self._marg_heap
        while h and h[0][0] < m:
            _, i = heapq.heappop(h)
            f = self._factors[i]
            if f is not None:
                self._marg_factors.append(f)
                self._factors[i] = None
                self._index.pop(id(f), None)
        self._n_marg = m

    def _unmarginalise(self) -> None:
        """iSAM2 rebuilt over every factor (the marginalised keyframes' ones too) at the
        current estimate merged with the marginalised keyframes' (one batch update)."""
        if not self._n_marg:
            return
        est = _merge(self._isam.calculateEstimate(), self._marg_values)
        self._rebuild(self._live_factors(), est, self._factorization)
        self._after_update()

    def _store(self, f, j: int) -> None:
        while len(self._factors) <= j:
            self._factors.append(None)
        self._factors[j] = f
        self._index[id(f)] = j
        if self._marg_on:
            heapq.heappush(self._marg_heap, (_oldest_keyframe(f), j))

    def _live_factors(self) -> list:
        return self._marg_factors + [f for f in self._factors if f is not None]

    def _rebuild(self, factors: list, values: gtsam.Values, factorization: str) -> None:
        """A new iSAM2 over ``factors`` from ``values`` (one batch update)."""
        self._isam = self._new_isam(factorization)
        self._factors, self._index = [], {}
        # every factor is back in iSAM2, ordered by COLAMD (old keyframes no longer leaves)
        self._marg_on, self._n_marg = False, 0
        self._marg_factors, self._marg_values, self._marg_heap = [], gtsam.Values(), []
        g = gtsam.NonlinearFactorGraph()
        for f in factors:
            g.add(f)
        res = self._isam.update(g, values, self._update_params(values))
        self._update_count += 1
        for i, j in enumerate(res.getNewFactorsIndices()):
            self._store(factors[i], int(j))

    def _after_update(self) -> None:
        if self._theta is None:
            self._theta = self._isam.getLinearizationPoint()  # keep alive: callbacks see it by reference

    def _iterate(self, n: int) -> int:
        relin = 0
        for _ in range(n):
            relin += self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(),
                                       self._update_params(full=not self._marg_on)).getVariablesRelinearized()
            self._update_count += 1
        return relin

    def _update(self, graph, values, k: int, t0: float, fixed: bool) -> LiveEstimate:
        relin = self._isam_update(graph, values)
        if fixed:
            relin += self._iterate(self.options.fix_iterations)
        return self._record(k, t0, relin)

    # --- GNSS ----------------------------------------------------------------------------------
    def _attach_due_fixes(self, graph: gtsam.NonlinearFactorGraph) -> bool:
        """Add to ``graph`` the GNSS priors whose keyframe has arrived (the newest one, or
        one already passed for a late fix). True if any was added."""
        b = self.builder
        if b is None or not self._pending:
            return False
        t_kf = b.t_kf_s
        half = 0.5 * b.step * b.imu_dt_s
        added = False
        for name in list(self._pending):
            t_target, p, sigma = self._fixes[name]
            if t_kf[-1] + half < t_target - _EPS_T:
                continue  # its keyframe is still to come
            k = int(np.argmin(np.abs(t_kf - t_target)))
            timed = self._fix_objects[name].t_s is not None
            if timed and b.still_window[k] < 0 and abs(t_kf[k] - t_target) > 1e-6:
                # passed while moving: tied to the instant from the keyframe before it, as
                # fg-batch does (graphmap.factors.control_point), once the IMU has reached it
                if t_kf[-1] < t_target - _EPS_T:
                    continue
                k = int(np.clip(np.searchsorted(t_kf, t_target, side="right") - 1, 0, len(t_kf) - 1))
                self._fix_deltas[name] = self._imu_delta(k, t_target)
                prior = GnssPrior(name, k, p, sigma, float(t_target))
            else:
                prior = GnssPrior(name, k, p, sigma)
            graph.add(self._prior_factor(prior))
            self._gnss_priors.append(prior)
            self._pending.remove(name)
            self._in_graph.append(name)
            log.info("GNSS fix %r enters at keyframe %d (t = %.1f s)", name, k, t_kf[k])
            added = True
        return added

    def _late_fix(self) -> LiveEstimate | None:
        """A fix whose keyframe has passed: its own update."""
        t0 = time.perf_counter()
        graph = gtsam.NonlinearFactorGraph()
        if not self._attach_due_fixes(graph):
            return None
        k = self.builder.n_keyframes - 1
        if self._heading_fixed():
            return self._snap(graph, gtsam.Values(), k, t0)
        return self._update(graph, gtsam.Values(), k, t0, True)

    def _heading_fixed(self) -> bool:
        """True once two GNSS points a few metres apart are in the graph and the live
        heading prior has not been swapped for fg-batch's yet."""
        if self._snapped or len(self._gnss_priors) < 2:
            return False
        ps = np.array([g.p_n_m for g in self._gnss_priors])
        return float(np.max(np.linalg.norm(ps[:, :2] - ps[0, :2], axis=1))) > MIN_CHORD_M

    def _snap(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, k: int, t0: float) -> LiveEstimate:
        """The heading becomes observable (entry and exit fixes): swap the live attitude prior
        for fg-batch's (GraphOptions.attitude_prior_sigma_scale), and - if the chord of the
        live estimate misses the fixes' bearing by more than reanchor_heading_deg - rotate
        the whole estimate about the entry onto it and rebuild iSAM2 there (re-preintegrated
        with the Earth rate in the new attitudes): Gauss-Newton from a plan tens of degrees
        off would relinearise the robust odometer factors at points where Tukey rejects
        them for good."""
        self._snapped = True
        self._unmarginalise()
        b = self.builder
        est = self._isam.calculateEstimate()
        est.insert(values)
        dpsi = self._heading_misclosure(est)
        batch_options = self._batch_graph_options
        log.info("heading misclosure at the %s fix: %.2f deg", self._gnss_priors[-1].name, np.degrees(dpsi))
        if abs(dpsi) <= self.options.reanchor_heading_deg * DEG_TO_RAD:
            b.options = batch_options
            self.graph_options = batch_options
            old = [self._prior] if self._prior is not None else []
            self._prior = b._attitude_prior(b.anchor) if batch_options.attitude_prior_sigma_scale > 0 else None
            if self._prior is not None:
                graph.add(self._prior)
            relin = self._isam_update(graph, values, old, freeze=False)
            relin += self._iterate(self.options.fix_iterations)
            self._reanchored = 0.0
            return self._record(k, t0, relin)
        # rotate the estimate about the vertical through the entry keyframe
        Rz = _rot_z(dpsi)
        k_entry = self._gnss_priors[0].keyframe
        pivot = np.asarray(est.atPose3(X(k_entry)).translation(), float)
        K = b.n_keyframes
        rotated = gtsam.Values()
        positions = []
        for j in range(K):
            pose = est.atPose3(X(j))
            p = pivot + Rz @ (np.asarray(pose.translation(), float) - pivot)
            rotated.insert(X(j), gtsam.Pose3(gtsam.Rot3(Rz @ pose.rotation().matrix()), p))
            rotated.insert(V(j), Rz @ np.asarray(est.atVector(V(j)), float))
            rotated.insert(B(j), est.atConstantBias(B(j)))
            positions.append(p)
        for j in range(K) if b.calibration_chain else (0,):
            rotated.insert(b.cal_key(j), est.atVector(b.cal_key(j)))
        al = self.alignment
        R_al = Rz @ np.asarray(al.R_nb, float)
        bias = self._w_still - R_al.T @ np.asarray(self.frame.earth_rate_n_rad_per_s, float)
        heading_sigma = al.heading_sigma_rad if self._given_alignment is not None else HEADING_SIGMA_RAD
        self.alignment = Alignment(al.t_s, R_al, bias, al.level_sigma_rad, heading_sigma)
        self.graph_options = batch_options
        nb = self.builder = self._make_builder(self.alignment, batch_options, positions)
        factors = []
        for j in range(K):
            g = nb.keyframe_factors(j)
            factors.extend(g.at(i) for i in range(g.size()))
        self._prior = self._find_attitude_prior_list(factors)
        if nb.final_stage().quantisation == "state":
            # as fg-batch before its final stage: pulse fractions that fit every increment
            # the white-quantisation Tukey accepts at the rotated estimate
            go = batch_options
            q = nb.quantisation_guess(rotated, OdometerStage(go.odometer_kernel, go.odometer_kernel_threshold,
                                                             "white"))
            for j in range(K):
                rotated.insert(Q(j), np.array([q[j]]))
        for fix in self._gnss_priors:
            factors.append(self._prior_factor(fix))
        self._rebuild(factors, rotated, self._factorization)
        self._after_update()
        relin = K * 4 + self._iterate(self.options.fix_iterations)
        self._reanchored = float(dpsi)
        return self._record(k, t0, relin)

    def _imu_delta(self, k: int, t_s: float):
        """IMU increments from keyframe k to the instant t_s, over the samples held as the
        batch holds them (``graphmap.factors.control_point.imu_delta_between``)."""
        b = self.builder
        i0 = int(b.kf_index[k])
        i1 = min(int(np.searchsorted(self._t, t_s, side="right")), len(self._t) - 1)  # the sample after t_s
        t, om, f = b.hold(*self._raw(i0, i1))
        om, f = np.vstack([om, om[-1:]]), np.vstack([f, f[-1:]])  # the last row repeats, as in hold_samples
        return cp_factors.imu_delta_between(t, om, f, b.gyro_bias_hat, b.accel_bias_hat, 0, t_s)

    def _prior_factor(self, prior: GnssPrior):
        """The factor of a GNSS prior: at its keyframe, or (a fix with a time between
        keyframes) at its instant from the keyframe before it."""
        lever = self.config.gnss.lever_arm_b_m
        if prior.t_s is None:
            return gnss_factors.gnss_factor(X(prior.keyframe), prior.p_n_m, lever, prior.sigma_enu_m)
        return cp_factors.control_point_factor(X(prior.keyframe), V(prior.keyframe), self._fix_deltas[prior.name],
                                               self.builder.g_n, lever, prior.p_n_m,
                                               gtsam.noiseModel.Diagonal.Sigmas(prior.sigma_enu_m))

    @staticmethod
    def _find_attitude_prior_list(factors):
        for f in factors:
            if isinstance(f, gtsam.PriorFactorPose3):
                return f
        return None

    def _heading_misclosure(self, est: gtsam.Values) -> float:
        """Rotation about the vertical [rad, counter-clockwise] that takes the live chord
        between the first and the last GNSS point onto the fixes' own chord."""
        lever = np.asarray(self.config.gnss.lever_arm_b_m, float)
        g0, g1 = self._gnss_priors[0], self._gnss_priors[-1]

        def point(g):
            pose = est.atPose3(X(g.keyframe))
            return np.asarray(pose.translation(), float) + pose.rotation().matrix() @ lever

        c_est = point(g1) - point(g0)
        c_fix = g1.p_n_m - g0.p_n_m
        a = np.arctan2(c_fix[1], c_fix[0]) - np.arctan2(c_est[1], c_est[0])
        return float((a + np.pi) % (2 * np.pi) - np.pi)

    def _estimates(self, first: int, last: int) -> gtsam.Values:
        """iSAM2's current estimate of keyframes first..last and C, in one call: gtsam's
        ISAM2.calculateEstimate(keys) costs per key, while calculateEstimatePose3(key) and its
        siblings cost in proportion to all variables (measured: 41 us per call at 8000
        variables, 2 us at 500)."""
        b = self.builder
        q = b.final_stage().quantisation == "state"
        keys = [] if b.calibration_chain else [CAL_KEY]
        for j in range(max(first, 0), last + 1):
            keys.extend((X(j), V(j), B(j)) + ((Q(j),) if q else ()) + ((C(j),) if b.calibration_chain else ()))
        return self._isam.calculateEstimate(keys)

    def _estimate_at(self, k: int) -> gtsam.Values:
        return self._estimates(k, k)

    def _marginal(self, key: int) -> np.ndarray | None:
        """iSAM2's marginal covariance of ``key``; None if the (Cholesky) factorisation finds
        it indeterminate."""
        try:
            return self._isam.marginalCovariance(key)
        except RuntimeError:
            log.warning("marginal covariance of %s is indeterminate", gtsam.DefaultKeyFormatter(key))
            return None

    def _weights(self, k: int, est: gtsam.Values | None = None) -> tuple[float, float]:
        """Robust weights of the odometer increments ending in the last weight window, at
        the current estimate (``est``: one holding that window, else fetched): (newest, lowest)."""
        b = self.builder
        if k < 1:
            return float("nan"), float("nan")
        go = self.graph_options
        t_kf = b.t_kf_list
        if est is None:
            est = self._estimates(self._weight_window_start(k), k)
        q_state = b.final_stage().quantisation == "state"
        ws = []
        i = k - 1
        q_next = est.atVector(Q(k))[0] if q_state else 0.0
        while i >= 0 and t_kf[k] - t_kf[i + 1] <= self.options.weight_window_s:
            pose = est.atPose3(X(i))
            z = float(b.distance_m[i])
            q_i = 0.0
            if q_state:
                q_i = est.atVector(Q(i))[0]
                z += q_next - q_i
            e, *_ = odo.distance_error_and_jacobians(pose.rotation().matrix(), est.atVector(V(i)),
                                                     est.atConstantBias(B(i)).accelerometer(),
                                                     est.atVector(b.cal_key(i)), b.pre[i], b.g_n, z)
            r = e[0] / b.distance_sigma_m[b.final_stage().quantisation][i]
            ws.append(float(kernel_weight(go.odometer_kernel, go.odometer_kernel_threshold, np.array([r]))[0]))
            q_next = q_i
            i -= 1
        return ws[0], min(ws)

    def _weight_window_start(self, k: int) -> int:
        """The first keyframe of the odometer increments _weights looks at."""
        t_kf = self.builder.t_kf_list
        i = k - 1
        while i > 0 and t_kf[k] - t_kf[i] <= self.options.weight_window_s:
            i -= 1
        return max(i, 0)

    def _record(self, k: int, t0: float, relin: int) -> LiveEstimate:
        est = self._estimates(self._weight_window_start(k) if k > 0 else 0, k)
        pose = est.atPose3(X(k))
        R = pose.rotation().matrix()
        p = np.asarray(pose.translation(), float)
        cov = self._marginal(X(k))
        sigma = (np.sqrt(np.maximum(np.diag(R @ cov[3:, 3:] @ R.T), 0.0)) if cov is not None
                 else np.full(3, np.nan))
        v = np.asarray(est.atVector(V(k)), float)
        if k > 0 and self._live and self._live[-1].keyframe == k - 1:
            p_prev = np.asarray(est.atPose3(X(k - 1)).translation(), float)
            self._chainage += float(np.linalg.norm(p - p_prev))
        w_new, w_min = self._weights(k, est)
        dt = time.perf_counter() - t0
        self._runtime_s += dt
        live = LiveEstimate(t_s=float(self.builder.t_kf_list[k]), keyframe=k, chainage_m=self._chainage, p_n_m=p,
                            sigma_p_n_m=sigma, v_n_m_per_s=v, update_time_s=dt, robust_weight=w_new,
                            robust_weight_min=w_min, relinearized=int(relin), gnss=tuple(self._in_graph))
        self._live.append(live)
        return live


