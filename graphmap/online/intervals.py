"""The stream's keyframe intervals, preprocessed as the batch preprocesses them
(``StreamIntervals``, the base of ``graphmap.online.builder.StreamingBuilder``).

``graphmap.graph.builder.GraphBuilder`` preprocesses a whole run in its constructor
(keyframes, preintegration, odometer increments, initial values). Online the run is not
there yet, so this subclass replaces only that preprocessing: it takes the IMU samples
and odometer counts of each keyframe interval as it completes and computes exactly the
quantities the batch computes (same keyframe grid, same sample holding, the same
two-pass attitude chain for the Earth-rate resolution, same wheel and gtsam
preintegration, same odometer noise).

Contract: owns the per-keyframe records (IMU sample index, time, still window, odometer
count, the first-pass attitude chain, the initial attitudes) and the per-interval ones
(``pre``: wheel preintegration, ``pims``: gtsam preintegration, pulses, distance and its
sigmas per quantisation model, non-holonomic sigma) under the names ``GraphBuilder``
reads them by. Calls ``graphmap.online.preint`` (the vectorised wheel preintegration),
``graphmap.graph.builder.hold_samples`` and GraphBuilder's ``_imu_params``; makes no
factor and no value (``graphmap.online.builder``) and calls no solver. ``start`` /
``extend`` / ``extend_many`` return nothing but the new keyframe's index.

Still windows are known up front (run.yaml or detection over the run) - the one piece
of look-ahead kept, as the batch's ``stillness`` needs a window's extent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphmap.config import RunConfig
from graphmap.factors import odometer as odo
from graphmap.geodesy import LocalFrame
from graphmap.graph.builder import GnssPrior, GraphBuilder, bias_process, hold_samples, increment_sigmas_m
from graphmap.graph.options import GraphOptions
from graphmap.online.preint import preintegrate_intervals, rotation_chains


@dataclass
class _Config:
    """Stands in for ``GraphBuilder.run`` until the stream ends (the builder reads only
    ``run.config`` while it hands out factors)."""

    config: RunConfig


class _Initial:
    """What ``GraphBuilder`` reads of ``self.initial`` while building factors: the
    attitude and position of the anchor keyframe (attitude prior) and the calibration."""

    def __init__(self, calibration: np.ndarray):
        self.R_nb: list[np.ndarray] = []
        self.p_n_m: list[np.ndarray] = []
        self.calibration = calibration


class StreamIntervals(GraphBuilder):
    """GraphBuilder's preprocessing, interval by interval as keyframes complete.

    ``alignment``: a ``graphmap.alignment.Alignment`` at the end of the first still
    window (``t_s``); keyframes up to it are preprocessed together (``start``), later
    ones one at a time (``extend``) or a few at once (``extend_many``)."""

    key_offset = 0  # GraphBuilder's key shift (one pass per builder here)

    def __init__(self, config: RunConfig, options: GraphOptions, frame: LocalFrame, alignment,
                 stationary_s, imu_dt_s: float, t0_s: float):
        # GraphBuilder.__init__ is not called: it needs the whole run.
        self.run = _Config(config)
        self.options = o = options
        self.frame = frame
        self.g_n = np.array([0.0, 0.0, -float(np.linalg.norm(frame.gravity_n_m_per_s2))])
        self.omega_ie_n = np.asarray(frame.earth_rate_n_rad_per_s, float)
        self.stationary_s = tuple((float(a), float(b)) for a, b in stationary_s)
        self.step = max(1, int(round(o.keyframe_interval_s / imu_dt_s)))
        self.imu_dt_s = float(imu_dt_s)
        self.t0_s = float(t0_s)
        self._alignment = alignment
        self.gyro_bias_hat = np.asarray(alignment.gyro_bias_b_rad_per_s, float)
        self.accel_bias_hat = np.zeros(3)
        self.mpp = config.odometer.metres_per_pulse
        self.imu_params = self._imu_params()
        self.bias_process = bias_process(config, o)
        # per keyframe
        self.kf_index: list[int] = []
        self.t_kf_list: list[float] = []
        self.still_list: list[int] = []
        self.counts: list[int] = []
        self.R_chain0: list[np.ndarray] = []  # first-pass attitude chain (Earth rate resolved in R_al)
        # per interval
        self.pre: list[odo.WheelPreintegration] = []
        self.pims: list = []
        self.pulses: list[int] = []
        self.distance_m: list[float] = []
        self.distance_sigma_m = {"state": [], "none": [], "white": []}
        self.nhc_sigma_m: list[float] = []
        self.gnss_priors: list[GnssPrior] = []
        self.initial = _Initial(np.array([config.odometer.scale_error, 0.0, 0.0]))
        self.calibration_prior, self.calibration_prior_sigma = o.calibration_prior(
            config.odometer.scale_error, config.odometer.scale_error_sigma)
        self.anchor = -1

    # --- the keyframe grid ------------------------------------------------------------
    @property
    def n_keyframes(self) -> int:
        return len(self.kf_index)

    @property
    def t_kf_s(self) -> np.ndarray:
        return np.asarray(self.t_kf_list)

    @property
    def still_window(self) -> list[int]:
        return self.still_list

    def _still(self, t: float) -> int:
        m = self.options.stationary_margin_s
        for w, (a, b) in enumerate(self.stationary_s):
            if a + m <= t <= b - m:
                return w
        return -1

    # --- preprocessing of intervals -----------------------------------------------------
    def hold(self, t: np.ndarray, omega_b: np.ndarray, f_b: np.ndarray) -> tuple:
        """An interval's block (t (n+1,), held omega (n, 3), held f (n, 3)) from its raw samples,
        the first and last being keyframes (``graphmap.graph.builder.hold_samples``)."""
        om, f = hold_samples(t, omega_b, f_b, self.options.imu_samples, self.gyro_bias_hat)
        return t, om[:-1], f[:-1]

    def _omega_nb(self, omega_hold: np.ndarray, R_start: np.ndarray) -> np.ndarray:
        """omega_hold (K, n, 3) less the gyro bias and the Earth rate resolved in R_start (K, 3, 3)."""
        omega_ie_b = np.einsum("kji,j->ki", R_start, self.omega_ie_n)  # R^T omega_ie_n
        return omega_hold - (self.gyro_bias_hat + omega_ie_b)[:, None, :]

    @staticmethod
    def _by_length(blocks) -> dict[int, list[int]]:
        """Indices of the interval blocks, grouped by their number of samples (stacked together)."""
        groups: dict[int, list[int]] = {}
        for k, b in enumerate(blocks):
            groups.setdefault(len(b[1]), []).append(k)
        return groups

    def _dR_first_pass(self, blocks, R_al: np.ndarray) -> list[np.ndarray]:
        """Per interval block, its rotation increment with the Earth rate resolved in R_al
        (the batch's first pass, which only chains attitudes)."""
        out = [None] * len(blocks)
        for ks in self._by_length(blocks).values():
            t = np.stack([blocks[k][0] for k in ks])
            om = np.stack([blocks[k][1] for k in ks])
            R = rotation_chains(self._omega_nb(om, np.broadcast_to(R_al, (len(ks), 3, 3))), np.diff(t, axis=1))
            for i, k in enumerate(ks):
                out[k] = R[i, -1].copy()
        return out

    def _intervals(self, blocks, R_start: list[np.ndarray], p_start_n_m: list | None) -> list[tuple]:
        """Wheel preintegration of interval blocks (as GraphBuilder._preintegrate), all at once:
        samples held over [t_m, t_m+1), Earth rate resolved in R_start[k]; with the gravity
        correction, the anomaly at p_start_n_m[k] folded into the specific force (as
        GraphBuilder._gravity_anomaly_b: R_s^T (g(p) - g(origin)) per sample, with the anomaly
        at the interval's start - it changes by 2e-7 rad per metre). Returns per block
        (WheelPreintegration, the specific force the gtsam preintegration integrates)."""
        out = [None] * len(blocks)
        lever = self.run.config.odometer.lever_arm_b_m
        gravity = self.options.gravity_correction and p_start_n_m is not None
        for ks in self._by_length(blocks).values():
            t = np.stack([blocks[k][0] for k in ks])
            om = np.stack([blocks[k][1] for k in ks])
            f = np.stack([blocks[k][2] for k in ks])
            Rs = np.stack([np.asarray(R_start[k], float) for k in ks])
            h = np.diff(t, axis=1)
            omega = self._omega_nb(om, Rs)
            R = rotation_chains(omega, h)
            if gravity:
                dg_n = self.frame.gravity_at_n(np.stack([np.asarray(p_start_n_m[k], float) for k in ks])) - self.g_n
                R_s = Rs[:, None] @ R[:, :-1]
                f = f + np.einsum("knji,kj->kni", R_s, dg_n)
            pres = preintegrate_intervals(omega, f, h, lever, self.accel_bias_hat, R)
            for i, k in enumerate(ks):
                out[k] = (pres[i], f[i])
        return out

    def _add_interval(self, t, omega_hold, f_hold, count_end: int, pre: odo.WheelPreintegration):
        """Record one interval: its wheel preintegration ``pre`` (``_intervals``), the gtsam
        preintegration of (f_hold, omega_hold), the odometer increment to ``count_end``."""
        self.pre.append(pre)
        pim = self.new_preintegration()
        dts = np.diff(t)
        for m in range(len(dts)):
            pim.integrateMeasurement(f_hold[m], omega_hold[m], float(dts[m]))
        self.pims.append(pim)
        pulses = int(count_end - self.counts[-1])
        self.pulses.append(pulses)
        self.distance_m.append(pulses * self.mpp)
        sig = increment_sigmas_m(np.array([pre.dt_s]), self.options, self.run.config, float(np.linalg.norm(self.g_n)))
        for model, s in sig.items():
            self.distance_sigma_m[model].append(float(s[0]))
        self.nhc_sigma_m.append(max(self.options.nonholonomic_sigma_m_per_s * pre.dt_s, 1e-6))
        self.counts.append(int(count_end))

    def _append_keyframe(self, index: int, t: float, count: int | None = None) -> None:
        self.kf_index.append(int(index))
        self.t_kf_list.append(float(t))
        self.still_list.append(self._still(t))
        if count is not None:
            self.counts.append(int(count))

    def start(self, index_t: list[tuple[int, float, int]], blocks, p_start_n_m: np.ndarray) -> None:
        """Keyframes 0..anchor at once (the first still period, seen before the pull).

        index_t: (sample index, time, odometer count) per keyframe; blocks: per interval
        (t (n+1,), omega_hold (n, 3), f_hold (n, 3))."""
        t_al = self._alignment.t_s
        times = np.array([x[1] for x in index_t])
        self.anchor = int(np.argmin(np.abs(times - t_al)))
        if self.anchor != len(index_t) - 1:
            raise ValueError("start() needs the keyframes up to the alignment's, and no more")
        R_al = np.asarray(self._alignment.R_nb, float)
        n = len(index_t)
        # first pass: Earth rate resolved in R_al, chained backwards from the anchor
        dR0 = self._dR_first_pass(blocks, R_al)
        R0 = [None] * n
        R0[-1] = R_al
        for k in range(n - 2, -1, -1):
            R0[k] = R0[k + 1] @ dR0[k].T
        self.R_chain0 = list(R0)
        self._append_keyframe(index_t[0][0], index_t[0][1], index_t[0][2])
        done = self._intervals(blocks, R0[:-1], [p_start_n_m] * len(blocks) if p_start_n_m is not None else None)
        for k in range(1, n):
            pre, f_hold = done[k - 1]
            self._add_interval(blocks[k - 1][0], blocks[k - 1][1], f_hold, index_t[k][2], pre)
            self._append_keyframe(index_t[k][0], index_t[k][1])
        # second pass: the initial attitudes, chained with the second-pass increments
        R = [None] * n
        R[-1] = R_al
        for k in range(n - 2, -1, -1):
            R[k] = R[k + 1] @ self.pre[k].dR_end.T
        self.initial.R_nb.extend(R)

    def extend(self, index: int, t_end: float, block, count_end: int, p_start_n_m: np.ndarray) -> int:
        """Keyframe k = n_keyframes from the interval block (t, omega_hold, f_hold) ending at
        IMU sample ``index`` (time t_end) with odometer count ``count_end``; ``p_start_n_m``
        the current estimate of the interval's first position (gravity); returns k."""
        return self.extend_many([(index, t_end, count_end)], [block], [p_start_n_m])

    def extend_many(self, index_t: list[tuple[int, float, int]], blocks, p_start_n_m: list) -> int:
        """``extend`` for several keyframes in a row, their intervals preintegrated together:
        index_t (sample index, time, odometer count) per keyframe, blocks and p_start_n_m per
        interval (the one ending at that keyframe); returns the last keyframe's index."""
        dR0 = self._dR_first_pass(blocks, np.asarray(self._alignment.R_nb, float))
        R_start = []
        for dR in dR0:  # first pass chained forward; each interval's Earth rate in its start's
            R_start.append(self.R_chain0[-1])
            self.R_chain0.append(self.R_chain0[-1] @ dR)
        done = self._intervals(blocks, R_start, p_start_n_m if all(p is not None for p in p_start_n_m) else None)
        for (index, t_end, count_end), block, (pre, f_hold) in zip(index_t, blocks, done):
            self._add_interval(block[0], block[1], f_hold, count_end, pre)
            self._append_keyframe(index, t_end)
            self.initial.R_nb.append(self.initial.R_nb[-1] @ pre.dR_end)
        return self.n_keyframes - 1
