"""Run -> factor graph + initial values.

Variables per keyframe k (times on IMU samples, ``GraphOptions.keyframe_interval_s``
apart): ``X(k)`` Pose3 (R_nb, p_n of the IMU), ``V(k)`` velocity v_n, ``B(k)``
imuBias.ConstantBias (the total bias); one ``C`` = [k, mount_pitch, mount_heading]
(Vector3) and, with the Gauss-Markov bias model, one ``T`` (the turn-on bias) for the
run (``graphmap.graph.keys``). Factors for the interval k-1 -> k and for keyframe k come from
``GraphBuilder.keyframe_factors(k)`` (one keyframe at a time, in order, so an
incremental solver can feed them as the run streams in); ``build()`` collects all.

Per interval: the IMU factor (gtsam preintegration, MakeSharedU(g), Earth rate as
omega_coriolis) with the bias model (``GraphOptions.bias_model``: ``ImuFactor`` and the
Gauss-Markov step of ``graphmap.factors.bias``, or ``CombinedImuFactor``'s random
walk), the odometer distance-increment factor (robust) and the non-holonomic factor.
Per keyframe: zero velocity inside still windows, no-motion between consecutive
still keyframes, GNSS priors (entry/exit/control points with a time), and at the
start priors on the bias, the calibration and (weakly) the aligned attitude.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, Q, V, X

from graphmap.alignment import occupation_time_s
from graphmap.factors import bias as bias_factors
from graphmap.factors import control_point as cp_factors
from graphmap.factors import gnss as gnss_factors
from graphmap.factors import odometer as odo
from graphmap.factors import zero_velocity as zv
from graphmap.factors._so3 import exp_so3
from graphmap.factors.odometer import WheelPreintegration
from graphmap.geodesy import LocalFrame
from graphmap.graph.initial import InitialGuess, chain_attitudes, dead_reckoning, initial_scale_error
from graphmap.graph.keys import CAL_KEY, turn_on_key
from graphmap.graph.options import GraphOptions
from graphmap.rundata import Run

log = logging.getLogger(__name__)

_SCALAR = gtsam.noiseModel.mEstimator.Base.ReweightScheme.Scalar


def robust(kernel: str, threshold: float, base: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
    """Wrap ``base`` in a Huber or Tukey M-estimator (Scalar reweighting: per row)."""
    if kernel == "none":
        return base
    if kernel == "huber":
        m = gtsam.noiseModel.mEstimator.Huber.Create(threshold, _SCALAR)
    elif kernel == "tukey":
        m = gtsam.noiseModel.mEstimator.Tukey.Create(threshold, _SCALAR)
    else:
        raise ValueError(f"unknown robust kernel {kernel!r}")
    return gtsam.noiseModel.Robust.Create(m, base)


def kernel_weight(kernel: str, threshold: float, r: np.ndarray) -> np.ndarray:
    """IRLS weight of whitened residuals r under the kernel (1 = full, 0 = rejected)."""
    a = np.abs(np.asarray(r, float))
    if kernel == "none":
        return np.ones_like(a)
    if kernel == "huber":
        return np.where(a <= threshold, 1.0, threshold / np.maximum(a, 1e-300))
    if kernel == "tukey":
        return np.where(a <= threshold, (1.0 - (a / threshold) ** 2) ** 2, 0.0)
    raise ValueError(f"unknown robust kernel {kernel!r}")


@dataclass(frozen=True)
class OdometerStage:
    """How the odometer increments enter one solve: robust kernel, its threshold [sigma],
    and the quantisation model (see GraphOptions.odometer_quantisation)."""

    kernel: str
    threshold: float
    quantisation: str


@dataclass(frozen=True)
class GnssPrior:
    name: str
    keyframe: int
    p_n_m: np.ndarray
    sigma_enu_m: np.ndarray
    t_s: float | None = None  # a fix taken while moving: at t_s, IMU-interpolated from ``keyframe`` (before it)


def hold_samples(t_s: np.ndarray, omega_b: np.ndarray, f_b: np.ndarray, convention: str,
                 gyro_bias_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The angular rate and specific force held over [t_m, t_m+1) for each sample m (the
    last row repeats), for a first-order integrator (gtsam's, and ours).

    "instant": samples are instantaneous values (a simulator; many MEMS IMUs at their
    output rate): hold the mean of the two ends - second-order accurate, where holding
    sample m errs by dt/2 x its change (measured: 2e-3 rad per second in a 30 deg
    joint bend). "average": sample m+1 is the mean over [t_m, t_m+1) (integrating
    IMUs): hold it.

    The held specific force is then rotated by half the sub-step's rotation, so that
    the integrators (which resolve it in the attitude at the start of the sub-step)
    resolve it at the middle: without it the gravity carried by f errs by
    g x |omega| dt / 2 (measured: 1 mm/s per second on straights with the roll drift,
    5 mm/s in a joint bend at 100 Hz)."""
    if convention == "instant":
        om = np.vstack([0.5 * (omega_b[:-1] + omega_b[1:]), omega_b[-1:]])
        f = np.vstack([0.5 * (f_b[:-1] + f_b[1:]), f_b[-1:]])
    elif convention == "average":
        om = np.vstack([omega_b[1:], omega_b[-1:]])
        f = np.vstack([f_b[1:], f_b[-1:]])
    else:
        raise ValueError(f"unknown IMU sample convention {convention!r}")
    dt = np.append(np.diff(t_s), 0.0)
    half = exp_so3(0.5 * (om - gyro_bias_b) * dt[:, None])
    return om, np.einsum("nij,nj->ni", half, f)


