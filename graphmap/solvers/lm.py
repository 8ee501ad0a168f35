"""Levenberg-Marquardt over a ``gtsam.NonlinearFactorGraph``, driven from Python.

Each iteration: ``graph.linearize(values)`` (the Values object passed is a Python
object, so CustomFactor callbacks receive it by reference, not as a copy), then
trials ``(J^T J + lambda I) delta = -J^T r`` solved by elimination in an ordering
computed once (given, e.g. a pass's keyframes in time order, or COLAMD), the
damping added as one ``JacobianFactor`` per variable (``sqrt(lambda) I``),
``values.retract(delta)`` and ``graph.error``.

Global variables (the run's calibration, in every odometer factor) are eliminated
apart, last: the others by partial sequential elimination, then the small remaining
system. Eliminated as one ordering, gtsam's elimination-tree construction walks from
each of the global key's factors up to the root without path compression: O(factors
x depth), quadratic on a chain (measured: 0.09 / 0.56 / 3.2 s per solve at 1 / 3 / 10
km; apart: linear). A solve whose Cholesky factorisation fails (indeterminate: a
poorly conditioned clique, e.g. near a quantisation state) is repeated with QR at the
same lambda instead of damping harder: LM had stayed at 10 x the damping Cholesky
could take and crawled along a long run's heading-drift valley (1 km pipe-factor
stage: 50 iterations of 0.02 each).
A trial that lowers the error is accepted and lambda shrinks; otherwise lambda
grows and the same linearisation is re-solved. Lambda is kept in
[lambda_min, lambda_max] (gtsam's own LM lets it decay to 1e-12 and then retries
wastefully).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np

from graphmap.results import SolverStage

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LMSettings:
    max_iterations: int = 50  # linearisations
    lambda_initial: float = 1e-4
    lambda_factor: float = 10.0  # lambda multiplied on a rejected trial, divided on an accepted one
    lambda_min: float = 1e-8
    lambda_max: float = 1e8  # giving up: no trial lowers the error
    relative_error_tol: float = 1e-6  # stop when (e_old - e_new) / e_old falls below
    absolute_error_tol: float = 1e-6  # stop when e_old - e_new falls below
    error_tol: float = 0.0  # stop when the error falls below
    correction: bool = True  # on a rejected trial, try it plus one more step from it (see optimize)
    correction_max_error_ratio: float = 1e3  # ... only if the undamped trial's error is below this x the current
    correction_max_failures: int = 3  # ... and not after this many corrections that did not lower the error
    correction_steps: int = 4  # Gauss-Newton steps of a correction (error may rise between them)


@dataclass(frozen=True)
class LMResult:
    values: gtsam.Values
    iterations: int  # accepted steps
    linearizations: int
    initial_error: float
    final_error: float
    final_lambda: float
    converged: bool  # a tolerance was met (not the iteration limit nor lambda_max)
    error_history: tuple[float, ...]
    corrections: int = 0  # accepted steps that were a rejected trial plus a correction step
    qr_solves: int = 0  # linear solves that fell back to QR (Cholesky indeterminate)

    def stage(self, name: str, **labels) -> SolverStage:
        """This solve as the estimate's record (``graphmap.results.SolverStage``, solver
        "LM"); ``labels``: the stage's kernel, quantisation, factors ..."""
        return SolverStage(name, "LM", self.iterations, self.converged, error_before=self.initial_error,
                           error_after=self.final_error, **labels)


def global_keys(linear: gtsam.GaussianFactorGraph, keys) -> list[int]:
    """Keys in more than max(64, 5 %) of the factors (e.g. a run's calibration)."""
    vi = gtsam.VariableIndex(linear)
    limit = max(64, 0.05 * linear.size())
    return [int(k) for k in keys if len(vi.at(k)) > limit]


