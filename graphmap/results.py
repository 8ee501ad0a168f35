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
    stated_scale_error: float | None = None  # run.yaml's k, the prior's mean (None: the method has no prior on k)
    stated_scale_error_sigma: float | None = None  # the prior's sigma in force (run.yaml's or the default)


@dataclass(frozen=True)
class RobustWeights:
    """Final weight (0 rejected .. 1 full) of each odometer measurement/factor."""

    t_s: np.ndarray  # (K,) time of each odometer measurement (window centre)
    weight: np.ndarray  # (K,)


@dataclass(frozen=True)
class FactorGroupFit:
    """Fit of one kind of factor in the final graph (``graphmap.integrity``): residuals
    whitened with the base (un-robustified) noise model."""

    name: str  # "imu", "odometer", "non-holonomic", "zero-velocity", "no-motion", "gnss", "pipe", priors ...
    rows: int
    rejected_rows: int  # rows the robust kernel weighted below 0.5 (left out of chi2)
    chi2: float  # sum of squared whitened residuals of the accepted rows
    max_abs_residual: float  # largest accepted |whitened residual|
    worst_t_s: float | None = None  # time of the factor holding it, where it has one


@dataclass(frozen=True)
class FixCheck:
    """A GNSS fix against the adjustment: residual (estimate - fix, e/n/u), its redundancy
    number r = Q_ee / Q_ll per axis (0: the fix is absorbed, nothing checks it), and the
    normalised residual w = e / sqrt(Q_ee) where r is large enough to test (else None)."""

    name: str
    residual_enu_m: tuple[float, float, float]
    redundancy_enu: tuple[float, float, float] | None = None
    w_enu: tuple[float | None, float | None, float | None] | None = None


@dataclass(frozen=True)
class SlipCheck:
    """The odometer increments the robust kernel rejected, judged as wheel slip."""

    rejected_increments: int
    longest_span_s: float  # longest run of consecutive rejected increments
    rejected_distance_m: float  # distance the estimate moved over the rejected increments
    odometer_distance_m: float  # distance the odometer counted over the whole pass
    counted_while_rejected_m: float  # odometer count inside rejected spans (a slipping wheel counts ~0)
    counted_more_m: float  # rejected increments where the odometer counted more than the estimate moved


@dataclass(frozen=True)
class PriorCheck:
    """An estimated calibration against its prior: w = (estimate - prior) / sqrt(sigma_prior^2
    - sigma_posterior^2) (the prior's residual normalised by its own redundancy)."""

    name: str
    estimate: float
    prior: float
    prior_sigma: float
    w: float


@dataclass(frozen=True)
class Quality:
    """The adjustment's self-test (``graphmap.integrity``): verdict PASS / WARN / FAIL and
    why, with the statistics it rests on. ``variance_factor`` s0^2 = chi2 / dof over the
    accepted rows (dof = accepted rows - state dimensions); ``chi2_limit`` its upper
    test bound."""

    verdict: str  # "PASS", "WARN" or "FAIL"
    reasons: tuple[str, ...] = ()
    variance_factor: float | None = None
    chi2: float | None = None
    dof: int | None = None
    chi2_limit: float | None = None
    rejected_rows: int = 0
    groups: tuple[FactorGroupFit, ...] = ()
    fixes: tuple[FixCheck, ...] = ()
    slip: SlipCheck | None = None
    calibration: tuple[PriorCheck, ...] = ()
    converged: bool | None = None
    notes: tuple[str, ...] = ()  # what was not (or could not be) checked

    def line(self, max_reasons: int = 2) -> str:
        """One console line: ``quality: WARN: reason; reason (+N more in the report)``."""
        if not self.reasons:
            return f"quality: {self.verdict}"
        more = len(self.reasons) - max_reasons
        return (f"quality: {self.verdict}: {'; '.join(self.reasons[:max_reasons])}"
                + (f" (+{more} more in the report)" if more > 0 else ""))


@dataclass(frozen=True)
class JointPositionCovariance:
    """The smoother's joint posterior of neighbouring keyframe positions (factor graph,
    ``graphmap.graph.joint``), what bend radius sigma needs (``graphmap.asbuilt``):
    ``cov_m2[k, d] = Cov(p_k, p_{k+d})`` in ``n`` (3 x 3, e/n/u), d = 0 .. band; blocks past
    the last keyframe are zero. Pairs further apart than ``band`` keyframes are not kept."""

    t_s: np.ndarray  # (K,) keyframe times
    p_n_m: np.ndarray  # (K, 3) keyframe positions
    cov_m2: np.ndarray  # (K, band + 1, 3, 3)

    @property
    def band(self) -> int:
        return int(self.cov_m2.shape[1]) - 1

    def cov(self, i: int, j: int) -> np.ndarray:
        """Cov(p_i, p_j) (3 x 3); KeyError beyond the band."""
        if abs(i - j) > self.band:
            raise KeyError(f"keyframes {i} and {j} are more than {self.band} apart")
        return self.cov_m2[i, j - i] if j >= i else self.cov_m2[j, i - j].T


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
    quality: Quality | None = None  # the adjustment's self-test (graphmap.integrity)
    joint_position_cov: JointPositionCovariance | None = None  # neighbouring keyframes' joint posterior (FG only)