def increment_sigmas_m(dt_s: np.ndarray, o: GraphOptions, cfg, g_m_per_s2: float) -> dict[str, np.ndarray]:
    """1-sigma of each odometer increment's distance [m], per quantisation model ("state",
    "none", "white"), for intervals of ``dt_s``: the wheel's jitter (run.yaml
    velocity_noise, or GraphOptions.odometer_distance_noise_m_per_rts) and, with
    ``odometer_imu_noise_floor``, the IMU noise of the predicted displacement; "white" adds
    the quantisation of the two counts (2 x mpp^2 / 12). fg-batch and fg-isam2 both use it."""
    density = (o.odometer_distance_noise_m_per_rts if o.odometer_distance_noise_m_per_rts is not None
               else cfg.odometer.velocity_noise_m_per_s * np.sqrt(0.01))
    var_jitter = density ** 2 * dt_s
    if o.odometer_imu_noise_floor:
        # the predicted displacement w integrates the IMU from keyframe i only: accelerometer
        # white noise twice (q_a^2 T^3 / 3), gyro white noise through the tilt of gravity three
        # times (g^2 q_g^2 T^5 / 20); 1.2 mm of the 2.4 mm per 1 s interval (thesis IMU)
        s_imu = o.imu_noise_scale
        q_a = s_imu * cfg.imu.accel_noise_m_per_s2_rthz
        q_g = s_imu * cfg.imu.gyro_noise_rad_per_s_rthz * g_m_per_s2
        var_jitter = var_jitter + q_a ** 2 * dt_s ** 3 / 3.0 + q_g ** 2 * dt_s ** 5 / 20.0
    mpp = cfg.odometer.metres_per_pulse
    return {"state": np.sqrt(np.maximum(var_jitter, 1e-12)),
            "none": np.sqrt(np.maximum(var_jitter, 1e-12)),
            "white": np.sqrt(var_jitter + mpp ** 2 / 6.0)}


def keyframe_indices(t_s: np.ndarray, interval_s: float) -> np.ndarray:
    """IMU sample indices of the keyframes: every round(interval / dt) samples, the last
    sample always one (a remainder under half a step is merged into the last interval)."""
    n = len(t_s)
    dt = float(np.median(np.diff(t_s)))
    step = max(1, int(round(interval_s / dt)))
    idx = np.arange(0, n, step)
    if idx[-1] != n - 1:
        if (n - 1 - idx[-1]) < step / 2 and len(idx) > 1:
            idx[-1] = n - 1
        else:
            idx = np.append(idx, n - 1)
    return idx


def stillness(t_kf_s: np.ndarray, windows, margin_s: float) -> np.ndarray:
    """Per keyframe: index of the still window it lies in (margin inside), or -1."""
    out = np.full(len(t_kf_s), -1)
    for w, (a, b) in enumerate(windows):
        out[(t_kf_s >= a + margin_s) & (t_kf_s <= b - margin_s)] = w
    return out


