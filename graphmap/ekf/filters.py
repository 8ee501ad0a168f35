"""The driver: forward and backward closed-loop error-state EKFs, and their
combination. Short functions over the pure pieces in ``mechanisation``,
``model`` and ``kalman``.

One filter pass (``run_filter``) walks the IMU in update intervals
(``EkfOptions.update_interval_s``, 1 s): mechanise the interval at the IMU rate
(vectorised), propagate the covariance in sub-steps of
``covariance_interval_s``, then at the interval's end apply a ZUPT (inside a
still window) or the odometer update (elsewhere), then any GNSS fix that is
due, feeding each correction back into the nominal state.

The backward pass is the same code on the time-reversed run (``reverse_setup``;
see ``graphmap.ekf.mechanisation`` for why reversed time is the same
mechanisation with negated gyro readings, Earth rate and velocity).

Forward-backward combination (``combine``; with ``EkfOptions.interval_corrections``,
the default, evaluated at the update epochs and carried between them like an RTS
smoother's error, ``combine(at_updates=True)``): a two-filter smoother
(Fraser-Potter). At each IMU epoch the forward estimate (entry fix + data
before t, and the exit fix once reached) and the backward estimate (exit fix +
data after t, and the entry fix once reached) are fused by their covariances.
Chosen over an RTS smoother because the backward filter is the forward code run
on reversed data (no per-step transition matrices and linearisation points to
store and replay through the closed-loop resets), because each direction rejects
the slip with its own IGG weights on independent predictions, and because it is
what the thesis describes (Section 6.3, "forward and backward Kalman filter").
Attitude, position and the mount angles are fused jointly, which keeps their
correlations: a pass's heading and mount errors show up in its position with a
lever that grows with the distance from its starting fix, and the fusion solves
for them (fusing the mount took the simulated runs' height max from 0.08-0.15 m
to 0.03-0.07 m). Velocity is fused on its own: on the simulated MEMS IMU
(scale-factor and misalignment errors the 15-19 states do not model) the passes'
vertical velocities are 3x over-confident, and fused jointly their disagreement
leaked into height (6-15 cm RMS instead of 2-4 cm). Approximations: the two passes share the bias priors and the coarse
heading seed (counted twice), and the fusion is linear about the forward pass.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np

from graphmap.ekf import kalman, model
from graphmap.ekf.mechanisation import (EarthModel, NavBlock, NavState, gravity_ned, matrix_to_rotvec,
                                        propagate, radii_of_curvature_m, rotvec_to_matrix)
from graphmap.ekf.model import ATT, BA, BG, MOUNT, POS, QUANT, SCALE, VEL
from graphmap.ekf.options import EkfOptions

log = logging.getLogger(__name__)

# Fused jointly: attitude, position and the mount angles (their correlations carry the
# heading and the mount errors); velocity on its own (see ``combine``).
_JOINT = np.array([0, 1, 2, 6, 7, 8])
_VELOCITY = np.array([3, 4, 5])


@dataclass(frozen=True)
class GnssUpdate:
    """A GNSS fix of the GNSS point, and when the filter may use it."""

    name: str
    t_apply_s: float  # first update epoch at or after this time uses the fix
    lat_rad: float
    lon_rad: float
    h_m: float
    sigma_ned_m: np.ndarray  # (3,)


@dataclass(frozen=True)
class FilterSetup:
    """Everything one filter pass needs, in its own time direction."""

    t_s: np.ndarray  # (N,) IMU epochs, increasing
    omega_b_rad_per_s: np.ndarray  # (N, 3) raw readings (biases are estimated)
    f_b_m_per_s2: np.ndarray  # (N, 3)
    odo_t_s: np.ndarray  # (M,) increasing
    odo_distance_m: np.ndarray  # (M,) wheel distance as counted (count x metres_per_pulse)
    speed_sign: float  # +1 forward; -1 backward (the probe moves along -x in reversed time)
    zupt_windows_s: tuple[tuple[float, float], ...]  # where ZUPTs replace odometer updates
    gnss: tuple[GnssUpdate, ...]
    start: NavState
    gyro_bias_b_rad_per_s: np.ndarray
    accel_bias_b_m_per_s2: np.ndarray
    P0: np.ndarray
    n_states: int  # 15 (loosely coupled), 17 (+ mount), 18 (+ scale error), 19 (+ quantisation)
    robust: bool
    odo_lever_b_m: np.ndarray
    gnss_lever_b_m: np.ndarray
    q_psd: np.ndarray  # continuous process-noise PSD diagonal
    bias_tau_s: float
    odo_noise_m_per_s: float
    options: EkfOptions
    earth: EarthModel = EarthModel()
    scale_error: float = 0.0  # k the odometer speed is divided by (1 + k): fixed, or the
    #                           scale state's initial nominal value (n_states 18, 19)
    metres_per_pulse: float = 0.0  # pulse length (the quantisation state, n_states 19)
    odo_jitter_var_m2_per_s: float = 0.0  # white wheel-distance noise density^2 (n_states 19)
    smoother_record: bool = False  # keep what rts_smooth needs, at the update epochs only
    covariance_substeps: bool = True  # record the covariance at the sub-steps too (the two-filter
    #                                   fusion's gains; the RTS pass needs the update epochs only)


@dataclass(frozen=True)
class _Event:
    """One correction at an update epoch, as the RTS pass needs it: the error of the
    variables before it (``pre``) from the error of those after it (``post``),
    e_pre = A e_post + dx (A None: the same variables, A = I), with the conditional
    covariance ``Sigma`` of the variables the event marginalised (None: none)."""

    dx: np.ndarray
    A: np.ndarray | None = None
    Sigma: np.ndarray | None = None
    interval: bool = True  # a measurement about the interval before the epoch (odometer, ZUPT); False: a fix


@dataclass(frozen=True)
class SmootherRecord:
    """Per update interval k (epoch k -> k+1): the covariance after epoch k's updates,
    the interval's transition matrix (product of the sub-steps), the predicted
    covariance at epoch k+1 and epoch k+1's corrections. O(n^2) per update epoch
    (1 s), not per sample: 1 km at 0.3 m/s is ~3 300 epochs, ~30 MB for 19 states."""

    t_s: np.ndarray  # (U+1,) update epochs (the first: the start)
    index: np.ndarray  # (U+1,) their sample index in FilterOutput.t_s
    P_plus: list  # U+1 (n, n): after each epoch's corrections
    phi: list  # U (n, n)
    P_minus: list  # U (n, n): predicted, before epoch k+1's corrections
    events: list  # U lists of _Event


@dataclass(frozen=True)
class FilterOutput:
    """One pass: nominal states at every IMU epoch from the start, covariances at the
    covariance epochs, and the odometer updates' robust weights."""

    t_s: np.ndarray  # (K,)
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    h_m: np.ndarray
    v_ned_m_per_s: np.ndarray  # (K, 3)
    R_ned_b: np.ndarray  # (K, 3, 3)
    cov_t_s: np.ndarray  # (C,)
    P: np.ndarray  # (C, n, n) error-state covariance at the covariance epochs
    mount_hist_rad: np.ndarray  # (C, 2) mount estimate at the covariance epochs
    odo_t_s: np.ndarray  # (U,) centre of each odometer update interval
    odo_weight: np.ndarray  # (U,) IGG weight of the along-track component (1: not robust)
    odo_standardised_residual: np.ndarray  # (U, 3)
    mount_rad: np.ndarray  # (2,) final mount pitch, heading
    mount_sigma_rad: np.ndarray  # (2,)
    gyro_bias_b_rad_per_s: np.ndarray  # final
    accel_bias_b_m_per_s2: np.ndarray  # final
    scale_hist: np.ndarray  # (C,) nominal odometer scale error k at the covariance epochs
    scale_error: float  # final k
    scale_error_sigma: float  # its sigma (0 when k is not a state)
    smoother: SmootherRecord | None = None  # FilterSetup.smoother_record
    mount_nominal_rad: np.ndarray | None = None  # (U+1, 2) nominal mount at the update epochs (smoother_record)
    scale_nominal: np.ndarray | None = None  # (U+1,) nominal k at the update epochs (smoother_record)


