"""Typed run configuration: the contents of ``run.yaml``, in SI units.

Key names in the YAML carry their units (``gyro_noise_deg_per_s_rthz``); they
are converted exactly once, when the file is parsed (see ``graphmap.io``), into
the SI fields below. Unknown keys are an error; optional keys take the defaults
documented in ``configs/run_example.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RUN_FORMAT = "graphmap-run/1"


@dataclass(frozen=True)
class ImuModel:
    """IMU axes and stochastic error model (white noise densities, bias instability
    as the stationary sigma of a first-order Gauss-Markov process)."""

    R_body_from_sensor: np.ndarray  # (3, 3); imu.csv values are rotated by it on load
    gyro_noise_rad_per_s_rthz: float
    gyro_bias_instability_rad_per_s: float
    accel_noise_m_per_s2_rthz: float
    accel_bias_instability_m_per_s2: float
    bias_correlation_time_s: float
    axes_label: str = "FRD"  # what run.yaml said: FRD, FLU, or "matrix"


@dataclass(frozen=True)
class OdometerModel:
    metres_per_pulse: float
    velocity_noise_m_per_s: float
    scale_error: float  # k: measured distance = (1 + k) * true distance (known calibration)
    lever_arm_b_m: np.ndarray  # (3,) IMU -> wheel contact, body frame
    scale_error_sigma: float | None = None  # 1-sigma of that calibration; None: not stated (estimators' default)


@dataclass(frozen=True)
class PosFile:
    """A still GNSS occupation given as an RTKLIB .pos file instead of a gnss.csv row
    (run.yaml ``gnss.pos_files``); averaged on load (``graphmap.importers.occupation``)."""

    name: str  # the fix's name: entry, exit or a control point
    path: str  # as written in run.yaml: relative to the run directory, or absolute
    line: int | None = None  # its line in run.yaml (for error messages)


@dataclass(frozen=True)
class GnssConfig:
    lever_arm_b_m: np.ndarray  # (3,) IMU -> the point whose position gnss.csv gives
    pos_files: tuple[PosFile, ...] = ()  # fixes averaged from RTKLIB .pos files on load


DEFAULT_STATION_INTERVAL_M = 1.0  # spacing of the GIS stations layer


@dataclass(frozen=True)
class OutputConfig:
    crs: str | None  # projected CRS for easting/northing outputs, e.g. "EPSG:32651"
    station_interval_m: float = DEFAULT_STATION_INTERVAL_M  # stations layer of centreline.gpkg [m of chainage]


@dataclass(frozen=True)
class SiteConfig:
    """Origin of the local ENU frame. Default (None in RunConfig): the entry fix."""

    origin_lat_deg: float
    origin_lon_deg: float
    origin_h_m: float


DEFAULT_CURVATURE_SPAN_M = 3.0  # chord span of the bend-radius estimate (graphmap.asbuilt)
DEFAULT_TICK_INTERVAL_M = 10.0  # chainage ticks and labels of the as-built drawing and sheet


@dataclass(frozen=True)
class PipeConfig:
    """run.yaml ``pipe``: the product installed and its limits (graphmap.asbuilt). Every
    field optional; a limit that is None is not checked."""

    outer_diameter_m: float | None = None  # D: bending strain = D/2 x curvature; crown = centreline + D/2
    min_bend_radius_m: float | None = None  # the product's allowable bend radius
    max_bending_strain: float | None = None  # allowable bending strain [-] (e.g. 0.025 = 2.5 %)
    min_cover_m: float | None = None  # required depth of cover over the crown
    curvature_span_m: float = DEFAULT_CURVATURE_SPAN_M  # span the curvature is measured over
    tick_interval_m: float = DEFAULT_TICK_INTERVAL_M  # chainage ticks/labels in the DXF and the sheet


@dataclass(frozen=True)
class RunConfig:
    format: str
    name: str
    imu: ImuModel
    odometer: OdometerModel
    gnss: GnssConfig
    output: OutputConfig
    site: SiteConfig | None = None
    stationary_s: tuple[tuple[float, float], ...] | None = None  # still windows, when known
    pipe_section_m: float | None = None  # length of the straight pipe sections, when known
    # the pipe is laid as straight lengths joined by bends (rigid pipes, a jointed duct): True;
    # continuously curving (an HDD bore, coiled PE): False; None: not stated (= False, unless
    # pipe_section_m is given). See ``straight_lengths``.
    straight_sections: bool | None = None
    pipe: PipeConfig = PipeConfig()  # the product and its limits (run.yaml ``pipe``)

    @property
    def straight_lengths(self) -> bool:
        """Whether the pipe may be held straight where it looks straight: run.yaml's
        ``straight_sections``, or, when that is not stated, whether ``pipe_section_m`` (the
        length of its straight pipes) is given. Not assumed by default: on a continuously
        curving bore the short stretches where the curvature passes through zero look
        straight to the detector, and holding them straight bends the track there."""
        return self.straight_sections if self.straight_sections is not None else self.pipe_section_m is not None
