"""Factor-graph smoothing of one pass: ``estimate(run, options) -> TrajectoryEstimate``
(method ``fg-batch``).

One graph over the whole pass (``graphmap.graph.builder``), solved with
Levenberg-Marquardt driven from Python (``graphmap.solvers.lm``) in stages, each
started from the last (``GraphBuilder.warm_start_stages``): Huber with the pulse
quantisation as white noise, Tukey with white quantisation (rejects a slip), then
Tukey with per-keyframe quantisation states initialised from that solution; then
the pipe factors found on that solution - straight sections, joints, control points
by chainage (``graphmap.graph.pipefactors``; GraphOptions.straight_sections, joints,
control_points) - and a re-solve; then marginal covariances and the output
trajectory at the IMU rate (``graphmap.graph.densify``). Two passes in one graph:
``graphmap.graph.twoway.estimate_two_way``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import gtsam
import numpy as np

from graphmap import alignment as _alignment
from graphmap.graph.builder import CAL_KEY, GraphBuilder
from graphmap.graph import pipefactors as _pipe
from graphmap.graph.densify import densify
from graphmap.graph import joint as _joint
from graphmap.graph import modes as _modes
from graphmap.graph import solution as _solution
from graphmap.graph.options import GraphOptions
from graphmap.graph.ordering import pass_ordering
from graphmap.integrity import assess_graph
from graphmap.results import SolverStage, TrajectoryEstimate, stage_lines
from graphmap.rundata import Run
from graphmap.solvers.lm import optimize
from graphmap.solvers.marginals import position_marginals

__all__ = ["GraphOptions", "GraphBuilder", "PassSolution", "estimate", "make_builder", "solve_pass",
           "solve_pass_stages", "trajectory_from_solution"]

log = logging.getLogger(__name__)
METHOD = "fg-batch"


def make_builder(run: Run, options: GraphOptions | None = None, frame=None, key_offset: int = 0) -> GraphBuilder:
    """The graph builder of a run: frame, still windows, alignment and GNSS points from
    ``graphmap.alignment``. ``frame`` (default: the run's own) and ``key_offset`` let a
    second pass join the first's graph (``graphmap.graph.twoway``)."""
    options = options or GraphOptions()
    frame = frame if frame is not None else _alignment.run_frame(run)
    windows = _alignment.stationary_windows(run)
    al = _alignment.coarse_alignment(run, frame)
    points = []
    for fix in run.gnss:
        if fix.t_s is None and fix.name not in ("entry", "exit"):
            if fix.chainage_m is not None:
                continue  # a control point by chainage: added with the pipe factors (graph.pipefactors)
            log.warning("GNSS fix %r has neither a time nor is it entry/exit: not used", fix.name)
            continue
        p, s = _alignment.gnss_point_n(run, frame, fix.name)
        points.append((fix.name, fix.t_s, p, s))
    return GraphBuilder(run, options, frame, al, windows, points, key_offset=key_offset)


def estimate(run: Run, options: GraphOptions | None = None) -> TrajectoryEstimate:
    t_start = time.perf_counter()
    o = options or GraphOptions()
    builder = make_builder(run, o)
    ps = solve_pass_stages(builder, o)
    return trajectory_from_solution(builder, ps.graph, ps.values, o, ps.notes, t_start, stages=ps.stages,
                                    modes=ps.modes)


@dataclass(frozen=True)
class PassSolution:
    """A pass's staged solve: the final graph and its solution, the solver stages
    (``graphmap.results.SolverStage``), the other remarks, the pipe factors (or None)."""

    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    stages: tuple[SolverStage, ...]
    notes: tuple[str, ...]
    pipe: _pipe.PipeFactors | None
    modes: _modes.ModeCheck | None = None  # the heading-drift modes searched (GraphOptions.heading_modes)


def solve_pass_stages(builder: GraphBuilder, o: GraphOptions) -> PassSolution:
    """The staged solve of one pass: the warm-start stages, the final stage started from
    them (quantisation states guessed from the last), then the pipe factors (straight
    sections, joints, chainage control points) when enabled, then the heading-drift modes
    of a pass fixed at its two ends (``graphmap.graph.modes``), the lowest cost kept."""
    lm = o.lm_settings(builder.n_keyframes)
    stages: list[SolverStage] = []
    values = None
    stage = None
    for stage in builder.warm_start_stages():
        g0, v0 = builder.build(stage)
        x0 = values if values is not None else v0
        r0 = optimize(g0, x0, lm, prepare=builder.prepare, ordering=pass_ordering(builder, x0, CAL_KEY),
                      last_keys=[CAL_KEY], name=f"LM stage {stage.kernel}/{stage.quantisation}")
        stages.append(r0.stage("stage", kernel=stage.kernel, quantisation=stage.quantisation, warm_start=True,
                               counts_in_verdict=False))
        values = r0.values
    final = builder.final_stage()
    graph, v_init = builder.build(final)
    if values is not None and final.quantisation == "state":
        _solution.insert_quantisation_states(builder, values, stage)
    x0 = values if values is not None else v_init
    res = optimize(graph, x0, lm, prepare=builder.prepare, ordering=pass_ordering(builder, x0, CAL_KEY),
                   last_keys=[CAL_KEY], name=f"LM final {final.kernel}/{final.quantisation}")
    stages.append(res.stage("final", kernel=final.kernel, quantisation=final.quantisation))
    sol = res.values
    pf = None
    notes: tuple[str, ...] = ()
    if _pipe.wanted(o):
        graph, sol, pipe_stages, pf = _pipe.refine(builder, graph, sol, o, CAL_KEY)
        stages.extend(pipe_stages)
        notes = pf.notes
    mode_check = None
    if o.heading_modes:
        sol, mode_check, mode_stages = _modes.resolve_modes(builder, graph, sol, lm, CAL_KEY, _pipe.keys_of(builder),
                                                            lambda v: pass_ordering(builder, v, CAL_KEY))
        stages = mode_check.ordered_stages(stages, mode_stages)
        notes = tuple(notes) + (mode_check.note,)
    return PassSolution(graph, sol, tuple(stages), tuple(notes), pf, mode_check)


def solve_pass(builder: GraphBuilder, o: GraphOptions):
    """``solve_pass_stages`` as a tuple (final graph, solution, notes, PipeFactors or None),
    the notes being the stages' text (``graphmap.results.stage_lines``) and the remarks."""
    ps = solve_pass_stages(builder, o)
    return ps.graph, ps.values, list(stage_lines(ps.stages) + ps.notes), ps.pipe


def trajectory_from_solution(builder: GraphBuilder, graph, sol, o: GraphOptions, notes,
                             t_start: float, method: str = METHOD, prepare=None,
                             stages: tuple[SolverStage, ...] = (),
                             modes: _modes.ModeCheck | None = None) -> TrajectoryEstimate:
    """The TrajectoryEstimate of ``builder``'s pass in a solved graph: keyframe states,
    position marginals, calibration, robust weights, densified to the output interval
    with the IMU. ``t_start`` (perf_counter) dates the runtime. ``prepare``: of every
    builder in ``graph`` (default ``builder.prepare``; see ``graphmap.solvers.lm``).
    ``stages``: the solve's records (the verdict reads their convergence; the last, if it is
    the whole solve's, gets the count of down-weighted odometer increments); ``notes``: the
    other remarks; ``modes``: the heading-drift modes searched (their spread is added to
    the position covariance, ``graphmap.graph.modes.ModeCheck.covariance_n_m2``)."""
    Xk = _pipe.keys_of(builder)[0]
    K = builder.n_keyframes
    st = _solution.keyframe_states(builder, sol, CAL_KEY)
    notes = list(notes)

    sigma_kf = None
    cal_sigma = (None, None, None)
    m = marginals_error = None
    if o.marginals:
        try:
            m = position_marginals(graph, sol, [Xk(k) for k in range(K)], [CAL_KEY],
                                   prepare=prepare or builder.prepare,
                                   ordering=pass_ordering(builder, sol, CAL_KEY) if prepare is None else None)
            if not (np.all(np.isfinite(m.cov_p_n_m2)) and np.all(np.isfinite(m.cov_other[CAL_KEY]))):
                m, marginals_error = None, "non-finite covariances"
        except RuntimeError as exc:  # no sigma rather than nan: the verdict says why
            marginals_error = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if m is not None and modes is not None:
            m = _modes.with_mode_spread(m, modes)
        if m is not None:
            sigma_kf = np.sqrt(np.maximum(np.diagonal(m.cov_p_n_m2, axis1=1, axis2=2), 0.0))
            cal_sigma = tuple(float(s) for s in np.sqrt(np.diag(m.cov_other[CAL_KEY])))
    joint = _joint.keyframe_joint(graph, sol, [Xk(k) for k in range(K)], builder, prepare, notes) if m else None

    ow = _solution.odometer_weights(builder, sol, o.odometer_kernel, o.odometer_kernel_threshold)
    r, w = ow.residuals, ow.weights.weight
    quality = assess_graph(graph, sol, builder, cov_p_n_m2=None if m is None else m.cov_p_n_m2,
                           cal_cov=None if m is None else m.cov_other[CAL_KEY], marginals_error=marginals_error,
                           stages=stages, prepare=prepare or builder.prepare, odometer_weights=w, modes=modes,
                           odometer_residuals=r)
    if stages and not stages[-1].scope:
        stages = _solution.with_downweighted(stages, ow)
    elif ow.note:  # text notes only (solve_pass), or a joint solve whose last stage is one pass's
        notes.append(ow.note)

    dt_imu = float(np.median(np.diff(builder.run.imu.t_s)))
    step = max(1, int(round(o.output_interval_s / dt_imu)))
    t_out, p_out, v_out, R_out, s_out = densify(builder, st.R_nb, st.p_n_m, st.v_n_m_per_s,
                                                st.accel_bias_b_m_per_s2, st.gyro_bias_b_rad_per_s, sigma_kf, step)
    notes.append("position sigma between keyframes interpolated linearly")
    return TrajectoryEstimate(
        method=method, frame=builder.frame, t_s=t_out, p_n_m=p_out, v_n_m_per_s=v_out, R_nb=R_out,
        sigma_p_n_m=s_out,
        calibration=_solution.odometer_calibration(builder, st.calibration, cal_sigma),
        robust_weights=ow.weights,
        stationary_s=builder.stationary_s, runtime_s=time.perf_counter() - t_start, notes=tuple(notes),
        quality=quality, joint_position_cov=joint, stages=tuple(stages))
