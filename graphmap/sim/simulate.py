"""Simulate a survey pass (or two) through a pipe: the reference experiment of
thesis Chapter 6 by default (configs/thesis_w_pipe.yaml)."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from graphmap.config import (RUN_FORMAT, GnssConfig, ImuModel, OdometerModel, OutputConfig, RunConfig,
                             SiteConfig)
from graphmap.geodesy import LocalFrame, enu_to_ned, euler_from_R_nb
from graphmap.rundata import (GnssFix, ImuData, Markers, OdometerData, Run, SimulationTruth, TruthCentreline,
                              TruthTrajectory)
from graphmap.sim.config import CALIBRATIONS, UNCALIBRATED_K_RANGE, SimConfig, SimImuErrors, SimOdometer
from graphmap.sim.kinematics import ProbeTilt, TrueStates, exact_imu, true_states
from graphmap.sim.motion import Motion, PullProfile, shift_past_stops, stop_windows
from graphmap.sim.pipe import PipeGeometry
from graphmap.sim.sensors import ImuErrorDraw, corrupt_imu, draw_imu_errors, odometer_counts, wheel_speed_o

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimResult:
    forward: Run  # A -> B
    backward: Run | None  # B -> A (the probe turned round at B), on the same clock


def simulate(cfg: SimConfig, seed: int = 0, ideal: bool = False) -> SimResult:
    """Simulate the configured experiment. ``ideal`` turns every sensor error off
    (biases, noise, scale factors, misalignment, odometer scale and mount error,
    slips, GNSS noise); pulse quantisation remains, it is how an odometer works.
    The stops (timeline.stops) remain too: they are motion, not an error. What
    run.yaml states as the odometer calibration: see ``odometer_scale_errors``."""
    rng = np.random.default_rng(seed)
    frame = LocalFrame(cfg.site_lat_deg, cfg.site_lon_deg, cfg.site_h_m)
    pipe = PipeGeometry(np.zeros(3), cfg.initial_heading_rad, cfg.initial_pitch_rad, cfg.pieces)
    imu_errors = _ideal_imu(cfg.imu) if ideal else cfg.imu
    draw = draw_imu_errors(imu_errors, rng)
    od = cfg.odometer
    k_cal, k_true = odometer_scale_errors(od, rng, ideal)
    mount_pitch = 0.0 if ideal else rng.normal(0.0, od.mount_pitch_sigma_rad)
    mount_heading = 0.0 if ideal else rng.normal(0.0, od.mount_heading_sigma_rad)
    common = _Common(cfg, frame, imu_errors, draw, k_cal, k_true, mount_pitch, mount_heading, ideal)

    joints_m = _joint_chainages(cfg, pipe.length_m)
    forward, t_end = _pass(common, pipe, 0.0, od.slips_s if not ideal else (), f"{cfg.name}-a-to-b", rng, joints_m)
    backward = None
    if cfg.return_pass:
        backward, _ = _pass(common, pipe.reversed(), t_end, (), f"{cfg.name}-b-to-a", rng,
                            pipe.length_m - joints_m[::-1])
    return SimResult(forward, backward)


def odometer_scale_errors(od: SimOdometer, rng: np.random.Generator, ideal: bool = False) -> tuple[float, float]:
    """(k stated in run.yaml, true k). One normal draw from ``rng`` in every mode (ideal:
    none), so a seed's other errors do not depend on the mode.

    - ``stated``: run.yaml states calibrated_scale_error; true k = that + N(0, residual sigma).
    - ``uncalibrated``: run.yaml states 0; true k = +-U(2 %, 4 %), sign and magnitude from
      the one standard normal z (sign(z), and 2 Phi(|z|) - 1 is uniform on [0, 1]).
    - ``scale_error_offset`` set: run.yaml states true k - offset exactly (either mode).
    - ideal: true k = 0 (and run.yaml 0, or -offset when an offset is set)."""
    if od.calibration not in CALIBRATIONS:
        raise ValueError(f"odometer calibration must be one of {CALIBRATIONS}, got {od.calibration!r}")
    if ideal:
        k_stated, k_true = 0.0, 0.0
    elif od.calibration == "stated":
        k_stated = od.calibrated_scale_error
        k_true = k_stated + rng.normal(0.0, od.scale_error_residual_sigma)
    else:
        z = float(rng.standard_normal())
        lo, hi = UNCALIBRATED_K_RANGE
        k_stated = 0.0
        k_true = (1.0 if z >= 0 else -1.0) * (lo + (hi - lo) * math.erf(abs(z) / math.sqrt(2.0)))
    if od.scale_error_offset is not None:
        k_stated = k_true - od.scale_error_offset
    return float(k_stated), float(k_true)


@dataclass(frozen=True)
class _Common:
    cfg: SimConfig
    frame: LocalFrame
    imu_errors: SimImuErrors
    draw: ImuErrorDraw
    k_calibrated: float
    k_true: float
    mount_pitch_rad: float
    mount_heading_rad: float
    ideal: bool


def _ideal_imu(m: SimImuErrors) -> SimImuErrors:
    return SimImuErrors(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, m.bias_correlation_time_s, 0.0, 0.0, 0.0)


def _joint_chainages(cfg: SimConfig, length_m: float) -> np.ndarray:
    """Chainages from A of the joints between the pipe sections (the ends excluded)."""
    if cfg.joint_shocks is None or not cfg.pipe_section_m:
        return np.zeros(0)
    L = cfg.pipe_section_m
    return np.arange(L, length_m - 0.5 * L, L)


def _add_joint_shocks(f_b: np.ndarray, t_s: np.ndarray, motion: Motion, joints_m: np.ndarray, shocks) -> np.ndarray:
    """f_b with a one-period sine jolt in body z as each wheel set reaches each joint."""
    f = f_b.copy()
    T = shocks.duration_s
    for d in shocks.wheel_offsets_m:
        for t0 in motion.times_at_chainage(joints_m - d):
            m = (t_s >= t0) & (t_s < t0 + T)
            f[m, 2] += shocks.peak_m_per_s2 * np.sin(2 * np.pi * (t_s[m] - t0) / T)
    return f


def _pass(c: _Common, pipe: PipeGeometry, t0_s: float, slips_s, name: str,
          rng: np.random.Generator, joints_m: np.ndarray | None = None) -> tuple[Run, float]:
    """One pass; ``joints_m``: chainages of the joints along this pass (joint shocks)."""
    started = time.perf_counter()
    cfg = c.cfg
    duration = pipe.length_m / cfg.pull_speed_m_per_s  # moving time; the stops add to it
    stops = tuple((st.at_fraction, st.duration_s) for st in cfg.stops)
    n_jerks = int(round(cfg.jerks_per_minute * duration / 60.0))
    phase = float(rng.uniform(0, 2 * np.pi))  # draw order as before the stops existed (a seed's run is unchanged)
    jerks = np.sort(rng.uniform(cfg.still_start_s + 3, cfg.still_start_s + duration - 3, n_jerks))
    pull = PullProfile(
        t_start_s=cfg.still_start_s, duration_s=duration, length_m=pipe.length_m,
        oscillation_amplitude=cfg.oscillation_amplitude, oscillation_hz=cfg.oscillation_hz,
        oscillation_phase_rad=phase,
        jerk_times_s=tuple(shift_past_stops(jerks, cfg.still_start_s, duration, stops)),
        jerk_speed_m_per_s=cfg.jerk_speed_m_per_s, jerk_width_s=cfg.jerk_width_s,
        roll_start_rad=float(rng.normal(0.0, cfg.roll_start_sigma_rad)),
        roll_drift_rad=cfg.roll_drift_rad * float(rng.choice([-1.0, 1.0])),
        roll_wobble_rad=cfg.roll_wobble_rad,
        stops_s=stop_windows(cfg.still_start_s, duration, stops))
    t_local_end = pull.end_s + cfg.still_end_s
    motion = Motion(pull, t_local_end)
    if motion.min_pull_speed_m_per_s() <= 0.02:
        raise ValueError("the hand-pull profile nearly stops the probe; reduce oscillation or jerks")
    for a, b in slips_s:
        for sa, sb in pull.stops_s:
            if a - t0_s < sb + pull.ramp_s and b - t0_s > sa - pull.ramp_s:
                log.warning("%s: the slip %.1f-%.1f s overlaps the stop %.1f-%.1f s (with its ramps); "
                            "a slip is only seen while the probe moves", name, a, b, t0_s + sa, t0_s + sb)

    n_imu = int(np.floor(t_local_end * cfg.imu_rate_hz + 1e-9)) + 1
    t_imu_local = np.arange(n_imu) / cfg.imu_rate_hz
    log.info("%s: motion over %.0f s; true states at %d IMU epochs (%.1f s)", name, t_local_end, n_imu,
             time.perf_counter() - started)
    # the probe's tilt in the pipe, from its own stream (the seed's other draws stay as they were)
    tilt = (None if c.ideal or cfg.probe_tilt_rad <= 0 else
            ProbeTilt.draw(cfg.probe_tilt_rad, cfg.probe_tilt_wavelength_m,
                           np.random.default_rng(rng.bit_generator.seed_seq.spawn(1)[0])))
    states = true_states(pipe, motion, t_imu_local, c.mount_pitch_rad, c.mount_heading_rad, tilt)
    omega_b, f_b = exact_imu(states, c.frame)
    if joints_m is not None and len(joints_m) and cfg.joint_shocks is not None:
        f_b = _add_joint_shocks(f_b, t_imu_local, motion, joints_m, cfg.joint_shocks)
    if not c.ideal:
        log.info("%s: IMU errors (%.1f s)", name, time.perf_counter() - started)
        omega_b, f_b = corrupt_imu(omega_b, f_b, cfg.imu_rate_hz, c.imu_errors, c.draw, rng)
    t_imu = t0_s + t_imu_local
    log.info("%s: odometer, fixes, truth (%.1f s)", name, time.perf_counter() - started)

    n_odo = int(np.floor(t_local_end * cfg.odometer_rate_hz + 1e-9)) + 1
    t_odo_local = np.arange(n_odo) / cfg.odometer_rate_hz
    if np.array_equal(t_odo_local, t_imu_local):  # the same epochs: the same states (not computed twice)
        odo_states = states
    else:
        odo_states = true_states(pipe, motion, t_odo_local, c.mount_pitch_rad, c.mount_heading_rad, tilt)
    speed = wheel_speed_o(odo_states, cfg.odometer.lever_arm_b_m, c.mount_pitch_rad, c.mount_heading_rad)
    counts = odometer_counts(t_odo_local, speed, cfg.odometer.metres_per_pulse, c.k_true,
                             0.0 if c.ideal else cfg.odometer.velocity_noise_m_per_s,
                             tuple((a - t0_s, b - t0_s) for a, b in slips_s), rng,
                             run_on_at_s=tuple(a for a, _ in motion.still_windows()[1:]),
                             run_on_m=0.0 if c.ideal else cfg.odometer.run_on_m, run_on_s=cfg.odometer.run_on_s)

    # entry, the intermediate stops, exit (the fixes are occupied in the first and last)
    still = tuple((t0_s + a, t0_s + b) for a, b in motion.still_windows())
    gnss = (_fix(c, states, t_imu, "entry", 0.5 * (still[0][0] + still[0][1]), rng),
            _fix(c, states, t_imu, "exit", 0.5 * (still[-1][0] + still[-1][1]), rng))
    if cfg.control_points_every_m:
        gnss = gnss + _control_points(c, pipe, motion, states, t_imu, t0_s, rng)
    run = Run(
        config=_run_config(c, name, still if cfg.declare_stationary else None),
        imu=ImuData(t_imu, omega_b, f_b),
        odometer=OdometerData(t0_s + t_odo_local, counts),
        gnss=gnss,
        markers=_markers(motion, t0_s, pipe.length_m, cfg.marker_spacing_m),
        truth=_truth_centreline(c.frame, pipe, cfg.truth_spacing_m),
        truth_trajectory=_truth_trajectory(c.frame, states, t_imu),
        sim_truth=SimulationTruth(c.k_true, c.mount_pitch_rad, c.mount_heading_rad,
                                  c.draw.gyro_turn_on_rad_per_s, c.draw.accel_turn_on_m_per_s2,
                                  tuple(slips_s), still),
    )
    log.info("simulated %s: %.1f m, %.0f s, %d IMU samples (%.1f s)", name, pipe.length_m, t_local_end, n_imu,
             time.perf_counter() - started)
    return run, t0_s + t_local_end


def _fix(c: _Common, states: TrueStates, t_imu: np.ndarray, name: str, t_s: float,
         rng: np.random.Generator) -> GnssFix:
    k = int(np.argmin(np.abs(t_imu - t_s)))
    p = states.p_n_m[k] + states.R_nb[k] @ c.cfg.gnss.lever_arm_b_m
    sigma = c.cfg.gnss.sigma_enu_m
    if not c.ideal:
        p = p + rng.normal(0.0, sigma)
    lat, lon, h = c.frame.enu_to_geodetic(p)
    return GnssFix(name, float(lat), float(lon), float(h), sigma.copy())


def _control_points(c: _Common, pipe: PipeGeometry, motion: Motion, states: TrueStates, t_imu: np.ndarray,
                    t0_s: float, rng: np.random.Generator) -> tuple[GnssFix, ...]:
    """Surveyed points every ``control_points_every_m`` of chainage (the ends excluded):
    the GNSS point (IMU + lever arm) when the IMU passed that chainage, with the fixes'
    sigma, named cp1, cp2, ... along the pass, each with its time t."""
    every = c.cfg.control_points_every_m
    s_cp = np.arange(every, pipe.length_m - 0.5 * every + 1e-9, every)
    if len(s_cp) == 0:
        return ()
    t_cp = motion.times_at_chainage(s_cp)
    sigma = c.cfg.gnss.sigma_enu_m
    out = []
    for j, (s, t) in enumerate(zip(s_cp, t_cp)):
        k = int(np.argmin(np.abs(t_imu - (t0_s + t))))
        p = pipe.position([s])[0] + states.R_nb[k] @ c.cfg.gnss.lever_arm_b_m
        if not c.ideal:
            p = p + rng.normal(0.0, sigma)
        lat, lon, h = c.frame.enu_to_geodetic(p)
        out.append(GnssFix(f"cp{j + 1}", float(lat), float(lon), float(h), sigma.copy(), t_s=float(t0_s + t)))
    return tuple(out)


def _markers(motion: Motion, t0_s: float, length_m: float, spacing_m: float) -> Markers:
    marks = np.arange(spacing_m, length_m - 1e-6, spacing_m)
    return Markers(t0_s + motion.times_at_chainage(marks), marks)


def _truth_centreline(frame: LocalFrame, pipe: PipeGeometry, spacing_m: float) -> TruthCentreline:
    s = np.append(np.arange(0.0, pipe.length_m, spacing_m), pipe.length_m)
    lat, lon, h = frame.enu_to_geodetic(pipe.position(s))
    return TruthCentreline(s, lat, lon, h)


def _truth_trajectory(frame: LocalFrame, states: TrueStates, t_s: np.ndarray) -> TruthTrajectory:
    """Velocity and attitude relative to the local NED frame at each point (file convention)."""
    lat, lon, h = frame.enu_to_geodetic(states.p_n_m)
    R_local_n = np.swapaxes(frame.R_n_local_at(states.p_n_m), -1, -2)  # local ENU <- n
    v_local = np.einsum("nij,nj->ni", R_local_n, states.v_n_m_per_s)
    rph = euler_from_R_nb(R_local_n @ states.R_nb)
    return TruthTrajectory(t_s, lat, lon, h, enu_to_ned(v_local), rph)


def _run_config(c: _Common, name: str, still) -> RunConfig:
    cfg = c.cfg
    m = cfg.imu
    return RunConfig(
        format=RUN_FORMAT, name=name,
        imu=ImuModel(np.eye(3), m.gyro_noise_rad_per_s_rthz, m.gyro_bias_instability_rad_per_s,
                     m.accel_noise_m_per_s2_rthz, m.accel_bias_instability_m_per_s2, m.bias_correlation_time_s),
        odometer=OdometerModel(cfg.odometer.metres_per_pulse, cfg.odometer.velocity_noise_m_per_s,
                               c.k_calibrated, cfg.odometer.lever_arm_b_m.copy()),
        gnss=GnssConfig(cfg.gnss.lever_arm_b_m.copy()),
        output=OutputConfig(cfg.output_crs),
        site=SiteConfig(cfg.site_lat_deg, cfg.site_lon_deg, cfg.site_h_m),
        stationary_s=None if still is None else tuple((float(a), float(b)) for a, b in still),
        pipe_section_m=cfg.pipe_section_m,
        straight_sections=cfg.straight_sections,
    )
