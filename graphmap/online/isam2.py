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
  (``marginalize_frozen``; their factors and estimates kept), so an update costs the
  same at any chainage; the exit fix and the final estimate rebuild iSAM2 from every factor;
- ``finish()`` ends the stream; ``final_estimate()`` iterates Gauss-Newton through
  iSAM2 with every variable relinearised (``final_relinearisation``) and returns a
  ``TrajectoryEstimate`` densified at the IMU rate like fg-batch's.

This module is the facade: it owns the pieces and the order in which they act, and
nothing of their state. The pieces, one concern each:

- ``graphmap.online.buffers.StreamBuffers``: the raw IMU and odometer streams;
- ``graphmap.online.keyframes.KeyframeGrid``: the keyframe grid and the builders over it;
- ``graphmap.online.intervals.StreamIntervals``: each keyframe interval preprocessed as the
  batch preprocesses it (preintegration, odometer increments and their noise);
- ``graphmap.online.builder.StreamingBuilder`` (a StreamIntervals): the batch's factors and
  the stream's initial values of each keyframe, the calibration chain;
- ``graphmap.online.session.IsamSession``: iSAM2, its linearisation point, frozen and
  marginalised keyframes, rebuilds;
- ``graphmap.online.fixes.FixBook``: GNSS fixes, late fixes, the heading snap's geometry;
- ``graphmap.online.recorder.LiveRecorder``: live estimates, chainage, robust weights;
- ``graphmap.online.final``: the final estimate after the stream.