# --- the mutable state of one pass --------------------------------------------------
@dataclass
class _State:
    nav: NavState
    b_a: np.ndarray
    b_g: np.ndarray
    mount: np.ndarray
    P: np.ndarray
    scale: float = 0.0  # nominal odometer scale error k (a state with n_states 18, 19)
    quant: float = 0.0  # nominal uncounted wheel distance at the latest odometer update [m]
    rejected_streak: int = 0  # consecutive odometer updates the IGG weighting rejected
    events: list | None = None  # corrections of the current epoch, for the RTS pass (None: not kept)

    def note(self, event: "_Event") -> None:
        if self.events is not None:
            self.events.append(event)

    def correct(self, dx: np.ndarray) -> None:
        """Feed an error-state estimate back (model.py's sign conventions)."""
        n = self.nav
        r_n, r_e = radii_of_curvature_m(n.lat_rad)
        dp = dx[POS]
        self.nav = NavState(n.t_s, n.lat_rad - dp[0] / (r_n + n.h_m),
                            n.lon_rad - dp[1] / ((r_e + n.h_m) * np.cos(n.lat_rad)), n.h_m + dp[2],
                            n.v_ned_m_per_s - dx[VEL], rotvec_to_matrix(-dx[ATT]) @ n.R_ned_b)
        self.b_a = self.b_a + dx[BA]
        self.b_g = self.b_g + dx[BG]
        if len(dx) > model.N_NAV:
            self.mount = self.mount + dx[MOUNT]
        if len(dx) > model.N_MOUNT:
            self.scale = self.scale + float(dx[SCALE])
        if len(dx) > model.N_SCALE:
            self.quant = self.quant + float(dx[QUANT])

    def reset_quantisation(self, metres_per_pulse: float) -> None:
        """Forget the uncounted fraction (the wheel moved with no odometer update in
        between, e.g. into a still window): prior mean mpp/2, sigma mpp/sqrt(12)."""
        if len(self.P) > model.N_SCALE:
            self.quant = 0.5 * metres_per_pulse
            if self.events is not None:  # the old q is marginalised, a new independent one takes its slot
                n = len(self.P)
                P_aug = np.zeros((n + 1, n + 1))
                P_aug[:n, :n] = self.P
                P_aug[n, n] = metres_per_pulse**2 / 12.0
                self.note(_marginalising_event(P_aug, np.zeros(n), np.r_[0:QUANT, n]))
            self.P[QUANT, :] = 0.0
            self.P[:, QUANT] = 0.0
            self.P[QUANT, QUANT] = metres_per_pulse**2 / 12.0


@dataclass
class _Recorder:
    t: list = field(default_factory=list)
    lat: list = field(default_factory=list)
    lon: list = field(default_factory=list)
    h: list = field(default_factory=list)
    v: list = field(default_factory=list)
    R: list = field(default_factory=list)
    cov_t: list = field(default_factory=list)
    P: list = field(default_factory=list)
    mount: list = field(default_factory=list)
    scale: list = field(default_factory=list)
    odo_t: list = field(default_factory=list)
    odo_w: list = field(default_factory=list)
    odo_z: list = field(default_factory=list)

    def nav(self, s: NavState) -> None:
        self.t.append(np.array([s.t_s]))
        self.lat.append(np.array([s.lat_rad]))
        self.lon.append(np.array([s.lon_rad]))
        self.h.append(np.array([s.h_m]))
        self.v.append(s.v_ned_m_per_s[None])
        self.R.append(s.R_ned_b[None])

    def block(self, b: NavBlock) -> None:
        """All but the last sample (the interval's end is recorded after its updates)."""
        self.t.append(b.t_s[:-1])
        self.lat.append(b.lat_rad[:-1])
        self.lon.append(b.lon_rad[:-1])
        self.h.append(b.h_m[:-1])
        self.v.append(b.v_ned_m_per_s[:-1])
        self.R.append(b.R_ned_b[:-1])

    def covariance(self, t_s: float, st: _State) -> None:
        self.cov_t.append(t_s)
        self.P.append(st.P.copy())
        self.mount.append(st.mount.copy())
        self.scale.append(st.scale)

    def finish(self, st: _State) -> FilterOutput:
        n = len(st.P)
        mount_sigma = np.sqrt(np.diag(st.P)[MOUNT]) if n > model.N_NAV else np.zeros(2)
        scale_sigma = float(np.sqrt(st.P[SCALE, SCALE])) if n > model.N_MOUNT else 0.0
        return FilterOutput(
            np.concatenate(self.t), np.concatenate(self.lat), np.concatenate(self.lon),
            np.concatenate(self.h), np.concatenate(self.v), np.concatenate(self.R),
            np.array(self.cov_t), np.array(self.P), np.array(self.mount), np.array(self.odo_t),
            np.array(self.odo_w),
            np.array(self.odo_z).reshape(-1, 3), st.mount.copy(), mount_sigma, st.b_g.copy(), st.b_a.copy(),
            np.array(self.scale), float(st.scale), scale_sigma)


