"""What the pipe adds to one pass's graph: straight sections, joints as chainage
checkpoints, control points given by chainage.

Two-pass scheme (the one chosen): the staged batch solve (``graphmap.graph.estimate``)
gives a first estimate; sections and bends are detected on its densified track
(``graphmap.graph.sections``), and the factors below are added to the final graph,
which is re-solved from that estimate. Detection needs a trajectory: a raw IMU +
odometer dead reckoning drifts too much in heading to tell a 0.3 deg/m curve from a
straight, a smoothed estimate does not.

Factors (``graphmap.factors.straightness``):

- straight section: the first and last keyframes of the section define its line;
  every keyframe between them (>= 0.1 m from either end in chainage) gets a
  point-on-line factor (2 rows, ``GraphOptions.straight_sigma_m``, robust
  ``straight_kernel``: Block reweighting, the whole offset is judged at once, so a
  section laid over a bend by mistake has its far-off points rejected);
- and every keyframe of the section, its ends included, an axis-on-line factor: the
  probe's axis of travel (the odometer axis, mount angles from the calibration
  state) points along the line (``straight_direction_sigma_rad``). This ties the
  track to the gyro-integrated attitude; the line alone does not (measured: a
  section's track pitched 0.8 deg off its well-estimated attitude);
- joint checkpoint: the polyline through the keyframes from the one nearest the
  first joint to the one nearest the second is ``n x pipe_section_m`` plus the
  (estimated, sub-keyframe) chainage offsets of those keyframes from the joints
  (``joint_sigma_m``, robust); the polyline is thinned where the first solution's
  track is straight (``polyline_subset``, ``joint_polyline_tolerance_m``), so that the
  factor stays small on long pipes;
- chainage control point: the fix is tied to the instant the estimate passed its
  chainage (``graphmap.factors.control_point``), keyframe-interpolated.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from graphmap.factors.control_point import control_point_factor, imu_delta_between
from graphmap.factors.straightness import (arc_length_factor, axis_on_line_factor, perpendicular_basis,
                                          point_on_line_factor)
from graphmap.geodesy import R_bo_from_mount
from graphmap.graph.densify import densify
from graphmap.graph.sections import (JointCheckpoint, SectionDetection, SectionSettings, StraightSection,
                                     detect_sections, joint_checkpoints, shock_checkpoints)
from graphmap.shocks import ShockSettings, at_chainage, detect_shocks

log = logging.getLogger(__name__)

_MIN_GAP_M = 0.1
_KERNELS = {"huber": gtsam.noiseModel.mEstimator.Huber, "tukey": gtsam.noiseModel.mEstimator.Tukey,
            "cauchy": gtsam.noiseModel.mEstimator.Cauchy}


def block_robust(kernel: str, threshold: float, base: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
    """``base`` under an M-estimator with Block reweighting (one weight per factor)."""
    if kernel == "none":
        return base
    return gtsam.noiseModel.Robust.Create(_KERNELS[kernel].Create(threshold), base)


def keys_of(builder):
    """Key functions (X, V, B) of a builder's keyframes (its ``key_offset``, default 0)."""
    off = int(getattr(builder, "key_offset", 0))
    return (lambda k: X(k + off)), (lambda k: V(k + off)), (lambda k: B(k + off))


@dataclass(frozen=True)
class PassTrack:
    """A solved pass: keyframe states and the densified track with chainage."""

    t_kf_s: np.ndarray
    p_kf_n_m: np.ndarray
    R_kf_nb: np.ndarray
    s_kf_m: np.ndarray  # chainage of each keyframe along the densified track
    t_s: np.ndarray
    p_n_m: np.ndarray
    R_nb: np.ndarray
    s_m: np.ndarray
    axis_b: np.ndarray  # probe's axis of travel in the body frame (odometer axis)


