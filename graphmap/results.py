"""Typed estimator results: what every method (EKF or factor graph) returns, and
what evaluation, plots and reports consume.

Positions are of the IMU (the probe is centred in the pipe by its wheel sets, so
the IMU track is the centreline), in the run's local ENU frame ``n``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphmap.geodesy import LocalFrame


@dataclass(frozen=True)
class OdometerCalibration:
    """Estimated odometer calibration (k: measured = (1 + k) * true), with 1-sigma."""

    scale_error: float
    mount_pitch_rad: float
    mount_heading_rad: float
    scale_error_sigma: float | None = None
    mount_pitch_sigma_rad: float | None = None
    mount_heading_sigma_rad: float | None = None


@dataclass(frozen=True)
class RobustWeights:
    """Final weight (0 rejected .. 1 full) of each odometer measurement/factor."""

    t_s: np.ndarray  # (K,) time of each odometer measurement (window centre)
    weight: np.ndarray  # (K,)


@dataclass(frozen=True)
class TrajectoryEstimate:
    method: str
    frame: LocalFrame
    t_s: np.ndarray  # (N,) output epochs (at least 10 Hz / every 0.1 m of chainage)
    p_n_m: np.ndarray  # (N, 3) IMU position, ENU
    v_n_m_per_s: np.ndarray  # (N, 3)
    R_nb: np.ndarray  # (N, 3, 3) ENU <- FRD body
    sigma_p_n_m: np.ndarray | None = None  # (N, 3) 1-sigma of p_n (e, n, u), if the method has it
    calibration: OdometerCalibration | None = None
    robust_weights: RobustWeights | None = None
    stationary_s: tuple[tuple[float, float], ...] = ()  # still windows used
    runtime_s: float = 0.0  # wall time of the estimation itself
    notes: tuple[str, ...] = ()  # human-readable remarks for the report
