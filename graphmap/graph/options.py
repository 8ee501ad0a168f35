"""Options of the factor-graph smoother (``GraphOptions``): every field documented,
units in the names. ``GraphOptions.from_dict`` reads them from a config mapping
and rejects unknown keys."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from graphmap.yamlconf import options_from_mapping
from graphmap.solvers.lm import LMSettings

KERNELS = ("none", "huber", "tukey")
QUANTISATION = ("state", "white", "none")
DEG = math.pi / 180.0
DEFAULT_SCALE_ERROR_SIGMA = 0.05
"""Prior sigma of k when neither the options nor run.yaml state one (see GraphOptions)."""


@dataclass(frozen=True)
class GraphOptions:
    # --- keyframes and output ------------------------------------------------------
    keyframe_interval_s: float = 1.0
    """Time between keyframes (rounded to whole IMU samples). Each keyframe carries
    pose, velocity and IMU bias; IMU and odometer factors span one interval.
    Measured (6 seeds with the slip, default pipe factors, sample_runs/benchmarks/
    fg_keyframes.md): median max error horizontal / vertical 0.029 / 0.020 m at 0.5 s
    (estimate 2.5 s), 0.035 / 0.020 m at 1 s (1.4 s), 0.048 / 0.022 m at 2 s (0.8 s);
    1 s is the default: within 6 mm of 0.5 s at half the work."""
    output_interval_s: float = 0.01
    """Spacing of the output epochs; 0.01 = every IMU sample at 100 Hz. Between
    keyframes the state is predicted with the IMU from the keyframe before."""

    imu_samples: str = "instant"
    """What an IMU sample is: "instant" (the value at its time stamp; graphmap.sim) - the
    mean of consecutive samples is held between them; "average" (the mean over the
    preceding sample interval, integrating IMUs) - held as is."""

    # --- odometer ------------------------------------------------------------------
    odometer_kernel: str = "tukey"
    """Robust kernel of the distance-increment factors: none, huber or tukey
    (``noiseModel.Robust``, Scalar reweighting). Tukey rejects a slip outright; Huber
    only caps its influence (a 6 s slip then leaks into the scale)."""
    odometer_kernel_threshold: float = 4.685
    """Kernel threshold in sigmas of the whitened residual (Tukey c; Huber k)."""
    warm_start_kernel: str = "huber"
    """Kernel of a first, convex solve whose result starts the final one (none: skip
    it). Tukey's loss is flat beyond c, so it needs a start near the answer."""
    warm_start_kernel_threshold: float = 1.345
    odometer_quantisation: str = "state"
    """How pulse quantisation enters. A count is the floor of the travelled distance
    over metres_per_pulse. "state": a variable per keyframe holds the fraction of a
    pulse not yet counted (prior uniform -> mean mpp/2, sigma mpp/sqrt(12)), shared by
    the increments on either side, so the pulses of a whole pass are exact to a pulse
    (measured: the scale error is then observed to ~0.05 %, against ~0.4 % with
    "white"). "white": independent increments, variance mpp^2/6 each (difference of
    two uniform fractions). "none": ignored."""
    quantisation_prior_sigma_scale: float = 1.0
    """Multiplies the quantisation states' prior sigma mpp / sqrt(12) (the moment-matched
    Gaussian of the uniform fraction). It is what limits a noiseless run (measured,
    simulate(ideal=True), seed 1: 17 mm horizontal / 1.4 mm vertical at 1; with it at
    1000 - the increments then carry no information - 0.5 mm / 0.03 mm: every other
    factor is exact at the true states to < 0.1 mm). Keep 1 for real data."""
    odometer_distance_noise_m_per_rts: float | None = None
    """White wheel-distance noise density [m / sqrt(s)]: adds density^2 * interval
    to the distance variance. None: run.yaml odometer.velocity_noise_m_per_s x
    sqrt(0.01 s) (that noise white at 100 Hz)."""
    odometer_imu_noise_floor: bool = True
    """Add to each increment's variance what the IMU's white noise puts into the predicted
    wheel displacement over the interval (accelerometer q_a^2 T^3 / 3, gyro through the
    tilt of gravity g^2 q_g^2 T^5 / 20; the factor sees the IMU only from keyframe i):
    2.1 -> 2.4 mm per 1 s with the thesis IMU. (It did not change the ~0.8 sound increments
    per run that were rejected: their cause was the quantisation guess, fixed in
    GraphBuilder.quantisation_guess. At the true states of a simulated run the increments
    still scatter 1.6-1.9 sigma RMS, from the simulated IMU scale-factor and misalignment
    errors that run.yaml's IMU model does not describe; the quantisation states absorb it.)"""
    nonholonomic_sigma_m_per_s: float = 0.003
    """Sideways / vertical velocity of the IMU point in the odometer frame (1-sigma, a
    probe centred in a pipe); the displacement sigma over an interval is this x the
    interval. A probe's axis tilts against the pipe's within its play (the simulator's
    ``hand_pull.probe_tilt_deg``): 0.2 deg at 0.3 m/s is ~1 mm/s sideways, correlated
    over ~10 s, i.e. ~3 mm/s per independent 1 s interval. The earlier 0.01 threw away
    what the constraint says about the mount angles: on the 400 m field pass with the
    roll drifting 45 deg, a mount-heading error becomes a tilt: max height error on seeds
    1 / 2 / 3 was 0.059 / 0.070 / 0.446 m at 0.01, 0.033 / 0.030 m at 0.003 and 0.026 m
    (seed 3) at 0.002 (sample_runs/benchmarks/height_field.md)."""
    nonholonomic_point: str = "imu"
    """Which point has no sideways/vertical motion in the odometer frame (x_o = R_bo e_x,
    the mount angles being states): "imu" - the IMU point (the probe moves along its
    odometer axis with the IMU on that axis, the IMU's own x leaning by the mount angles:
    graphmap.sim, thesis Eq. 5.53, the EKF's default); "wheel" - the wheel contact (the
    thesis' Eq. 5.41 vehicle-frame form; in a bend the contact's omega x lever is then
    wrongly constrained: 0.1 m per second in the simulated joints)."""
    nonholonomic_kernel: str = "huber"
    nonholonomic_kernel_threshold: float = 3.0

    # --- calibration prior ------------------------------------------------------------
    scale_error_sigma: float | None = None
    """1-sigma of the prior on the odometer scale error k about run.yaml
    odometer.scale_error. None (default): run.yaml's odometer.scale_error_sigma when it
    states one, else DEFAULT_SCALE_ERROR_SIGMA (5 %, weakly informative): in the field
    the stated calibration is a nominal metres_per_pulse, a worn tyre or a calibration
    from another pipe, a few per cent off (the thesis's wheel read 1.3 % long against
    its manual, the real car logs 3.3 %), and the pass's own end fixes determine k far
    better (0.1-0.2 % on 30-60 m). A tight prior that is wrong is not overruled: with
    0.5 % and run.yaml 6 % off, k stayed 5 % off and a 60 m bore came out 1.6 m wrong
    (field notes; scripts/benchmark_calibration.py)."""
    mount_pitch_sigma_rad: float = 1.0 * DEG
    mount_heading_sigma_rad: float = 1.0 * DEG

    # --- IMU ---------------------------------------------------------------------------
    gravity_correction: bool = True
    """Use normal gravity at each point (its tilt from the origin's vertical, 5e-6 rad
    per 30 m, and its height change) instead of the origin's: the difference is added
    to the specific force along the initial track. Without it a noiseless 30 m run
    errs by ~3 cm."""
    imu_noise_scale: float = 1.0
    """Multiplies run.yaml's IMU white-noise densities (1: as declared; small values
    model a noiseless IMU, e.g. a simulator's ideal=True run)."""
    bias_model: str = "random-walk"
    """How the IMU bias may change during the pass. ``gauss-markov``: a turn-on constant
    (prior: ``*_bias_prior_sigma_*``) plus an in-run first-order Gauss-Markov part of
    run.yaml's stationary sigmas (``*_bias_instability_*``) and ``bias_correlation_time_s``
    (``graphmap.factors.bias``; the in-run part stays within its sigma however long the
    pass). ``random-walk``: gtsam's CombinedImuFactor, a random walk of the Gauss-Markov's
    short-term density s sqrt(2 / tau), unbounded (5.4 x s after 1463 s at tau 100 s).
    random-walk stays the default: on the passes measured the Gauss-Markov model moved
    the errors by less than their seed-to-seed spread, and it makes fg-isam2's updates
    ~1.7x slower (the chained turn-on bias: 6 more states per keyframe); see
    sample_runs/benchmarks/height_field.md."""
    bias_random_walk_scale: float = 1.0
    """Multiplies the in-run bias sigmas derived from run.yaml: the Gauss-Markov's
    stationary sigmas, or (random-walk model) the random walk's density s sqrt(2 / tau)."""
    imu_integration_sigma_m_per_s_rthz: float = 1e-4
    """gtsam's integration uncertainty (continuous-time, position)."""
    accel_bias_prior_sigma_m_per_s2: float = 0.01
    """Prior on the first keyframe's accelerometer bias (zero mean). Loose: run.yaml
    gives the in-run instability, not the turn-on bias; the still periods observe it."""
    gyro_bias_prior_sigma_rad_per_s: float = 0.1 * DEG
    """Prior on the first gyro bias, about the coarse-alignment estimate (loose;
    the still periods re-observe it)."""
    attitude_prior_sigma_scale: float = 10.0
    """First-keyframe attitude prior: coarse-alignment level / heading sigmas times
    this (weak: the same data observe them inside the graph). <= 0 disables it."""

    # --- still periods and GNSS ----------------------------------------------------------
    stationary_margin_s: float = 0.5
    """Keyframes closer than this to either end of a still window get no still factors."""
    zero_velocity_sigma_m_per_s: float = 1e-3
    no_motion_sigma_rad: float = 1e-4
    """No-motion factor between consecutive still keyframes: rotation sigma."""
    no_motion_sigma_m: float = 1e-3
    """... and translation sigma."""

    # --- pipe geometry (graphmap.graph.pipefactors; added after a first solve) ---------
    straight_sections: bool = True
    """Where the pipe is laid as straight lengths (run.yaml ``straight_sections: true``,
    or ``pipe_section_m`` given), detect straight sections on the first solution
    (graphmap.graph.sections), constrain every keyframe inside one onto the line through
    its first and last keyframe, and re-solve. On a pipe not stated to be straight
    lengths (a bore) nothing is detected: its short zero-curvature stretches look
    straight to the detector (measured on configs/curved_400m.yaml: 14 false sections,
    max horizontal 8.5 m and RMS(err/sigma) 7 with them, 4.6 m and 1.7 without).
    False: never."""
    straight_sigma_m: float = 0.005
    """1-sigma of a keyframe's offset from its section's line (pipe straightness and
    the probe's play in the pipe)."""
    straight_direction_sigma_rad: float = 0.05 * DEG
    """1-sigma of the angle between the probe's axis of travel (the odometer axis, with
    the mount angles estimated) and its section's line, at every keyframe of the
    section; <= 0: no axis factors (the line factors only)."""
    straight_kernel: str = "tukey"
    """Robust kernel of the straight-section factors (Block reweighting: a point far
    off the line, e.g. a section wrongly laid over a bend, is rejected as a whole)."""
    straight_kernel_threshold: float = 4.685
    section_max_curvature_rad_per_m: float = 0.3 * DEG
    """Straight candidates: curvature of the estimated track (over 1 m) below this."""
    section_min_length_m: float = 3.0
    """... at least this long after trimming 0.3 m of bend tails at each end."""
    section_max_turn_rad: float = 0.5 * DEG
    """... and turning by less than this between their first and last metre."""
    joints: bool = True
    """With run.yaml pipe_section_m: detected joints a whole number of pipe lengths
    apart are chainage checkpoints; the track's arc length between them is constrained to
    that length (calibrates the odometer scale without the GNSS ends). The joints are
    found as joint_events says (the reference simulation has bends at its joints and no
    jolts; configs/straight_joints.yaml has jolts and no bends)."""
    joint_events: str = "auto"
    """Where the joints come from: "shocks" (the jolts of the wheel sets crossing the
    sockets, graphmap.shocks; they find joints on straight runs), "bends" (consecutive
    bends a whole number of pipe lengths apart), or "auto" (shocks where at least two
    pair up, else bends)."""
    shock_min_peak_m_per_s2: float = 1.0
    """A shock is a lateral/vertical jolt of at least this (and 10x the noise level)."""
    joint_sigma_m: float = 0.01
    """1-sigma of the arc length between two joints (joint location on the estimate)."""
    joint_kernel: str = "tukey"
    joint_kernel_threshold: float = 4.685
    joint_polyline_tolerance_m: float = 0.001
    """The arc between two joints is the polyline through the keyframes that stand more
    than this off the chord of their neighbours on the first solution (straights need
    only their ends; the length the thinning cuts off is added back)."""
    joint_min_bend_rad: float = 2.0 * DEG
    """A bend (curvature above 2 deg/m) counts when it turns the track by at least this."""
    control_points: bool = True
    """Use gnss.csv fixes other than entry/exit: with a time t, as a fix of the GNSS point
    at t (interpolated from the keyframe before with the IMU); with only a chainage,
    at the instant the first solution passed that chainage (added with the pipe
    factors). False: entry and exit only."""

    # --- two passes (graphmap.graph.twoway.estimate_two_way) ------------------------------
    two_way_sigma_m: float = 0.005
    """1-sigma of a keyframe's distance from the other pass's track at the same chainage
    (across the pipe only; Tukey, Block reweighting)."""
    two_way_gate_m: float = 0.3
    """Associations farther than this from the other track (single-pass solutions) are
    not made."""
    two_way_max_turn_rad: float = 2.0 * DEG
    """... nor where the other track turns by more than this between its chords (bends:
    a 0.3 m chord there is not the pipe)."""

    # --- uncertainty and solver ---------------------------------------------------------
    marginals: bool = True
    """Compute marginal covariances (sigma_p_n_m, calibration sigmas)."""
    heading_modes: bool = True
    """After the solve, search the heading-drift modes of a pass fixed only at its two
    ends (``graphmap.graph.modes``): tracks that meet both fixes with the heading turned
    by a + b t (a constant gyro-bias error b), often the solution's bow mirrored about
    the chord. The graph is re-solved from each and the lowest cost kept; when another
    mode is within 3 in cost (likelihood ratio 20) the verdict says the plan is
    ambiguous, and the modes' spread is added to the position sigma. 1 km pipe, seeds 1
    and 4, k known: 54 / 58 m -> 8.1 / 3.0 m (the solve had settled in the mirrored
    mode). False: keep the solve's own solution."""
    lm_max_iterations: int = 50
    lm_lambda_initial: float = 1e-4
    lm_lambda_factor: float = 10.0
    lm_lambda_min: float = 1e-8
    lm_lambda_max: float = 1e8
    lm_relative_error_tol: float = 1e-6
    lm_absolute_error_tol: float = 1e-4
    lm_error_tol_per_keyframe: float = 1e-4
    """Stop when an accepted step lowers the error (0.5 chi^2) by less than this times the
    number of keyframes (or lm_absolute_error_tol, whichever is larger): a per-variable
    tolerance, so long runs are not iterated for decreases far below their noise
    (30 m: 0.016; 1 km: 0.34). Measured on the 30 m run: 19 -> 14 LM iterations over the
    three stages, estimate() 1.5 -> 1.1 s, the track unchanged to 0.01 mm."""

    def __post_init__(self) -> None:
        for name in ("odometer_kernel", "warm_start_kernel", "nonholonomic_kernel", "straight_kernel",
                     "joint_kernel"):
            if getattr(self, name) not in KERNELS:
                raise ValueError(f"{name}: {getattr(self, name)!r} is not one of {', '.join(KERNELS)}")
        if self.odometer_quantisation not in QUANTISATION:
            raise ValueError(f"odometer_quantisation: {self.odometer_quantisation!r} is not one of "
                             f"{', '.join(QUANTISATION)}")
        if self.imu_samples not in ("instant", "average"):
            raise ValueError(f"imu_samples: {self.imu_samples!r} is not instant or average")
        if self.bias_model not in ("gauss-markov", "random-walk"):
            raise ValueError(f"bias_model: {self.bias_model!r} is not gauss-markov or random-walk")
        if self.joint_events not in ("auto", "shocks", "bends"):
            raise ValueError(f"joint_events: {self.joint_events!r} is not auto, shocks or bends")
        if self.nonholonomic_point not in ("imu", "wheel"):
            raise ValueError(f"nonholonomic_point: {self.nonholonomic_point!r} is not imu or wheel")
        if not self.keyframe_interval_s > 0:
            raise ValueError("keyframe_interval_s must be positive")
        if not self.output_interval_s > 0:
            raise ValueError("output_interval_s must be positive")

    def lm_settings(self, n_keyframes: int = 0) -> LMSettings:
        return LMSettings(max_iterations=self.lm_max_iterations, lambda_initial=self.lm_lambda_initial,
                          lambda_factor=self.lm_lambda_factor, lambda_min=self.lm_lambda_min,
                          lambda_max=self.lm_lambda_max, relative_error_tol=self.lm_relative_error_tol,
                          absolute_error_tol=max(self.lm_absolute_error_tol,
                                                 self.lm_error_tol_per_keyframe * n_keyframes))

    def scale_error_prior_sigma(self, stated_sigma: float | None) -> float:
        """The prior sigma of k in force: this option, else run.yaml's
        ``odometer.scale_error_sigma`` (``stated_sigma``), else DEFAULT_SCALE_ERROR_SIGMA."""
        if self.scale_error_sigma is not None:
            return float(self.scale_error_sigma)
        return float(stated_sigma) if stated_sigma is not None else DEFAULT_SCALE_ERROR_SIGMA

    def calibration_prior(self, stated_k: float, stated_sigma: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Mean and sigma of the prior on cal = [k, mount pitch, mount heading]: run.yaml's
        calibration (``odometer.scale_error`` and its ``scale_error_sigma``), mounts about zero."""
        return (np.array([float(stated_k), 0.0, 0.0]),
                np.array([self.scale_error_prior_sigma(stated_sigma), self.mount_pitch_sigma_rad,
                          self.mount_heading_sigma_rad]))

    def with_(self, **changes) -> "GraphOptions":
        return replace(self, **changes)

    @classmethod
    def from_dict(cls, d: dict | None, path: str | Path | None = None) -> "GraphOptions":
        """Options from a mapping (e.g. the ``fg`` section of a config file). Unknown keys
        and ill-typed values raise ``InputError`` naming ``path``."""
        return options_from_mapping(cls, d, path, "factor-graph")
