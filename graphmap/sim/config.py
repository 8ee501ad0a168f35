"""Simulator configuration (``graphmap-sim/1`` YAML; see configs/thesis_w_pipe.yaml,
where every key is explained). Parsed once into SI-unit dataclasses."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from graphmap.geodesy import check_projected_crs
from graphmap.sim.pipe import PipePiece
from graphmap.units import DEG_PER_H_TO_RAD_PER_S, DEG_TO_RAD
from graphmap.yamlconf import Items, Section, read_yaml, read_yaml_file

SIM_FORMAT = "graphmap-sim/1"


@dataclass(frozen=True)
class SimImuErrors:
    gyro_noise_rad_per_s_rthz: float
    gyro_bias_instability_rad_per_s: float
    gyro_turn_on_bias_rad_per_s: float  # sigma of the constant bias drawn per run
    accel_noise_m_per_s2_rthz: float
    accel_bias_instability_m_per_s2: float
    accel_turn_on_bias_m_per_s2: float
    bias_correlation_time_s: float
    gyro_scale_factor_sigma: float  # dimensionless (ppm / 1e6)
    accel_scale_factor_sigma: float
    misalignment_sigma_rad: float


@dataclass(frozen=True)
class SimOdometer:
    metres_per_pulse: float
    calibrated_scale_error: float  # k stated in run.yaml (the calibration)
    scale_error_residual_sigma: float  # true k = calibrated + N(0, sigma)
    velocity_noise_m_per_s: float
    mount_pitch_sigma_rad: float
    mount_heading_sigma_rad: float
    lever_arm_b_m: np.ndarray
    slips_s: tuple[tuple[float, float], ...]  # count frozen while the probe moves (A->B pass)
    # "stated": run.yaml states calibrated_scale_error, true k = calibrated + N(0, residual sigma);
    # "uncalibrated": run.yaml states 0, true k = +-U(2 %, 4 %) (random sign; calibrated_scale_error unused)
    calibration: str = "stated"
    # when set (benchmarks, via dataclasses.replace), run.yaml states exactly true k - offset,
    # whatever the calibration mode (0: the oracle). The true k is drawn as without it.
    scale_error_offset: float | None = None
    # the wheel runs on at each stop (the intermediate stops and the exit, not the entry):
    # run_on_m of extra distance counted over the run_on_s after the probe came to rest
    # (the IMU is still): a wheel's inertia, a spring-loaded arm settling, the rope's recoil
    run_on_m: float = 0.0
    run_on_s: float = 1.0


CALIBRATIONS = ("stated", "uncalibrated")
UNCALIBRATED_K_RANGE = (0.02, 0.04)  # |true k| of an uncalibrated odometer (nominal metres_per_pulse)


@dataclass(frozen=True)
class SimStop:
    """An intermediate stop: the probe stands still for ``duration_s``, starting when
    the pull has moved for ``at_fraction`` of its moving time (length / mean speed)."""

    at_fraction: float
    duration_s: float


@dataclass(frozen=True)
class SimGnss:
    lever_arm_b_m: np.ndarray
    sigma_enu_m: np.ndarray


@dataclass(frozen=True)
class SimJointShocks:
    """A jolt as each wheel set crosses a joint socket: one sine period of vertical
    acceleration (body z) of ``peak`` over ``duration`` (no net velocity change; the
    probe rises and falls by peak T^2 / 2 pi, 0.3 mm at 5 m/s^2 and 20 ms, left out of
    the truth), when the wheel set at ``wheel_offsets_m`` (chainage ahead of the IMU)
    reaches a joint."""

    peak_m_per_s2: float
    duration_s: float
    wheel_offsets_m: tuple[float, ...]


@dataclass(frozen=True)
class SimConfig:
    name: str
    site_lat_deg: float
    site_lon_deg: float
    site_h_m: float
    initial_heading_rad: float
    initial_pitch_rad: float
    pieces: tuple[PipePiece, ...]
    still_start_s: float
    still_end_s: float
    pull_speed_m_per_s: float
    imu_rate_hz: float
    odometer_rate_hz: float
    oscillation_amplitude: float
    oscillation_hz: float
    jerks_per_minute: float
    jerk_speed_m_per_s: float
    jerk_width_s: float
    roll_start_sigma_rad: float
    roll_drift_rad: float
    roll_wobble_rad: float
    return_pass: bool
    imu: SimImuErrors
    odometer: SimOdometer
    gnss: SimGnss
    output_crs: str | None
    marker_spacing_m: float
    truth_spacing_m: float
    declare_stationary: bool
    control_points_every_m: float | None = None  # surveyed points along the pipe (gnss.csv rows with t)
    pipe_section_m: float | None = None  # length of the straight pipes, written to run.yaml when known
    joint_shocks: SimJointShocks | None = None  # jolts in the accelerometer at the joints (every pipe_section_m)
    stops: tuple[SimStop, ...] = ()  # intermediate stops in each pull (timeline.stops)
    straight_sections: bool | None = None  # written to run.yaml: the pipe is laid as straight lengths
    probe_tilt_rad: float = 0.0  # 1-sigma of the probe's axis against the pipe's (pitch, yaw), sim.kinematics.ProbeTilt
    probe_tilt_wavelength_m: float = 5.0  # its typical wavelength along the pipe

    def with_length_scaled(self, factor: float) -> "SimConfig":
        """The same pipe with every piece's length multiplied (e.g. a 1 km version)."""
        return replace(self, pieces=tuple(replace(p, length_m=p.length_m * factor) for p in self.pieces))


