"""The final estimate of the online smoother, after the stream (``final_estimate``).

Contract: takes a finished ``OnlineSmoother`` and returns fg-isam2's
``TrajectoryEstimate``. Owns nothing; drives the smoother's ``IsamSession``: the
marginalised keyframes back in, Gauss-Newton iterations through iSAM2 with every
variable relinearised (``relinearise_all``: each rebuilds iSAM2 at the estimate) on
fg-batch's factors (``StreamingBuilder.batch_factor``: one calibration C), then
fg-batch's pipe-factor stages (``graphmap.graph.pipefactors.staged_pipe_factors``, the
same list fg-batch's ``refine`` solves, here each an iSAM2 update and relinearisation).
Then fg-batch's heading-drift mode search (``graphmap.graph.modes``: LM on the live
factors from each other track that meets both fixes, the lowest cost kept; the kept
solution is ``sm.final_values``). The solution is read off as fg-batch reads it
(``graphmap.graph.solution``) and densified at the IMU rate (``graphmap.graph.densify``).
"""

from __future__ import annotations

import time

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from graphmap.graph import modes as _modes
from graphmap.graph import pipefactors
from graphmap.graph.keys import CAL_KEY, value_of
from graphmap.graph.densify import densify
from graphmap.graph.ordering import pass_ordering
from graphmap.graph.solution import keyframe_states, odometer_calibration, odometer_weights, with_downweighted
from graphmap.results import SolverStage, TrajectoryEstimate
from graphmap.solvers.marginals import position_marginals

METHOD = "fg-isam2"


def batch_graph(session, builder) -> tuple[list, gtsam.Values]:
    """fg-batch's factors for the live ones (one calibration C and turn-on bias T: the
    chains C(i) = C(i+1), T(i) = T(i+1) dropped, every factor back on C and T) and the
    current estimate with C's and T's; the builder is switched to the single C and T."""
    factors = [g for g in (builder.batch_factor(f) for f in session.live_factors()) if g is not None]
    est = session.isam.calculateBestEstimate()
    out = gtsam.Values()
    builder.calibration_chain = False
    keep = set(builder.single_keys())  # the batch's single C and T: keyframe 0's in the chain
    for key in est.keys():
        c = chr(gtsam.Symbol(key).chr())
        if c in "ct" and key not in keep:
            continue
        out.insert(key, value_of(est, key))
    return factors, out


def relinearise_all(session, options, n_keyframes: int, what: str, batch_factors: list | None = None,
                    est: gtsam.Values | None = None, **labels) -> SolverStage:
    """Gauss-Newton iterations over the whole graph through iSAM2: each rebuilds iSAM2 at
    the current estimate (every factor relinearised there, robust weights included; one
    batch elimination) until the keyframe positions move less than final_tolerance_m.
    ``batch_factors``: the factors of the first rebuild (default the live ones). Returns
    the stage's record (``what``: its name; ``labels``: its other fields). (iSAM2's own
    force_relinearize only touches variables whose delta exceeds its threshold, and
    leaves a nonlinear factor added last - fg-batch's pipe factors - short of
    convergence: measured 1.7 cm.)"""
    o = options
    if est is None:
        est = session.isam.calculateBestEstimate()
    it, move = 0, float("inf")
    while it < o.final_max_iterations and move > o.final_tolerance_m:
        session.rebuild(batch_factors if batch_factors is not None and it == 0 else session.live_factors(), est)
        new = session.isam.calculateBestEstimate()
        move = max(float(np.linalg.norm(new.atPose3(X(k)).translation() - est.atPose3(X(k)).translation()))
                   for k in range(n_keyframes))
        est = new
        it += 1
    return SolverStage(what, "Gauss-Newton", it, move <= o.final_tolerance_m, last_step_m=move, **labels)