def pass_track(builder, values: gtsam.Values, cal_key: int, step_s: float = 0.1) -> PassTrack:
    """Densify a solution of ``builder``'s pass every ``step_s`` (and at every keyframe)."""
    Xk, Vk, Bk = keys_of(builder)
    K = builder.n_keyframes
    poses = [values.atPose3(Xk(k)) for k in range(K)]
    R_kf = np.array([x.rotation().matrix() for x in poses])
    p_kf = np.array([x.translation() for x in poses])
    v_kf = np.array([values.atVector(Vk(k)) for k in range(K)])
    biases = [values.atConstantBias(Bk(k)) for k in range(K)]
    ba = np.array([b.accelerometer() for b in biases])
    bg = np.array([b.gyroscope() for b in biases])
    dt = float(np.median(np.diff(builder.run.imu.t_s)))
    t, p, _, R, _ = densify(builder, R_kf, p_kf, v_kf, ba, bg, None, max(1, int(round(step_s / dt))))
    ds = np.linalg.norm(np.diff(p, axis=0), axis=1)
    t_mid = 0.5 * (t[1:] + t[:-1])
    for a, b in builder.stationary_s:  # still: the densified track's jitter is not chainage
        ds[(t_mid > a) & (t_mid < b)] = 0.0
    s = np.concatenate([[0.0], np.cumsum(ds)])
    cal = values.atVector(cal_key)
    axis = R_bo_from_mount(float(cal[1]), float(cal[2])) @ np.array([1.0, 0.0, 0.0])
    return PassTrack(builder.t_kf_s, p_kf, R_kf, np.interp(builder.t_kf_s, t, s), t, p, R, s, axis)