iSAM2 keeps its linearisation point ``theta`` in C++; a CustomFactor callback gets
it without a copy only while a Python wrapper of that very object exists, so the
session holds ``isam.getLinearizationPoint()`` for its whole life (GTSAM_NOTES.md:
about 5x faster updates).
"""

from __future__ import annotations

import logging
import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X

from graphmap.alignment import HEADING_SIGMA_RAD, Alignment, level
from graphmap.config import RunConfig
from graphmap.geodesy import LocalFrame
from graphmap.graph.builder import OdometerStage
from graphmap.graph.options import GraphOptions
from graphmap.graph.solution import insert_quantisation_states
from graphmap.online import final as _final
from graphmap.online.buffers import EPS_T, StreamBuffers
from graphmap.online.builder import StreamingBuilder
from graphmap.online.fixes import MIN_CHORD_M, FixBook, rot_z
from graphmap.online.keyframes import KeyframeGrid, align_from_still
from graphmap.online.options import OnlineOptions
from graphmap.online.recorder import LiveEstimate, LiveRecorder
from graphmap.online.session import IsamSession
from graphmap.results import TrajectoryEstimate
from graphmap.rundata import GnssFix
from graphmap.units import DEG_TO_RAD

__all__ = ["METHOD", "MIN_CHORD_M", "LiveEstimate", "OnlineSmoother", "align_from_still"]

log = logging.getLogger(__name__)

METHOD = _final.METHOD


def _attitude_prior(factors):
    """The attitude prior (PriorFactorPose3) among ``factors``, or None."""
    for f in factors:
        if isinstance(f, gtsam.PriorFactorPose3):
            return f
    return None


class OnlineSmoother:
    """Incremental smoother of one pass (see the module docstring).

    ``config``: the run's RunConfig; ``frame``: its local ENU frame
    (``graphmap.alignment.run_frame``); ``stationary_s``: the still windows (the first
    one ends before the pull: alignment; the last is where the exit fix belongs; the
    GNSS fixes given to ``add_gnss`` are converted into ``frame``); ``alignment``: an
    ``Alignment`` to use instead of levelling the first still window with
    ``OnlineOptions.initial_heading_deg``.

    Owns the pieces (``buffers``, ``grid``, ``fixes``, ``session``, ``recorder``), the
    current ``builder`` and ``alignment``, the attitude prior in the graph and the
    options in force (the live ones until the heading snap, fg-batch's after); calls
    them in the order of the stream; returns ``LiveEstimate`` s and, after the stream,
    the ``TrajectoryEstimate`` of ``graphmap.online.final``."""

    def __init__(self, config: RunConfig, frame: LocalFrame, stationary_s, options: OnlineOptions | None = None,
                 graph_options: GraphOptions | None = None, alignment: Alignment | None = None):
        if not stationary_s:
            raise ValueError("the online smoother needs the first still period (levelling, gyro bias): "
                             "give stationary_s")
        self.config = config
        self.frame = frame
        self.stationary_s = tuple((float(a), float(b)) for a, b in stationary_s)
        self.options = o = options or OnlineOptions()
        self._batch_graph_options = graph_options or GraphOptions()
        self.graph_options = self._batch_graph_options.with_(attitude_prior_sigma_scale=o.attitude_prior_sigma_scale)
        self._given_alignment = alignment
        self.alignment: Alignment | None = None
        self.buffers = StreamBuffers()
        self.grid = KeyframeGrid(config, frame, self.stationary_s, self.buffers,
                                 self.graph_options.keyframe_interval_s, o.calibration_chain)
        self.fixes = FixBook(frame, self.stationary_s, config.gnss.lever_arm_b_m, self.buffers)
        self.session = IsamSession(o)
        self.recorder = LiveRecorder(o.weight_window_s)
        self.builder: StreamingBuilder | None = None
        self._prior = None  # the attitude prior factor in the graph
        self._reanchored: float | None = None  # heading rotation of the snap [rad] (0: none needed)
        self._w_still = np.zeros(3)
        self._p_start = np.zeros(3)
        self._misfit: list[float] = []
        self._finished = False
        self._final: TrajectoryEstimate | None = None
        # the final estimate's solution and heading-drift modes (graphmap.online.final)
        self.final_values: gtsam.Values | None = None
        self.final_modes = None

    # --- measurements --------------------------------------------------------------------
    def add_imu(self, t_s: float, omega_b_rad_per_s, f_b_m_per_s2) -> LiveEstimate | None:
        """One IMU sample (FRD body). Returns the new live estimate if a keyframe completed."""
        out = self._advance(t_s)
        self.buffers.append_imu(t_s, omega_b_rad_per_s, f_b_m_per_s2)
        return out

    def add_odometer(self, t_s: float, count: int) -> LiveEstimate | None:
        """One cumulative pulse count."""
        out = self._advance(t_s)
        self.buffers.append_odometer(t_s, count)
        return out

    def add_gnss(self, fix: GnssFix, t_s: float | None = None) -> LiveEstimate | None:
        """A GNSS fix, at stream time ``t_s`` (default: the fix's own time, else now). It is
        tied to the keyframe nearest its time (entry/exit without a time: the middle of
        the first/last still window); if that keyframe exists already, at once."""
        t = self.buffers.t
        now = t_s if t_s is not None else (fix.t_s if fix.t_s is not None else (t[-1] if t else 0.0))
        out = self._advance(now)
        if not self.fixes.receive(fix):
            return out
        if self.session.isam is not None:
            return self._late_fix() or out
        return out

    # --- results ---------------------------------------------------------------------------
    def current(self) -> LiveEstimate | None:
        """The newest keyframe's estimate (None before the first still period ended)."""
        live = self.recorder.live
        return live[-1] if live else None

    @property
    def history(self) -> tuple[LiveEstimate, ...]:
        """Every live estimate so far, one per keyframe update."""
        return tuple(self.recorder.live)

    def finish(self) -> LiveEstimate | None:
        """End of the stream: the last keyframe (the last IMU sample, if at least half a
        keyframe interval after the previous one, as the batch's grid)."""
        if self._finished:
            return self.current()
        out = self._advance(float("inf"))
        n = len(self.buffers)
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
        if self.session.isam is None:
            raise ValueError("the stream ended before the first still period did: nothing estimated")
        self._final = _final.final_estimate(self)
        return self._final

    # --- the stream -----------------------------------------------------------------------------
    def _advance(self, t_now: float) -> LiveEstimate | None:
        """Process every keyframe whose time is before ``t_now``."""
        out = None
        while not self._finished:
            idx = self.grid.due(t_now)
            if idx is None:
                break
            out = self._process(idx) or out
        return out

    def _set_builder(self, b: StreamingBuilder) -> StreamingBuilder:
        self.builder = self.session.builder = b
        return b

    def _make_builder(self, al: Alignment, graph_options: GraphOptions, p_n_m=None) -> StreamingBuilder:
        """A StreamingBuilder over every keyframe so far (``KeyframeGrid.make_builder``)."""
        b, self._p_start = self.grid.make_builder(al, graph_options, p_n_m, self.fixes.entry_position())
        return b

    def _record(self, k: int, t0: float, relin: int) -> LiveEstimate:
        return self.recorder.record(self.session, self.builder, self.graph_options, k, t0, relin,
                                    tuple(self.fixes.in_graph))

    def _update(self, graph, values, k: int, t0: float, fixed: bool) -> LiveEstimate:
        relin = self.session.update(graph, values)
        if fixed:
            relin += self.session.iterate(self.options.fix_iterations)
        return self._record(k, t0, relin)

    def _process(self, idx: int) -> LiveEstimate | None:
        """Keyframe at IMU sample ``idx`` (its time has passed)."""
        t0 = time.perf_counter()
        t_kf, count = self.grid.take(idx)
        if self.builder is None:
            if t_kf < self._alignment_time() - 0.5 * self.grid.step * self.buffers.imu_dt() + EPS_T:
                return None
            return self._start(t0)
        b, s = self.builder, self.session
        prev = s.estimates(b.n_keyframes - 1, b.n_keyframes - 1)
        i0 = b.kf_index[-1]
        k = b.extend(idx, t_kf, self.grid.block(b, i0, idx), count, prev.atPose3(X(b.n_keyframes - 1)).translation())
        graph = b.keyframe_factors(k)
        cov_v = s.marginal(V(k - 1))
        values, misfit = b.predicted_values(k, prev, cov_v, self.options.slip_gate_sigma,
                                            self.options.slip_gate_speed_sigma_m_per_s)
        self._misfit.append(misfit)
        fixed = self.fixes.attach_due(graph, b)
        if fixed and self.fixes.heading_fixed():
            return self._snap(graph, values, k, t0)
        return self._update(graph, values, k, t0, fixed)

    def _alignment_time(self) -> float:
        if self._given_alignment is not None:
            return self._given_alignment.t_s
        return self.stationary_s[0][1]

    def _start(self, t0: float) -> LiveEstimate:
        """Keyframes 0..anchor: alignment, preprocessing, first iSAM2 update."""
        o = self.options
        imu = self.buffers.imu_data()
        _, _, self._w_still, _ = level(imu, self.stationary_s[0])
        al = self._given_alignment
        if al is None:
            s = self.graph_options.attitude_prior_sigma_scale
            al = align_from_still(imu, self.stationary_s[0], self.config, self.frame,
                                  o.initial_heading_deg * DEG_TO_RAD,
                                  o.heading_sigma_deg * DEG_TO_RAD / (s if s > 0 else 1.0))
        self.alignment = al
        b = self._set_builder(self._make_builder(al, self.graph_options))
        graph = gtsam.NonlinearFactorGraph()
        for k in range(b.n_keyframes):
            graph.push_back(b.keyframe_factors(k))
        self._prior = _attitude_prior(graph.at(i) for i in range(graph.size()))
        values = b.start_values(self._p_start)
        fixed = self.fixes.attach_due(graph, b)
        self.session.new_isam(o.factorization)
        return self._update(graph, values, b.n_keyframes - 1, t0, fixed)

    # --- fixes ---------------------------------------------------------------------------------
    def _late_fix(self) -> LiveEstimate | None:
        """A fix whose keyframe has passed: its own update."""
        t0 = time.perf_counter()
        graph = gtsam.NonlinearFactorGraph()
        if not self.fixes.attach_due(graph, self.builder):
            return None
        k = self.builder.n_keyframes - 1
        if self.fixes.heading_fixed():
            return self._snap(graph, gtsam.Values(), k, t0)
        return self._update(graph, gtsam.Values(), k, t0, True)

    def _snap(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, k: int, t0: float) -> LiveEstimate:
        """The heading becomes observable (entry and exit fixes): swap the live attitude prior
        for fg-batch's (GraphOptions.attitude_prior_sigma_scale), and - if the chord of the
        live estimate misses the fixes' bearing by more than reanchor_heading_deg - rotate
        the whole estimate about the entry onto it and rebuild iSAM2 there (re-preintegrated
        with the Earth rate in the new attitudes): Gauss-Newton from a plan tens of degrees
        off would relinearise the robust odometer factors at points where Tukey rejects
        them for good."""
        fx, s = self.fixes, self.session
        fx.snapped = True
        s.unmarginalise()
        b = self.builder
        est = s.isam.calculateEstimate()
        est.insert(values)
        dpsi = fx.heading_misclosure(est)
        batch_options = self._batch_graph_options
        log.info("heading misclosure at the %s fix: %.2f deg", fx.priors[-1].name, np.degrees(dpsi))
        if abs(dpsi) <= self.options.reanchor_heading_deg * DEG_TO_RAD:
            b.options = batch_options
            self.graph_options = batch_options
            old = [self._prior] if self._prior is not None else []
            self._prior = b._attitude_prior(b.anchor) if batch_options.attitude_prior_sigma_scale > 0 else None
            if self._prior is not None:
                graph.add(self._prior)
            relin = s.update(graph, values, old, freeze=False)
            relin += s.iterate(self.options.fix_iterations)
            self._reanchored = 0.0
            return self._record(k, t0, relin)
        # rotate the estimate about the vertical through the first fix's keyframe
        K = b.n_keyframes
        rotated, positions = fx.rotate_estimate(est, b, dpsi)
        al = self.alignment
        R_al = rot_z(dpsi) @ np.asarray(al.R_nb, float)
        bias = self._w_still - R_al.T @ np.asarray(self.frame.earth_rate_n_rad_per_s, float)
        heading_sigma = al.heading_sigma_rad if self._given_alignment is not None else HEADING_SIGMA_RAD
        self.alignment = Alignment(al.t_s, R_al, bias, al.level_sigma_rad, heading_sigma)
        self.graph_options = batch_options
        nb = self._set_builder(self._make_builder(self.alignment, batch_options, positions))
        factors = []
        for j in range(K):
            g = nb.keyframe_factors(j)
            factors.extend(g.at(i) for i in range(g.size()))
        self._prior = _attitude_prior(factors)
        if nb.final_stage().quantisation == "state":
            # as fg-batch before its final stage: pulse fractions that fit every increment
            # the white-quantisation Tukey accepts at the rotated estimate
            go = batch_options
            insert_quantisation_states(nb, rotated, OdometerStage(go.odometer_kernel, go.odometer_kernel_threshold,
                                                                  "white"))
        for prior in fx.priors:
            factors.append(fx.prior_factor(prior, nb))
        s.rebuild(factors, rotated)
        relin = K * 4 + s.iterate(self.options.fix_iterations)
        self._reanchored = float(dpsi)
        return self._record(k, t0, relin)
