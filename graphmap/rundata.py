"""The in-memory form of a run directory (one survey pass). Loaded and written by
``graphmap.io``; produced in memory by ``graphmap.sim``.

All times are seconds on one clock; arrays are numpy, SI units, frames in names.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphmap.config import RunConfig


@dataclass(frozen=True)
class ImuData:
    """imu.csv, already rotated into the FRD body frame."""

    t_s: np.ndarray  # (N,)
    omega_b_rad_per_s: np.ndarray  # (N, 3) angular rate omega_ib_b
    f_b_m_per_s2: np.ndarray  # (N, 3) specific force


@dataclass(frozen=True)
class OdometerData:
    """odometer.csv: cumulative pulse counts."""

    t_s: np.ndarray  # (M,)
    count: np.ndarray  # (M,) int64, never decreasing
    count2: np.ndarray | None = None  # second wheel, when present


@dataclass(frozen=True)
class GnssFix:
    """One gnss.csv row: a surveyed position of the GNSS point (see RunConfig.gnss)."""

    name: str  # "entry", "exit", or a control point's name
    lat_deg: float
    lon_deg: float
    h_m: float
    sigma_enu_m: np.ndarray  # (3,) sigma_e, sigma_n, sigma_u
    t_s: float | None = None  # instant of the occupation, when given
    chainage_m: float | None = None  # chainage of a control point, when given instead of t


@dataclass(frozen=True)
class Markers:
    """markers.csv: times at which known chainages were passed (rope marks)."""

    t_s: np.ndarray
    chainage_m: np.ndarray


@dataclass(frozen=True)
class TruthCentreline:
    """truth.csv: the surveyed centreline."""

    chainage_m: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    h_m: np.ndarray


@dataclass(frozen=True)
class TruthTrajectory:
    """truth_trajectory.csv (simulated runs): the IMU's true motion."""

    t_s: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    h_m: np.ndarray
    v_ned_m_per_s: np.ndarray  # (N, 3) vn, ve, vd
    rph_rad: np.ndarray  # (N, 3) roll, pitch, heading of FRD body w.r.t. NED


@dataclass(frozen=True)
class SimulationTruth:
    """What only a simulator knows (written to ``sim_truth.yaml``): the true sensor errors."""

    odometer_scale_error: float  # total k, measured = (1 + k) * true
    mount_pitch_rad: float
    mount_heading_rad: float
    gyro_bias_turn_on_rad_per_s: np.ndarray  # (3,)
    accel_bias_turn_on_m_per_s2: np.ndarray  # (3,)
    slips_s: tuple[tuple[float, float], ...]
    stationary_s: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class GroundSurface:
    """surface.csv: ground points over the route (e.g. a GNSS walk), for the depth of cover."""

    lat_deg: np.ndarray
    lon_deg: np.ndarray
    h_m: np.ndarray  # ellipsoidal, as gnss.csv
    sigma_u_m: np.ndarray | None = None  # 1-sigma of h, when given


@dataclass(frozen=True)
class Run:
    config: RunConfig
    imu: ImuData
    odometer: OdometerData
    gnss: tuple[GnssFix, ...]
    markers: Markers | None = None
    truth: TruthCentreline | None = None
    truth_trajectory: TruthTrajectory | None = None
    sim_truth: SimulationTruth | None = None
    directory: Path | None = None  # where it was loaded from, if anywhere
    findings: tuple = ()  # plausibility warnings at load (graphmap.plausibility.Finding)
    surface: GroundSurface | None = None  # surface.csv, when the run directory has one

    def fix(self, name: str) -> GnssFix:
        for f in self.gnss:
            if f.name == name:
                return f
        raise KeyError(f"run has no GNSS fix named {name!r}")