def _polyline_length(p: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def polyline_subset(p_n_m: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Indices (ascending, first and last included) of the points of a polyline that
    Ramer-Douglas-Peucker keeps: every dropped point lies within ``tolerance_m`` of the
    chord of the kept ones around it. A dropped point at offset d from a chord of length
    l shortens the polyline by ~2 d^2 / l (1 mm tolerance, 3 m chord: 0.7 um)."""
    p = np.asarray(p_n_m, float)
    n = len(p)
    keep = np.zeros(n, bool)
    keep[[0, n - 1]] = True
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        chord = p[j] - p[i]
        L = np.linalg.norm(chord)
        d = p[i + 1:j] - p[i]
        if L > 0:
            u = chord / L
            off = np.linalg.norm(d - np.outer(d @ u, u), axis=1)
        else:
            off = np.linalg.norm(d, axis=1)
        m = int(np.argmax(off))
        if off[m] > tolerance_m:
            k = i + 1 + m
            keep[k] = True
            stack += [(i, k), (k, j)]
    return np.flatnonzero(keep)


def joint_events(builder, tr: PassTrack, detection: SectionDetection, pipe_len: float, o):
    """(joint checkpoints, "shocks" or "bends"): from the accelerometer's shocks at the
    joints (``graphmap.shocks``) when ``joint_events`` is "shocks", or "auto" and at
    least one pair of shocks is a whole number of pipe lengths apart; else from the
    detected bends."""
    if o.joint_events in ("auto", "shocks"):
        imu = builder.run.imu
        shocks = at_chainage(detect_shocks(imu.t_s, imu.f_b_m_per_s2, builder.stationary_s,
                                           ShockSettings(min_peak_m_per_s2=o.shock_min_peak_m_per_s2)),
                             tr.t_s, tr.s_m)
        cps = shock_checkpoints(shocks, pipe_len, section_settings(o))
        if cps or o.joint_events == "shocks":
            return cps, "shocks"
    return joint_checkpoints(detection.bends, pipe_len, section_settings(o)), "bends"


def section_settings(o) -> SectionSettings:
    return SectionSettings(straight_max_curvature_rad_per_m=o.section_max_curvature_rad_per_m,
                           min_length_m=o.section_min_length_m, max_turn_rad=o.section_max_turn_rad,
                           bend_min_angle_rad=o.joint_min_bend_rad)


@dataclass(frozen=True)
class SectionUse:
    section: StraightSection
    first: int  # keyframe defining the line's start
    last: int  # ... and its end
    points: tuple[int, ...]  # keyframes constrained onto the line


@dataclass(frozen=True)
class JointUse:
    checkpoint: JointCheckpoint
    first: int
    last: int
    length_m: float  # the polyline length the factor asks for


@dataclass(frozen=True)
class PipeFactors:
    graph: gtsam.NonlinearFactorGraph
    detection: SectionDetection | None
    sections: tuple[SectionUse, ...]
    joints: tuple[JointUse, ...]
    control_points: tuple[tuple[str, float, float], ...]  # (name, chainage, time)
    notes: tuple[str, ...]
    joint_events: tuple | None = None  # (checkpoints, "shocks" or "bends") the joints were taken from


def section_keyframes(section: StraightSection, s_kf_m: np.ndarray) -> SectionUse | None:
    """The keyframes of a section: its line's ends (the first and last keyframe inside
    it) and the keyframes between them, at least 0.1 m of chainage from either end."""
    inside = np.flatnonzero((s_kf_m >= section.s_start_m) & (s_kf_m <= section.s_end_m))
    if len(inside) < 3:
        return None
    a = int(inside[0])
    # at a still start many keyframes share chainage 0: the line starts at the last of them
    same = inside[s_kf_m[inside] - s_kf_m[a] < 1e-4]
    a = int(same[-1])
    c = int(inside[-1])
    pts = tuple(int(k) for k in inside if a < k < c and s_kf_m[k] - s_kf_m[a] >= _MIN_GAP_M
                and s_kf_m[c] - s_kf_m[k] >= _MIN_GAP_M)
    if not pts:
        return None
    return SectionUse(section, a, c, pts)


def pipe_factors(builder, values: gtsam.Values, options, cal_key: int,
                 track: PassTrack | None = None, detection: SectionDetection | None = None,
                 events: tuple | None = None) -> PipeFactors:
    """The pipe factors of one pass from a solution of its graph (see the module doc).
    ``detection``: use these sections and bends instead of detecting them (tests);
    ``events``: these joint checkpoints (``joint_events``' result, e.g. another stage's)."""
    o = options
    Xk, Vk, _ = keys_of(builder)
    tr = track or pass_track(builder, values, cal_key)
    g = gtsam.NonlinearFactorGraph()
    notes = []
    sections: list[SectionUse] = []
    joints: list[JointUse] = []
    straight = o.straight_sections and builder.run.config.straight_lengths
    if o.straight_sections and not straight:
        notes.append("straight sections: none assumed (run.yaml does not state straight_sections: true, "
                     "nor pipe_section_m: a continuously curving pipe)")
    if detection is None and (straight or o.joints):
        detection = detect_sections(tr.t_s, tr.p_n_m, tr.R_nb, section_settings(o), tr.axis_b)
    if straight and detection is not None:
        noise = block_robust(o.straight_kernel, o.straight_kernel_threshold,
                             gtsam.noiseModel.Isotropic.Sigma(2, o.straight_sigma_m))
        dir_noise = None
        if o.straight_direction_sigma_rad > 0:
            dir_noise = block_robust(o.straight_kernel, o.straight_kernel_threshold,
                                     gtsam.noiseModel.Isotropic.Sigma(2, o.straight_direction_sigma_rad))
        for sec in detection.sections:
            use = section_keyframes(sec, tr.s_kf_m)
            if use is None:
                continue
            E = perpendicular_basis(sec.direction_n)
            for k in use.points:
                g.add(point_on_line_factor(Xk(use.first), Xk(use.last), Xk(k), E, noise))
            if dir_noise is not None:
                for k in (use.first,) + use.points + (use.last,):
                    g.add(axis_on_line_factor(Xk(use.first), Xk(use.last), Xk(k), cal_key, E, dir_noise))
            sections.append(use)
        if sections:
            notes.append("straight sections (chainage, m): " + ", ".join(
                f"{u.section.s_start_m:.1f}-{u.section.s_end_m:.1f} ({len(u.points)} pts)" for u in sections))
        else:
            notes.append("straight sections: none detected")
        if detection.rejected:
            notes.append(f"{len(detection.rejected)} low-curvature stretch(es) not taken as straight "
                         f"(too short or turning)")
    pipe_len = builder.run.config.pipe_section_m
    if o.joints and detection is not None and pipe_len:
        events = events or joint_events(builder, tr, detection, pipe_len, o)
        cps, source = events
        noise = block_robust(o.joint_kernel, o.joint_kernel_threshold,
                             gtsam.noiseModel.Isotropic.Sigma(1, o.joint_sigma_m))
        for cp in cps:
            a = int(np.argmin(np.abs(tr.t_kf_s - cp.first.t_s)))
            b = int(np.argmin(np.abs(tr.t_kf_s - cp.second.t_s)))
            if b - a < 2:
                continue
            length = cp.length_m + (tr.s_kf_m[b] - cp.second.s_m) - (tr.s_kf_m[a] - cp.first.s_m)
            # the polyline through the keyframes a..b, thinned where the track is straight (one
            # factor on every keyframe of a 50 m pipe is a dense 170-pose clique: minutes on 1 km);
            # the target is shortened by what the thinning cuts off the current track (< 1 mm)
            p_ab = tr.p_kf_n_m[a:b + 1]
            keep = a + polyline_subset(p_ab, o.joint_polyline_tolerance_m)
            cut = _polyline_length(p_ab) - _polyline_length(tr.p_kf_n_m[keep])
            g.add(arc_length_factor([Xk(int(k)) for k in keep], float(length - cut), noise))
            joints.append(JointUse(cp, a, b, float(length)))
        if joints:
            notes.append(f"joints ({source} as joints, pipe length {pipe_len:g} m) at chainage (m): "
                         + ", ".join(f"{u.checkpoint.first.s_m:.2f}->{u.checkpoint.second.s_m:.2f}"
                                     f" ({u.checkpoint.n_sections}x)" for u in joints))
        else:
            notes.append(f"joints: none usable ({len(detection.bends)} bend(s) detected, {source} tried)")
    elif o.joints and detection is not None:
        notes.append("joints: pipe_section_m not given in run.yaml, none used")
    cps_used = []
    timed = [g_ for g_ in getattr(builder, "gnss_priors", []) if g_.name not in ("entry", "exit")]
    if timed:
        notes.append("control points by time (GNSS factors in the graph): " + ", ".join(
            f"{g_.name} (t {g_.t_s if g_.t_s is not None else builder.t_kf_s[g_.keyframe]:.1f} s)" for g_ in timed))
    if o.control_points:
        for name, s_cp, p_meas, sigma in chainage_points(builder):
            if not tr.s_m[0] <= s_cp <= tr.s_m[-1]:
                notes.append(f"control point {name!r}: chainage {s_cp:g} m outside the pass, not used")
                continue
            moving = np.flatnonzero(np.diff(tr.s_m) > 1e-6)
            t_cp = float(np.interp(s_cp, tr.s_m[moving], tr.t_s[moving]))
            g.add(interpolated_fix_factor(builder, t_cp, p_meas, sigma))
            cps_used.append((name, s_cp, t_cp))
        if cps_used:
            notes.append("control points by chainage: " + ", ".join(f"{n} ({s:g} m, t {t:.1f} s)"
                                                                    for n, s, t in cps_used))
    return PipeFactors(g, detection, tuple(sections), tuple(joints), tuple(cps_used), tuple(notes), events)


def chainage_points(builder) -> list[tuple[str, float, np.ndarray, np.ndarray]]:
    """The run's fixes given by chainage only (no time): (name, chainage, p_n, sigma)."""
    from graphmap import alignment as _alignment

    out = []
    for fix in builder.run.gnss:
        if fix.t_s is None and fix.chainage_m is not None and fix.name not in ("entry", "exit"):
            p, s = _alignment.gnss_point_n(builder.run, builder.frame, fix.name)
            out.append((fix.name, float(fix.chainage_m), p, s))
    return out


def interpolated_fix_factor(builder, t_s: float, p_meas_n_m: np.ndarray, sigma_enu_m: np.ndarray):
    """A fix of the GNSS point at ``t_s`` on the keyframe before it (IMU-interpolated)."""
    Xk, Vk, _ = keys_of(builder)
    i = int(np.clip(np.searchsorted(builder.t_kf_s, t_s, side="right") - 1, 0, builder.n_keyframes - 1))
    delta = imu_delta_between(builder.run.imu.t_s, builder.omega_hold_b, builder.f_hold_b,
                              builder.gyro_bias_hat, builder.accel_bias_hat, int(builder.kf_index[i]), t_s)
    return control_point_factor(Xk(i), Vk(i), delta, builder.g_n, builder.run.config.gnss.lever_arm_b_m,
                                p_meas_n_m, gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigma_enu_m, float)))


