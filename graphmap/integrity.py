"""The adjustment tests itself: a quality verdict (PASS / WARN / FAIL, with reasons)
for an estimate, so that a wrong centreline does not go out silently.

Factor graph (fg-batch, fg-isam2's final graph): ``assess_graph``.

- Non-finite values (states, the graph's error, marginal sigmas): FAIL.
- Convergence: a solver stage (``graphmap.results.SolverStage``, warm starts aside) that
  did not converge, or a Gauss-Newton
  step from the solution that still lowers the cost by more than
  ``convergence_rel_decrease``: FAIL (not a minimum).
- Global test: every factor's residual whitened with its *base* noise model (the
  robust kernel's M-estimator taken off); rows the kernel weighted below 0.5 are
  counted apart (``rejected_rows``) and left out. s0^2 = chi2 / dof, dof = accepted
  rows - state dimensions. The test bound is the chi2(dof) quantile at
  ``global_alpha`` (Wilson-Hilferty). graphmap's noise models are conservative
  (clean runs give s0^2 ~ 0.3), so the test catches gross misfit only; the tests below
  are the sharp ones.
- Data snooping per factor: the factor's chi2 against the chi2(rows) quantile at
  ``factor_alpha`` / number of factors (Bonferroni), without the redundancy number
  (conservative: a residual is at most its normalised residual).
- GNSS fixes (w-test): residual e = estimate - fix; Q_ee = Q_ll - Q_xx per axis with
  Q_xx the posterior covariance of the position at the fix (marginals), redundancy
  r = Q_ee / Q_ll, w = e / sqrt(Q_ee) where r >= ``min_redundancy``. With two fixes
  (entry and exit) and a free odometer scale, mount and heading, r is ~0: the fixes
  fit exactly whatever they say, and a wrong one shows only as a calibration far from
  its prior or an implausible slip - then the reason says that entry and exit cannot
  be told apart.
- Calibration against its prior (odometer scale error, mount pitch/heading):
  w = (estimate - prior) / sqrt(sigma_prior^2 - sigma_posterior^2).
- Slip plausibility: a slip is the wheel stopping while the probe moves. Rejected
  increments are grouped into spans; implausible are: spans longer than
  ``slip_span_warn_s``, a rejected distance above ``slip_fraction_warn`` of the
  odometer's, a wheel that counted (inside a span, its end increments excepted) more
  than ``slip_counted_fraction`` of the motion, and rejected increments where the
  odometer counted more than the probe moved.

EKF methods: ``assess_filter`` (non-finite values, the robust weights' rejected share,
mount estimates against their prior).

Thresholds (``IntegritySettings``) were set on clean simulated runs for <= 5 % false
WARN/FAIL (``scripts/benchmark_integrity.py``; sample_runs/benchmarks/integrity.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Callable

import numpy as np

from graphmap.results import (FactorGroupFit, FixCheck, PriorCheck, Quality, SlipCheck, TrajectoryEstimate,
                              stages_converged)

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"
_RANK = {PASS: 0, WARN: 1, FAIL: 2}


@dataclass(frozen=True)
class IntegritySettings:
    global_alpha: float = 1e-3  # chi2 test of s0^2 (upper tail)
    factor_alpha: float = 1e-3  # per-factor snooping, family-wise (Bonferroni over the factors)
    w_warn: float = 3.29  # normalised residual: two-sided alpha 1e-3
    w_fail: float = 5.0
    min_redundancy: float = 0.01  # below it a fix component is not testable
    prior_w_warn: float = 3.0  # calibration against its prior
    prior_w_fail: float = 5.0
    scale_error_plausible: float = 0.05  # |k - run.yaml's k| beyond this: more than a worn tyre or a stale
    scale_error_implausible: float = 0.15  # calibration does (WARN); beyond this: a unit or fix mistake (FAIL)
    weight_rejected: float = 0.5  # a row weighted below this counts as rejected
    slip_span_warn_s: float = 10.0
    slip_span_fail_s: float = 20.0
    slip_fraction_warn: float = 0.12  # rejected distance / odometer distance
    slip_fraction_fail: float = 0.25
    slip_counted_fraction: float = 0.5  # a rejected increment whose wheel counted this share of the motion
    slip_counted_warn: tuple[float, float] = (0.3, 0.01)  # ... summed over the spans' interior increments:
    slip_counted_fail: tuple[float, float] = (1.0, 0.03)  # (metres, share of the odometer distance), the larger
    counted_more_warn: tuple[float, float] = (0.2, 0.005)  # rejected increments where the odometer counted more
    counted_more_fail: tuple[float, float] = (1.0, 0.02)  # than the probe moved (as above)
    convergence_rel_decrease: float = 1e-3  # a Gauss-Newton step from the solution lowers the cost by more


def chi2_quantile(dof: int, upper_alpha: float) -> float:
    """chi2(dof) quantile with upper-tail probability ``upper_alpha`` (Wilson-Hilferty;
    within 0.5 % of the exact value for dof >= 10 at alpha >= 1e-6)."""
    z = NormalDist().inv_cdf(1.0 - upper_alpha)
    d = max(int(dof), 1)
    return d * (1.0 - 2.0 / (9.0 * d) + z * math.sqrt(2.0 / (9.0 * d))) ** 3


def verdict_of(findings: list[tuple[str, str]]) -> tuple[str, tuple[str, ...]]:
    """(level, reason) pairs -> the worst level and the reasons, FAILs first."""
    if not findings:
        return PASS, ()
    worst = max(findings, key=lambda f: _RANK[f[0]])[0]
    ordered = sorted(findings, key=lambda f: -_RANK[f[0]])
    return worst, tuple(r for _, r in ordered)


# --- the factors of a graphmap graph ------------------------------------------------------
def factor_group(factor) -> str:
    """The kind of a factor built by graphmap.graph (by its class, keys and dimension)."""
    import gtsam

    name = type(factor).__name__
    chars = [chr(gtsam.Symbol(k).chr()) for k in factor.keys()]
    if name in ("CombinedImuFactor", "ImuFactor"):
        return "imu"
    if name == "LinearContainerFactor" and set(chars) <= {"b", "t"}:
        return "bias process"
    if name == "BetweenFactorPose3":
        return "no-motion"
    if name == "PriorFactorConstantBias":
        return "bias prior"
    if name == "PriorFactorPose3":
        return "attitude prior"
    if name == "GPSFactor":
        return "gnss"
    if name == "PriorFactorVector":
        return {"v": "zero-velocity", "q": "quantisation prior", "c": "calibration prior"}.get(chars[0], "prior")
    if name == "CustomFactor":
        if chars[:4] == ["x", "v", "b", "c"]:
            return "odometer" if factor.dim() == 1 else "non-holonomic"
        if factor.dim() == 3 and chars in (["x"], ["x", "v"]):
            return "gnss"
        return "pipe"
    return name


def _whitened(factor, values) -> tuple[np.ndarray, np.ndarray]:
    """Residual whitened by the base noise model, and each row's robust weight (1 if none)."""
    import gtsam

    if isinstance(factor, gtsam.LinearContainerFactor):  # a linear factor (the bias process): b = -r
        _, b = factor.linearize(values).jacobian()
        return -np.asarray(b, float), np.ones(len(b))
    nm = factor.noiseModel()
    e = np.asarray(factor.unwhitenedError(values), float)
    if isinstance(nm, gtsam.noiseModel.Robust):
        base = np.asarray(nm.noise().whiten(e), float)
        robust = np.asarray(nm.whiten(e), float)
        safe = np.where(base == 0.0, 1.0, base)
        w = np.where(base == 0.0, 1.0, (robust / safe) ** 2)
        return base, w
    return np.asarray(nm.whiten(e), float), np.ones(len(e))