# --- one pass --------------------------------------------------------------------------
def run_filter(setup: FilterSetup) -> FilterOutput:
    """Run one closed-loop EKF pass from ``setup.start`` to the end of the data."""
    t = setup.t_s
    dt = float(np.median(np.diff(t)))
    n_update = max(int(round(setup.options.update_interval_s / dt)), 1)
    n_cov = max(int(round(setup.options.covariance_interval_s / dt)), 1)
    i = int(np.searchsorted(t, setup.start.t_s - 0.5 * dt))
    st = _State(setup.start, setup.accel_bias_b_m_per_s2.copy(), setup.gyro_bias_b_rad_per_s.copy(),
                np.zeros(2), setup.P0.copy(), float(setup.scale_error), 0.5 * setup.metres_per_pulse)
    rec = _Recorder()
    sm = _SmootherLists() if setup.smoother_record else None
    pending = sorted(setup.gnss, key=lambda g: g.t_apply_s)
    pending = _apply_due_gnss(st, setup, pending, st.nav.t_s)
    rec.nav(st.nav)
    rec.covariance(st.nav.t_s, st)
    if sm is not None:
        sm.epoch(st, 0)
    while i < len(t) - 1:
        j = min(i + n_update, len(t) - 1)
        block, F_interval, phi = _predict(st, setup, i, j, n_cov, rec, setup.covariance_substeps)
        if sm is not None:
            sm.phi.append(phi)
            sm.P_minus.append(st.P.copy())
            st.events = []
        _measure(st, setup, block, F_interval, rec)
        pending = _apply_due_gnss(st, setup, pending, st.nav.t_s)
        rec.nav(st.nav)
        rec.covariance(st.nav.t_s, st)
        if sm is not None:
            sm.events.append(st.events)
            st.events = None
            sm.epoch(st, sum(len(a) for a in rec.t) - 1)
        i = j
    for g in pending:
        log.warning("GNSS fix %r at %.1f s was never reached by the filter", g.name, g.t_apply_s)
    out = rec.finish(st)
    if sm is None:
        return out
    return dataclasses.replace(out, smoother=SmootherRecord(np.array(sm.t), np.array(sm.index), sm.P_plus,
                                                           sm.phi, sm.P_minus, sm.events),
                               mount_nominal_rad=np.array(sm.mount), scale_nominal=np.array(sm.scale))


@dataclass
class _SmootherLists:
    t: list = field(default_factory=list)
    index: list = field(default_factory=list)
    P_plus: list = field(default_factory=list)
    phi: list = field(default_factory=list)
    P_minus: list = field(default_factory=list)
    events: list = field(default_factory=list)
    mount: list = field(default_factory=list)
    scale: list = field(default_factory=list)

    def epoch(self, st: _State, index: int) -> None:
        self.t.append(st.nav.t_s)
        self.index.append(index)
        self.P_plus.append(st.P.copy())
        self.mount.append(st.mount.copy())
        self.scale.append(st.scale)


def _marginalising_event(P_aug: np.ndarray, dx_pre: np.ndarray, keep: np.ndarray) -> _Event:
    """The event of an update over the augmented variables (the first len(dx_pre) are
    those before it) after which only ``keep`` remain: e_pre = A e_keep + dx_pre with
    A = P[pre, keep] P[keep, keep]^-1 and Sigma the conditional covariance of pre."""
    pre = np.arange(len(dx_pre))
    P_kk = P_aug[np.ix_(keep, keep)]
    P_pk = P_aug[np.ix_(pre, keep)]
    A = np.linalg.solve(P_kk, P_pk.T).T
    Sigma = P_aug[np.ix_(pre, pre)] - A @ P_pk.T
    return _Event(np.asarray(dx_pre, float), A, 0.5 * (Sigma + Sigma.T))


def _predict(st: _State, setup: FilterSetup, i: int, j: int, n_cov: int,
             rec: _Recorder, record_substeps: bool = True) -> tuple[NavBlock, np.ndarray, np.ndarray]:
    """Mechanise samples i..j and propagate the covariance in sub-steps. Returns the
    block, the error dynamics F averaged over the interval and the interval's
    transition matrix (the product of the sub-steps')."""
    sl = slice(i, j + 1)
    block = propagate(st.nav, setup.t_s[sl], setup.omega_b_rad_per_s[sl] - st.b_g,
                      setup.f_b_m_per_s2[sl] - st.b_a, setup.earth)
    g = gravity_ned(st.nav.lat_rad, st.nav.h_m)[2]
    K = len(block.t_s)
    F_sum = np.zeros_like(st.P)
    phi_interval = np.eye(len(st.P))
    t_prev = st.nav.t_s
    for a in range(0, K, n_cov):
        b = min(a + n_cov, K)
        mid = (a + b - 1) // 2
        F = model.system_matrix(block.R_ned_b[mid], block.f_ned_m_per_s2[a:b].mean(axis=0),
                                block.v_ned_m_per_s[a:b].mean(axis=0), block.lat_rad[mid], block.h_m[mid],
                                g, setup.bias_tau_s, setup.n_states, setup.earth)
        step = float(block.t_s[b - 1] - t_prev)
        phi, Qd = model.discretise(F, setup.q_psd, step)
        st.P = kalman.predict_covariance(st.P, phi, Qd)
        phi_interval = phi @ phi_interval
        F_sum += F * step
        t_prev = float(block.t_s[b - 1])
        if b < K and record_substeps:
            rec.covariance(t_prev, st)
    st.nav = block.state()
    rec.block(block)
    return block, F_sum / max(t_prev - float(setup.t_s[i]), 1e-12), phi_interval


