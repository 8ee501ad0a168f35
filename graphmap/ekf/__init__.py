"""The EKF family of the reference thesis (Chapter 5), the baseline the factor
graph is compared against.

``estimate(run, method, options)`` returns a ``graphmap.results.TrajectoryEstimate``
for ``method`` in ``METHODS``:

``ekf-lc``            15 states (attitude, velocity, position errors; accelerometer and
                      gyro biases, first-order Gauss-Markov); the odometer speed over each
                      update interval as the body velocity [v, 0, 0]: the speed of the
                      wheel contact (lever-arm compensated) plus the two non-holonomic
                      constraints; the odometer calibration is NOT applied.
``ekf-lc-scale``      the same with the odometer scale corrected by run.yaml's
                      ``odometer.scale_error`` (measured = (1 + k) true).
``ekf-tc``            18 states: adds the odometer mount pitch and heading (random
                      constants, 1 deg prior); the speed is along the odometer axis
                      ``x_o = R_bo e_x`` and the constraints are across it (thesis
                      Eq. 5.53/5.54 with ``R_bo = Rz(heading) Ry(pitch)``); and the
                      odometer scale error k (random constant starting at run.yaml's
                      ``odometer.scale_error``, initial sigma
                      ``EkfOptions.scale_error_prior_sigma``: run.yaml's
                      ``odometer.scale_error_sigma``, else 5 %), the speed divided by
                      (1 + k_est) and the remaining dk a state (``model.odometer_model``).
``ekf-tc-robust``     ``ekf-tc`` with IGG weights on the odometer speed (Eq. 5.21,
                      k0 = 3.5, k1 = 8); ``RobustWeights`` holds the weight of each update.
``ekf-tc-robust-fb``  forward and backward ``ekf-tc-robust`` passes, each using both
                      pipe-end fixes, fused by a two-filter smoother (``filters.combine``):
                      this is what the name means with the default options
                      (``EkfOptions.smoother = "two-filter"``); ``smoother: rts`` makes it
                      the Rauch-Tung-Striebel smoother of the forward pass instead.

Every variant: coarse alignment from ``graphmap.alignment`` (levelling of the first
still period, gyro bias from its mean less the Earth rate, heading from the
entry->exit geometry with its wide 5 deg prior: no magnetometer in a pipe); the
vertical accelerometer bias from the same still mean; ZUPTs in the still windows;
GNSS position updates of the pipe-end point (lever arm ``gnss.lever_arm_b_m``) at
the entry when the filter starts and at the exit once the probe is in the last
still window (the forward pass), or the other way round (the backward pass).

Design (see the modules): local-level NED mechanisation with Earth rate, transport
rate and WGS84 normal gravity (``mechanisation``), converted to the run's
Earth-fixed ENU frame only at output; closed-loop error-state EKF
(``model``, ``kalman``), nominal state at the IMU rate, covariance propagated at
10 Hz, updates at 1 s. Output: the IMU position at every IMU epoch from the end of
the first still window, ``sigma_p_n_m`` from the covariance (held from the latest
0.1 s covariance epoch), calibration (tc variants: the estimated k and mount
angles with their sigmas), robust weights (robust variants), the still windows, the runtime.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass

import numpy as np

from graphmap import alignment
from graphmap.ekf import filters, model
from graphmap.ekf.mechanisation import NavState, gravity_ned
from graphmap.ekf.options import EkfOptions
from graphmap.integrity import assess_filter
from graphmap.geodesy import R_ENU_FROM_NED, LocalFrame, R_nb_from_euler, euler_from_R_nb
from graphmap.results import OdometerCalibration, RobustWeights, SolverStage, TrajectoryEstimate
from graphmap.rundata import Run

__all__ = ["METHODS", "EkfOptions", "estimate"]

log = logging.getLogger(__name__)

METHODS = ("ekf-lc", "ekf-lc-scale", "ekf-tc", "ekf-tc-robust", "ekf-tc-robust-fb")


@dataclass(frozen=True)
class _Variant:
    n_states: int
    apply_scale: bool
    robust: bool
    forward_backward: bool


_VARIANTS = {
    "ekf-lc": _Variant(model.N_NAV, False, False, False),
    "ekf-lc-scale": _Variant(model.N_NAV, True, False, False),
    "ekf-tc": _Variant(model.N_SCALE, True, False, False),
    "ekf-tc-robust": _Variant(model.N_SCALE, True, True, False),
    "ekf-tc-robust-fb": _Variant(model.N_SCALE, True, True, True),
}


def estimate(run: Run, method: str, options: EkfOptions | None = None) -> TrajectoryEstimate:
    """Estimate the IMU trajectory of ``run`` with one of ``METHODS``."""
    if method not in _VARIANTS:
        raise ValueError(f"unknown EKF method {method!r}; choose one of {', '.join(METHODS)}")
    options = options or EkfOptions()
    variant = _VARIANTS[method]
    if variant.n_states > model.N_MOUNT and options.odometer_quantisation_state:
        variant = dataclasses.replace(variant, n_states=model.N_QUANT)
    t0 = time.perf_counter()
    frame = alignment.run_frame(run)
    align = alignment.coarse_alignment(run, frame)
    windows = alignment.stationary_windows(run)
    setup = _forward_setup(run, frame, align, windows, variant, options)
    rts = variant.forward_backward and options.smoother == "rts"
    if variant.forward_backward:
        setup = dataclasses.replace(setup, smoother_record=True, covariance_substeps=not rts)
    elif options.interval_corrections:
        setup = dataclasses.replace(setup, smoother_record=True)
    out = filters.run_filter(setup)
    notes = [f"heading seeded from the entry->exit geometry: "
             f"{np.degrees(euler_from_R_nb(align.R_nb)[2]):.2f} deg"]
    stages: list[SolverStage] = []
    k_run_yaml = float(run.config.odometer.scale_error)
    if rts:
        out = filters.rts_smooth(out)
        P_pos = filters.position_covariance_at(out, out.t_s)
        if variant.n_states > model.N_MOUNT and options.scale_error_restart:
            k_first = float(out.scale_error)
            setup = dataclasses.replace(setup, scale_error=k_first)
            out = filters.rts_smooth(filters.run_filter(setup))
            P_pos = filters.position_covariance_at(out, out.t_s)
            stages.append(SolverStage("smoother", "rts", 2, restart_scale_error=k_first,
                                      stated_scale_error=k_run_yaml))
        else:
            stages.append(SolverStage("smoother", "rts", 1))
        notes.append("smoother: Rauch-Tung-Striebel over the forward pass (both pipe-end fixes)")
    elif variant.forward_backward:
        out, P_pos = _forward_backward(run, frame, align, windows, setup, out)
        if variant.n_states > model.N_MOUNT and options.scale_error_restart:
            k_first = float(out.scale_error)
            setup = dataclasses.replace(setup, scale_error=k_first)
            out, P_pos = _forward_backward(run, frame, align, windows, setup, filters.run_filter(setup))
            stages.append(SolverStage("smoother", "fraser-potter", 2, restart_scale_error=k_first,
                                      stated_scale_error=k_run_yaml))
        else:
            stages.append(SolverStage("smoother", "fraser-potter", 1))
        notes.append("forward-backward: two-filter (Fraser-Potter) fusion of attitude, position, mount "
                     "and odometer scale error (jointly) and velocity")
    else:
        if options.interval_corrections:
            out = filters.rts_smooth(out, lag_one=True)
            notes.append("interval corrections: each odometer / ZUPT correction spread over its update "
                         "interval (the output lags the data by one interval); GNSS fixes as steps")
        P_pos = filters.position_covariance_at(out, out.t_s)
    runtime = time.perf_counter() - t0
    log.info("%s: %d epochs in %.2f s", method, len(out.t_s), runtime)
    est = _to_estimate(method, frame, out, P_pos, run, variant, windows, runtime, tuple(notes),
                       options.scale_error_prior_sigma(run.config.odometer.scale_error_sigma))
    return dataclasses.replace(est, stages=tuple(stages), quality=assess_filter(est, options.mount_sigma_rad))


# --- setting up a pass ---------------------------------------------------------------
def _R_ned_b_from_n(frame: LocalFrame, p_n_m: np.ndarray, R_nb: np.ndarray) -> np.ndarray:
    """Attitude w.r.t. local-level NED at p_n from attitude w.r.t. the run's ENU frame."""
    R_local_n = np.swapaxes(frame.R_n_local_at(p_n_m)[0], 0, 1)
    return R_ENU_FROM_NED.T @ R_local_n @ R_nb