def wanted(o) -> bool:
    return bool(o.straight_sections or o.joints or o.control_points)


def staged_pipe_factors(builder, values: gtsam.Values, options, cal_key: int,
                        detection: SectionDetection | None = None) -> list[PipeFactors]:
    """The pipe factors found on ``values``, in the order the solves should take them:
    with redescending kernels (Tukey) first under the convex ``warm_start_kernel``
    (Huber), as the odometer stages are, then as configured (the last entry; both from
    the same track and detection). Tukey started from the first solution would reject
    exactly the factors that contradict its errors (measured: the last section of a run,
    bent 0.6 deg by the exit fix, had all its axis factors rejected and kept the bend)."""
    o = options
    track = pass_track(builder, values, cal_key)
    pf = pipe_factors(builder, values, o, cal_key, track=track, detection=detection)
    if pf.graph.size() == 0 or o.warm_start_kernel == "none" or "tukey" not in (o.straight_kernel,
                                                                                   o.joint_kernel):
        return [pf]
    w = dict(kernel=o.warm_start_kernel, threshold=o.warm_start_kernel_threshold)
    warm = o.with_(straight_kernel=w["kernel"], straight_kernel_threshold=w["threshold"],
                   joint_kernel=w["kernel"], joint_kernel_threshold=w["threshold"])
    return [pipe_factors(builder, values, warm, cal_key, track=track, detection=pf.detection,
                         events=pf.joint_events), pf]


