"""The batch's graph builder fed incrementally: ``StreamingBuilder``.

Contract: what iSAM2 gets per keyframe - factors and initial values - from the
preprocessed intervals of ``graphmap.online.intervals.StreamIntervals`` (its base,
which owns them). The factors are ``GraphBuilder.keyframe_factors``, inherited
unchanged, so the online graph *is* the batch graph; this class owns only the
calibration chain (below) and the map from each chain factor to fg-batch's own
(``batch_factor``), and ties GNSS fixes to keyframes as the batch does (``gnss_prior``).
Returns factor graphs (``keyframe_factors``) and ``gtsam.Values``
(``start_values``, ``predicted_values``); calls ``graphmap.factors.odometer`` and
gtsam's preintegration ``predict``; calls no solver. After the stream ``materialise``
gives it the whole received run, for GraphBuilder's post-solve helpers.

Two differences from the batch, both on purpose:
- GNSS priors enter when their fix arrives (``graphmap.online.fixes``): the exit prior
  only when the probe has reached the exit. A fix is attached to the keyframe the
  batch attaches it to (its time; else the middle of the first/last still window).
- Initial values of a new keyframe are predicted from the current estimate of the
  one before (``predicted_values``), not from whole-run dead reckoning.

With ``calibration_chain`` (OnlineOptions.calibration_chain) the odometer calibration
is one variable per keyframe, C(i) for the increments from keyframe i, tied by
``C(i) = C(i+1)`` to 1e-6 of its prior sigma - the batch's single C (``CAL_KEY = C(0)``)
as a chain: a variable in every odometer factor is, in iSAM2, in every clique's
separator, and each update, re-eliminating it, back-substitutes the whole tree. The
turn-on bias of the Gauss-Markov bias model (``T``, in every bias step) is chained the
same way: T(i) for the step from keyframe i, ``T(i) = T(i+1)`` to 1e-6 of the in-run
sigma. ``batch_factor`` maps each such factor back to the batch's own (single C, T).
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, C, Q, T, V, X

from graphmap.config import RunConfig
from graphmap.factors import bias as bias_factors
from graphmap.factors import odometer as odo
from graphmap.geodesy import LocalFrame
from graphmap.graph.builder import CAL_KEY, GnssPrior, OdometerStage, hold_samples, robust
from graphmap.graph.keys import value_of
from graphmap.graph.options import GraphOptions
from graphmap.online.intervals import StreamIntervals
from graphmap.rundata import ImuData, OdometerData, Run

CALIBRATION_LINK_SIGMA_SCALE = 1e-6
"""Sigma of the chain link C(i) = C(i+1), as a fraction of C's prior sigma: over 10^4
keyframes the chain can bend by 1e-4 of that sigma, far below what C's estimate resolves."""


class StreamingBuilder(StreamIntervals):
    """The batch's factors and the stream's initial values, keyframe by keyframe (see the
    module docstring); the intervals are preprocessed by ``StreamIntervals``."""

    def __init__(self, config: RunConfig, options: GraphOptions, frame: LocalFrame, alignment,
                 stationary_s, imu_dt_s: float, t0_s: float):
        super().__init__(config, options, frame, alignment, stationary_s, imu_dt_s, t0_s)
        self.calibration_chain = False
        # id(chain factor) -> (that factor, kept alive so that its id stays its own; the batch's or None)
        self._batch_version: dict[int, tuple] = {}

    # --- the calibration chain ---------------------------------------------------------------
    def cal_key(self, i: int) -> int:
        """The calibration variable of the odometer increment from keyframe i."""
        return C(i) if self.calibration_chain else CAL_KEY

    def turn_on_key_at(self, i: int) -> int:
        """The turn-on bias variable of the bias step from keyframe i (Gauss-Markov model)."""
        return T(i) if self.calibration_chain else self.turn_on_key

    def chain_keys(self, j: int) -> tuple:
        """Keyframe j's own copies of the run's single variables (the chain: C(j), and T(j)
        with the Gauss-Markov bias model); () without the chain."""
        if not self.calibration_chain:
            return ()
        return (C(j), T(j)) if self.options.bias_model == "gauss-markov" else (C(j),)

    def single_keys(self) -> tuple:
        """The run's single variables iSAM2 holds as they are (without the chain: C, and T
        with the Gauss-Markov bias model); () with the chain."""
        if self.calibration_chain:
            return ()
        return (CAL_KEY, self.turn_on_key) if self.options.bias_model == "gauss-markov" else (CAL_KEY,)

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
        turn_on = self.turn_on_key
        for j in range(g.size()):
            f = g.at(j)
            if turn_on in f.keys() and i > 0:  # the bias step on T: on T(k-1), and the link T(k-1) = T(k)
                new = bias_factors.step_factor(B(i), B(k), T(i), self.bias_process, self.pims[i].deltaTij())
                self._batch_version[id(new)] = (new, f)
                out.add(new)
                link = gtsam.BetweenFactorConstantBias(
                    T(i), T(k), gtsam.imuBias.ConstantBias(),
                    gtsam.noiseModel.Diagonal.Sigmas(CALIBRATION_LINK_SIGMA_SCALE * self.bias_process.sigma_b))
                self._batch_version[id(link)] = (link, None)
                out.add(link)
                continue
            if turn_on in f.keys():  # T(0) is the batch's T: its factor as it is
                out.add(f)
                continue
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

    def gnss_prior(self, name: str, t_s: float | None, p_n_m: np.ndarray, sigma_enu_m: np.ndarray) -> GnssPrior:
        """fg-batch's ``GnssPrior`` of a fix over the keyframes so far (``GraphBuilder._assign_fix``:
        the keyframe nearest its time - an untimed entry/exit: the middle of its still window
        - or, passed while moving, the keyframe before its instant, with ``t_s``)."""
        return self._assign_fix(name, t_s, p_n_m, sigma_enu_m)

    def batch_factor(self, f: gtsam.NonlinearFactor) -> gtsam.NonlinearFactor | None:
        """fg-batch's factor for factor ``f`` of this builder (None: a chain link, not in the batch)."""
        return self._batch_version.get(id(f), (f, f))[1]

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
        for key_i, key_k in zip(self.chain_keys(i), self.chain_keys(k)):
            vals.insert(key_k, value_of(estimate, key_i))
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
            if self.options.bias_model == "gauss-markov" and (self.calibration_chain or k == 0):
                vals.insert(self.turn_on_key_at(k), gtsam.imuBias.ConstantBias(self.accel_bias_hat,
                                                                               self.gyro_bias_hat))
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
