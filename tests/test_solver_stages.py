"""Solver stages as typed records (graphmap.results.SolverStage): they render to the
text the free-text notes had (the format strings of fg-batch's LM stages, fg-isam2's
iSAM2 and Gauss-Newton stages, the EKF's restart), and the verdict reads their
convergence (tests/test_integrity.py)."""

from __future__ import annotations

import dataclasses

from graphmap.results import SolverStage, TrajectoryEstimate, stage_lines, stages_converged
from graphmap.solvers.lm import LMResult


def _lm(it=8, e0=1.884e8, e1=1507.2, converged=True) -> LMResult:
    return LMResult(None, it, it + 1, e0, e1, 1e-5, converged, (e0, e1))


def test_fg_batch_stages_render_as_the_old_notes():
    stages = (
        _lm().stage("stage", kernel="huber", quantisation="white", warm_start=True, counts_in_verdict=False),
        _lm(12, 1507.2, 1421.0, converged=False).stage("stage", kernel="tukey", quantisation="white",
                                                       warm_start=True, counts_in_verdict=False),
        _lm(5, 1421.0, 1399.55).stage("final", kernel="tukey", quantisation="state"),
        _lm(4, 1399.55, 1380.1).stage("pipe factors", factors=812, kernel="huber", warm_start=True),
        dataclasses.replace(_lm(3, 1380.1, 1379.0, converged=False).stage("pipe factors", factors=812,
                                                                          kernel="tukey"), downweighted=13),
    )
    assert stage_lines(stages) == (
        "stage (huber, quantisation white): 8 LM iterations, error 1.884e+08 -> 1507",
        "stage (tukey, quantisation white): 12 LM iterations, error 1507 -> 1421",  # warm start: never flagged
        "final (tukey, quantisation state): 5 LM iterations, error 1421 -> 1400",
        "pipe factors (812, huber): 4 LM iterations, error 1400 -> 1380",
        "pipe factors (812, tukey): 3 LM iterations, error 1380 -> 1379 (not converged)",
        "13 odometer increment(s) down-weighted below 0.5 (slip?)",
    )
    assert not stages_converged(stages)
    assert stages_converged(stages[:4])  # the warm start that did not converge does not count


def test_fg_isam2_stages_render_as_the_old_notes():
    stages = (
        SolverStage("iSAM2", "iSAM2", 137, keyframes=131),
        SolverStage("final relinearisation", "Gauss-Newton", 3, True, last_step_m=4.2e-6),
        SolverStage("pipe factors", "Gauss-Newton", 2, True, factors=812, warm_start=True, last_step_m=1.5e-5),
        SolverStage("pipe factors", "Gauss-Newton", 10, False, factors=812, last_step_m=2.5e-4, downweighted=1),
    )
    assert stage_lines(stages) == (
        "iSAM2: 137 updates, 131 keyframes",
        "final relinearisation: 3 Gauss-Newton iteration(s) (iSAM2 rebuilt at the estimate), last step 0.004 mm",
        "pipe factors (812, warm start) added; relinearisation: 2 Gauss-Newton iteration(s) (iSAM2 rebuilt at "
        "the estimate), last step 0.015 mm",
        "pipe factors (812, final) added; relinearisation: 10 Gauss-Newton iteration(s) (iSAM2 rebuilt at the "
        "estimate), last step 0.250 mm (not converged)",
        "1 odometer increment(s) down-weighted below 0.5 (slip?)",
    )
    assert not stages_converged(stages) and stages_converged(stages[:3])


def test_ekf_restart_and_two_way_scope_render_as_the_old_notes():
    assert stage_lines([SolverStage("smoother", "rts", 2, restart_scale_error=0.0123, stated_scale_error=0.0)]) == (
        "odometer scale error: the pass run again from the smoothed k = +1.23 % (run.yaml: +0.00 %)",)
    assert stage_lines([SolverStage("smoother", "fraser-potter", 2, restart_scale_error=-0.004,
                                    stated_scale_error=0.013)]) == (
        "odometer scale error: both passes run again from the first fusion's k = -0.40 % (run.yaml: +1.30 %)",)
    assert stage_lines([SolverStage("smoother", "rts", 1)]) == ()  # a single pass: the notes describe it
    a = dataclasses.replace(_lm(5, 10.0, 9.0).stage("final", kernel="tukey", quantisation="state"), scope="pass A")
    assert stage_lines([a]) == ("pass A: final (tukey, quantisation state): 5 LM iterations, error 10 -> 9",)


def test_remarks_are_the_stages_then_the_notes():
    est = TrajectoryEstimate("fg-isam2", None, None, None, None, None,
                             notes=("no exit fix in the graph",),
                             stages=(SolverStage("iSAM2", "iSAM2", 3, keyframes=2),))
    assert est.remarks == ("iSAM2: 3 updates, 2 keyframes", "no exit fix in the graph")