class LinearSolver:
    """Solves damped linearisations of one graph structure: ``ordering`` without the
    ``last`` (global) keys by partial sequential elimination, then those; Cholesky,
    QR where Cholesky fails."""

    def __init__(self, ordering: gtsam.Ordering, last):
        last = set(int(k) for k in last)
        self.front = gtsam.Ordering()
        back = []
        for i in range(ordering.size()):
            k = int(ordering.at(i))
            if k in last:
                back.append(k)
            else:
                self.front.push_back(k)
        self.back = gtsam.Ordering()
        for k in back:
            self.back.push_back(k)
        self.qr_solves = 0

    def _eliminate(self, graph: gtsam.GaussianFactorGraph, qr: bool) -> gtsam.GaussianBayesNet:
        if qr:
            bn, rest = graph.eliminatePartialSequential(self.front, gtsam.EliminateQR)
        else:
            bn, rest = graph.eliminatePartialSequential(self.front)
        if self.back.size():
            bn.push_back(rest.eliminateSequential(self.back, gtsam.EliminateQR) if qr
                         else rest.eliminateSequential(self.back))
        return bn

    def bayes_net(self, graph: gtsam.GaussianFactorGraph) -> gtsam.GaussianBayesNet:
        try:
            return self._eliminate(graph, False)
        except RuntimeError as exc:  # IndeterminantLinearSystem
            log.debug("Cholesky failed (%s); QR", str(exc).strip().splitlines()[0] if str(exc).strip() else exc)
            self.qr_solves += 1
            return self._eliminate(graph, True)

    def solve(self, graph: gtsam.GaussianFactorGraph) -> gtsam.VectorValues:
        return self.bayes_net(graph).optimize()


def _damping_graph(dims: dict[int, int], lam: float) -> gtsam.GaussianFactorGraph:
    g = gtsam.GaussianFactorGraph()
    s = math.sqrt(lam)
    blocks = {}  # by dimension: (sqrt(lambda) I, 0, unit noise), shared by the variables
    for key, d in dims.items():
        if d not in blocks:
            blocks[d] = (s * np.eye(d), np.zeros(d), gtsam.noiseModel.Unit.Create(d))
        A, b, model = blocks[d]
        g.push_back(gtsam.JacobianFactor(key, A, b, model))
    return g