def _gnss_updates(run: Run, frame: LocalFrame, windows, options: EkfOptions,
                  t_start: float) -> tuple[filters.GnssUpdate, ...]:
    """Entry fix at the filter start; exit fix once the probe is in the last still
    window (or at the fix's own time, when gnss.csv gives one)."""
    updates = []
    for name in ("entry", "exit"):
        fix = run.fix(name)
        if name == "entry":
            t_apply = t_start
        elif fix.t_s is not None:
            t_apply = float(fix.t_s)
        elif len(windows) > 1:
            t_apply = windows[-1][0] + options.zupt_still_margin_s
        else:
            t_apply = float(run.imu.t_s[-1])
        s = np.asarray(fix.sigma_enu_m, float)
        updates.append(filters.GnssUpdate(name, t_apply, np.radians(fix.lat_deg), np.radians(fix.lon_deg),
                                          float(fix.h_m), np.array([s[1], s[0], s[2]])))
    return tuple(updates)


def _initial_covariance(n_states: int, options: EkfOptions, heading_sigma_rad: float,
                        scale_error_sigma: float = 0.0, metres_per_pulse: float = 0.0) -> np.ndarray:
    """Thesis Section 6.2.3 P0 (attitude in NED: north/east tilt, down = heading)."""
    sig = np.zeros(n_states)
    sig[0:2] = options.initial_level_sigma_rad
    sig[2] = heading_sigma_rad
    sig[model.VEL] = options.initial_velocity_sigma_m_per_s
    sig[model.POS] = options.initial_position_sigma_m
    sig[model.BA] = options.accel_bias_sigma_m_per_s2
    sig[model.BG] = options.gyro_bias_sigma_rad_per_s
    if n_states > model.N_NAV:
        sig[model.MOUNT] = options.mount_sigma_rad
    if n_states > model.N_MOUNT:
        sig[model.SCALE] = scale_error_sigma
    if n_states > model.N_SCALE:
        sig[model.QUANT] = metres_per_pulse / np.sqrt(12.0)
    return np.diag(sig**2)