def _in_windows(t_s: float, windows) -> bool:
    return any(a <= t_s <= b for a, b in windows)


def _measure(st: _State, setup: FilterSetup, block: NavBlock, F_interval: np.ndarray,
             rec: _Recorder) -> None:
    """ZUPT inside a still window, otherwise the odometer update."""
    if _in_windows(st.nav.t_s, setup.zupt_windows_s):
        h, H = model.zupt_model(st.nav.v_ned_m_per_s, setup.n_states)
        noise = np.full(3, setup.options.zupt_noise_m_per_s**2)
        upd = kalman.update(st.P, H, -h, noise)
        st.note(_Event(upd.dx))
        st.P = upd.P
        st.correct(upd.dx)
        st.reset_quantisation(setup.metres_per_pulse)
        return
    else:
        upd = _odometer_update(st, setup, block, F_interval, rec)
        if upd is None:
            st.reset_quantisation(setup.metres_per_pulse)
            return
    st.P = upd.P
    st.correct(upd.dx)


def _odometer_update(st: _State, setup: FilterSetup, block: NavBlock, F_interval: np.ndarray,
                     rec: _Recorder) -> kalman.Update | None:
    """Mean wheel speed over the interval (count difference / interval) against the
    mean predicted wheel-contact velocity in the odometer frame, plus the two
    non-holonomic constraints; IGG-weighted for the robust variants.

    With the quantisation state (n_states 19) the interval's end fraction q_end joins
    the state (prior mpp/2, mpp^2/12, independent), the speed row holds
    (q_start - q_end) / (T (1 + k)), its white noise is the wheel jitter alone
    (density^2 / T) plus what the IMU's white noise puts into the interval-mean
    velocity, and after the update q_start is marginalised out and q_end takes its
    slot. The robust weighting standardises the speed residual by the sigma of all its
    measurement errors (jitter and both quantisation terms), about the thesis' 0.021 m/s."""
    t_a, t_b = float(block.t_s[0] - (block.t_s[1] - block.t_s[0])), float(block.t_s[-1])
    if t_a < setup.odo_t_s[0] or t_b > setup.odo_t_s[-1]:
        return None
    d_a, d_b = np.interp([t_a, t_b], setup.odo_t_s, setup.odo_distance_m)
    speed = setup.speed_sign * (d_b - d_a) / (t_b - t_a) / (1.0 + st.scale)
    z = np.array([speed, 0.0, 0.0])

    mount = tuple(st.mount) if setup.n_states > model.N_NAV else (0.0, 0.0)
    at_wheel = setup.options.nhc_at_wheel
    predicted = model.odometer_prediction(block.R_ned_b, block.v_ned_m_per_s, block.omega_ib_b_rad_per_s,
                                          block.omega_in_ned_rad_per_s, setup.odo_lever_b_m, mount,
                                          at_wheel).mean(axis=0)
    mid = len(block.t_s) // 2
    _, H = model.odometer_model(block.R_ned_b[mid], block.v_ned_m_per_s.mean(axis=0),
                                block.omega_ib_b_rad_per_s.mean(axis=0), block.omega_in_ned_rad_per_s,
                                setup.odo_lever_b_m, setup.n_states, mount, at_wheel, st.scale, t_b - t_a)
    n = setup.n_states
    # the measurement is the interval mean: relate the mid-interval error to the end's
    H = H @ (np.eye(n) - 0.5 * (t_b - t_a) * F_interval)
    o = setup.options
    noise = np.array([setup.odo_noise_m_per_s**2, o.nhc_noise_m_per_s**2, o.nhc_noise_m_per_s**2])
    P = st.P
    noise_robust = noise
    quantised = n > model.N_SCALE
    if quantised:
        T, mpp = t_b - t_a, setup.metres_per_pulse
        c = 1.0 / (T * (1.0 + st.scale))
        predicted = predicted.copy()
        predicted[0] += c * (st.quant - 0.5 * mpp)  # q_start - q_end at their nominal values
        H = np.column_stack([H, np.array([-c, 0.0, 0.0])])  # q_end's column
        P = np.zeros((n + 1, n + 1))
        P[:n, :n] = st.P
        P[n, n] = mpp**2 / 12.0
        q_acc, q_gyro = setup.q_psd[VEL][0], setup.q_psd[ATT][0]
        g = 9.81
        noise = noise.copy()
        noise[0] = setup.odo_jitter_var_m2_per_s / T + q_acc * T / 3.0 + g**2 * q_gyro * T**3 / 20.0
        noise_robust = noise.copy()
        noise_robust[0] = noise[0] + c**2 * (st.P[QUANT, QUANT] + P[n, n])
    residual = z - predicted
    weight = None
    z_std = kalman.standardised_residuals(P, H, residual, noise)
    if setup.robust:
        weight = _igg_weights(st, o, residual, noise_robust, z_std, wheel_turning=d_b > d_a)
    rec.odo_t.append(0.5 * (t_a + t_b))
    rec.odo_w.append(1.0 if weight is None else float(weight[0]))
    rec.odo_z.append(z_std)
    upd = kalman.update(P, H, residual, noise, weight)
    if not quantised:
        st.note(_Event(upd.dx))
        return upd
    keep = np.r_[0:QUANT, n]  # marginalise q_start; q_end takes its slot
    if st.events is not None:
        st.note(_marginalising_event(upd.P, upd.dx[:n], keep))
    st.quant = 0.5 * setup.metres_per_pulse  # q_end's nominal, corrected by dx[QUANT] in correct()
    return kalman.Update(upd.dx[keep], upd.P[np.ix_(keep, keep)], upd.standardised_residual, upd.weight)