def imu_params(cfg, o: GraphOptions, g_m_per_s2: float, omega_ie_n: np.ndarray):
    """gtsam preintegration parameters from run.yaml's IMU (``cfg``: RunConfig): white
    noise densities, Earth rate, and with the random-walk bias model its densities (a
    Gauss-Markov of stationary sigma s and correlation time tau is driven by white noise of
    density s sqrt(2 / tau); ``bias_random_walk_scale`` multiplies them)."""
    imu = cfg.imu
    gauss_markov = o.bias_model == "gauss-markov"
    p = (gtsam.PreintegrationParams if gauss_markov else gtsam.PreintegrationCombinedParams).MakeSharedU(g_m_per_s2)
    s = o.imu_noise_scale
    p.setAccelerometerCovariance(np.eye(3) * max(s * imu.accel_noise_m_per_s2_rthz, 1e-7) ** 2)
    p.setGyroscopeCovariance(np.eye(3) * max(s * imu.gyro_noise_rad_per_s_rthz, 1e-8) ** 2)
    p.setIntegrationCovariance(np.eye(3) * o.imu_integration_sigma_m_per_s_rthz ** 2)
    if not gauss_markov:
        tau = imu.bias_correlation_time_s
        rw_a = o.bias_random_walk_scale * imu.accel_bias_instability_m_per_s2 * np.sqrt(2.0 / tau)
        rw_g = o.bias_random_walk_scale * imu.gyro_bias_instability_rad_per_s * np.sqrt(2.0 / tau)
        p.setBiasAccCovariance(np.eye(3) * max(rw_a, 1e-7) ** 2)
        p.setBiasOmegaCovariance(np.eye(3) * max(rw_g, 1e-9) ** 2)
    p.setOmegaCoriolis(np.asarray(omega_ie_n, float))
    return p


def new_preintegration(params, o: GraphOptions, bias: gtsam.imuBias.ConstantBias):
    """An empty gtsam preintegration of the bias model's kind (``imu_params``' params)."""
    if o.bias_model == "gauss-markov":
        return gtsam.PreintegratedImuMeasurements(params, bias)
    return gtsam.PreintegratedCombinedMeasurements(params, bias)


def bias_process(cfg, o: GraphOptions) -> bias_factors.GaussMarkovBias:
    """The in-run bias's Gauss-Markov model from run.yaml (``bias_random_walk_scale`` on its sigmas)."""
    imu = cfg.imu
    return bias_factors.GaussMarkovBias.from_instability(
        o.bias_random_walk_scale * imu.accel_bias_instability_m_per_s2,
        o.bias_random_walk_scale * imu.gyro_bias_instability_rad_per_s, imu.bias_correlation_time_s)


