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
class RelativePositionCovariance:
    """The smoother's joint posterior of neighbouring keyframe positions relative to each
    other (factor graph, ``graphmap.graph.joint``), what bend radius sigma needs (``graphmap.asbuilt``).

    Window ``w`` holds keyframes ``start[w] .. start[w] + L - 1`` (``L = 2 x band``, fewer
    at the end of the pass); ``sqrt_cov_m[w]`` (3L x 3L) is ``S`` with ``Cov(u) = S S^T``
    for ``u_a = p_{start+a} - p_{start}`` in ``n`` (e/n/u; rows of ``a = 0`` are zero).
    Any keyframes at most ``band`` apart lie together in the window starting at
    ``band x floor(first / band)``."""

    t_s: np.ndarray  # (K,) keyframe times
    p_n_m: np.ndarray  # (K, 3) keyframe positions
    band: int
    start: np.ndarray  # (W,) first keyframe of each window (= w x band)
    length: np.ndarray  # (W,) keyframes in each window
    sqrt_cov_m: np.ndarray  # (W, 3 x 2band, 3 x 2band), zero-padded past a short window's end
    elimination: str = "cholesky"  # or "qr" (relative_position_covariance)

    def window_of(self, kf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For sets of keyframe indices ``kf`` (M, n): the window holding each set and
        whether it does (False: the set is more than ``band`` keyframes wide)."""
        kf = np.asarray(kf, int)
        w = np.clip(kf.min(axis=1) // max(self.band, 1), 0, len(self.start) - 1)
        ok = (kf.min(axis=1) >= self.start[w]) & (kf.max(axis=1) < self.start[w] + self.length[w])
        return w, ok

    def combination_variance(self, kf: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Variance of ``sum_a g[m, a] . p[kf[m, a]]`` for each row m, for weights whose sum
        over a is zero (a translation-invariant combination, e.g. a curvature's gradient:
        a common shift of the keyframes does not change it). ``kf`` (M, n) keyframe
        indices (repeats allowed), ``g`` (M, n, 3). NaN where the keyframes do not fit in
        one window."""
        kf = np.asarray(kf, int)
        g = np.asarray(g, float)
        out = np.full(len(kf), np.nan)
        if not len(kf):
            return out
        w, ok = self.window_of(kf)
        n3 = self.sqrt_cov_m.shape[1]
        for wi in np.unique(w[ok]):
            m = np.flatnonzero(ok & (w == wi))
            G = np.zeros((len(m), n3))
            a = kf[m] - self.start[wi]  # (m, n) window coordinates
            for c in range(3):
                np.add.at(G, (np.repeat(np.arange(len(m)), a.shape[1]), (3 * a + c).ravel()), g[m, :, c].ravel())
            out[m] = np.sum((G @ self.sqrt_cov_m[wi]) ** 2, axis=1)
        return out

    def relative_cov(self, i: int, j: int, ref: int) -> np.ndarray:
        """Cov(p_i - p_ref, p_j - p_ref) (3 x 3); KeyError when the three keyframes are not
        within ``band`` of each other."""
        kf = np.array([[i, j, ref]])
        w, ok = self.window_of(kf)
        if not ok[0]:
            raise KeyError(f"keyframes {i}, {j}, {ref} are more than {self.band} apart")
        w = int(w[0])
        s = self.sqrt_cov_m[w]
        b = lambda k: s[3 * (k - self.start[w]):3 * (k - self.start[w]) + 3]  # noqa: E731 - rows of u_k
        return (b(i) - b(ref)) @ (b(j) - b(ref)).T


@dataclass(frozen=True)
class SolverStage:
    """One stage of a method's solve, as the solver reported it (fg-batch's
    Levenberg-Marquardt stages, fg-isam2's updates and Gauss-Newton relinearisations, an
    EKF's smoothing pass). ``stage_lines`` renders them to the report's text.

    ``name`` is the stage's label: "stage" (an odometer warm start), "final", "pipe
    factors" (fg-batch's LM / fg-isam2's relinearisation with the pipe factors), "final
    relinearisation", "iSAM2" (the stream's updates), "smoother" (EKF); ``solver``: "LM",
    "Gauss-Newton" (iSAM2 rebuilt at the estimate), "iSAM2", "rts" or "fraser-potter".
    ``iterations``: LM accepted steps, Gauss-Newton iterations, iSAM2 updates, EKF passes
    (2: run again from the first pass's odometer scale error)."""

    name: str
    solver: str
    iterations: int
    converged: bool = True  # a tolerance was met (LM, Gauss-Newton); always True where nothing iterates
    counts_in_verdict: bool = True  # False: a warm start whose solution only starts the next stage
    kernel: str | None = None  # odometer (or pipe-factor) robust kernel: "huber", "tukey", "none"
    quantisation: str | None = None  # odometer pulse quantisation: "white", "state", "none"
    warm_start: bool = False  # a stage solved to start the next one (fg-isam2's pipe-factor warm start)
    factors: int | None = None  # pipe factors in the stage
    error_before: float | None = None  # graph error (0.5 chi2) at the start and end (LM)
    error_after: float | None = None
    last_step_m: float | None = None  # Gauss-Newton: largest keyframe move of the last iteration
    keyframes: int | None = None  # iSAM2: keyframes in the estimate
    downweighted: int | None = None  # odometer increments weighted below 0.5 at this stage's solution
    restart_scale_error: float | None = None  # EKF: k the second pass started from
    stated_scale_error: float | None = None  # EKF: run.yaml's k (beside restart_scale_error)
    scope: str = ""  # which pass of a joint solve ("pass A"), "" for a single pass


def _stage_lines(s: SolverStage) -> list[str]:
    flag = "" if s.converged or not s.counts_in_verdict else " (not converged)"
    if s.solver == "LM":
        what = (f"{s.factors}, {s.kernel}" if s.name == "pipe factors"
                else "the final graph from another track that meets both fixes" if s.name.startswith("heading mode")
                else f"{s.kernel}, quantisation {s.quantisation}")
        lines = [f"{s.name} ({what}): {s.iterations} LM iterations, "
                 f"error {s.error_before:.4g} -> {s.error_after:.4g}{flag}"]
    elif s.solver == "Gauss-Newton":
        gn = (f"{s.iterations} Gauss-Newton iteration(s) (iSAM2 rebuilt at the estimate), last step "
              f"{1e3 * s.last_step_m:.3f} mm{flag}")
        if s.name == "pipe factors":
            lines = [f"pipe factors ({s.factors}, {'warm start' if s.warm_start else 'final'}) added; "
                     f"relinearisation: {gn}"]
        else:
            lines = [f"{s.name}: {gn}"]
    elif s.solver == "iSAM2":
        lines = [f"iSAM2: {s.iterations} updates, {s.keyframes} keyframes"]
    elif s.solver in ("rts", "fraser-potter"):  # the method itself is described in the notes
        lines = []
        if s.restart_scale_error is not None:
            k, k0 = 100 * s.restart_scale_error, 100 * (s.stated_scale_error or 0.0)
            lines.append(f"odometer scale error: the pass run again from the smoothed k = {k:+.2f} % "
                         f"(run.yaml: {k0:+.2f} %)" if s.solver == "rts" else
                         f"odometer scale error: both passes run again from the first fusion's k = {k:+.2f} % "
                         f"(run.yaml: {k0:+.2f} %)")
    else:
        raise ValueError(f"unknown solver {s.solver!r} of stage {s.name!r}")
    if s.downweighted:
        lines.append(downweighted_text(s.downweighted))
    return [f"{s.scope}: {line}" for line in lines] if s.scope else lines


def downweighted_text(n: int) -> str:
    """The remark on odometer increments the robust kernel weighted below 0.5."""
    return f"{n} odometer increment(s) down-weighted below 0.5 (slip?)"


def stage_lines(stages) -> tuple[str, ...]:
    """The report's text of solver stages, in order (the one place it is written)."""
    return tuple(line for s in stages for line in _stage_lines(s))


def stages_converged(stages) -> bool:
    """False if a stage whose convergence counts in the verdict did not converge."""
    return all(s.converged for s in stages if s.counts_in_verdict)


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
    notes: tuple[str, ...] = ()  # human-readable remarks for the report, besides the solver stages
    quality: Quality | None = None  # the adjustment's self-test (graphmap.integrity)
    joint_position_cov: RelativePositionCovariance | None = None  # neighbouring keyframes' joint posterior (FG only)
    stages: tuple[SolverStage, ...] = ()  # the solve, stage by stage (rendered by stage_lines)

    @property
    def remarks(self) -> tuple[str, ...]:
        """The report's remarks: the solver stages' text (``stage_lines``), then the notes."""
        return stage_lines(self.stages) + tuple(self.notes)
