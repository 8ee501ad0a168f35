"""Tuning of the EKF family: one frozen dataclass, SI units inside.

Defaults are the thesis tuning (Section 6.2.3, 6.2.4.2, 6.2.5 and the appendix
listing) except where a field says otherwise. ``EkfOptions.from_dict`` reads
the user-facing keys, which carry their units in their names (``KEYS`` below:
``initial_level_sigma_deg``, ``gyro_bias_sigma_deg_per_h`` ...), converts them
once and rejects unknown keys with a ``graphmap.errors.InputError``.

IMU noise densities and bias instabilities are *not* options: they are sensor
properties and come from run.yaml (``graphmap.config.ImuModel``); so does the
odometer velocity noise (``OdometerModel.velocity_noise_m_per_s``). The fields
``accel_bias_sigma_m_per_s2`` / ``gyro_bias_sigma_rad_per_s`` below are the
*initial* bias uncertainties of the filter (thesis ``init_b_a_unc``,
``init_b_g_unc``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from graphmap.errors import InputError
from graphmap.units import DEG_PER_H_TO_RAD_PER_S, DEG_TO_RAD

SMOOTHERS = ("two-filter", "rts")
"""``EkfOptions.smoother``: the forward-backward variant's smoother."""

DEFAULT_SCALE_ERROR_SIGMA = 0.05
"""Initial sigma of the odometer scale error k when neither the options nor run.yaml
state one: the factor graph's weakly informative default
(``graphmap.graph.options.DEFAULT_SCALE_ERROR_SIGMA``; tests/ekf checks they agree)."""


