"""The batch's graph builder fed incrementally: ``StreamingBuilder``.

``graphmap.graph.builder.GraphBuilder`` preprocesses a whole run in its constructor
(keyframes, preintegration, odometer increments, initial values) and then hands out
factors keyframe by keyframe. Online the run is not there yet, so this subclass
replaces only the preprocessing: it takes the IMU samples and odometer counts as they
arrive and computes, per keyframe interval, exactly the quantities the batch computes
(same keyframe grid, same sample holding, the same two-pass attitude chain for the
Earth-rate resolution, same gtsam preintegration and noise) - and inherits
``keyframe_factors`` unchanged, so the online graph *is* the batch graph.

Two differences, both on purpose:
- GNSS priors enter when their fix arrives (``add_fix``): the exit prior only when
  the probe has reached the exit. A fix is attached to the keyframe the batch
  attaches it to (its time; else the middle of the first/last still window).
- Initial values of a new keyframe are predicted from the current estimate of the
  one before (``predicted_values``), not from whole-run dead reckoning.

With ``calibration_chain`` (OnlineOptions.calibration_chain) the odometer calibration
is one variable per keyframe, C(i) for the increments from keyframe i, tied by
``C(i) = C(i+1)`` to 1e-6 of its prior sigma - the batch's single C (``CAL_KEY = C(0)``)
as a chain: a variable in every odometer factor is, in iSAM2, in every clique's
separator, and each update, re-eliminating it, back-substitutes the whole tree.
``batch_factor`` maps each such factor back to the batch's own (single C).

Still windows are known up front (run.yaml or detection over the run) - the one
piece of look-ahead kept, as the batch's ``stillness`` needs a window's extent.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, C, Q, V, X

from graphmap.config import RunConfig
from graphmap.factors import odometer as odo
from graphmap.geodesy import LocalFrame
from graphmap.online.preint import preintegrate_intervals, rotation_chains
from graphmap.graph.builder import CAL_KEY, GnssPrior, GraphBuilder, OdometerStage, hold_samples, robust
from graphmap.graph.options import GraphOptions
from graphmap.rundata import ImuData, OdometerData, Run

log = logging.getLogger(__name__)

CALIBRATION_LINK_SIGMA_SCALE = 1e-6
"""Sigma of the chain link C(i) = C(i+1), as a fraction of C's prior sigma: over 10^4
keyframes the chain can bend by 1e-4 of that sigma, far below what C's estimate resolves."""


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