class GraphBuilder:
    """Preprocesses a run (keyframes, preintegration, odometer increments, initial
    values) and produces its factors keyframe by keyframe."""

    def __init__(self, run: Run, options: GraphOptions, frame: LocalFrame, alignment, stationary_s,
                 gnss_points: list[tuple[str, float | None, np.ndarray, np.ndarray]], key_offset: int = 0):
        """``alignment``: ``graphmap.alignment.Alignment`` (t_s, R_nb, gyro_bias_b_rad_per_s,
        level_sigma_rad, heading_sigma_rad). ``gnss_points``: (name, t_s or None,
        p_n_m of the GNSS point, sigma_enu_m) for each fix. ``key_offset``: added to the
        index of every keyframe variable (X, V, B, Q), so that two passes can share one
        graph (``graphmap.graph.twoway``); the calibration key C(0) is not offset."""
        self.run = run
        self.key_offset = int(key_offset)
        self.options = o = options
        self.frame = frame
        cfg = run.config
        imu = run.imu
        self.g_n = np.array([0.0, 0.0, -float(np.linalg.norm(frame.gravity_n_m_per_s2))])
        self.omega_ie_n = np.asarray(frame.earth_rate_n_rad_per_s, float)
        self.stationary_s = tuple((float(a), float(b)) for a, b in stationary_s)

        # --- keyframes --------------------------------------------------------------
        self.kf_index = keyframe_indices(imu.t_s, o.keyframe_interval_s)
        self.t_kf_s = imu.t_s[self.kf_index]
        K = self.n_keyframes = len(self.kf_index)
        self.still_window = stillness(self.t_kf_s, self.stationary_s, o.stationary_margin_s)

        # --- nominal biases, the IMU samples as held over each sample interval ------------
        self.gyro_bias_hat = np.asarray(alignment.gyro_bias_b_rad_per_s, float)
        self.omega_hold_b, self.f_hold_b = hold_samples(imu.t_s, imu.omega_b_rad_per_s, imu.f_b_m_per_s2,
                                                        o.imu_samples, self.gyro_bias_hat)
        self.accel_bias_hat = np.zeros(3)
        self._blocks = self._sample_blocks()

        # --- attitude chain from the alignment, then wheel preintegration with the
        # Earth rate resolved in each interval's initial attitude --------------------------
        self.anchor = int(np.argmin(np.abs(self.t_kf_s - alignment.t_s)))
        R_al = np.asarray(alignment.R_nb, float)
        pre0, _ = self._preintegrate(np.broadcast_to(R_al, (K - 1, 3, 3)),
                                     np.tile(self.gyro_bias_hat, (K - 1, 1)), np.zeros((K - 1, 3)))
        R_kf = chain_attitudes(R_al, self.anchor, self._dR(pre0))
        self.pre, _ = self._preintegrate(R_kf[:-1], np.tile(self.gyro_bias_hat, (K - 1, 1)),
                                         np.zeros((K - 1, 3)))
        R_kf = chain_attitudes(R_al, self.anchor, self._dR(self.pre))

        # --- odometer increments -----------------------------------------------------
        od = run.odometer
        i_od = np.clip(np.searchsorted(od.t_s, self.t_kf_s + 1e-9, side="right") - 1, 0, len(od.t_s) - 1)
        counts = np.asarray(od.count, np.int64)[i_od]
        self.pulses = np.diff(counts)
        self.distance_m = self.pulses * cfg.odometer.metres_per_pulse
        dts = np.array([p.dt_s for p in self.pre])
        self.mpp = cfg.odometer.metres_per_pulse
        self.distance_sigma_m = increment_sigmas_m(dts, o, cfg, float(np.linalg.norm(self.g_n)))
        self.nhc_sigma_m = np.maximum(o.nonholonomic_sigma_m_per_s * dts, 1e-6)

        # --- GNSS priors ------------------------------------------------------------------
        self.gnss_priors = [self._assign_fix(*g) for g in gnss_points
                            if o.control_points or g[0] in ("entry", "exit")]
        by_name = {g.name: g for g in self.gnss_priors}

        # --- initial values -------------------------------------------------------------------
        entry = by_name.get("entry")
        exit_ = by_name.get("exit")
        lever_g = np.asarray(cfg.gnss.lever_arm_b_m, float)
        start = entry.keyframe if entry else 0
        p_start = entry.p_n_m - R_kf[start] @ lever_g if entry else np.zeros(3)
        end = exit_.keyframe if exit_ else K - 1
        p_end = exit_.p_n_m - R_kf[end] @ lever_g if exit_ else None
        mean_x = np.array([p.A.T[:, 0] / max(p.dt_s, 1e-9) for p in self.pre])
        # the prior on cal = [k, mount pitch, mount heading]: run.yaml's calibration
        self.calibration_prior, self.calibration_prior_sigma = o.calibration_prior(
            cfg.odometer.scale_error, cfg.odometer.scale_error_sigma)
        self.scale_error_start = initial_scale_error(R_kf, mean_x, self.distance_m, cfg.odometer.scale_error,
                                                     self.calibration_prior_sigma[0], self.still_window >= 0,
                                                     p_start, p_end, start, end)
        p, v = dead_reckoning(self.t_kf_s, R_kf, mean_x, self.distance_m, self.scale_error_start,
                              self.still_window >= 0, p_start, p_end, start, end)
        self.initial = InitialGuess(R_kf, p, v, np.zeros((K, 3)), np.tile(self.gyro_bias_hat, (K, 1)),
                                    np.array([self.scale_error_start, 0.0, 0.0]))

        # --- gravity: n's tangent-plane gravity is that of the origin; the true one tilts
        # with the distance from it (5e-6 rad per 30 m: cm over a pull). Fold the
        # difference into the specific force, at the initial track (metres suffice) -------
        if o.gravity_correction:
            self.f_hold_b = self.f_hold_b + self._gravity_anomaly_b(R_kf, p)
            self.pre, _ = self._preintegrate(R_kf[:-1], np.tile(self.gyro_bias_hat, (K - 1, 1)),
                                             np.zeros((K - 1, 3)))

        # --- IMU preintegration (gtsam) ------------------------------------------------------
        self.imu_params = self._imu_params()
        self.bias_process = bias_process(cfg, o)
        self.pims = self._gtsam_preintegration()
        self._alignment = alignment
        self.wheel_batch = self._wheel_batch()
        log.info("graph: %d keyframes (%.2f s), %d still, %d GNSS priors", K, o.keyframe_interval_s,
                 int(np.sum(self.still_window >= 0)), len(self.gnss_priors))

    # --- preprocessing helpers -------------------------------------------------------------
    def _sample_blocks(self):
        t = self.run.imu.t_s
        starts, ends = self.kf_index[:-1], self.kf_index[1:]
        n = int(np.max(ends - starts))
        K1 = len(starts)
        rows = starts[:, None] + np.arange(n)[None, :]
        valid = rows < ends[:, None]
        rows_c = np.where(valid, rows, 0)
        dt = np.where(valid, t[np.minimum(rows_c + 1, len(t) - 1)] - t[rows_c], 0.0)
        return rows_c, valid, dt, n, K1

    def _preintegrate(self, R_start: np.ndarray, gyro_bias: np.ndarray, accel_bias: np.ndarray,
                      keep_track: bool = False):
        rows, valid, dt, n, K1 = self._blocks
        omega_ie_b = np.einsum("kji,j->ki", R_start, self.omega_ie_n)  # R^T omega_ie_n
        omega = self.omega_hold_b[rows] - (gyro_bias + omega_ie_b)[:, None, :]
        omega = np.where(valid[..., None], omega, 0.0)
        f = np.where(valid[..., None], self.f_hold_b[rows], 0.0)
        return odo.preintegrate_wheel(omega, f, dt, self.run.config.odometer.lever_arm_b_m, accel_bias,
                                      keep_track=keep_track)

    def _gravity_anomaly_b(self, R_kf: np.ndarray, p_kf: np.ndarray) -> np.ndarray:
        """(N, 3) R_nb^T (g_n(p) - g_n(origin)) per IMU sample along the initial track
        (attitude: keyframe attitudes with the preintegrated increments; position: linear
        between keyframes; gravity evaluated every 0.5 s and interpolated)."""
        t = self.run.imu.t_s
        K = self.n_keyframes
        _, track = self._preintegrate(R_kf[:-1], np.tile(self.gyro_bias_hat, (K - 1, 1)), np.zeros((K - 1, 3)),
                                      keep_track=True)
        rows, valid, _, n, _ = self._blocks
        R_s = np.empty((len(t), 3, 3))
        R_s[:] = R_kf[-1]
        R_blk = R_kf[:-1, None] @ track.dR[:, :n]
        R_s[rows[valid]] = R_blk[valid]
        p_s = np.column_stack([np.interp(t, self.t_kf_s, p_kf[:, i]) for i in range(3)])
        t_g = np.append(np.arange(t[0], t[-1], 0.5), t[-1])
        p_g = np.column_stack([np.interp(t_g, t, p_s[:, i]) for i in range(3)])
        dg_g = self.frame.gravity_at_n(p_g) - self.g_n
        dg = np.column_stack([np.interp(t, t_g, dg_g[:, i]) for i in range(3)])
        return np.einsum("nji,nj->ni", R_s, dg)

    @staticmethod
    def _dR(pre: list[WheelPreintegration]) -> np.ndarray:
        return np.array([p.dR_end for p in pre])

    def _assign_fix(self, name, t_s, p_n_m, sigma_enu_m) -> GnssPrior:
        if t_s is not None:
            k = int(np.argmin(np.abs(self.t_kf_s - t_s)))
            if self.still_window[k] < 0 and abs(self.t_kf_s[k] - t_s) > 1e-6:
                # passed while moving: tie it to the instant (graphmap.factors.control_point)
                k = int(np.clip(np.searchsorted(self.t_kf_s, t_s, side="right") - 1, 0, self.n_keyframes - 1))
                return GnssPrior(name, k, np.asarray(p_n_m, float), np.asarray(sigma_enu_m, float), float(t_s))
        else:
            if name not in ("entry", "exit"):
                raise ValueError(f"GNSS fix {name!r} has no time")
            t_occ = occupation_time_s(name, self.stationary_s)
            if t_occ is not None:
                k = int(np.argmin(np.abs(self.t_kf_s - t_occ)))
            else:
                k = 0 if name == "entry" else self.n_keyframes - 1
        return GnssPrior(name, k, np.asarray(p_n_m, float), np.asarray(sigma_enu_m, float))

    def _imu_params(self):
        return imu_params(self.run.config, self.options, -self.g_n[2], self.omega_ie_n)

    def new_preintegration(self):
        """An empty gtsam preintegration about the nominal biases, of the bias model's kind."""
        return new_preintegration(self.imu_params, self.options,
                                  gtsam.imuBias.ConstantBias(self.accel_bias_hat, self.gyro_bias_hat))

    def _gtsam_preintegration(self):
        imu = self.run.imu
        pims = []
        t = imu.t_s
        acc, gyr = self.f_hold_b, self.omega_hold_b
        for i0, i1 in zip(self.kf_index[:-1], self.kf_index[1:]):
            pim = self.new_preintegration()
            for m in range(i0, i1):
                pim.integrateMeasurement(acc[m], gyr[m], t[m + 1] - t[m])
            pims.append(pim)
        return pims

    def _wheel_batch(self) -> odo.WheelBatch:
        """The odometer factors' rows of every interval in one numpy pass (``prepare``)."""
        X, V, B, _ = self.keys()
        idx = range(len(self.pre))
        return odo.WheelBatch(self.pre, self.g_n, [X(i) for i in idx], [V(i) for i in idx], [B(i) for i in idx],
                              CAL_KEY, at_wheel=self.options.nonholonomic_point == "wheel")

    def prepare(self, values: gtsam.Values) -> None:
        """Evaluate the odometer factors of ``build()``'s graph at ``values`` in one pass; the
        solver calls it right before linearising or evaluating the graph there
        (``odo.WheelBatch``; ~4x faster linearisation)."""
        self.wheel_batch.prepare(values)

    # --- factors and values ----------------------------------------------------------------
    @property
    def turn_on_key(self) -> int:
        """The key of this pass's turn-on bias (Gauss-Markov bias model)."""
        return turn_on_key(self.key_offset)

    def keys(self):
        """The key functions (X, V, B, Q) of this builder's keyframes (``key_offset`` added)."""
        if not self.key_offset:
            return X, V, B, Q
        off = self.key_offset
        return (lambda k: X(k + off)), (lambda k: V(k + off)), (lambda k: B(k + off)), (lambda k: Q(k + off))

    def final_stage(self) -> OdometerStage:
        o = self.options
        return OdometerStage(o.odometer_kernel, o.odometer_kernel_threshold, o.odometer_quantisation)

    def warm_start_stages(self) -> list[OdometerStage]:
        """Solves before the final one, each started from the last: (1) the warm-start
        kernel (Huber, convex in the residual) with quantisation as white noise, whose
        looser sigma keeps a slip from being fitted as a stop; (2) the final kernel still
        with white quantisation, which rejects the slip without the sub-pulse precision
        that would also reject sound increments from a start a few mm off. The final
        stage's quantisation states are then initialised from (2)."""
        o = self.options
        final = self.final_stage()
        stages = []
        if o.warm_start_kernel != "none":
            stages.append(OdometerStage(o.warm_start_kernel, o.warm_start_kernel_threshold, "white"))
        if final.quantisation == "state":
            stages.append(OdometerStage(final.kernel, final.threshold, "white"))
        return [s for i, s in enumerate(stages) if s != final and s not in stages[:i]]

    def keyframe_factors(self, k: int, stage: OdometerStage | None = None,
                         wheel_batch: odo.WheelBatch | None = None) -> gtsam.NonlinearFactorGraph:
        """Factors that keyframe k adds: those of the interval k-1 -> k and keyframe k's own.
        ``wheel_batch``: the odometer factors answer from it where it was prepared."""
        X, V, B, Q = self.keys()
        o = self.options
        st = stage or self.final_stage()
        q_states = st.quantisation == "state"
        g = gtsam.NonlinearFactorGraph()
        gauss_markov = o.bias_model == "gauss-markov"
        if k == 0:
            sig_b = np.array([o.accel_bias_prior_sigma_m_per_s2] * 3 + [o.gyro_bias_prior_sigma_rad_per_s] * 3)
            # the prior is on the turn-on bias (Gauss-Markov) or on the first keyframe's (random walk)
            g.add(gtsam.PriorFactorConstantBias(
                self.turn_on_key if gauss_markov else B(0),
                gtsam.imuBias.ConstantBias(self.accel_bias_hat, self.gyro_bias_hat),
                gtsam.noiseModel.Diagonal.Sigmas(sig_b)))
            if gauss_markov:
                g.add(bias_factors.start_factor(B(0), self.turn_on_key, self.bias_process))
            g.add(gtsam.PriorFactorVector(CAL_KEY, self.calibration_prior,
                                          gtsam.noiseModel.Diagonal.Sigmas(self.calibration_prior_sigma)))
        if k == self.anchor and o.attitude_prior_sigma_scale > 0:
            g.add(self._attitude_prior(k))
        if k > 0:
            i = k - 1
            if gauss_markov:
                g.add(gtsam.ImuFactor(X(i), V(i), X(k), V(k), B(i), self.pims[i]))
                g.add(bias_factors.step_factor(B(i), B(k), self.turn_on_key, self.bias_process,
                                               self.pims[i].deltaTij()))
            else:
                g.add(gtsam.CombinedImuFactor(X(i), V(i), X(k), V(k), B(i), B(k), self.pims[i]))
            noise = robust(st.kernel, st.threshold,
                           gtsam.noiseModel.Isotropic.Sigma(1, float(self.distance_sigma_m[st.quantisation][i])))
            g.add(odo.distance_factor(X(i), V(i), B(i), CAL_KEY, self.pre[i], self.g_n,
                                      float(self.distance_m[i]), noise, (Q(i), Q(k)) if q_states else None,
                                      batch=wheel_batch, index=i))
            nhc_noise = robust(o.nonholonomic_kernel, o.nonholonomic_kernel_threshold,
                               gtsam.noiseModel.Isotropic.Sigma(2, float(self.nhc_sigma_m[i])))
            g.add(odo.nonholonomic_factor(X(i), V(i), B(i), CAL_KEY, self.pre[i], self.g_n, nhc_noise,
                                          at_wheel=o.nonholonomic_point == "wheel", batch=wheel_batch, index=i))
            if self.still_window[i] >= 0 and self.still_window[i] == self.still_window[k]:
                g.add(zv.no_motion_factor(X(i), X(k), o.no_motion_sigma_rad, o.no_motion_sigma_m))
        if q_states:
            g.add(gtsam.PriorFactorVector(Q(k), np.array([0.5 * self.mpp]), gtsam.noiseModel.Isotropic.Sigma(
                1, o.quantisation_prior_sigma_scale * self.mpp / np.sqrt(12.0))))
        if self.still_window[k] >= 0:
            g.add(zv.zero_velocity_factor(V(k), o.zero_velocity_sigma_m_per_s))
        lever = self.run.config.gnss.lever_arm_b_m
        for fix in self.gnss_priors:
            if fix.keyframe == k and fix.t_s is None:
                g.add(gnss_factors.gnss_factor(X(k), fix.p_n_m, lever, fix.sigma_enu_m))
            elif fix.keyframe == k:
                delta = cp_factors.imu_delta_between(self.run.imu.t_s, self.omega_hold_b, self.f_hold_b,
                                                     self.gyro_bias_hat, self.accel_bias_hat,
                                                     int(self.kf_index[k]), fix.t_s)
                g.add(cp_factors.control_point_factor(X(k), V(k), delta, self.g_n, lever, fix.p_n_m,
                                                      gtsam.noiseModel.Diagonal.Sigmas(fix.sigma_enu_m)))
        return g

    def _attitude_prior(self, k: int):
        """Weak prior on the aligned attitude: level and heading sigmas are about n's axes;
        the Pose3 tangent is body-frame, so the covariance is R^T diag(...) R."""
        X, _, _, _ = self.keys()
        a = self._alignment
        s = self.options.attitude_prior_sigma_scale
        R = self.initial.R_nb[k]
        cov_rot_n = np.diag([(s * a.level_sigma_rad) ** 2] * 2 + [(s * a.heading_sigma_rad) ** 2])
        cov = np.zeros((6, 6))
        cov[:3, :3] = R.T @ cov_rot_n @ R
        cov[3:, 3:] = np.eye(3) * 1e4
        pose = gtsam.Pose3(gtsam.Rot3(R), self.initial.p_n_m[k])
        return gtsam.PriorFactorPose3(X(k), pose, gtsam.noiseModel.Gaussian.Covariance(cov))

    def keyframe_values(self, k: int, stage: OdometerStage | None = None) -> gtsam.Values:
        """Initial values of the variables keyframe k introduces."""
        X, V, B, Q = self.keys()
        ig = self.initial
        vals = gtsam.Values()
        vals.insert(X(k), gtsam.Pose3(gtsam.Rot3(ig.R_nb[k]), ig.p_n_m[k]))
        vals.insert(V(k), ig.v_n_m_per_s[k])
        vals.insert(B(k), gtsam.imuBias.ConstantBias(ig.accel_bias_b_m_per_s2[k], ig.gyro_bias_b_rad_per_s[k]))
        if (stage or self.final_stage()).quantisation == "state":
            vals.insert(Q(k), np.array([0.5 * self.mpp]))
        if k == 0:
            vals.insert(CAL_KEY, ig.calibration)
            if self.options.bias_model == "gauss-markov":
                vals.insert(self.turn_on_key, gtsam.imuBias.ConstantBias(self.accel_bias_hat, self.gyro_bias_hat))
        return vals

    def build(self, stage: OdometerStage | None = None) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        for k in range(self.n_keyframes):
            graph.push_back(self.keyframe_factors(k, stage, self.wheel_batch))
            values.insert(self.keyframe_values(k, stage))
        return graph, values

    def quantisation_guess(self, values: gtsam.Values, stage: OdometerStage) -> np.ndarray:
        """Quantisation states that make the increments agree with a solution of another
        stage: q_{k+1} = q_k + (predicted - counted) over the increments that stage
        accepted (inside Tukey's threshold; a rejected one, e.g. a slip, carries q over),
        then shifted so their mean is half a pulse. Without it Tukey would start with
        every increment up to a pulse (20 sigma of the jitter) off, and reject it."""
        r = self.distance_residuals(values, stage)
        sig = self.distance_sigma_m[stage.quantisation]
        # accepted: inside Tukey's threshold (not weight >= 0.5: an increment at 2.5-4.7 sigma
        # of the white stage carried over would start the final stage ~20 sigma off, and
        # stay rejected: measured 0.6 sound increments per run)
        ok = (np.abs(r) < stage.threshold if stage.kernel == "tukey"
              else kernel_weight(stage.kernel, stage.threshold, r) >= 0.5)
        step = np.where(ok, r * sig, 0.0)
        q = np.concatenate([[0.0], np.cumsum(step)])
        return q - q.mean() + 0.5 * self.mpp

    # --- after the solve ----------------------------------------------------------------------
    def distance_residuals(self, values: gtsam.Values, stage: OdometerStage | None = None) -> np.ndarray:
        """Whitened residual of each distance-increment factor at ``values``."""
        X, V, B, Q = self.keys()
        st = stage or self.final_stage()
        n = self.n_keyframes - 1  # a streaming builder (graphmap.online) grows n and self.pre
        batch = odo.WheelBatch(self.pre[:n], self.g_n, [X(i) for i in range(n)], [V(i) for i in range(n)],
                               [B(i) for i in range(n)], CAL_KEY)
        batch.prepare(values)
        z = np.asarray(self.distance_m[:n], float)
        if st.quantisation == "state":
            q = np.array([values.atVector(Q(k))[0] for k in range(n + 1)])
            z = z + np.diff(q)
        return (batch.distance[0][:, 0] - z) / self.distance_sigma_m[st.quantisation][:n]