@dataclass(frozen=True)
class EkfOptions:
    """EKF tuning. Every field is SI; the matching user key is in ``KEYS``."""

    update_interval_s: float = 1.0
    """Odometer (and ZUPT) update interval; the thesis' ``tor_s`` = 1 s. The odometer
    speed is the count difference over this interval divided by its length."""

    covariance_interval_s: float = 0.1
    """Covariance propagation interval. The nominal state is integrated at the IMU
    rate; the 15-19-state covariance is propagated at this lower rate with a
    second-order transition matrix. 0.1 s keeps the discretisation error of
    Phi = I + F dt + (F dt)^2 / 2 far below the process noise (F's largest
    entries are |f| ~ g coupling attitude to velocity, g dt^3/6 ~ 2e-3) while
    cutting the matrix work 10x against the 100 Hz IMU. Must divide
    ``update_interval_s`` (rounded to whole IMU samples)."""

    initial_level_sigma_rad: float = 0.5 * DEG_TO_RAD
    """Initial roll/pitch sigma (thesis ``init_att_unc`` = 0.5 deg)."""

    initial_heading_sigma_rad: float | None = None
    """Initial heading sigma. None: take ``Alignment.heading_sigma_rad`` from
    ``graphmap.alignment.coarse_alignment``. The thesis had a magnetometer heading
    with 0.5 deg; here the heading comes from the entry->exit bearing, which differs
    from the probe's heading in the first pipe section by the pipe's plan geometry
    (several degrees for the W-shaped pipe), so the prior must be wide or the
    filter is over-confident and the exit fix cannot pull the heading."""

    initial_velocity_sigma_m_per_s: float = 0.1
    """Initial velocity sigma (thesis ``init_vel_unc``)."""

    initial_position_sigma_m: float = 0.1
    """Initial position sigma of the IMU point before the entry fix is applied
    (thesis ``init_pos_unc``); the entry fix then enters as a GNSS update."""

    accel_bias_sigma_m_per_s2: float = 0.0004
    """Initial accelerometer bias sigma (thesis ``init_b_a_unc``)."""

    gyro_bias_sigma_rad_per_s: float = 18.0 * DEG_PER_H_TO_RAD_PER_S
    """Initial sigma of the gyro bias left after the still-period mean is removed
    (thesis ``init_b_g_unc`` = 18 deg/h)."""

    accel_attitude_error_m_per_s2: float = 0.003
    """The part of the accelerometer error that changes with the probe's attitude under
    gravity, which the accelerometer-bias states must carry: their Gauss-Markov process
    (correlation time ``bias_correlation_time_s``) has the stationary sigma
    sqrt(run.yaml ``imu.accel_bias_instability_m_per_s2``^2 + this^2). 0: the thesis'
    process noise exactly (Accel_bias_PSD from the bias instability alone, 0.0004 m/s^2).

    Why not the thesis' value (a deliberate departure, measured): the thesis' 15-19
    states model the accelerometer by a bias alone, but the sensor also has scale-factor
    and misalignment errors (3DM-GX3-45: misalignment +-0.05 deg, 8.7e-4 rad; scale
    factor a few 1e-4), which act on the specific force, and under gravity that changes
    whenever the probe's attitude does: error = b + (S + M) f_b with |delta f_b| =
    2 g sin(delta theta / 2). A probe in a pipe rolls freely (20-45 deg over a pull) and
    pitches with the profile; delta theta ~ 25 deg gives |delta f_b| ~ 4 m/s^2 and, with
    |S + M| ~ 7e-4, an error change of ~3 mg within the correlation time, 7x the in-run
    instability. The horizontal turn-on bias that levelling absorbed into the tilt (a
    MEMS accelerometer's is mg-level) re-appears the same way as the probe rolls. With
    the instability alone the filter holds the bias to ~0.2 mg, learns ~3 mg of it by the
    exit and the Rauch-Tung-Striebel smoother, which trusts the bias dynamics, carries it
    back over the pull as a vertical-velocity error (+0.011 m/s at 4 sigma over 20 s):
    reference W seed 1, no slip, RTS max height 0.273 m against the two-filter's 0.042 m
    (height error up to 3.45 sigma); medians of seeds 1-6, no slip, reference W / pull 2:
    RTS 0.143 / 0.169 m, two-filter 0.048 / 0.069 m. With 0.003: RTS 0.045 / 0.044 m,
    two-filter 0.037 / 0.037 m, horizontal unchanged (0.002: two-filter 0.035 / 0.039 m;
    0.005: 0.037 / 0.035 m, RTS 0.038 / 0.038 m); the 20 seeds:
    sample_runs/benchmarks/ekf_smoothness.md. The real car logs (run.yaml instability
    0.002 m/s^2) are unchanged: max vertical 0.226 -> 0.230 m and 0.245 -> 0.245 m. The initial
    sigma stays the thesis' (``accel_bias_sigma_m_per_s2``): at the start the still window
    has just observed the bias, and the attitude-dependent part grows as the attitude
    changes, which is what the Gauss-Markov process does."""

    mount_sigma_rad: float = 1.0 * DEG_TO_RAD
    """Prior sigma of the odometer mount pitch and heading (random constants,
    thesis 1 deg). Used by the tightly coupled variants only."""

    scale_error_sigma: float | None = None
    """Initial sigma of the odometer scale error k (measured = (1 + k) true), a state of
    the tightly coupled variants (ekf-tc, ekf-tc-robust, ekf-tc-robust-fb: a random
    constant starting at run.yaml's odometer.scale_error). None (default): run.yaml's
    odometer.scale_error_sigma when it states one, else 0.05 (5 %, weakly informative,
    the factor graph's default): a stated calibration is in the field a nominal
    metres_per_pulse, a worn tyre or another pipe's, a few per cent off, and the pass's
    two end fixes determine k. Same precedence as the factor graph's option. ekf-lc-scale
    applies run.yaml's k as known (the thesis' variant) and ekf-lc applies none."""

    scale_error_restart: bool = True
    """ekf-tc-robust-fb: after the first forward-backward fusion, run both passes again
    with k starting from the fused estimate (the initial sigma unchanged, centred there:
    a 5 % prior moved by a few per cent is worth < 1 % of what the pass says about k).
    Each pass alone cannot see k before it reaches the far fix, so with a stale run.yaml
    k both carry an along-track error of k's error times the distance for most of the
    pull, and their linear fusion leaves part of it (measured, thesis W seed 5, run.yaml
    k 4 % low: 0.129 m max horizontal against 0.092 m with k exact)."""

    odometer_quantisation_state: bool = True
    """Tightly coupled variants: carry the pulse quantisation as a state (the wheel
    distance turned but not yet counted at the latest odometer update; prior mpp/2,
    sigma mpp/sqrt(12)), so the counted distances of a pass add up to the wheel's within
    a pulse, and the speed's white noise is the wheel jitter alone (run.yaml
    odometer.velocity_noise_m_per_s white at the odometer's sample rate, as graphmap.sim
    and the factor graph take it) plus the IMU's share. False: the thesis' model, each
    1 s speed with independent noise velocity_noise_m_per_s; its along-track random walk
    (2 cm per update, 0.2 m over 100 s) then limits k to ~0.7 % on the 30 m reference
    pass (the factor graph's quantisation states: ~0.05 %)."""

    smoother: str = "two-filter"
    """What ekf-tc-robust-fb smooths with; ``ekf-tc-robust-fb`` with the defaults is the
    two-filter smoother. "two-filter" (default): the thesis' forward and backward passes
    fused (Fraser-Potter, ``graphmap.ekf.filters.combine``). "rts": the
    Rauch-Tung-Striebel smoother of the forward pass (which uses both pipe-end fixes),
    the textbook fixed-interval smoother of a linearised filter
    (``filters.rts_smooth``; it keeps the filter's matrices at the update epochs only).
    The other variants are filters and ignore it."""

    interval_corrections: bool = True
    """Continuous output through the update epochs. The causal variants (ekf-lc,
    ekf-lc-scale, ekf-tc, ekf-tc-robust): each odometer or ZUPT correction is spread over
    the update interval it measured (``filters.rts_smooth(lag_one=True)``: the update is
    the interval's mean speed, so its correction is about the whole interval; the output
    lags the data by one interval); a GNSS fix, about its instant, stays a step.
    ekf-tc-robust-fb (two-filter): the fusion is evaluated at the update epochs, where
    both passes' estimates and covariances are their filters' after the corrections, and
    the fused error is carried between epochs like an RTS smoother's
    (``filters.combine(at_updates=True)``). False: the filters' output as it ran, which
    holds each correction back until the epoch, so the track steps at every update (1 s;
    ekf-tc on the reference W: 43 mm at the median epoch), and the two-filter fusion is
    evaluated at every sample with the covariances interpolated: the fused height's
    sawtooth, 1-2 cm per step on the reference W. Measured (reference W, seed 1, no slip,
    centreline length against the 30 m pipe): ekf-tc +17 % (+24 % without: the rest is the
    unknown odometer scale error and the exit fix's correction, which a causal filter
    cannot spread), ekf-tc-robust-fb +0.05 % (+2.0 % without)."""

    bias_correlation_time_s: float | None = None
    """First-order Gauss-Markov correlation time of both biases. None: run.yaml's
    ``imu.bias_correlation_time_s`` (the thesis used 100 s)."""

    nhc_noise_m_per_s: float = 0.02
    """Sigma of the two non-holonomic constraints (zero lateral and vertical
    velocity of the wheel contact in the odometer frame). The probe is held on the
    pipe axis by two centralising wheel sets, so the constraint is tight; 0.02 m/s
    (about the odometer noise) also absorbs the pipe joints' steps."""

    nhc_at_wheel: bool = False
    """Where the non-holonomic constraints act. False: zero velocity of the IMU point
    across the odometer (probe) frame's x axis; the probe moves along the pipe with
    the IMU on its axis, so the IMU track is the centreline (``graphmap.results``,
    graphmap.sim). True: of the wheel contact in the odometer frame, the thesis'
    Eq. 5.41-5.53 (the wheel velocity is R_bo [v, 0, 0]); in a bend that model
    forbids the omega x lever sideways velocity the wheel then has (0.07 m/s at a
    30 deg joint, a 2 deg heading error on the ideal simulated run)."""

    zupt_noise_m_per_s: float = 0.005
    """Sigma of a zero-velocity update (each axis) in the still windows."""

    zupt_still_margin_s: float = 0.5
    """ZUPTs are applied only this far inside a still window (its edges are where
    the probe starts or stops)."""

    igg_k0: float = 3.5
    """IGG: standardised residuals up to k0 keep full weight (thesis 3.5)."""

    igg_k1: float = 8.0
    """IGG: standardised residuals beyond k1 are rejected (thesis 8)."""

    igg_exponent: float = 2.0
    """Exponent of the down-weighting segment, w = k0/|v| ((k1 - |v|)/(k1 - k0))^e.
    2 is Yang et al. (2001)'s IGG III, which Eq. 5.21 cites; the thesis' listing
    inflates R with e = 1."""

    igg_normalise_by_innovation: bool = False
    """What the IGG residual is divided by. False (the thesis listing): the
    measurement sigma, r_i / sqrt(R_ii). True: the innovation sigma,
    r_i / sqrt((H P H^T + R)_ii). The innovation form adapts to the filter's own
    uncertainty, which grows while a slip is being rejected (the tilt alone adds
    ~0.01 m/s per second of free inertial), until slipped intervals at a slow pull
    pass at partial weight and drag the velocity; the measurement form keeps the
    threshold where the odometer's noise puts it."""

    igg_reacquire_after: int = 3
    """After this many odometer updates in a row rejected by IGG (weight 0), and as
    soon as the wheel counts again, the next residual is standardised by the
    innovation sigma instead. A slip freezes the count: while it lasts the
    measurement-sigma test keeps rejecting; when the wheel turns again the INS has
    drifted for the length of the slip (tilt errors of ~0.1 deg give 0.03 m/s per
    second) and a fixed threshold of k1 x 0.021 m/s would reject it for good. Not in
    the thesis, whose single 6 s slip the filter survived."""

    frozen_count_is_slip: bool = True
    """Robust variants: an update interval without a single pulse while the predicted
    wheel speed exceeds k0 odometer sigmas is rejected (weight 0) whatever its IGG
    weight. The IGG weight inflates R by 1/w; during a slip the filter's velocity
    sigma grows past the odometer's (0.06 m/s after 4 s here), so even w = 0.05
    keeps a gain of ~0.3 on the frozen count's zero speed, which drags the velocity
    down and makes the next slipped intervals look less outlying. Not in the thesis.
    A probe that really stops between the still windows reads no pulses and a
    predicted speed below that threshold, and is still updated."""

    def __post_init__(self) -> None:
        positive = ("update_interval_s", "covariance_interval_s", "initial_level_sigma_rad",
                    "initial_velocity_sigma_m_per_s", "initial_position_sigma_m",
                    "accel_bias_sigma_m_per_s2", "gyro_bias_sigma_rad_per_s", "mount_sigma_rad",
                    "nhc_noise_m_per_s", "zupt_noise_m_per_s", "igg_k0", "igg_exponent")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"EkfOptions.{name} must be > 0, got {getattr(self, name)!r}")
        if not self.accel_attitude_error_m_per_s2 >= 0.0:
            raise ValueError("EkfOptions.accel_attitude_error_m_per_s2 must be >= 0, "
                             f"got {self.accel_attitude_error_m_per_s2!r}")
        for name in ("initial_heading_sigma_rad", "bias_correlation_time_s", "scale_error_sigma"):
            value = getattr(self, name)
            if value is not None and not value > 0.0:
                raise ValueError(f"EkfOptions.{name} must be > 0 or None, got {value!r}")
        if self.smoother not in SMOOTHERS:
            raise ValueError(f"EkfOptions.smoother must be one of {', '.join(SMOOTHERS)}, got {self.smoother!r}")
        if self.igg_reacquire_after < 1:
            raise ValueError("EkfOptions.igg_reacquire_after must be >= 1")
        if self.zupt_still_margin_s < 0.0:
            raise ValueError("EkfOptions.zupt_still_margin_s must be >= 0")
        if not self.igg_k1 > self.igg_k0:
            raise ValueError("EkfOptions.igg_k1 must exceed igg_k0")
        if self.covariance_interval_s > self.update_interval_s:
            raise ValueError("EkfOptions.covariance_interval_s must not exceed update_interval_s")

    def scale_error_prior_sigma(self, stated_sigma: float | None) -> float:
        """The initial sigma of k in force: this option, else run.yaml's
        ``odometer.scale_error_sigma`` (``stated_sigma``), else DEFAULT_SCALE_ERROR_SIGMA."""
        if self.scale_error_sigma is not None:
            return float(self.scale_error_sigma)
        return float(stated_sigma) if stated_sigma is not None else DEFAULT_SCALE_ERROR_SIGMA

    @classmethod
    def from_dict(cls, d: dict[str, Any], path: str | Path | None = None) -> "EkfOptions":
        """Options from user keys (``KEYS``); missing keys take the defaults.
        Raises InputError naming ``path`` on an unknown key or a bad value."""
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise InputError(path, None, f"EKF options must be a mapping, got {type(d).__name__}")
        unknown = sorted(set(d) - set(KEYS))
        if unknown:
            raise InputError(path, None, f"unknown EKF option(s) {', '.join(map(repr, unknown))}; "
                                         f"known: {', '.join(sorted(KEYS))}")
        values: dict[str, Any] = {}
        for key, raw in d.items():
            field_name, factor = KEYS[key]
            if field_name in _CHOICE:
                if raw not in _CHOICE[field_name]:
                    raise InputError(path, None, f"EKF option {key!r} must be one of "
                                                 f"{', '.join(_CHOICE[field_name])}, got {raw!r}")
                values[field_name] = raw
                continue
            if field_name in _BOOLEAN:
                if not isinstance(raw, bool):
                    raise InputError(path, None, f"EKF option {key!r} must be true or false, got {raw!r}")
                values[field_name] = raw
                continue
            if raw is None and field_name in _OPTIONAL:
                values[field_name] = None
                continue
            if isinstance(raw, bool) or not isinstance(raw, (int, float)):
                raise InputError(path, None, f"EKF option {key!r} must be a number, got {raw!r}")
            if field_name in _INTEGER:
                if not isinstance(raw, int):
                    raise InputError(path, None, f"EKF option {key!r} must be an integer, got {raw!r}")
                values[field_name] = raw
                continue
            values[field_name] = float(raw) * factor
        try:
            return replace(cls(), **values)
        except ValueError as exc:
            raise InputError(path, None, str(exc)) from exc


