"""The heading-drift modes of a pass fixed at its two ends.

With GNSS only at the entry and the exit, the plan is pinned by the chord between
them. A constant gyro z-bias error b with an initial heading error a turns the
whole track by a + b tau (tau: time since the entry). The track keeps every step's
length (the odometer sees nothing), and its chord turns by a and changes length
with b. Besides b = 0, other values of b can give the chord its length again, and a
then turns it back onto the fixes: a second track that meets both fixes, often the
first one's bow mirrored about the chord. On the 1 km pipe (configs/pipe_1km.yaml,
seeds 1 and 4, k known) fg-batch settled in such a mode: a 39 deg/h bias error, the
heading 10 deg off at the entry and -12 deg at the exit, the track 54-58 m from the
truth with a reported sigma of 5-9 m. Started from the truth, the same graph's
minimum was 3.4 m from it (seed 4); re-solved from the mirrored track, the truth-side
minimum was 2.2 (seed 4) and 0.4 (seed 1) lower in cost: the data barely tell them
apart (sample_runs/benchmarks/heading_modes.md).

So after the solve, the modes are searched for: the roots of
``|chord(b)| - |chord(0)|`` over the plausible range of b, each turned onto the
fixes (a). The solver is re-run from each mode's track, and the solution of lowest
cost is kept. The record says what was found, the cost of the other modes against
the one kept, and whether they are too close to tell apart (an ambiguous plan,
which the integrity verdict reports).

Contract: pure functions of a builder (``graphmap.graph.builder.GraphBuilder``) and
a solved ``gtsam.Values``; the re-solve uses ``graphmap.solvers.lm.optimize`` on the
caller's graph. Nothing here changes the graph.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import gtsam
import numpy as np

from graphmap.results import SolverStage
from graphmap.solvers.lm import LMSettings, optimize
from graphmap.units import DEG_PER_H_TO_RAD_PER_S

# b is searched over +-MAX_BIAS_ERROR_DEG_PER_H: several times the gyro-bias error a
# MEMS gyro leaves after a 30 s still window (ARW 0.03 deg/s/rtHz: 20 deg/h) plus its
# in-run instability (18 deg/h); a mode beyond it would need a bias the still windows
# at the ends rule out
MAX_BIAS_ERROR_DEG_PER_H = 300.0
# at most this many modes are re-solved, those of smallest |b| (the most plausible)
MAX_MODES = 3
# the grid step of b: the heading at the exit moves by at most this between grid points,
# on at most MAX_GRID points (the search's cost: MAX_GRID x keyframes)
GRID_STEP_RAD = np.radians(0.25)
MAX_GRID = 4001
# a re-solve that ends within max(SAME_MODE_M, SAME_MODE_FRACTION x its start's shift) of
# the solve's own solution went back to it: not another mode
SAME_MODE_M = 0.02
SAME_MODE_FRACTION = 0.05
# a mode whose cost is within this of the kept one is not told apart by the data
# (likelihood ratio exp(3) = 20): the plan is ambiguous
AMBIGUOUS_COST = 3.0


@dataclass(frozen=True)
class HeadingMode:
    """One track that meets both fixes: its bias error b against the solve's track, the
    entry heading turn a, the largest horizontal shift from the solve's track, and the
    cost of the graph after re-solving from it."""

    bias_error_deg_per_h: float
    entry_turn_deg: float
    max_shift_m: float
    cost: float
    distinct: bool = True  # False: the re-solve went back to the solve's own minimum


@dataclass(frozen=True)
class ModeCheck:
    """The modes searched for after a pass's solve: the solve's own cost, the other modes,
    which one was kept (-1: the solve's own) and the smallest cost gap between the kept
    solution and any other (None: no other mode)."""

    own_cost: float
    modes: tuple[HeadingMode, ...]
    kept: int
    cost_gap: float | None
    # keyframe positions (K, 3) of the kept solution and of the other one closest in cost
    kept_p_n_m: np.ndarray | None = field(default=None, compare=False, repr=False)
    rival_p_n_m: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def rival_weight(self) -> float:
        """The rival's share of the two modes' likelihood, 1 / (1 + exp(cost gap)) (the
        costs are negative log-likelihoods; the two Hessians taken as equal)."""
        return 0.0 if self.cost_gap is None else float(1.0 / (1.0 + np.exp(min(self.cost_gap, 700.0))))

    def covariance_n_m2(self) -> np.ndarray | None:
        """(K, 3, 3) the second moment of the two-mode posterior about the kept solution
        beyond the kept mode's own covariance: w d d^T, d = rival - kept positions."""
        if self.rival_p_n_m is None or self.kept_p_n_m is None:
            return None
        d = self.rival_p_n_m - self.kept_p_n_m
        return self.rival_weight * d[:, :, None] * d[:, None, :]

    @property
    def rival_shift_m(self) -> float | None:
        """Largest horizontal distance between the kept and the rival solution's keyframes."""
        if self.rival_p_n_m is None or self.kept_p_n_m is None:
            return None
        return float(np.max(np.hypot(*(self.rival_p_n_m - self.kept_p_n_m)[:, :2].T)))

    def ordered_stages(self, stages: list[SolverStage], mode_stages) -> list[SolverStage]:
        """``stages`` with the re-solves' records: before the last one when the solve's own
        solution was kept (it stays the final stage's), else after it (the kept mode's last)."""
        if self.kept < 0:
            return stages[:-1] + list(mode_stages) + stages[-1:]
        return stages + list(mode_stages)

    @property
    def ambiguous(self) -> bool:
        return self.cost_gap is not None and self.cost_gap < AMBIGUOUS_COST

    @property
    def note(self) -> str:
        if not self.modes:
            return "heading-drift modes: none besides the solution's (the fixes pin the plan)"
        parts = [f"b {m.bias_error_deg_per_h:+.0f} deg/h, shift {m.max_shift_m:.1f} m, "
                 + (f"cost {m.cost - self.own_cost:+.2f}" if m.distinct else "back to the solution")
                 for m in self.modes]
        kept = "the solve's own" if self.kept < 0 else f"mode {self.kept + 1}"
        text = (f"heading-drift modes (tracks turned by a gyro-bias error that meet both fixes, re-solved; "
                f"cost against the solve's own): {'; '.join(parts)}; kept {kept}")
        if self.ambiguous:
            text += (f"; AMBIGUOUS: the kept and another track differ in cost by {self.cost_gap:.2f} "
                     f"(< {AMBIGUOUS_COST:g}), the data do not tell them apart")
        return text


def _ends(builder) -> tuple[int, int] | None:
    by_name = {g.name: g for g in builder.gnss_priors}
    if "entry" not in by_name or "exit" not in by_name:
        return None
    s0, s1 = by_name["entry"].keyframe, by_name["exit"].keyframe
    return (s0, s1) if s1 > s0 else None


def _steps(p_n_m: np.ndarray, t_kf_s: np.ndarray, s0: int, s1: int):
    """Complex horizontal steps of the track between the ends, and the time of each
    step's middle since the entry keyframe."""
    d = np.diff(p_n_m[s0:s1 + 1], axis=0)
    z = d[:, 0] + 1j * d[:, 1]
    tau = 0.5 * (t_kf_s[s0:s1] + t_kf_s[s0 + 1:s1 + 1]) - t_kf_s[s0]
    return z, tau


def find_modes(p_n_m: np.ndarray, t_kf_s: np.ndarray, s0: int, s1: int,
               max_bias_error_rad_per_s: float = MAX_BIAS_ERROR_DEG_PER_H * DEG_PER_H_TO_RAD_PER_S
               ) -> list[tuple[float, float]]:
    """(b rad/s, a rad) of the other tracks that meet the fixes (at most MAX_MODES, smallest
    |b| first): the track's steps turned by a + b tau keep their lengths; b a root of
    |sum e^(i b tau) z| - |sum z| other than 0, a the turn that puts the chord back on
    its direction."""
    z, tau = _steps(p_n_m, t_kf_s, s0, s1)
    T = float(tau[-1]) if len(tau) else 0.0
    if T <= 0.0 or not np.any(z):
        return []
    chord0 = np.sum(z)
    n = min(int(np.ceil(max_bias_error_rad_per_s * T / GRID_STEP_RAD)), (MAX_GRID - 1) // 2)
    b = np.linspace(-max_bias_error_rad_per_s, max_bias_error_rad_per_s, 2 * n + 1)

    def mismatch(bb: np.ndarray) -> np.ndarray:
        return np.abs(np.exp(1j * np.outer(bb, tau)) @ z) - abs(chord0)

    # on the grid by recurrence: e^(i b_j tau) = e^(i b_0 tau) (e^(i db tau))^j, one product per point
    w, dw = np.exp(1j * b[0] * tau), np.exp(1j * (b[1] - b[0]) * tau) if len(b) > 1 else 1.0
    m = np.empty(len(b))
    for j in range(len(b)):
        m[j] = abs(np.sum(w * z)) - abs(chord0)
        w *= dw
    m[n] = 0.0
    # sign changes of the mismatch, nearest b = 0 first (the most plausible); the solve's own root apart
    brackets = [j for j in range(len(b) - 1) if j != n and j + 1 != n and (m[j] == 0.0 or m[j] * m[j + 1] < 0.0)]
    brackets = sorted(brackets, key=lambda j: abs(b[j] + b[j + 1]))[:MAX_MODES]
    modes = []
    for j in brackets:
        lo, hi, m_lo = b[j], b[j + 1], m[j]
        for _ in range(40):  # bisection
            mid = 0.5 * (lo + hi)
            m_mid = mismatch(np.array([mid]))[0]
            if m_lo * m_mid <= 0.0:
                hi = mid
            else:
                lo, m_lo = mid, m_mid
        root = 0.5 * (lo + hi)
        chord = np.sum(np.exp(1j * root * tau) * z)
        modes.append((float(root), float(np.angle(chord0 / chord))))
    return modes


def turned_values(builder, sol: gtsam.Values, keys, b_rad_per_s: float, a_rad: float,
                  s0: int) -> tuple[gtsam.Values, float]:
    """``sol`` with every keyframe's attitude, velocity and path turned about the vertical
    by a + b (t - t_entry), the entry keyframe held, and the gyro bias changed so the
    gyros agree with the turned attitudes (bias - R^T e_up b). Returns the values and the
    largest horizontal shift of a keyframe."""
    X, V, B = keys
    K = builder.n_keyframes
    t = builder.t_kf_s
    psi = a_rad + b_rad_per_s * (t - t[s0])
    p = np.array([sol.atPose3(X(k)).translation() for k in range(K)])
    out = gtsam.Values(sol)
    steps = np.diff(p, axis=0)
    psi_mid = 0.5 * (psi[1:] + psi[:-1])
    c, s = np.cos(psi_mid), np.sin(psi_mid)
    turned = np.column_stack([c * steps[:, 0] - s * steps[:, 1], s * steps[:, 0] + c * steps[:, 1], steps[:, 2]])
    p_new = np.vstack([np.zeros(3), np.cumsum(turned, axis=0)])
    p_new += p[s0] - p_new[s0]
    e_up = np.array([0.0, 0.0, 1.0])
    d_gyro = np.zeros(3)
    for k in range(K):
        Rz = gtsam.Rot3.Rz(float(psi[k]))
        pose = sol.atPose3(X(k))
        R_new = Rz.compose(pose.rotation())
        out.update(X(k), gtsam.Pose3(R_new, p_new[k]))
        out.update(V(k), Rz.matrix() @ sol.atVector(V(k)))
        bias = sol.atConstantBias(B(k))
        gyro = bias.gyroscope() - R_new.matrix().T @ e_up * b_rad_per_s
        d_gyro += gyro - bias.gyroscope()
        out.update(B(k), gtsam.imuBias.ConstantBias(bias.accelerometer(), gyro))
    turn_on = builder.turn_on_key
    if out.exists(turn_on):  # the Gauss-Markov model's turn-on bias: the mean change
        c = sol.atConstantBias(turn_on)
        out.update(turn_on, gtsam.imuBias.ConstantBias(c.accelerometer(), c.gyroscope() + d_gyro / K))
    shift = float(np.max(np.hypot(*(p_new - p)[:, :2].T)))
    return out, shift


def resolve_modes(builder, graph: gtsam.NonlinearFactorGraph, sol: gtsam.Values, settings: LMSettings,
                  cal_key: int, keys, ordering_of,
                  prepare=None) -> tuple[gtsam.Values, ModeCheck, tuple[SolverStage, ...]]:
    """Search the heading-drift modes of ``sol`` (a solution of ``graph``), re-solve
    ``graph`` from each and keep the lowest cost. ``keys``: the builder's (X, V, B) key
    functions; ``ordering_of(values)``: the elimination ordering; ``prepare``: called before
    the graph is evaluated at a Values (default ``builder.prepare``). Returns the kept
    values, the record and the re-solves' solver stages. A pass without both end fixes
    (or whose entry is not before its exit) has no modes to search."""
    prepare = prepare or builder.prepare

    def cost(values: gtsam.Values) -> float:
        prepare(values)
        return float(graph.error(values))

    own = cost(sol)
    ends = _ends(builder)
    if ends is None:
        return sol, ModeCheck(own, (), -1, None), ()
    s0, s1 = ends
    X = keys[0]
    K = builder.n_keyframes

    def positions(values: gtsam.Values) -> np.ndarray:
        return np.array([values.atPose3(X(k)).translation() for k in range(K)])

    p = positions(sol)
    modes, results = [], []
    for i, (b, a) in enumerate(find_modes(p, builder.t_kf_s, s0, s1)):
        start, shift = turned_values(builder, sol, keys, b, a, s0)
        res = optimize(graph, start, settings, prepare=prepare, ordering=ordering_of(start),
                       last_keys=[cal_key], name=f"LM heading mode {i + 1}")
        results.append(res)
        separation = float(np.max(np.hypot(*(positions(res.values) - p)[:, :2].T)))
        modes.append(HeadingMode(b / DEG_PER_H_TO_RAD_PER_S, float(np.degrees(a)), shift, cost(res.values),
                                 distinct=separation > max(SAME_MODE_M, SAME_MODE_FRACTION * shift)))
    distinct = [i for i, m in enumerate(modes) if m.distinct]
    stages = [r.stage("heading mode", warm_start=True, counts_in_verdict=False)
              for i, r in enumerate(results) if i not in distinct]  # back to the solution
    if not distinct:
        return sol, ModeCheck(own, tuple(modes), -1, None), tuple(stages)
    costs = [own] + [modes[i].cost for i in distinct]
    solutions = [sol] + [results[i].values for i in distinct]
    order = np.argsort(costs, kind="stable")
    best, rival = int(order[0]), int(order[1])
    kept = distinct[best - 1] if best > 0 else -1
    # the kept solution's record last, as the final stage's (the others start nothing)
    stages += [results[i].stage("heading mode", warm_start=True, counts_in_verdict=False)
               for i in distinct if i != kept]
    if kept >= 0:
        stages.append(results[kept].stage("heading mode (kept)"))
    check = ModeCheck(own, tuple(modes), kept, float(costs[rival] - costs[best]),
                      kept_p_n_m=positions(solutions[best]), rival_p_n_m=positions(solutions[rival]))
    return solutions[best], check, tuple(stages)


def with_mode_spread(marginals, check: ModeCheck):
    """``marginals`` (``graphmap.solvers.marginals.PositionMarginals``) with the modes'
    spread added to each keyframe's position covariance (``ModeCheck.covariance_n_m2``)."""
    extra = check.covariance_n_m2()
    if extra is None:
        return marginals
    return replace(marginals, cov_p_n_m2=marginals.cov_p_n_m2 + extra)