def _factor_time(factor, t_of_key: Callable[[int], float | None]) -> float | None:
    for k in factor.keys():
        t = t_of_key(int(k))
        if t is not None:
            return t
    return None


def _values_finite(values) -> bool:
    import gtsam

    from graphmap.graph.keys import value_of

    for key in values.keys():
        v = value_of(values, key)
        a = v.matrix() if isinstance(v, gtsam.Pose3) else v.vector() if isinstance(v, gtsam.imuBias.ConstantBias) else v
        if not np.all(np.isfinite(a)):
            return False
    return True


def _gauss_newton_decrease(graph, values, prepare) -> float | None:
    """Relative cost decrease of one undamped Gauss-Newton step from ``values`` (None if
    the step cannot be solved)."""
    try:
        if prepare is not None:
            prepare(values)
        e0 = graph.error(values)
        lin = graph.linearize(values)
        trial = values.retract(lin.optimize())
        if prepare is not None:
            prepare(trial)
        e1 = graph.error(trial)
    except RuntimeError:
        return None
    finally:
        if prepare is not None:
            prepare(values)
    if not (math.isfinite(e0) and math.isfinite(e1)) or e0 <= 0:
        return None
    return (e0 - e1) / e0


# --- slip -------------------------------------------------------------------------------
def slip_check(t_kf_s: np.ndarray, counted_m: np.ndarray, moved_m: np.ndarray, weight: np.ndarray,
               s: IntegritySettings) -> SlipCheck:
    """Rejected odometer increments (weight < s.weight_rejected) of intervals
    [t_kf[i], t_kf[i+1]]: what the odometer counted and what the estimate moved."""
    rej = np.asarray(weight) < s.weight_rejected
    n = len(rej)
    counted_m = np.asarray(counted_m, float)[:n]
    moved_m = np.asarray(moved_m, float)[:n]
    longest = 0.0
    counted_inside = 0.0
    i = 0
    while i < n:
        if not rej[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and rej[j + 1]:
            j += 1
        longest = max(longest, float(t_kf_s[j + 1] - t_kf_s[i]))
        for m in range(i + 1, j):  # interior: the wheel should have stopped
            if counted_m[m] > s.slip_counted_fraction * abs(moved_m[m]):
                counted_inside += counted_m[m]
        i = j + 1
    more = np.where(rej & (counted_m > moved_m), counted_m - moved_m, 0.0)
    return SlipCheck(int(rej.sum()), longest, float(np.sum(np.abs(moved_m[rej]))), float(np.sum(counted_m)),
                     counted_inside, float(more.sum()))


def slip_findings(sc: SlipCheck, s: IntegritySettings) -> list[tuple[str, str]]:
    out = []
    if sc.rejected_increments == 0:
        return out
    frac = sc.rejected_distance_m / max(sc.odometer_distance_m, 1e-9)
    what = (f"{sc.rejected_increments} odometer increments rejected as slip ({sc.rejected_distance_m:.2f} m, "
            f"{100 * frac:.0f} % of the odometer's {sc.odometer_distance_m:.1f} m, longest {sc.longest_span_s:.0f} s)")
    if sc.longest_span_s > s.slip_span_fail_s or frac > s.slip_fraction_fail:
        out.append((FAIL, what + ": implausible for a slip; a wrong GNSS fix, metres_per_pulse or odometer data?"))
    elif sc.longest_span_s > s.slip_span_warn_s or frac > s.slip_fraction_warn:
        out.append((WARN, what + ": longer than a slip usually is; check the fixes and the odometer"))
    def over(x: float, limit: tuple[float, float]) -> bool:
        return x > max(limit[0], limit[1] * sc.odometer_distance_m)

    if over(sc.counted_while_rejected_m, s.slip_counted_warn):
        out.append((FAIL if over(sc.counted_while_rejected_m, s.slip_counted_fail) else WARN, f"the wheel counted {sc.counted_while_rejected_m:.2f} m inside the rejected spans: "
                          "not a slip (a slipping wheel stops); the misfit is elsewhere (a GNSS fix, the IMU?)"))
    if over(sc.counted_more_m, s.counted_more_warn):
        out.append((FAIL if over(sc.counted_more_m, s.counted_more_fail) else WARN, f"the odometer counted {sc.counted_more_m:.2f} m more than the probe moved in rejected "
                          "increments: not a slip; a wrong GNSS fix or metres_per_pulse?"))
    return out


# --- calibration ---------------------------------------------------------------------------
_CAL_NAMES = ("odometer scale error k", "mount pitch", "mount heading")


def prior_check(name: str, estimate: float, prior: float, prior_sigma: float,
                posterior_sigma: float | None) -> PriorCheck:
    q = prior_sigma ** 2 - (posterior_sigma or 0.0) ** 2
    q = max(q, (0.3 * prior_sigma) ** 2)  # a prior the data hardly touch: its residual stays small
    return PriorCheck(name, float(estimate), float(prior), float(prior_sigma), float((estimate - prior) / math.sqrt(q)))


def calibration_findings(checks, s: IntegritySettings, two_fixes: bool) -> list[tuple[str, str]]:
    out = []
    for c in checks:
        if not math.isfinite(c.w) or abs(c.w) <= s.prior_w_warn:
            continue
        deg = "mount" in c.name
        f = (lambda x: f"{math.degrees(x):.2f} deg") if deg else (lambda x: f"{x:+.4f}")
        cause = ("a wrong GNSS fix (entry and exit cannot be told apart with two fixes), a wrong "
                 "metres_per_pulse or calibration, or corrupt IMU data" if two_fixes else
                 "a wrong GNSS fix, metres_per_pulse or calibration, or corrupt IMU data")
        out.append((FAIL if abs(c.w) > s.prior_w_fail else WARN,
                    f"{c.name} {f(c.estimate)} is {abs(c.w):.1f} sigma from its prior {f(c.prior)} "
                    f"(sigma {f(c.prior_sigma)}): {cause}"))
    return out


# --- the factor graph -------------------------------------------------------------------------
def assess_graph(graph, values, builder, *, cov_p_n_m2: np.ndarray | None = None,
                 cal_cov: np.ndarray | None = None, marginals_error: str | None = None,
                 stages=(), prepare=None, odometer_weights=None, odometer_residuals=None,
                 settings: IntegritySettings | None = None, modes=None) -> Quality:
    """The verdict on a solved graphmap graph. ``builder``: the pass's
    ``graphmap.graph.GraphBuilder`` (its GNSS priors, odometer increments, keyframe times,
    calibration prior); ``cov_p_n_m2`` (K, 3, 3) and ``cal_cov`` (3, 3): marginals at
    ``values`` (None when not computed; ``marginals_error`` says why they failed);
    ``stages``: the solve's ``SolverStage`` records (one not converged is a FAIL);
    ``odometer_weights``: the robust weight of each distance increment (with
    ``odometer_residuals``, their whitened residuals; default ``builder.distance_residuals``);
    ``modes``: the heading-drift modes searched (``graphmap.graph.modes.ModeCheck``; an
    ambiguous plan is a WARN)."""
    import gtsam

    s = settings or IntegritySettings()
    prepare = prepare or getattr(builder, "prepare", None)
    findings: list[tuple[str, str]] = []
    notes: list[str] = []
    X, _, _, _ = builder.keys()
    K = builder.n_keyframes
    key_time = {int(X(k)): float(builder.t_kf_s[k]) for k in range(K)}

    # --- non-finite ----------------------------------------------------------------------
    if prepare is not None:
        prepare(values)
    total_error = graph.error(values)
    finite = math.isfinite(total_error) and _values_finite(values)
    if not finite:
        findings.append((FAIL, "non-finite values in the solution or its cost (corrupt input? the solver "
                               "could not move)"))
        verdict, reasons = verdict_of(findings)
        return Quality(verdict, reasons, notes=("nothing else was tested: the solution is not finite",))
    if cov_p_n_m2 is not None and not np.all(np.isfinite(cov_p_n_m2)):
        findings.append((FAIL, "non-finite position covariance"))
        cov_p_n_m2 = None
    if marginals_error is not None:
        findings.append((WARN, f"no uncertainty: the marginal covariances failed ({marginals_error})"))

    # --- convergence ---------------------------------------------------------------------
    converged = stages_converged(stages)
    if not converged:
        findings.append((FAIL, "the final Levenberg-Marquardt stage did not converge"))
    dec = _gauss_newton_decrease(graph, values, prepare)
    if dec is not None and dec > s.convergence_rel_decrease:
        converged = False
        findings.append((FAIL, f"not at a minimum: a Gauss-Newton step still lowers the cost by {100 * dec:.1f} %"))

    # --- heading-drift modes: another track that meets both fixes ---------------------------------
    if modes is not None and modes.ambiguous:
        findings.append((WARN, f"ambiguous plan: another track, up to {modes.rival_shift_m:.1f} m away, meets both "
                               f"fixes and fits the data almost as well (cost {modes.cost_gap:.2f} higher; the "
                               f"heading drift of a gyro-bias error). sigma includes both; a control point or compass heading "
                               f"mid-pass, or a second pass, tells them apart"))

    # --- residuals per factor ----------------------------------------------------------------
    groups: dict[str, list] = {}  # name -> [rows, rejected, chi2, max_abs, worst_t]
    per_factor = []  # (group, chi2 of accepted rows, accepted rows, t)
    rows = rejected = 0
    chi2 = 0.0
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        g = factor_group(f)
        r, w = _whitened(f, values)
        acc = w >= s.weight_rejected
        c = float(np.sum(r[acc] ** 2))
        rows += len(r)
        rejected += int(np.sum(~acc))
        chi2 += c
        st = groups.setdefault(g, [0, 0, 0.0, 0.0, None])
        st[0] += len(r)
        st[1] += int(np.sum(~acc))
        st[2] += c
        m = float(np.max(np.abs(r[acc]), initial=0.0))
        if m > st[3]:
            st[3] = m
            st[4] = _factor_time(f, key_time.get)
        if acc.any():
            per_factor.append((g, c, int(acc.sum()), f))
    n_states = int(values.dim())
    dof = rows - rejected - n_states
    fits = tuple(FactorGroupFit(g, a, b, c, m, t) for g, (a, b, c, m, t) in groups.items())
    s02 = chi2 / dof if dof > 0 else None
    limit = chi2_quantile(dof, s.global_alpha) if dof > 0 else None
    if dof <= 0:
        notes.append(f"no redundancy ({rows - rejected} accepted rows for {n_states} states): nothing is checked")
    elif chi2 > limit:
        findings.append((WARN if chi2 < 2 * limit else FAIL,
                         f"global test: variance factor {s02:.2f} above its bound {limit / dof:.2f} "
                         f"(chi2 {chi2:.0f}, {dof} degrees of freedom): the data do not fit the model"))
    n_f = max(len(per_factor), 1)
    worst = {}
    for g, c, d, f in per_factor:
        if g in ("gnss", "calibration prior"):
            continue  # tested below, with their redundancy
        bound = chi2_quantile(d, s.factor_alpha / n_f)
        if c > bound and c / bound > worst.get(g, (0.0, None))[0]:
            worst[g] = (c / bound, _factor_time(f, key_time.get), c, d)
    for g, (ratio, t, c, d) in worst.items():
        when = f" at t = {t:.1f} s" if t is not None else ""
        findings.append((FAIL if ratio > 4.0 else WARN,
                         f"{g} factor{when}: chi2 {c:.0f} for {d} rows, {ratio:.1f}x its bound "
                         f"(an outlier the model does not reject: {'corrupt IMU data?' if g == 'imu' else 'check the data there'})"))

    # --- GNSS fixes ------------------------------------------------------------------------
    fixes = []
    lever = np.asarray(builder.run.config.gnss.lever_arm_b_m, float)
    testable = 0
    for fix in builder.gnss_priors:
        pose = values.atPose3(X(fix.keyframe))
        if fix.t_s is None:
            e = pose.translation() + pose.rotation().matrix() @ lever - fix.p_n_m
        else:  # a fix taken while moving: its factor holds the residual at its instant
            e = _control_point_residual(graph, values, X(fix.keyframe), fix.p_n_m)
            if e is None:
                e = pose.translation() + pose.rotation().matrix() @ lever - fix.p_n_m
        sig2 = np.asarray(fix.sigma_enu_m, float) ** 2
        red = w_fix = None
        if cov_p_n_m2 is not None:
            q_ee = sig2 - np.diag(cov_p_n_m2[fix.keyframe])
            red_a = np.clip(q_ee / sig2, 0.0, 1.0)
            red = tuple(float(x) for x in red_a)
            w_fix = tuple(float(e[j] / math.sqrt(q_ee[j])) if red_a[j] >= s.min_redundancy else None
                          for j in range(3))
            testable += sum(x is not None for x in w_fix)
            for j, ax in enumerate("enu"):
                wj = w_fix[j]
                if wj is not None and abs(wj) > s.w_warn:
                    findings.append((FAIL if abs(wj) > s.w_fail else WARN,
                                     f"GNSS fix {fix.name!r}: {ax} residual {e[j]:+.3f} m, normalised {wj:+.1f} "
                                     f"(redundancy {red_a[j]:.2f}): the fix or its sigma is wrong"))
        fixes.append(FixCheck(fix.name, tuple(float(x) for x in e), red, w_fix))
    two_fixes = len(builder.gnss_priors) <= 2
    if cov_p_n_m2 is not None and fixes and testable == 0:
        notes.append("GNSS fixes: redundancy ~0 (each fix is absorbed by the scale, mount and heading states), "
                     "so they are not tested one by one; a wrong fix shows as a calibration off its prior or an "
                     "implausible slip" + (", and entry and exit cannot be told apart" if two_fixes else ""))

    # --- odometer: slip plausibility -------------------------------------------------------------
    o = builder.options
    sc = None
    try:
        r = builder.distance_residuals(values) if odometer_residuals is None else np.asarray(odometer_residuals)
        wt = np.asarray(odometer_weights, float)
        sig = builder.distance_sigma_m[builder.final_stage().quantisation][:len(r)]
        counted = np.asarray(builder.distance_m[:len(r)], float)
        moved = counted + r * sig
        sc = slip_check(builder.t_kf_s, counted, moved, wt, s)
        findings.extend(slip_findings(sc, s))
    except (AttributeError, KeyError, RuntimeError, TypeError) as exc:  # no odometer increments or weights
        notes.append(f"slip plausibility not tested ({exc})")

    # --- calibration against its prior --------------------------------------------------------
    cal_checks = ()
    try:
        cal = values.atVector(_cal_key())
        prior = np.asarray(builder.calibration_prior, float)  # run.yaml's calibration, not the start value
        sp = tuple(float(x) for x in builder.calibration_prior_sigma)
        post = np.sqrt(np.diag(cal_cov)) if cal_cov is not None else (None, None, None)
        cal_checks = tuple(prior_check(n, cal[j], prior[j], sp[j], None if post[j] is None else float(post[j]))
                           for j, n in enumerate(_CAL_NAMES))
        findings.extend(calibration_findings(cal_checks, s, two_fixes))
        dk = float(cal[0] - prior[0])
        if abs(dk) > s.scale_error_plausible:
            findings.append((FAIL if abs(dk) > s.scale_error_implausible else WARN,
                             f"the odometer reads {100 * dk:+.1f} % against run.yaml's calibration: more than a stale "
                             "calibration does; a wrong entry/exit fix along the pipe (absorbed by the scale; with "
                             "two fixes they cannot be told apart) or a wrong metres_per_pulse?"))
    except (AttributeError, RuntimeError, IndexError) as exc:
        notes.append(f"calibration not tested ({exc})")
    _ = gtsam  # imported for the factor classes above
    verdict, reasons = verdict_of(findings)
    return Quality(verdict, reasons, s02, chi2, dof, limit, rejected, fits, tuple(fixes), sc, cal_checks, converged,
                   tuple(notes))


def _cal_key() -> int:
    from gtsam.symbol_shorthand import C

    return C(0)


def _control_point_residual(graph, values, pose_key: int, p_meas: np.ndarray) -> np.ndarray | None:
    """Unwhitened error of the GNSS factor on ``pose_key`` (estimate - fix), if one is in the graph."""
    for i in range(graph.size()):
        f = graph.at(i)
        if f is not None and factor_group(f) == "gnss" and int(f.keys()[0]) == int(pose_key):
            return np.asarray(f.unwhitenedError(values), float)
    return None


# --- EKF ----------------------------------------------------------------------------------
def assess_filter(est: TrajectoryEstimate, mount_prior_sigma_rad: float,
                  settings: IntegritySettings | None = None) -> Quality:
    """What an EKF result can be checked for cheaply: non-finite output, the share of
    odometer updates the robust weighting rejected (and the longest run of them), and
    the mount estimates against their prior."""
    s = settings or IntegritySettings()
    findings: list[tuple[str, str]] = []
    arrays = [est.p_n_m, est.v_n_m_per_s, est.R_nb] + ([est.sigma_p_n_m] if est.sigma_p_n_m is not None else [])
    if not all(np.all(np.isfinite(a)) for a in arrays):
        findings.append((FAIL, "non-finite values in the filter's output"))
    notes = ["EKF: no global test and no w-test of the fixes (innovations are not kept)"]
    if est.robust_weights is not None and len(est.robust_weights.weight) > 1:
        rw = est.robust_weights
        rej = rw.weight < s.weight_rejected
        dt = float(np.median(np.diff(rw.t_s)))
        longest, run_ = 0, 0
        for x in rej:
            run_ = run_ + 1 if x else 0
            longest = max(longest, run_)
        span = longest * dt
        frac = float(rej.mean())
        if span > s.slip_span_fail_s or frac > s.slip_fraction_fail:
            findings.append((FAIL, f"{int(rej.sum())} odometer updates rejected (longest {span:.0f} s, "
                                   f"{100 * frac:.0f} %): implausible for a slip"))
        elif span > s.slip_span_warn_s or frac > s.slip_fraction_warn:
            findings.append((WARN, f"{int(rej.sum())} odometer updates rejected (longest {span:.0f} s, "
                                   f"{100 * frac:.0f} %): longer than a slip usually is"))
    c = est.calibration
    checks = ()
    if c is not None:
        checks = (prior_check("mount pitch", c.mount_pitch_rad, 0.0, mount_prior_sigma_rad, c.mount_pitch_sigma_rad),
                  prior_check("mount heading", c.mount_heading_rad, 0.0, mount_prior_sigma_rad,
                              c.mount_heading_sigma_rad))
        findings.extend(calibration_findings(checks, s, True))
    verdict, reasons = verdict_of(findings)
    return Quality(verdict, reasons, calibration=checks, notes=tuple(notes))


def quality_to_dict(q: Quality) -> dict:
    """metrics.json's ``quality`` (plain JSON: no nan; None where not computed)."""
    def num(x):
        return None if x is None or not math.isfinite(float(x)) else float(x)

    def tup(t):
        return None if t is None else [num(x) for x in t]

    return {
        "verdict": q.verdict, "reasons": list(q.reasons), "notes": list(q.notes),
        "variance_factor": num(q.variance_factor), "chi2": num(q.chi2), "dof": q.dof,
        "chi2_limit": num(q.chi2_limit), "rejected_rows": q.rejected_rows, "converged": q.converged,
        "groups": [{"name": g.name, "rows": g.rows, "rejected_rows": g.rejected_rows, "chi2": num(g.chi2),
                    "max_abs_residual": num(g.max_abs_residual), "worst_t_s": num(g.worst_t_s)} for g in q.groups],
        "fixes": [{"name": f.name, "residual_enu_m": tup(f.residual_enu_m), "redundancy_enu": tup(f.redundancy_enu),
                   "w_enu": tup(f.w_enu)} for f in q.fixes],
        "slip": None if q.slip is None else {k: (num(v) if isinstance(v, float) else v)
                                             for k, v in q.slip.__dict__.items()},
        "calibration": [{"name": c.name, "estimate": num(c.estimate), "prior": num(c.prior),
                         "prior_sigma": num(c.prior_sigma), "w": num(c.w)} for c in q.calibration],
    }