def final_estimate(sm) -> TrajectoryEstimate:
    """fg-isam2's TrajectoryEstimate of a smoother whose stream has ended."""
    t_start = time.perf_counter()
    o, s, b = sm.options, sm.session, sm.builder
    K = b.n_keyframes
    stages = [SolverStage("iSAM2", "iSAM2", s.update_count, keyframes=b.n_keyframes)]
    notes: list[str] = []
    b.materialise(sm.buffers.imu_data(), sm.buffers.odometer_data(), tuple(sm.fixes.objects.values()))
    b.gnss_priors = list(sm.fixes.priors)
    s.unmarginalise()
    if o.final_relinearisation:
        factors, est = None, None
        if b.calibration_chain:
            factors, est = batch_graph(s, b)
        stages.append(relinearise_all(s, o, K, "final relinearisation", factors, est))
    if pipefactors.wanted(sm.graph_options):
        # fg-batch's pipe factors (straight sections, joints, chainage control points),
        # found on the solution as fg-batch finds them and in its stages (Huber, then
        # Tukey in their place), each one more iSAM2 update and relinearisation
        pipe_stages = pipefactors.staged_pipe_factors(b, s.isam.calculateBestEstimate(), sm.graph_options, CAL_KEY)
        notes.extend(pipe_stages[-1].notes)
        previous: list = []
        for i, pf in enumerate(pipe_stages):
            if not pf.graph.size():
                continue
            added = [pf.graph.at(j) for j in range(pf.graph.size())]
            s.update(pf.graph, gtsam.Values(), remove=previous)
            previous = added
            stages.append(relinearise_all(s, o, K, "pipe factors", factors=pf.graph.size(),
                                          warm_start=i < len(pipe_stages) - 1))
    sol = s.isam.calculateBestEstimate()  # full back-substitution (no wildfire)
    graph = gtsam.NonlinearFactorGraph()
    for f in s.live_factors():
        graph.add(f)
    go = sm.graph_options
    mode_check = None
    if go.heading_modes:  # fg-batch's search (graphmap.graph.modes), by LM on the same factors
        sol, mode_check, mode_stages = _modes.resolve_modes(
            b, graph, sol, go.lm_settings(K), CAL_KEY, b.keys()[:3], lambda v: pass_ordering(b, v, CAL_KEY),
            prepare=lambda values: None)
        stages = mode_check.ordered_stages(stages, mode_stages)
        notes.append(mode_check.note)
    sm.final_values, sm.final_modes = sol, mode_check
    st = keyframe_states(b, sol)
    sigma_kf, cal_sigma = None, (None, None, None)
    if o.final_marginals:
        m = position_marginals(graph, sol, [X(k) for k in range(K)], [CAL_KEY])
        if mode_check is not None:
            m = _modes.with_mode_spread(m, mode_check)
        sigma_kf = np.sqrt(np.maximum(np.diagonal(m.cov_p_n_m2, axis1=1, axis2=2), 0.0))
        cal_sigma = tuple(float(x) for x in np.sqrt(np.diag(m.cov_other[CAL_KEY])))
    ow = odometer_weights(b, sol, go.odometer_kernel, go.odometer_kernel_threshold)
    missing = [name for name in ("entry", "exit") if name not in sm.fixes.in_graph]
    if missing:
        notes.append(f"no {' or '.join(missing)} fix in the graph")
    step_out = max(1, int(round(go.output_interval_s / b.imu_dt_s)))
    t_out, p_out, v_out, R_out, s_out = densify(b, st.R_nb, st.p_n_m, st.v_n_m_per_s, st.accel_bias_b_m_per_s2,
                                                st.gyro_bias_b_rad_per_s, sigma_kf, step_out)
    sm.recorder.runtime_s += time.perf_counter() - t_start
    return TrajectoryEstimate(
        method=METHOD, frame=sm.frame, t_s=t_out, p_n_m=p_out, v_n_m_per_s=v_out, R_nb=R_out, sigma_p_n_m=s_out,
        calibration=odometer_calibration(b, st.calibration, cal_sigma), robust_weights=ow.weights,
        stationary_s=sm.stationary_s, runtime_s=sm.recorder.runtime_s, notes=tuple(notes),
        stages=with_downweighted(stages, ow))