def _igg_weights(st: _State, o: EkfOptions, residual: np.ndarray, noise: np.ndarray, z_std: np.ndarray,
                 wheel_turning: bool) -> np.ndarray:
    """IGG weights of the odometer update's components. Only the speed (row 0) is
    weighted: a slip corrupts the wheel's count, not the non-holonomic constraints,
    which keep full weight (weighting them too lets a vertical-velocity drift from
    an unmodelled accelerometer bias lock them out). The speed residual is divided
    by the measurement sigma (thesis listing), or by the innovation sigma
    (``igg_normalise_by_innovation``, and to re-acquire: after
    ``igg_reacquire_after`` rejected updates in a row, once the wheel turns again,
    so that a filter whose free-inertial drift has outgrown k1 measurement sigmas
    is not locked out for good). With ``frozen_count_is_slip`` an interval without a
    single pulse while the filter predicts more than k0 sigmas of speed is rejected
    outright: a small IGG weight still passes much of a wrong zero speed once the
    filter's own velocity sigma has grown past the odometer's during a slip."""
    reacquire = st.rejected_streak >= o.igg_reacquire_after and wheel_turning
    v = z_std[0] if (o.igg_normalise_by_innovation or reacquire) else residual[0] / np.sqrt(noise[0])
    w0 = float(kalman.igg_weight(v, o.igg_k0, o.igg_k1, o.igg_exponent))
    if o.frozen_count_is_slip and not wheel_turning and abs(residual[0]) > o.igg_k0 * np.sqrt(noise[0]):
        w0 = 0.0
    st.rejected_streak = st.rejected_streak + 1 if w0 == 0.0 else 0
    return np.array([w0, 1.0, 1.0])


def _apply_due_gnss(st: _State, setup: FilterSetup, pending: list, t_s: float) -> list:
    """Apply the fixes whose time has come (lever-arm compensated); return the rest."""
    rest = []
    for g in pending:
        if g.t_apply_s > t_s + 1e-9:
            rest.append(g)
            continue
        n = st.nav
        h, H = model.gnss_position_model(n.R_ned_b, setup.gnss_lever_b_m, setup.n_states)
        offset = model.ned_offset_m(g.lat_rad, g.lon_rad, g.h_m, n.lat_rad, n.lon_rad, n.h_m)
        upd = kalman.update(st.P, H, offset - h, g.sigma_ned_m**2)
        st.note(_Event(upd.dx, interval=False))
        log.debug("GNSS %s at %.2f s: residual %s m", g.name, t_s, np.round(offset - h, 3))
        st.P = upd.P
        st.correct(upd.dx)
    return rest


# --- time reversal -------------------------------------------------------------------
def reverse_setup(setup: FilterSetup, start: NavState, gyro_bias_b_rad_per_s: np.ndarray,
                  accel_bias_b_m_per_s2: np.ndarray, gnss: tuple[GnssUpdate, ...]) -> FilterSetup:
    """The same run seen backwards in time: t -> -t, omega -> -omega, Earth rate
    negated, wheel distance counted from the end, windows and fixes mirrored.
    ``start`` is the backward pass's initial state in *reversed* time (velocity
    negated), ``gyro_bias_b_rad_per_s`` its gyro bias (minus the forward-time one)
    and ``accel_bias_b_m_per_s2`` its accelerometer bias (the same as forward);
    ``gnss`` the fixes with their times in reversed time."""
    t_odo = -setup.odo_t_s[::-1]
    d = setup.odo_distance_m
    return FilterSetup(
        t_s=-setup.t_s[::-1], omega_b_rad_per_s=-setup.omega_b_rad_per_s[::-1],
        f_b_m_per_s2=setup.f_b_m_per_s2[::-1], odo_t_s=t_odo, odo_distance_m=d[-1] - d[::-1],
        speed_sign=-setup.speed_sign, zupt_windows_s=tuple((-b, -a) for a, b in reversed(setup.zupt_windows_s)),
        gnss=gnss, start=start, gyro_bias_b_rad_per_s=gyro_bias_b_rad_per_s,
        accel_bias_b_m_per_s2=accel_bias_b_m_per_s2, P0=setup.P0, n_states=setup.n_states,
        robust=setup.robust, odo_lever_b_m=setup.odo_lever_b_m, gnss_lever_b_m=setup.gnss_lever_b_m,
        q_psd=setup.q_psd, bias_tau_s=setup.bias_tau_s, odo_noise_m_per_s=setup.odo_noise_m_per_s,
        options=setup.options, earth=setup.earth.reversed(), scale_error=setup.scale_error,
        metres_per_pulse=setup.metres_per_pulse, odo_jitter_var_m2_per_s=setup.odo_jitter_var_m2_per_s,
        smoother_record=setup.smoother_record, covariance_substeps=setup.covariance_substeps)


def unreverse_output(out: FilterOutput) -> FilterOutput:
    """A backward pass's output in forward time (velocity and its covariance terms negated)."""
    T = np.ones(out.P.shape[-1])
    T[VEL] = -1.0
    return FilterOutput(
        -out.t_s[::-1], out.lat_rad[::-1], out.lon_rad[::-1], out.h_m[::-1], -out.v_ned_m_per_s[::-1],
        out.R_ned_b[::-1], -out.cov_t_s[::-1], (T[:, None] * out.P * T)[::-1], out.mount_hist_rad[::-1],
        -out.odo_t_s[::-1],
        out.odo_weight[::-1], out.odo_standardised_residual[::-1], out.mount_rad, out.mount_sigma_rad,
        -out.gyro_bias_b_rad_per_s, out.accel_bias_b_m_per_s2, out.scale_hist[::-1], out.scale_error,
        out.scale_error_sigma)


# --- combination -----------------------------------------------------------------------
def covariance_at(out: FilterOutput, t_s: np.ndarray, backward: bool = False) -> np.ndarray:
    """Error-state covariance held from the latest covariance epoch at or before each t
    (the pass's own time order: for an unreversed backward pass, ``backward=True``, the
    earliest epoch at or after t, which is where that pass came from)."""
    return out.P[_cov_index(out, t_s, backward)]