def _start_state(frame: LocalFrame, run: Run, fix_name: str, t_s: float, R_nb: np.ndarray) -> NavState:
    """Still at the pipe end: the IMU is the GNSS point less the lever arm."""
    p_fix_n, _ = alignment.gnss_point_n(run, frame, fix_name)
    p_n = p_fix_n - R_nb @ run.config.gnss.lever_arm_b_m
    lat, lon, h = frame.enu_to_geodetic(p_n)
    return NavState(float(t_s), float(np.radians(lat)), float(np.radians(lon)), float(h), np.zeros(3),
                    _R_ned_b_from_n(frame, p_n, R_nb))


def _still_accel_bias(run: Run, window: tuple[float, float], start: NavState) -> np.ndarray:
    """Accelerometer bias from a still window's mean, like the gyro bias: f_mean + R^T g.
    Levelling makes its horizontal part zero (a horizontal bias is indistinguishable
    from tilt when still); what remains is the vertical bias, |f| - g, which the
    thesis' 0.0004 m/s^2 prior could not learn from ZUPTs (a MEMS accelerometer's
    turn-on bias and scale error under 1 g are mg-level)."""
    _, _, _, f_mean = alignment.level(run.imu, window)
    return f_mean + start.R_ned_b.T @ gravity_ned(start.lat_rad, start.h_m)


def accel_bias_process_sigma(instability_m_per_s2: float, options: EkfOptions) -> float:
    """Stationary sigma of the accelerometer-bias states' Gauss-Markov process: run.yaml's
    in-run instability and the attitude-dependent error
    (``EkfOptions.accel_attitude_error_m_per_s2``, which says why) in quadrature."""
    return float(np.hypot(instability_m_per_s2, options.accel_attitude_error_m_per_s2))


def _forward_setup(run: Run, frame: LocalFrame, align: alignment.Alignment, windows, variant: _Variant,
                   options: EkfOptions) -> filters.FilterSetup:
    cfg = run.config
    start = _start_state(frame, run, "entry", align.t_s, align.R_nb)
    tau = options.bias_correlation_time_s or cfg.imu.bias_correlation_time_s
    heading_sigma = options.initial_heading_sigma_rad or align.heading_sigma_rad
    k = cfg.odometer.scale_error if variant.apply_scale else 0.0
    k_sigma = options.scale_error_prior_sigma(cfg.odometer.scale_error_sigma)
    distance = run.odometer.count.astype(float) * cfg.odometer.metres_per_pulse
    margin = options.zupt_still_margin_s
    zupt = tuple((a + margin, b - margin) for a, b in windows if b - a > 2 * margin)
    q = model.process_noise_psd(cfg.imu.gyro_noise_rad_per_s_rthz, cfg.imu.accel_noise_m_per_s2_rthz,
                                cfg.imu.gyro_bias_instability_rad_per_s,
                                accel_bias_process_sigma(cfg.imu.accel_bias_instability_m_per_s2, options),
                                tau, variant.n_states)
    return filters.FilterSetup(
        t_s=run.imu.t_s, omega_b_rad_per_s=run.imu.omega_b_rad_per_s, f_b_m_per_s2=run.imu.f_b_m_per_s2,
        odo_t_s=run.odometer.t_s, odo_distance_m=distance, speed_sign=1.0, zupt_windows_s=zupt,
        gnss=_gnss_updates(run, frame, windows, options, align.t_s),
        start=start, gyro_bias_b_rad_per_s=np.asarray(align.gyro_bias_b_rad_per_s, float),
        accel_bias_b_m_per_s2=_still_accel_bias(run, windows[0], start),
        P0=_initial_covariance(variant.n_states, options, heading_sigma, k_sigma, cfg.odometer.metres_per_pulse),
        n_states=variant.n_states,
        robust=variant.robust, odo_lever_b_m=cfg.odometer.lever_arm_b_m, gnss_lever_b_m=cfg.gnss.lever_arm_b_m,
        q_psd=q, bias_tau_s=tau, odo_noise_m_per_s=cfg.odometer.velocity_noise_m_per_s, options=options,
        scale_error=k, metres_per_pulse=cfg.odometer.metres_per_pulse,
        odo_jitter_var_m2_per_s=cfg.odometer.velocity_noise_m_per_s**2 * float(np.median(np.diff(run.odometer.t_s))))