def optimize(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, settings: LMSettings | None = None,
             ordering: gtsam.Ordering | None = None,
             prepare: Callable[[gtsam.Values], None] | None = None, last_keys=None,
             name: str = "LM") -> LMResult:
    """Minimise ``graph.error`` from ``initial``. Returns the best values found.

    ``ordering``: elimination ordering (default COLAMD of the first linearisation);
    ``last_keys``: keys eliminated apart, last (default: ``global_keys``). ``name``
    labels the progress lines (INFO: one per linearisation, with elapsed time).

    ``prepare(values)``, when given, is called right before the graph is linearised or
    evaluated at a Values (e.g. ``GraphBuilder.prepare``: batch-evaluated factors)."""
    s = settings or LMSettings()
    values = gtsam.Values(initial)
    zero = values.zeroVectors()
    dims = {int(k): int(zero.at(k).shape[0]) for k in values.keys()}

    def linearize(x: gtsam.Values) -> gtsam.GaussianFactorGraph:
        if prepare is not None:
            prepare(x)
        return graph.linearize(x)

    def graph_error(x: gtsam.Values) -> float:
        if prepare is not None:
            prepare(x)
        return graph.error(x)

    error = graph_error(values)
    initial_error = error
    history = [error]
    lam = s.lambda_initial
    iterations = linearizations = corrections = 0
    converged = False
    failed_corrections = 0  # corrections are given up after correction_max_failures (save the work)

    damping: dict[float, gtsam.GaussianFactorGraph] = {}  # by lambda (it takes few values)
    solver: LinearSolver | None = None
    accepted_last = [True]
    t0 = time.perf_counter()

    def solve(linear, lam_):
        if lam_ not in damping:
            damping[lam_] = _damping_graph(dims, lam_)
        damped = gtsam.GaussianFactorGraph()
        damped.push_back(linear)
        damped.push_back(damping[lam_])
        return solver.solve(damped)

    while linearizations < s.max_iterations:
        lin = linearize(values)
        linearizations += 1
        if solver is None:
            if ordering is None:
                ordering = gtsam.Ordering.Colamd(gtsam.VariableIndex(lin))
            solver = LinearSolver(ordering, global_keys(lin, dims) if last_keys is None else last_keys)
        elapsed = time.perf_counter() - t0
        log.log(logging.INFO if elapsed > 1.0 else logging.DEBUG, "%s: linearisation %d, error %.6g, "
                "lambda %.0e, %.1f s", name, linearizations, error, lam, elapsed)
        accepted = False
        corrected = not s.correction or failed_corrections >= s.correction_max_failures
        while lam <= s.lambda_max:
            try:
                delta = solve(lin, lam)
            except RuntimeError as exc:  # IndeterminantLinearSystem: damp harder
                log.debug("lambda %.1e: linear solve failed (%s)", lam, exc)
                lam *= s.lambda_factor
                continue
            trial = values.retract(delta)
            new_error = graph_error(trial)
            if np.isfinite(new_error) and new_error < error:
                accepted = True
                break
            if not corrected:
                # Second-order correction: along a weakly observed, curved valley (a long run's
                # heading-drift mode) the Gauss-Newton step points the right way but lands beside
                # the valley floor, and damping only shortens it (1 km run: LM crawled 0.002 per
                # iteration 15 m from the minimum, whose error was 0.3 lower). So, once per
                # linearisation: the undamped step (lambda_min), then up to correction_steps
                # Gauss-Newton steps from there, the error allowed to rise in between (1 km, seed
                # 4: 1549.3 -> 3.4e5 -> 3016 -> 1547.9); the best point is taken if it is lower.
                corrected = True
                error_c = float("inf")
                attempted = False
                try:
                    trial_g = values.retract(solve(lin, s.lambda_min)) if lam > s.lambda_min else trial
                    error_g = graph_error(trial_g) if lam > s.lambda_min else new_error
                    if np.isfinite(error_g) and error_g < s.correction_max_error_ratio * error:
                        attempted = True
                        cur, error_cur = trial_g, error_g
                        for _ in range(s.correction_steps):  # Gauss-Newton, not monotone
                            lin_t = linearize(cur)
                            linearizations += 1
                            cur = cur.retract(solve(lin_t, s.lambda_min))
                            error_prev, error_cur = error_cur, graph_error(cur)
                            if not np.isfinite(error_cur):
                                break
                            if error_cur < error_c:
                                trial_c, error_c = cur, error_cur
                            if error_cur < error and error_prev - error_cur < s.absolute_error_tol:
                                break
                except RuntimeError:
                    pass
                log.debug("LM: trial at lambda %.1e rejected (%.6g), corrected %.6g", lam, new_error, error_c)
                if np.isfinite(error_c) and error_c < error:
                    trial, new_error = trial_c, error_c
                    accepted = True
                    corrections += 1
                    break
                failed_corrections += attempted
            lam *= s.lambda_factor
        if not accepted:
            accepted_last[0] = False
            log.info("%s: no step lowers the error at lambda %.1e; stopping", name, lam)
            break
        decrease = error - new_error
        values, error_old, error = trial, error, new_error
        iterations += 1
        history.append(error)
        lam = max(lam / s.lambda_factor, s.lambda_min)
        log.debug("LM iteration %d: error %.6g (lambda %.1e)", iterations, error, lam)
        if (error <= s.error_tol or decrease < s.absolute_error_tol
                or decrease < s.relative_error_tol * error_old):
            converged = True
            break
    qr = solver.qr_solves if solver is not None else 0
    log.info("%s: %d iterations (%d corrected), %d linearisations, error %.6g -> %.6g, %.1f s%s", name,
             iterations, corrections, linearizations, initial_error, error, time.perf_counter() - t0,
             f", {qr} QR solves" if qr else "")
    if not converged:
        log.warning("%s did not converge: %s after %d linearisations (error %.6g -> %.6g)", name,
                    "no step lowered the error" if not accepted_last[0] else "iteration limit reached",
                    linearizations, initial_error, error)
    return LMResult(values, iterations, linearizations, initial_error, error, lam, converged, tuple(history),
                    corrections, qr)