def _cov_index(out: FilterOutput, t_s: np.ndarray, backward: bool = False) -> np.ndarray:
    if backward:
        k = np.searchsorted(out.cov_t_s, t_s - 1e-9, side="left")
    else:
        k = np.searchsorted(out.cov_t_s, t_s + 1e-9, side="right") - 1
    return np.clip(k, 0, len(out.cov_t_s) - 1)


def _covariance_interpolated(out: FilterOutput, t_s: np.ndarray) -> np.ndarray:
    """The pass's covariance linearly interpolated in time between its covariance epochs
    (K, n, n). Held from one epoch to the next instead, the fusion gain steps at every
    0.1 s epoch and with it the fused track, by the gain's change times the passes'
    difference (~1 mm per step on the reference W: +2-4 % of centreline length)."""
    c = out.cov_t_s
    j = np.clip(np.searchsorted(c, t_s, side="right") - 1, 0, len(c) - 1)
    j1 = np.minimum(j + 1, len(c) - 1)
    span = c[j1] - c[j]
    w = np.where(span > 0, (t_s - c[j]) / np.where(span > 0, span, 1.0), 0.0).clip(0.0, 1.0)
    return (1.0 - w)[:, None, None] * out.P[j] + w[:, None, None] * out.P[j1]


def combine(forward: FilterOutput, backward: FilterOutput,
            chunk: int = 20_000, interpolate: bool = True, at_updates: bool = False) -> tuple[FilterOutput, np.ndarray]:
    """Two-filter (Fraser-Potter) fusion of a forward pass and an unreversed backward
    pass at the forward pass's epochs. Where the backward pass has no estimate the
    forward one is kept. Returns the fused output (its final mount and k: the fused
    values with the smallest variance; its covariances: the fused ones at the forward
    pass's covariance epochs) and the fused position covariance at every forward
    epoch (K, 3, 3). Works through the epochs in chunks of ``chunk``, so no (K, n, n)
    array is ever held (1 km: ~330 000 epochs x 19 x 19 doubles = 1 GB each).

    ``at_updates=True`` (the forward pass run with ``FilterSetup.smoother_record``): the
    fusion is evaluated at the forward pass's update epochs only, where each pass's
    estimate and covariance are its filter's after the epoch's corrections, and the
    fused error of the forward pass is carried between them as ``rts_smooth`` carries
    its smoothed error (``_corrected``): from the fused error after epoch k to the fused
    error before epoch k+1's corrections (the fused error after them plus those
    corrections), linear for attitude and velocity, cubic Hermite for position with the
    velocity errors as slopes. The forward pass's own corrections at the epochs are
    then undone where they are made, and the fused track is continuous: between two
    epochs it is the forward pass's mechanised track less a smooth error. (Interpolating
    the fused correction linearly over a pass whose corrections were spread by a
    cubic of their own left the difference of the two shapes in the track: up to
    0.14 m in the exit window, where the forward pass's exit fix corrects 1.7 m, and
    +1.8 % of centreline length on the reference W, seed 1.)"""
    n = forward.P.shape[-1]
    # + mount pitch, heading, scale error (not the quantisation: each pass's own bookkeeping)
    joint = np.concatenate([_JOINT, np.arange(model.N_NAV, min(n, model.N_SCALE))])
    i_f_all = _cov_index(forward, forward.t_s)
    t_b = backward.t_s
    idx_c = np.clip(np.searchsorted(t_b, forward.t_s), 0, len(t_b) - 1)
    both_all = np.abs(t_b[idx_c] - forward.t_s) < 1e-6
    if at_updates:  # evaluate the fusion at the update epochs only, the fused error carried between
        if forward.smoother is None:
            raise ValueError("combine(at_updates=True) needs a forward pass run with FilterSetup.smoother_record")
        anchors = np.asarray(forward.smoother.index)
        sel = np.zeros(len(forward.t_s), bool)
        sel[anchors] = True
        both_all &= sel
        x_all = np.full((len(forward.t_s), n), np.nan)
    lat, lon, h = forward.lat_rad.copy(), forward.lon_rad.copy(), forward.h_m.copy()
    v, R = forward.v_ned_m_per_s.copy(), forward.R_ned_b.copy()
    P_pos = forward.P[:, POS, POS][i_f_all]
    # the fused covariance at the forward covariance epochs (the samples where each is recorded)
    cov_sample = np.clip(np.searchsorted(forward.t_s, forward.cov_t_s - 1e-9), 0, len(forward.t_s) - 1)
    P_cov = forward.P.copy()
    best_mount = (np.inf, forward.mount_rad, forward.mount_sigma_rad)
    best_scale = (np.inf, forward.scale_error, forward.scale_error_sigma)
    for c0 in range(0, len(forward.t_s), chunk):
        sl = slice(c0, min(c0 + chunk, len(forward.t_s)))
        k_f = c0 + np.flatnonzero(both_all[sl])
        if not len(k_f):
            continue
        k_b = idx_c[k_f]
        i_f = i_f_all[k_f]
        i_b = _cov_index(backward, t_b[k_b], backward=True)
        if interpolate:
            P_f, P_b = _covariance_interpolated(forward, forward.t_s[k_f]), _covariance_interpolated(backward, t_b[k_b])
        else:
            P_f, P_b = forward.P[i_f], backward.P[i_b]
        # d = x_f - x_b, the difference of the two passes' error states (model.py signs:
        # estimate - truth for attitude, velocity, position; truth - estimate for the mount and k)
        d = np.zeros((len(k_f), n))
        d[:, ATT] = matrix_to_rotvec(forward.R_ned_b[k_f] @ np.swapaxes(backward.R_ned_b[k_b], -1, -2))
        d[:, VEL] = forward.v_ned_m_per_s[k_f] - backward.v_ned_m_per_s[k_b]
        lat_f, h_f = forward.lat_rad[k_f], forward.h_m[k_f]
        r_n, r_e = radii_of_curvature_m(lat_f)
        d[:, 6] = (lat_f - backward.lat_rad[k_b]) * (r_n + h_f)
        d[:, 7] = (forward.lon_rad[k_f] - backward.lon_rad[k_b]) * (r_e + h_f) * np.cos(lat_f)
        d[:, 8] = -(h_f - backward.h_m[k_b])
        if n > model.N_NAV:
            d[:, MOUNT] = backward.mount_hist_rad[i_b] - forward.mount_hist_rad[i_f]
        if n > model.N_MOUNT:
            d[:, SCALE] = backward.scale_hist[i_b] - forward.scale_hist[i_f]
        x = np.zeros_like(d)
        P_s = P_f.copy()
        for group in (joint, _VELOCITY):
            ix = np.ix_(group, group)
            Pf_g, Pb_g = P_f[(slice(None),) + ix], P_b[(slice(None),) + ix]
            gain = np.linalg.solve(Pf_g + Pb_g, Pf_g).transpose(0, 2, 1)  # P_f S^-1 (S, P_f symmetric)
            x[:, group] = np.einsum("kij,kj->ki", gain, d[:, group])
            P_s[(slice(None),) + ix] = Pf_g - gain @ Pf_g
        if at_updates:
            x_all[k_f] = x
        else:
            R[k_f] = rotvec_to_matrix(-x[:, ATT]) @ R[k_f]
            v[k_f] -= x[:, VEL]
            lat[k_f] -= x[:, 6] / (r_n + h_f)
            lon[k_f] -= x[:, 7] / ((r_e + h_f) * np.cos(lat_f))
            h[k_f] += x[:, 8]
        P_pos[k_f] = P_s[:, POS, POS]
        at_cov = np.isin(k_f, cov_sample)
        if np.any(at_cov):
            P_cov[np.searchsorted(cov_sample, k_f[at_cov])] = P_s[at_cov]
        if n > model.N_NAV:
            var = np.diagonal(P_s[:, MOUNT, MOUNT], axis1=-2, axis2=-1).sum(axis=1)
            j = int(np.argmin(var))
            if var[j] < best_mount[0]:
                best_mount = (var[j], forward.mount_hist_rad[i_f[j]] + x[j, MOUNT],
                              np.sqrt(np.diagonal(P_s[j, MOUNT, MOUNT])))
        if n > model.N_MOUNT:
            var_k = P_s[:, SCALE, SCALE]
            j = int(np.argmin(var_k))
            if var_k[j] < best_scale[0]:
                best_scale = (var_k[j], float(forward.scale_hist[i_f[j]] + x[j, SCALE]), float(np.sqrt(var_k[j])))
    if at_updates:
        ok = np.flatnonzero(~np.isnan(x_all[anchors, 0]))  # anchors the backward pass covers
        e_plus = np.where(np.isnan(x_all[anchors]), 0.0, x_all[anchors])
        nav = _corrected(forward, anchors, e_plus, _before_corrections(forward.smoother, e_plus))
        lat, lon, h, v, R = nav['lat_rad'], nav['lon_rad'], nav['h_m'], nav['v_ned_m_per_s'], nav['R_ned_b']
        if len(ok):
            k_ok = anchors[ok]
            inside = np.arange(k_ok[0], k_ok[-1] + 1)
            P_pos[inside] = np.stack([[np.interp(inside, k_ok, P_pos[k_ok, a, b]) for b in range(3)]
                                      for a in range(3)]).transpose(2, 0, 1)
    fused = FilterOutput(forward.t_s, lat, lon, h, v, R, forward.cov_t_s, P_cov, forward.mount_hist_rad,
                         forward.odo_t_s, forward.odo_weight, forward.odo_standardised_residual,
                         best_mount[1], best_mount[2], forward.gyro_bias_b_rad_per_s,
                         forward.accel_bias_b_m_per_s2, forward.scale_hist, best_scale[1], best_scale[2])
    return fused, P_pos