class StreamingBuilder(GraphBuilder):
    """GraphBuilder whose per-interval quantities grow as keyframes complete.

    ``alignment``: a ``graphmap.alignment.Alignment`` at the end of the first still
    window (``t_s``); keyframes up to it are preprocessed together (``start``), later
    ones one at a time (``extend``)."""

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
        self.density = (o.odometer_distance_noise_m_per_rts if o.odometer_distance_noise_m_per_rts is not None
                        else config.odometer.velocity_noise_m_per_s * np.sqrt(0.01))
        self.imu_params = self._imu_params()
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
        self.calibration_chain = False
        # id(chain factor) -> (that factor, kept alive so that its id stays its own; the batch's or None)
        self._batch_version: dict[int, tuple] = {}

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

    # --- the calibration chain ---------------------------------------------------------------
    def cal_key(self, i: int) -> int:
        """The calibration variable of the odometer increment from keyframe i."""
        return C(i) if self.calibration_chain else CAL_KEY

    def keyframe_factors(self, k: int, stage: OdometerStage | None = None) -> gtsam.NonlinearFactorGraph:
        """GraphBuilder.keyframe_factors; with the calibration chain, the odometer factors of
        the increment k-1 -> k on C(k-1) instead of C, and the link C(k-1) = C(k)."""
        g = super().keyframe_factors(k, stage)
        if not self.calibration_chain or k == 0:
            return g
        i = k - 1
        o = self.options
        st = stage or self.final_stage()
        q_states = st.quantisation == "state"
        out = gtsam.NonlinearFactorGraph()
        n_cal = 0
        for j in range(g.size()):
            f = g.at(j)
            if CAL_KEY not in f.keys():
                out.add(f)
                continue
            if i == 0:  # C(0) is CAL_KEY: the batch's factor as it is
                out.add(f)
                n_cal += 1
                continue
            if n_cal == 0:  # GraphBuilder.keyframe_factors adds the distance factor first, then the non-holonomic
                noise = robust(st.kernel, st.threshold,
                               gtsam.noiseModel.Isotropic.Sigma(1, float(self.distance_sigma_m[st.quantisation][i])))
                new = odo.distance_factor(X(i), V(i), B(i), C(i), self.pre[i], self.g_n, float(self.distance_m[i]),
                                          noise, (Q(i), Q(k)) if q_states else None)
            elif n_cal == 1:
                noise = robust(o.nonholonomic_kernel, o.nonholonomic_kernel_threshold,
                               gtsam.noiseModel.Isotropic.Sigma(2, float(self.nhc_sigma_m[i])))
                new = odo.nonholonomic_factor(X(i), V(i), B(i), C(i), self.pre[i], self.g_n, noise,
                                              at_wheel=o.nonholonomic_point == "wheel")
            else:
                raise RuntimeError(f"keyframe {k}: more than two factors on the calibration (GraphBuilder changed?)")
            if len(new.keys()) != len(f.keys()):
                raise RuntimeError(f"keyframe {k}: odometer factor keys differ from GraphBuilder's")
            self._batch_version[id(new)] = (new, f)
            out.add(new)
            n_cal += 1
        if n_cal != 2:
            raise RuntimeError(f"keyframe {k}: {n_cal} factors on the calibration, expected 2 (GraphBuilder changed?)")
        sig = CALIBRATION_LINK_SIGMA_SCALE * self.calibration_prior_sigma
        link = gtsam.BetweenFactorVector(C(i), C(k), np.zeros(3), gtsam.noiseModel.Diagonal.Sigmas(sig))
        self._batch_version[id(link)] = (link, None)
        out.add(link)
        return out

    def batch_factor(self, f: gtsam.NonlinearFactor) -> gtsam.NonlinearFactor | None:
        """fg-batch's factor for factor ``f`` of this builder (None: a chain link, not in the batch)."""
        return self._batch_version.get(id(f), (f, f))[1]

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
        pim = gtsam.PreintegratedCombinedMeasurements(
            self.imu_params, gtsam.imuBias.ConstantBias(self.accel_bias_hat, self.gyro_bias_hat))
        dts = np.diff(t)
        for m in range(len(dts)):
            pim.integrateMeasurement(f_hold[m], omega_hold[m], float(dts[m]))
        self.pims.append(pim)
        pulses = int(count_end - self.counts[-1])
        self.pulses.append(pulses)
        self.distance_m.append(pulses * self.mpp)
        var_jitter = self._jitter_variance(pre.dt_s)
        self.distance_sigma_m["state"].append(float(np.sqrt(max(var_jitter, 1e-12))))
        self.distance_sigma_m["none"].append(float(np.sqrt(max(var_jitter, 1e-12))))
        self.distance_sigma_m["white"].append(float(np.sqrt(var_jitter + self.mpp ** 2 / 6.0)))
        self.nhc_sigma_m.append(max(self.options.nonholonomic_sigma_m_per_s * pre.dt_s, 1e-6))
        self.counts.append(int(count_end))

    def _jitter_variance(self, dt_s: float) -> float:
        """Variance of an increment's distance besides quantisation (mirrors
        GraphBuilder.__init__: wheel noise, and the IMU noise floor of the predicted
        displacement when GraphOptions.odometer_imu_noise_floor is on)."""
        o = self.options
        var = self.density ** 2 * dt_s
        if getattr(o, "odometer_imu_noise_floor", False):
            s_imu = getattr(o, "imu_noise_scale", 1.0)
            imu = self.run.config.imu
            q_a = s_imu * imu.accel_noise_m_per_s2_rthz
            q_g = s_imu * imu.gyro_noise_rad_per_s_rthz * float(np.linalg.norm(self.g_n))
            var += q_a ** 2 * dt_s ** 3 / 3.0 + q_g ** 2 * dt_s ** 5 / 20.0
        return float(var)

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

    # --- GNSS -------------------------------------------------------------------------------
    # --- values -------------------------------------------------------------------------------
    def predicted_values(self, k: int, estimate: gtsam.Values, cov_v_n: np.ndarray | None = None,
                         gate_sigma: float = 5.0, gate_speed_sigma_m_per_s: float = 0.05,
                         stage: OdometerStage | None = None) -> tuple[gtsam.Values, float]:
        """Initial values of keyframe k > anchor: the IMU prediction from the current
        estimate of k-1, and the pulse fraction Q(k).

        The robust kernel weighs a factor at its linearisation point, and the newest
        velocity is known only to a few cm/s (the odometer sees mean speeds), so a new
        increment is typically 5-20 sigma of its 2 mm jitter off the prediction: at the
        prediction Tukey would reject it, and nothing would pull the estimate back.
        As the batch's ``quantisation_guess`` does after its convex warm start, Q(k)
        starts where the increment fits the prediction exactly, if the misfit passes
        a gate of ``gate_sigma`` x its predicted sigma (the jitter, the pulse, and the
        velocity covariance ``cov_v_n`` along body x x the interval, the speed sigma
        capped at ``gate_speed_sigma_m_per_s``: during a slip the velocity is IMU-only
        and its sigma grows, and an uncapped gate would let the frozen count in - the
        slip fitted as a stop); a misfit beyond it (a slip: the count froze while the
        IMU moved) is left in, and the kernel rejects it. So is a count that did not move
        outside a still window while the prediction moved over two pulses (a frozen
        wheel, whatever the gate says).
        Returns the values and the misfit in sigmas of the gate."""
        i = k - 1
        pose = estimate.atPose3(X(i))
        v = estimate.atVector(V(i))
        bias = estimate.atConstantBias(B(i))
        nav = self.pims[i].predict(gtsam.NavState(pose.rotation(), pose.translation(), v), bias)
        vals = gtsam.Values()
        vals.insert(X(k), nav.pose())
        vals.insert(V(k), nav.velocity())
        vals.insert(B(k), bias)
        if self.calibration_chain:
            vals.insert(C(k), estimate.atVector(C(i)))
        misfit = 0.0
        if (stage or self.final_stage()).quantisation == "state":
            R = pose.rotation().matrix()
            cal = estimate.atVector(self.cal_key(i))
            e, *_ = odo.distance_error_and_jacobians(R, v, bias.accelerometer(), cal,
                                                     self.pre[i], self.g_n, float(self.distance_m[i]))
            q_i = estimate.atVector(Q(i))[0]
            var = self.distance_sigma_m["state"][i] ** 2 + self.mpp ** 2 / 6.0
            if cov_v_n is not None:
                x_n = R[:, 0]
                var += self.pre[i].dt_s ** 2 * min(float(x_n @ cov_v_n @ x_n), gate_speed_sigma_m_per_s ** 2)
            misfit = abs(float(e[0])) / np.sqrt(var)
            frozen = self.pulses[i] == 0 and self.still_list[k] < 0 and float(e[0]) > 2.0 * self.mpp
            q_k = q_i + float(e[0]) if misfit <= gate_sigma and not frozen else q_i
            vals.insert(Q(k), np.array([q_k]))
        return vals, misfit

    def start_values(self, p_start_n_m: np.ndarray, stage: OdometerStage | None = None) -> gtsam.Values:
        """Initial values of keyframes 0..anchor (the probe still at the entry)."""
        vals = gtsam.Values()
        for k in range(self.n_keyframes):
            R = self.initial.R_nb[k]
            vals.insert(X(k), gtsam.Pose3(gtsam.Rot3(R), p_start_n_m))
            vals.insert(V(k), np.zeros(3))
            vals.insert(B(k), gtsam.imuBias.ConstantBias(self.accel_bias_hat, self.gyro_bias_hat))
            if (stage or self.final_stage()).quantisation == "state":
                vals.insert(Q(k), np.array([0.5 * self.mpp]))
            if self.calibration_chain or k == 0:
                vals.insert(self.cal_key(k), self.initial.calibration)
        return vals

    def set_anchor_position(self, p_n_m: np.ndarray) -> None:
        """The attitude prior's Pose3 carries a (very loose) position: the batch's initial one."""
        self.initial.p_n_m = [np.asarray(p_n_m, float)] * (self.anchor + 1)

    # --- after the stream --------------------------------------------------------------------
    def materialise(self, imu: ImuData, odometer: OdometerData, gnss=()) -> None:
        """Give the builder the whole (received) run, so that GraphBuilder's post-solve
        helpers (densification, residuals) work as in batch."""
        self.run = Run(self.run.config, imu, odometer, tuple(gnss))
        self.omega_hold_b, self.f_hold_b = hold_samples(imu.t_s, imu.omega_b_rad_per_s, imu.f_b_m_per_s2,
                                                        self.options.imu_samples, self.gyro_bias_hat)
        self.kf_index = np.asarray(self.kf_index)
        self._blocks = self._sample_blocks()
        self.distance_m = np.asarray(self.distance_m)
        self.distance_sigma_m = {k: np.asarray(v) for k, v in self.distance_sigma_m.items()}