def refine(builder, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, options, cal_key: int,
           detection: SectionDetection | None = None):
    """Add the pipe factors found on ``values`` (a solution of ``graph``) and re-solve from
    it, stage by stage (``staged_pipe_factors``). Returns (graph with them, new solution,
    the solver stages as ``graphmap.results.SolverStage`` s, PipeFactors; its ``notes``
    the remarks on what was found)."""
    from graphmap.graph.ordering import pass_ordering
    from graphmap.solvers.lm import optimize

    o = options
    stages = staged_pipe_factors(builder, values, o, cal_key, detection)
    pf = stages[-1]
    records = []
    if pf.graph.size() == 0:
        return graph, values, (), pf
    g2 = graph
    for pf_st, kernel in zip(stages, [o.warm_start_kernel] * (len(stages) - 1) + [o.straight_kernel]):
        g2 = gtsam.NonlinearFactorGraph(graph)
        g2.push_back(pf_st.graph)
        res = optimize(g2, values, o.lm_settings(builder.n_keyframes), prepare=builder.prepare,
                       ordering=pass_ordering(builder, values, cal_key), last_keys=[builder.turn_on_key, cal_key],
                       name=f"LM pipe factors {kernel}")
        values = res.values
        records.append(res.stage("pipe factors", factors=pf_st.graph.size(), kernel=kernel,
                                 warm_start=pf_st is not pf))
    return g2, values, tuple(records), pf