# --- Rauch-Tung-Striebel smoother ----------------------------------------------------------
def rts_smooth(out: FilterOutput, lag_one: bool = False) -> FilterOutput:
    """The RTS smoother of one pass run with ``FilterSetup.smoother_record`` (closed-loop
    error-state form, e.g. Groves 2013 Section 3.4.2 with the feedback of every update
    undone: the error before an epoch's corrections is e^- = e^+ + dx, to first order).

    Backward over the update intervals k = U-1 .. 0, from the filtered end (e_s = 0):
    the smoothed error before epoch k+1's corrections, e_s^- = A e_s + dx through that
    epoch's events in reverse (A = I unless an event marginalised a quantisation
    state; then its smoothed error from the kept variables), and
    e_s(k) = C e_s^-(k+1), C = P_k^+ Phi^T (P_{k+1}^-)^-1,
    P_s(k) = P_k^+ + C (P_s^-(k+1) - P_{k+1}^-) C^T.
    Only the update epochs' matrices are kept (no per-sample or per-sub-step covariance
    history); inside an interval, where no measurement falls, the smoothed error goes
    from e_s(k) to e_s^-(k+1): linear for attitude and velocity, cubic Hermite for
    position with the velocity errors as its slopes (dp' = dv), so the smoothed track
    is continuous through the corrections (their steps are what the filter's output
    has at every update). Returns the pass with the nominal states corrected, the
    smoothed covariance at the update epochs (``cov_t_s``) and the smoothed mount and
    odometer scale error (random constants: one value).

    ``lag_one=True``: each interval is smoothed with its own end's interval corrections
    only (e_s(k) = 0 after epoch k, e_s^-(k+1) = epoch k+1's odometer / ZUPT
    corrections): the odometer update is the mean speed over the interval, so its
    correction belongs to the whole interval, not only to the samples after it. A GNSS
    fix is about its instant and stays a step at its epoch (spread, the exit fix's
    metres of correction would move the estimate through the still window before it:
    the same length, and a probe that moves while it stands still). The pass's output
    is then continuous through its odometer and ZUPT updates, its covariances (the
    filter's, at the covariance epochs) and estimates otherwise the filter's; this is
    the output of the causal variants (``EkfOptions.interval_corrections``).
    Limitation: inside a still interval the spread correction still moves the estimate
    (a first ZUPT's position correction through the correlations: 0.87 m on ekf-tc,
    reference W seed 1).

    The recursion is exact for a linear-Gaussian model (tests/ekf/test_ekf_rts.py checks
    it against the joint-Gaussian smoother), so unlike the two-filter fusion, which
    anchors each pass at its own fix, it is only as good as the model's dynamics: with
    the accelerometer-bias process noise of the in-run instability alone, it carried the
    bias learnt by the exit back over the whole pull (reference W seed 1: 0.273 m max
    height against the two-filter's 0.042 m; ``EkfOptions.accel_attitude_error_m_per_s2``
    says why and what fixed it)."""
    rec = out.smoother
    if rec is not None and lag_one:
        return _lag_one(out, rec)
    if rec is None:
        raise ValueError("rts_smooth needs a pass run with FilterSetup.smoother_record")
    U = len(rec.phi)
    n = rec.P_plus[0].shape[0]
    e_plus = np.zeros((U + 1, n))
    e_minus = np.zeros((U + 1, n))  # e_minus[k + 1]: before epoch k+1's corrections
    P_s = np.empty((U + 1, n, n))
    P_s[U] = rec.P_plus[U]
    for k in range(U - 1, -1, -1):
        e, P = e_plus[k + 1], P_s[k + 1]
        for ev in reversed(rec.events[k]):
            if ev.A is not None:
                e, P = ev.A @ e, ev.A @ P @ ev.A.T + ev.Sigma
            e = e + ev.dx
        e_minus[k + 1] = e
        C = np.linalg.solve(rec.P_minus[k], rec.phi[k] @ rec.P_plus[k]).T  # P+ Phi^T (P-)^-1
        e_plus[k] = C @ e
        Pk = rec.P_plus[k] + C @ (P - rec.P_minus[k]) @ C.T
        P_s[k] = 0.5 * (Pk + Pk.T)

    nav = _corrected(out, rec.index, e_plus, e_minus)
    lat, lon, h, v, R = nav['lat_rad'], nav['lon_rad'], nav['h_m'], nav['v_ned_m_per_s'], nav['R_ned_b']
    mount_hist = np.zeros((U + 1, 2))
    mount, mount_sigma = out.mount_rad, out.mount_sigma_rad
    if n > model.N_NAV:
        mount_hist = out.mount_nominal_rad + e_plus[:, MOUNT]
        mount = mount_hist[0].copy()
        mount_sigma = np.sqrt(np.diag(P_s[0])[MOUNT])
    scale_hist = np.zeros(U + 1)
    scale, scale_sigma = out.scale_error, out.scale_error_sigma
    if n > model.N_MOUNT:
        scale_hist = out.scale_nominal + e_plus[:, SCALE]
        scale, scale_sigma = float(scale_hist[0]), float(np.sqrt(P_s[0, SCALE, SCALE]))
    return FilterOutput(out.t_s, lat, lon, h, v, R, np.asarray(rec.t_s, float), P_s, mount_hist, out.odo_t_s,
                        out.odo_weight, out.odo_standardised_residual, mount, mount_sigma,
                        out.gyro_bias_b_rad_per_s, out.accel_bias_b_m_per_s2, scale_hist, scale, scale_sigma)