_INTEGER = {"igg_reacquire_after"}
_CHOICE = {"smoother": SMOOTHERS}
_BOOLEAN = {"interval_corrections", "nhc_at_wheel", "igg_normalise_by_innovation", "frozen_count_is_slip",
            "odometer_quantisation_state", "scale_error_restart"}
_OPTIONAL = {"initial_heading_sigma_rad", "bias_correlation_time_s", "scale_error_sigma"}

KEYS: dict[str, tuple[str, float]] = {
    "update_interval_s": ("update_interval_s", 1.0),
    "covariance_interval_s": ("covariance_interval_s", 1.0),
    "initial_level_sigma_deg": ("initial_level_sigma_rad", DEG_TO_RAD),
    "initial_heading_sigma_deg": ("initial_heading_sigma_rad", DEG_TO_RAD),
    "initial_velocity_sigma_m_per_s": ("initial_velocity_sigma_m_per_s", 1.0),
    "initial_position_sigma_m": ("initial_position_sigma_m", 1.0),
    "accel_bias_sigma_m_per_s2": ("accel_bias_sigma_m_per_s2", 1.0),
    "gyro_bias_sigma_deg_per_h": ("gyro_bias_sigma_rad_per_s", DEG_PER_H_TO_RAD_PER_S),
    "accel_attitude_error_m_per_s2": ("accel_attitude_error_m_per_s2", 1.0),
    "mount_sigma_deg": ("mount_sigma_rad", DEG_TO_RAD),
    "scale_error_sigma": ("scale_error_sigma", 1.0),
    "odometer_quantisation_state": ("odometer_quantisation_state", 1.0),
    "scale_error_restart": ("scale_error_restart", 1.0),
    "smoother": ("smoother", 1.0),
    "interval_corrections": ("interval_corrections", 1.0),
    "bias_correlation_time_s": ("bias_correlation_time_s", 1.0),
    "nhc_noise_m_per_s": ("nhc_noise_m_per_s", 1.0),
    "nhc_at_wheel": ("nhc_at_wheel", 1.0),
    "zupt_noise_m_per_s": ("zupt_noise_m_per_s", 1.0),
    "zupt_still_margin_s": ("zupt_still_margin_s", 1.0),
    "igg_k0": ("igg_k0", 1.0),
    "igg_k1": ("igg_k1", 1.0),
    "igg_exponent": ("igg_exponent", 1.0),
    "igg_normalise_by_innovation": ("igg_normalise_by_innovation", 1.0),
    "igg_reacquire_after": ("igg_reacquire_after", 1),
    "frozen_count_is_slip": ("frozen_count_is_slip", 1.0),
}
"""User key (units in the name) -> (EkfOptions field, factor to SI)."""

assert {f for f, _ in KEYS.values()} == {f.name for f in fields(EkfOptions)}