def load_sim_config(path: str | Path) -> SimConfig:
    return _parse(read_yaml_file(path))


def parse_sim_config(text: str, path: str = "<sim config>") -> SimConfig:
    return _parse(read_yaml(text, path))


def _parse(root: Section) -> SimConfig:
    fmt = root.take("format", kind=str)
    if fmt != SIM_FORMAT:
        raise root.error("format", f"expected '{SIM_FORMAT}', got {fmt!r}")
    name = root.take("name", kind=str)

    site = root.section("site")
    lat = site.number("lat_deg")
    lon = site.number("lon_deg")
    h = site.number("h_m")
    if not -90 <= lat <= 90:
        raise site.error("lat_deg", "latitude must lie in [-90, 90]")
    if not -180 <= lon <= 180:
        raise site.error("lon_deg", "longitude must lie in [-180, 180]")
    site.finish()

    pipe = root.section("pipe")
    heading = pipe.number("initial_heading_deg") * DEG_TO_RAD
    pitch = pipe.number("initial_pitch_deg", 0.0) * DEG_TO_RAD
    pieces = []
    for item in pipe.sections("pieces"):
        pieces.append(PipePiece(item.number("length_m", positive=True),
                                item.number("turn_deg", 0.0) * DEG_TO_RAD,
                                item.number("climb_deg", 0.0) * DEG_TO_RAD))
        item.finish()
    pipe.finish()

    tl = root.section("timeline")
    still_start = tl.number("still_start_s", positive=True)
    still_end = tl.number("still_end_s", positive=True)
    speed = tl.number("pull_speed_m_per_s", positive=True)
    imu_rate = tl.number("imu_rate_hz", positive=True)
    odo_rate = tl.number("odometer_rate_hz", positive=True)
    stops = []
    node = tl.values.get("stops")
    has_stops = isinstance(node, Items) and len(node.values) > 0
    if tl.has("stops") and not has_stops:
        tl.take("stops", None, kind=list)  # stops: [] or null: none (anything else is rejected here)
    for item in (tl.sections("stops") if has_stops else ()):
        frac = item.number("at_fraction")
        if not 0.0 < frac < 1.0:
            raise item.error("at_fraction", f"must lie strictly between 0 and 1, got {frac}")
        if stops and not frac > stops[-1].at_fraction:
            raise item.error("at_fraction", "the stops must be listed in increasing at_fraction")
        stops.append(SimStop(frac, item.number("duration_s", positive=True)))
        item.finish()
    tl.finish()

    hp = root.section("hand_pull")
    osc_a = hp.number("oscillation_amplitude", 0.3, minimum=0.0)
    if osc_a >= 0.8:
        raise hp.error("oscillation_amplitude", "must be < 0.8 (the probe would stop or reverse)")
    osc_hz = hp.number("oscillation_hz", 0.5, positive=True)
    jerks = hp.number("jerks_per_minute", 4.0, minimum=0.0)
    jerk_v = hp.number("jerk_speed_m_per_s", 0.15, minimum=0.0)
    jerk_w = hp.number("jerk_width_s", 0.15, positive=True)
    roll0 = hp.number("roll_start_sigma_deg", 10.0, minimum=0.0) * DEG_TO_RAD
    roll_drift = hp.number("roll_drift_deg", 0.0) * DEG_TO_RAD
    roll_wobble = hp.number("roll_wobble_deg", 0.0, minimum=0.0) * DEG_TO_RAD
    tilt = hp.number("probe_tilt_deg", 0.0, minimum=0.0) * DEG_TO_RAD
    tilt_wavelength = hp.number("probe_tilt_wavelength_m", 5.0, positive=True)
    hp.finish()

    return_pass = root.take("return_pass", False, kind=bool)

    im = root.section("imu")
    imu = SimImuErrors(
        gyro_noise_rad_per_s_rthz=im.number("gyro_noise_deg_per_s_rthz", minimum=0.0) * DEG_TO_RAD,
        gyro_bias_instability_rad_per_s=im.number("gyro_bias_instability_deg_per_h", minimum=0.0) * DEG_PER_H_TO_RAD_PER_S,
        gyro_turn_on_bias_rad_per_s=im.number("gyro_turn_on_bias_deg_per_h", minimum=0.0) * DEG_PER_H_TO_RAD_PER_S,
        accel_noise_m_per_s2_rthz=im.number("accel_noise_m_per_s2_rthz", minimum=0.0),
        accel_bias_instability_m_per_s2=im.number("accel_bias_instability_m_per_s2", minimum=0.0),
        accel_turn_on_bias_m_per_s2=im.number("accel_turn_on_bias_m_per_s2", minimum=0.0),
        bias_correlation_time_s=im.number("bias_correlation_time_s", positive=True),
        gyro_scale_factor_sigma=im.number("gyro_scale_factor_ppm", 0.0, minimum=0.0) * 1e-6,
        accel_scale_factor_sigma=im.number("accel_scale_factor_ppm", 0.0, minimum=0.0) * 1e-6,
        misalignment_sigma_rad=im.number("misalignment_deg", 0.0, minimum=0.0) * DEG_TO_RAD,
    )
    im.finish()

    od = root.section("odometer")
    slips = []
    for pair in od.take("slips_s", [], kind=list):
        if (not isinstance(pair, list) or len(pair) != 2 or not all(isinstance(x, (int, float)) for x in pair)
                or not pair[1] > pair[0]):
            raise od.error("slips_s", f"each slip is [t_start_s, t_end_s] with t_end > t_start, got {pair!r}")
        slips.append((float(pair[0]), float(pair[1])))
    odometer = SimOdometer(
        metres_per_pulse=od.number("metres_per_pulse", positive=True),
        calibrated_scale_error=od.number("calibrated_scale_error", 0.0),
        scale_error_residual_sigma=od.number("scale_error_residual_sigma", 0.0, minimum=0.0),
        velocity_noise_m_per_s=od.number("velocity_noise_m_per_s", minimum=0.0),
        mount_pitch_sigma_rad=od.number("mount_pitch_sigma_deg", 0.0, minimum=0.0) * DEG_TO_RAD,
        mount_heading_sigma_rad=od.number("mount_heading_sigma_deg", 0.0, minimum=0.0) * DEG_TO_RAD,
        lever_arm_b_m=np.array(od.vector("lever_arm_b_m", 3)),
        slips_s=tuple(slips),
        calibration=_calibration(od),
        run_on_m=od.number("run_on_m", 0.0, minimum=0.0),
        run_on_s=od.number("run_on_s", 1.0, positive=True),
    )
    od.finish()

    gn = root.section("gnss")
    gnss = SimGnss(np.array(gn.vector("lever_arm_b_m", 3, [0.0, 0.0, 0.0])),
                   np.array(gn.vector("sigma_enu_m", 3)))
    if np.any(gnss.sigma_enu_m <= 0):
        raise gn.error(None, "sigma_enu_m must be positive")
    gn.finish()

    out = root.section("output", required=False)
    crs = None
    if out is not None:
        crs = out.take("crs", None, kind=str)
        if crs is not None:
            try:
                check_projected_crs(crs)
            except ValueError as exc:
                raise out.error("crs", str(exc)) from None
        out.finish()
    marker_spacing = root.number("marker_spacing_m", 2.0, positive=True)
    truth_spacing = root.number("truth_spacing_m", 0.1, positive=True)
    declare = root.take("declare_stationary", True, kind=bool)
    control_every = root.number("control_points_every_m", None, positive=True)
    section_m = root.number("pipe_section_m", None, positive=True)
    straight = root.take("straight_sections", None, kind=bool)
    shocks = None
    js = root.section("joint_shocks", required=False)
    if js is not None:
        if section_m is None:
            raise root.error("joint_shocks", "need pipe_section_m (the joints are that far apart)")
        shocks = SimJointShocks(js.number("peak_m_per_s2", positive=True), js.number("duration_s", 0.02, positive=True),
                                tuple(float(x) for x in js.vector("wheel_offsets_m", 2, [0.5, -0.5])))
        js.finish()
    root.finish()

    return SimConfig(name, lat, lon, h, heading, pitch, tuple(pieces), still_start, still_end, speed,
                     imu_rate, odo_rate, osc_a, osc_hz, jerks, jerk_v, jerk_w, roll0, roll_drift, roll_wobble,
                     return_pass, imu, odometer, gnss, crs, marker_spacing, truth_spacing, declare, control_every, section_m,
                     shocks, tuple(stops), straight, probe_tilt_rad=tilt, probe_tilt_wavelength_m=tilt_wavelength)


def _calibration(od: Section) -> str:
    mode = od.take("calibration", "stated", kind=str)
    if mode not in CALIBRATIONS:
        raise od.error("calibration", f"expected one of {', '.join(CALIBRATIONS)}, got {mode!r}")
    return mode