def _corrected(out: FilterOutput, idx: np.ndarray, e_plus: np.ndarray, e_minus: np.ndarray) -> dict:
    """The pass's nominal states corrected by an error state known after each update
    epoch's corrections (``e_plus``) and before them (``e_minus``; see rts_smooth)."""
    n = e_plus.shape[1]
    U = len(e_plus) - 1
    # the smoothed error at every sample
    K = len(out.t_s)
    err = np.zeros((K, n))
    err[idx] = e_plus
    for k in range(U):
        a, b = int(idx[k]), int(idx[k + 1])
        if b - a < 2:
            continue
        inner = np.arange(a + 1, b)
        T = out.t_s[b] - out.t_s[a]
        s = ((out.t_s[inner] - out.t_s[a]) / T)[:, None]
        e0, e1 = e_plus[k], e_minus[k + 1]
        err[inner] = (1.0 - s) * e0 + s * e1
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        err[inner, 6:9] = h00 * e0[6:9] + h10 * T * e0[3:6] + h01 * e1[6:9] + h11 * T * e1[3:6]

    lat, lon, h = out.lat_rad.copy(), out.lon_rad.copy(), out.h_m.copy()
    r_n, r_e = radii_of_curvature_m(lat)
    lat -= err[:, 6] / (r_n + h)
    lon -= err[:, 7] / ((r_e + h) * np.cos(out.lat_rad))
    h += err[:, 8]
    v = out.v_ned_m_per_s - err[:, VEL]
    R = rotvec_to_matrix(-err[:, ATT]) @ out.R_ned_b
    return dict(lat_rad=lat, lon_rad=lon, h_m=h, v_ned_m_per_s=v, R_ned_b=R)


def _before_corrections(rec: SmootherRecord, e_plus: np.ndarray, intervals_only: bool = False) -> np.ndarray:
    """The error before each update epoch's corrections from the error after them:
    e_minus[k+1] = A e_plus[k+1] + dx through epoch k+1's events in reverse (``_Event``).
    ``intervals_only``: a GNSS fix (an event about its instant, not the interval) is
    left where it is made, a step at its epoch."""
    e_minus = np.zeros_like(e_plus)
    for k in range(len(rec.phi)):
        e = e_plus[k + 1]
        for ev in reversed(rec.events[k]):
            e = ev.A @ e if ev.A is not None else e
            if ev.interval or not intervals_only:
                e = e + ev.dx
        e_minus[k + 1] = e
    return e_minus


def _lag_one(out: FilterOutput, rec: SmootherRecord) -> FilterOutput:
    e_plus = np.zeros((len(rec.phi) + 1, rec.P_plus[0].shape[0]))
    return dataclasses.replace(out, **_corrected(out, rec.index, e_plus,
                                                 _before_corrections(rec, e_plus, intervals_only=True)))


def position_covariance_at(out: FilterOutput, t_s: np.ndarray, backward: bool = False) -> np.ndarray:
    """The position block of ``covariance_at`` (K, 3, 3) without the full (K, n, n)."""
    return out.P[:, POS, POS][_cov_index(out, t_s, backward)]