def _forward_backward(run: Run, frame: LocalFrame, align: alignment.Alignment, windows,
                      setup: filters.FilterSetup, forward: filters.FilterOutput):
    """The backward pass of ``setup`` and its fusion with ``forward``."""
    start, gyro_bias, accel_bias = _backward_start(run, frame, align, windows)
    gnss = tuple(dataclasses.replace(g, t_apply_s=start.t_s if g.name == "exit" else -align.t_s)
                 for g in setup.gnss)
    back_setup = dataclasses.replace(filters.reverse_setup(setup, start, gyro_bias, accel_bias, gnss),
                                     smoother_record=False)
    backward = filters.run_filter(back_setup)
    return filters.combine(forward, filters.unreverse_output(backward),
                           at_updates=setup.options.interval_corrections)


def _backward_start(run: Run, frame: LocalFrame, align: alignment.Alignment,
                    windows) -> tuple[NavState, np.ndarray, np.ndarray]:
    """Initial state of the backward pass, in reversed time, at the end of the last
    still window (the mirror of the forward pass starting at the end of the first;
    the backward pass then applies ZUPTs and the exit fix through the last window,
    so the two passes overlap over the whole pull): levelled from that window, heading from the alignment's dead
    reckoning at the exit, gyro bias from the window's mean less the Earth rate
    (negated for reversed time), accelerometer bias from the window's mean."""
    if len(windows) < 2:
        raise ValueError(f"run {run.config.name!r}: forward-backward needs a still period at the exit")
    last = windows[-1]
    roll, pitch, w_mean, _ = alignment.level(run.imu, last)
    t_dr, _, R_dr = alignment.dead_reckon(run, frame, align.t_s, align.R_nb, align.gyro_bias_b_rad_per_s)
    k = min(int(np.searchsorted(t_dr, last[0])), len(t_dr) - 1)
    heading = float(euler_from_R_nb(R_dr[k])[2])
    R_nb = R_nb_from_euler(roll, pitch, heading)
    gyro_bias = w_mean - R_nb.T @ frame.earth_rate_n_rad_per_s
    fwd = _start_state(frame, run, "exit", last[1], R_nb)
    start = NavState(-fwd.t_s, fwd.lat_rad, fwd.lon_rad, fwd.h_m, -fwd.v_ned_m_per_s, fwd.R_ned_b)
    return start, -gyro_bias, _still_accel_bias(run, last, fwd)


# --- output ----------------------------------------------------------------------------
def _to_estimate(method: str, frame: LocalFrame, out: filters.FilterOutput, P_pos_ned: np.ndarray, run: Run,
                 variant: _Variant, windows, runtime_s: float, notes: tuple[str, ...],
                 stated_k_sigma: float | None = None) -> TrajectoryEstimate:
    p_n = frame.geodetic_to_enu(np.degrees(out.lat_rad), np.degrees(out.lon_rad), out.h_m)
    R_n_ned = frame.R_n_local_at(p_n) @ R_ENU_FROM_NED  # n <- local ENU <- local NED
    v_n = np.einsum("kij,kj->ki", R_n_ned, out.v_ned_m_per_s)
    R_nb = R_n_ned @ out.R_ned_b
    P_pos = R_n_ned @ P_pos_ned @ np.swapaxes(R_n_ned, -1, -2)
    sigma = np.sqrt(np.clip(np.diagonal(P_pos, axis1=-2, axis2=-1), 0.0, None))
    calibration = None
    if variant.n_states > model.N_NAV:
        k_sigma = float(out.scale_error_sigma) if variant.n_states > model.N_MOUNT else None
        od = run.config.odometer
        calibration = OdometerCalibration(float(out.scale_error), float(out.mount_rad[0]),
                                          float(out.mount_rad[1]), k_sigma, float(out.mount_sigma_rad[0]),
                                          float(out.mount_sigma_rad[1]), stated_scale_error=od.scale_error,
                                          stated_scale_error_sigma=stated_k_sigma)
    weights = RobustWeights(out.odo_t_s.copy(), out.odo_weight.copy()) if variant.robust else None
    return TrajectoryEstimate(method, frame, out.t_s.copy(), p_n, v_n, R_nb, sigma, calibration, weights,
                              tuple(windows), runtime_s, notes)
