"""Options of the online estimator (``OnlineOptions``, method ``fg-isam2``): every field
documented, units in the names. The factor graph itself is the batch's
(``graphmap.graph.GraphOptions``); these options only say how iSAM2 solves it as
the run streams in. ``OnlineOptions.from_dict`` rejects unknown keys."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from graphmap.yamlconf import options_from_mapping

HEADINGS = ("alignment", "given")
FACTORIZATIONS = ("CHOLESKY", "QR")


@dataclass(frozen=True)
class OnlineOptions:
    # --- relinearisation -------------------------------------------------------------
    relinearize_rot_rad: float = 1e-3
    """iSAM2 relinearises a variable when its delta exceeds the threshold of its letter,
    and a robust (Tukey) factor is weighted at its linearisation point, so the
    thresholds bound how far a weight can lag. Attitude part of X [rad]: 1e-3 rad
    tilts the gravity term of a 1 s odometer increment by ~5 mm only through roll and
    pitch, which the IMU holds to 1e-4; the heading, which drifts with every update
    until the exit fix, leaves it unchanged. Measured: 2e-4 relinearises every
    variable at every update (5x the work) for the same answer."""
    relinearize_pos_m: float = 0.1
    """Position part of X [m]: the factors are linear in position given the attitude."""
    relinearize_vel_m_per_s: float = 1e-3
    """V [m/s]: 1 mm/s moves a 1 s increment by 1 mm, half its sigma (measured: 1e-2
    lets stale Tukey weights bend the final answer by 3.5 cm)."""
    relinearize_bias: float = 1e-3
    """B and the turn-on bias T (accelerometer [m/s^2] and gyro [rad/s] alike): gtsam's IMU
    factor corrects bias changes to first order itself, the odometer factors and the bias
    process are linear in the bias."""
    relinearize_calibration: float = 2e-3
    """C = [k, mount pitch, mount heading]: one variable in every odometer factor, so
    relinearising it relinearises the whole graph. 2e-3 moves a 0.5 m increment by 1 mm
    through k (0.4 sigma) and the non-holonomic rows by 1 mm of their 10 mm."""
    relinearize_pulse_fraction_m: float = 1e-3
    """Q (pulse fraction [m]): linear in the factor, but the robust weight is taken at the
    linearisation point, so a stale Q is a stale weight (measured: 1e-2 let Tukey reject
    a dozen sound increments on the reference pipe)."""
    relinearize_window_s: float = 10.0
    """Keyframes older than this (behind the newest) are held at their linearisation point
    (iSAM2 noRelinKeys) during the pull: the heading of the whole plan drifts by mrad
    from update to update until the exit fix, and would relinearise every keyframe at
    once (1 km: 200-350 ms updates, growing with the length). The factors are
    heading-invariant, so the delta carries the change; the updates after a GNSS fix
    and the final relinearisation release them all."""
    chronological_ordering: bool = True
    """Give iSAM2 the elimination order (ISAM2UpdateParams.constrainedKeys): keyframes in
    time order, C last. Without it iSAM2 orders each re-eliminated part by COLAMD with
    only the new keys constrained last, which eliminated long stretches of the chain from
    the newest end backwards: the newest keyframe then sat in the separator of every
    clique of the stretch, and relinearising it (every update) re-eliminated all of it
    (1 km: 1300 variables per update at 450 m, growing with the chainage)."""
    calibration_chain: bool = True
    """Odometer calibration as one variable per keyframe, C(i) = C(i+1) to 1e-6 of its prior
    sigma (StreamingBuilder), instead of the batch's single C; the final relinearisation
    goes back to the single C (fg-batch's graph). A single C is in every odometer factor,
    so in iSAM2 it sits in every clique's separator, and the back-substitution after each
    update (which re-eliminates C with the newest keyframe) reaches every clique (1 km: 5.5
    ms of 26 ms per update at 900 m, growing with the chainage)."""
    marginalize_frozen: bool = True
    """Marginalise the frozen keyframes (older than relinearize_window_s, less one) out of
    iSAM2 (ISAM2.marginalizeLeaves; with chronological_ordering they are the tree's
    leaves), keeping their factors and last estimate in Python: iSAM2 then holds only the
    recent stretch, and its relinearisation check no longer walks the whole pass. A GNSS
    fix on a marginalised keyframe, the exit fix (heading snap) and the final estimate
    first rebuild iSAM2 from every kept factor (the whole pass again), so the final
    relinearisation is unchanged."""
    relinearize_skip: int = 1
    """Check for relinearisation every this many updates (1: every keyframe)."""
    factorization: str = "QR"
    """iSAM2 factorisation: QR, or CHOLESKY (faster, but measured to raise
    IndeterminantLinearSystem on valid runs: in the exit's still window, where zero
    velocity, no-motion and the bias random walk give information 1e6..1e10 beside a
    heading known to degrees; a failed Cholesky update is retried once with iSAM2
    rebuilt on QR)."""
    wildfire_threshold: float = 1.0
    """Gauss-Newton wildfire threshold of the partial back-substitution: below it a change of a
    separator's delta is not propagated to the cliques beneath. The live view needs only the
    newest keyframes (in the re-eliminated top of the tree); the final estimate back-substitutes
    in full. Until the exit fix every update turns the whole plan by a little (heading drift),
    so at 1e-3 each update back-substituted the whole pass. Measured (seed 1, final estimate
    identical): 0.3-scaled 1 km pipe median update 9 -> 33 ms over 300 m at 1e-3, 5 -> 15 ms at
    1.0 (a busy machine: indicative). The growth that remained on the full 1 km came from the tree's
    shape (see chronological_ordering and calibration_chain; sample_runs/benchmarks/online_benchmark.md)."""

    slip_gate_sigma: float = 5.0
    """A new odometer increment whose misfit to the IMU prediction is within this many
    predicted sigmas (newest velocity, jitter, pulse) starts with its pulse fraction
    fitted to it (the factor enters with full weight); beyond it (a slip) it starts
    with its misfit and the robust kernel rejects it (see StreamingBuilder.predicted_values)."""

    slip_gate_speed_sigma_m_per_s: float = 0.03
    """Cap on the speed sigma in that gate: during a slip the velocity is IMU-only and
    its sigma grows; uncapped, the gate would soon let a frozen count in (the slip
    fitted as a stop)."""

    # --- GNSS fixes and the end of the run ---------------------------------------------
    fix_iterations: int = 3
    """Extra iSAM2 updates (without new factors) right after a GNSS fix enters, so the
    snap to the fix is relinearised at once (counted in that keyframe's update time)."""
    final_relinearisation: bool = True
    """After the last keyframe, Gauss-Newton over the whole graph: iSAM2 rebuilt at its own
    estimate (every factor relinearised, robust weights re-evaluated) until the keyframes
    move less than final_tolerance_m (off: the last incremental estimate, which matches
    fg-batch to ~1 mm without fg-batch's pipe factors, measured)."""
    final_max_iterations: int = 10
    final_tolerance_m: float = 1e-4
    """Largest keyframe position step [m] that ends the final iterations."""
    final_marginals: bool = True
    """Marginal position sigmas of every keyframe in the final estimate (as fg-batch)."""

    reanchor_heading_deg: float = 3.0
    """When the exit fix arrives and the live plan's entry->exit chord misses the fixes'
    bearing by more than this, the whole estimate is rotated about the entry onto it
    and iSAM2 rebuilt there (one batch-sized update) instead of snapping by
    Gauss-Newton steps (which, from tens of degrees, relinearise the Tukey odometer
    factors where they reject, for good)."""

    # --- initial heading ---------------------------------------------------------------
    heading: str = "alignment"
    """Where the initial heading comes from: "alignment" - graphmap.alignment's coarse
    alignment (the bearing of the entry->exit chord matched by dead reckoning: it needs
    the exit point's position, i.e. a pipe whose ends are known before the pull; the
    exit fix's prior itself still enters only when the probe arrives, and fg-batch uses
    the same alignment); "given" - initial_heading_deg with heading_sigma_deg (an
    unknown heading: the plan position is then a shape rotated about the entry until
    the exit fix fixes it). Roll, pitch and gyro bias come from the first still period
    either way."""
    initial_heading_deg: float = 0.0
    """Heading (clockwise from north) of the body x axis at the end of the first still
    period, for heading = "given"."""
    heading_sigma_deg: float = 180.0
    """1-sigma of that heading for heading = "given" (the attitude prior's heading sigma;
    GraphOptions.attitude_prior_sigma_scale is not applied to it)."""

    attitude_prior_sigma_scale: float = 1.0
    """Replaces GraphOptions.attitude_prior_sigma_scale online (fg-batch: 10, a prior the
    exit fix overrides). Until the exit fix the heading is known only from this prior
    and, nonlinearly, from the Earth rate the still periods see; at 50 deg the
    Gauss-Newton steps of iSAM2 swing the whole plan by metres from one update to the
    next in the exit's still window (measured), at the alignment's own 5 deg they do
    not. Its pull on the final answer against the exit fix is ~(1 mrad / 5 deg)^2:
    below 0.1 mm."""

    # --- live output ----------------------------------------------------------------------
    weight_window_s: float = 10.0
    """robust_weight_min of a live estimate: the lowest odometer weight (at the current
    estimate) over the increments of this last stretch of time."""
    realtime: bool = False
    """Replay at the speed of the recording (a live pull); default as fast as possible."""

    def __post_init__(self) -> None:
        if self.heading not in HEADINGS:
            raise ValueError(f"heading: {self.heading!r} is not one of {', '.join(HEADINGS)}")
        if self.factorization not in FACTORIZATIONS:
            raise ValueError(f"factorization: {self.factorization!r} is not one of {', '.join(FACTORIZATIONS)}")
        for name in ("relinearize_rot_rad", "relinearize_pos_m", "relinearize_vel_m_per_s", "relinearize_bias",
                     "relinearize_calibration", "relinearize_pulse_fraction_m", "relinearize_window_s",
                     "wildfire_threshold", "slip_gate_sigma", "slip_gate_speed_sigma_m_per_s",
                     "final_tolerance_m", "reanchor_heading_deg", "heading_sigma_deg",
                     "attitude_prior_sigma_scale", "weight_window_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive")
        for name in ("relinearize_skip", "final_max_iterations"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1")
        if self.fix_iterations < 0:
            raise ValueError("fix_iterations must not be negative")

    def with_(self, **changes) -> "OnlineOptions":
        return replace(self, **changes)

    @classmethod
    def from_dict(cls, d: dict | None, path: str | Path | None = None) -> "OnlineOptions":
        """Options from a mapping (e.g. the ``online`` section of a config file). Unknown
        keys and ill-typed values raise ``InputError`` naming ``path``."""
        return options_from_mapping(cls, d, path, "online")
