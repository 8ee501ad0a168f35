"""Two passes through the same pipe in one graph (A -> B, then B -> A on the same
clock): ``estimate_two_way(run_a, run_b, options) -> TrajectoryEstimate``.

Each pass keeps its own trajectory (keyframe states X, V, B, Q; pass B's keys offset
by ``KEY_OFFSET_B``) and its own IMU, odometer, still and GNSS factors; both share
the odometer calibration C(0) (one probe, one wheel: the scale and the mount angles
in the body are the same either way round; pass B's duplicate prior on it is
dropped) and the local frame (pass A's). What ties them is the geometry: a point of
one pass is a point of the pipe the other pass went through too.

Association (robust, by chainage and proximity): each pass is first solved alone
(the staged solve of ``graphmap.graph.estimate``, then its pipe factors); chainage
along each estimate is scaled so both passes have pass A's length and pass B's runs
backwards. A keyframe of one pass at chainage s is associated with the chord
between the two keyframes of the other pass that bracket s, if its distance from
that chord's line is below ``two_way_gate_m`` and the other track turns by less
than ``two_way_max_turn_rad`` there (in a bend a chord is not the pipe). The
association is a point-on-line factor (``graphmap.factors.straightness``, sigma
``two_way_sigma_m``, Tukey, Block reweighting): across the pipe only, so the
passes' along-track chainage errors are not forced together. Both directions are
used (A's keyframes on B's chords and B's on A's). The joint graph is solved from
the two single-pass solutions, the association redone on that solution and solved
once more.

The output is pass A's trajectory from the joint solution, with its marginal
sigmas: one centreline, with both passes' information in it.
"""

from __future__ import annotations

import dataclasses
import logging
import time

import gtsam
import numpy as np
from graphmap.factors.straightness import perpendicular_basis, point_on_line_factor
from graphmap.graph import make_builder, solve_pass_stages, trajectory_from_solution
from graphmap.graph import pipefactors as _pipe
from graphmap.graph.builder import CAL_KEY, GraphBuilder
from graphmap.graph.keys import value_of
from graphmap.graph.options import GraphOptions
from graphmap.results import TrajectoryEstimate
from graphmap.rundata import Run
from graphmap.solvers.lm import optimize

log = logging.getLogger(__name__)

METHOD = "fg-batch-two-way"
KEY_OFFSET_B = 1_000_000


def _without_calibration_prior(graph: gtsam.NonlinearFactorGraph) -> gtsam.NonlinearFactorGraph:
    out = gtsam.NonlinearFactorGraph()
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        if list(f.keys()) == [CAL_KEY]:
            continue
        out.add(f)
    return out


def _turn_at(p_kf: np.ndarray, i: int) -> float:
    """Angle between the chords before and after chord i -> i+1 of a keyframe track."""
    n = len(p_kf)
    a = p_kf[max(i, 1)] - p_kf[max(i - 1, 0)]
    b = p_kf[min(i + 2, n - 1)] - p_kf[min(i + 1, n - 2)]
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-6 or nb < 1e-6:
        return np.pi
    return float(np.arccos(np.clip(a @ b / (na * nb), -1.0, 1.0)))


def associate(track_from: _pipe.PassTrack, keys_from, track_to: _pipe.PassTrack, keys_to,
              s_map, o: GraphOptions) -> tuple[gtsam.NonlinearFactorGraph, int, int]:
    """Point-on-line factors putting keyframes of ``track_from`` on the chords of
    ``track_to``. ``s_map`` maps a chainage of ``from`` to one of ``to``. Returns the
    factors, the number used and the number gated out."""
    g = gtsam.NonlinearFactorGraph()
    noise = _pipe.block_robust("tukey", 4.685, gtsam.noiseModel.Isotropic.Sigma(2, o.two_way_sigma_m))
    s_to = track_to.s_kf_m
    moving_to = np.concatenate([np.diff(s_to) > 0.05, [False]])  # chord i -> i+1 long enough
    s_prev = -np.inf
    used = gated = 0
    for k, s in enumerate(track_from.s_kf_m):
        if s - s_prev < 0.05:  # still: one point per position
            continue
        s_prev = s
        s2 = s_map(s)
        i = int(np.searchsorted(s_to, s2, side="right") - 1)
        if i < 0 or i >= len(s_to) - 1 or not moving_to[i]:
            continue
        pa, pc, pb = track_to.p_kf_n_m[i], track_to.p_kf_n_m[i + 1], track_from.p_kf_n_m[k]
        u = (pc - pa) / np.linalg.norm(pc - pa)
        d = pb - pa
        off = np.linalg.norm(d - u * (u @ d))
        if off > o.two_way_gate_m or _turn_at(track_to.p_kf_n_m, i) > o.two_way_max_turn_rad:
            gated += 1
            continue
        g.add(point_on_line_factor(keys_to(i), keys_to(i + 1), keys_from(k), perpendicular_basis(u), noise))
        used += 1
    return g, used, gated


def estimate_two_way(run_a: Run, run_b: Run, options: GraphOptions | None = None) -> TrajectoryEstimate:
    """One centreline from an A -> B pass and the B -> A pass that followed it (see the
    module docstring)."""
    t_start = time.perf_counter()
    o = options or GraphOptions()
    lm = o.lm_settings()
    ba = make_builder(run_a, o)
    bb = make_builder(run_b, o, frame=ba.frame, key_offset=KEY_OFFSET_B)
    pa, pb = solve_pass_stages(ba, o), solve_pass_stages(bb, o)
    ga, sa, gb, sb = pa.graph, pa.values, pb.graph, pb.values
    stages = tuple(dataclasses.replace(s, scope=f"pass {p}") for p, ps in (("A", pa), ("B", pb)) for s in ps.stages)
    notes = [f"two-way: pass A {run_a.config.name}, pass B {run_b.config.name} (shared calibration)"]
    notes += ["pass A: " + n for n in pa.notes] + ["pass B: " + n for n in pb.notes]

    base = gtsam.NonlinearFactorGraph(ga)
    base.push_back(_without_calibration_prior(gb))
    values = gtsam.Values(sa)
    for key in sb.keys():
        if key != CAL_KEY:
            values.insert(key, value_of(sb, key))
    Xa, _, _ = _pipe.keys_of(ba)
    Xb, _, _ = _pipe.keys_of(bb)

    def prepare(v: gtsam.Values) -> None:
        ba.prepare(v)
        bb.prepare(v)

    graph = base
    for round_ in range(2):
        ta = _pipe.pass_track(ba, values, CAL_KEY)
        tb = _pipe.pass_track(bb, values, CAL_KEY)
        La, Lb = float(ta.s_m[-1]), float(tb.s_m[-1])
        g_ab, n_ab, x_ab = associate(ta, Xa, tb, Xb, lambda s: Lb - s * Lb / La, o)
        g_ba, n_ba, x_ba = associate(tb, Xb, ta, Xa, lambda s: La - s * La / Lb, o)
        graph = gtsam.NonlinearFactorGraph(base)
        graph.push_back(g_ab)
        graph.push_back(g_ba)
        res = optimize(graph, values, lm, prepare=prepare)
        values = res.values
        notes.append(f"two-way association {round_ + 1}: {n_ab} A keyframes on B's track, {n_ba} B keyframes on "
                     f"A's ({x_ab + x_ba} gated out; lengths A {La:.2f} m, B {Lb:.2f} m); {res.iterations} LM "
                     f"iterations, error {res.initial_error:.4g} -> {res.final_error:.4g}")
    return _pass_estimate(ba, graph, values, o, notes, t_start, prepare, stages)


def _pass_estimate(builder: GraphBuilder, graph, sol, o: GraphOptions, notes, t_start,
                   prepare=None, stages=()) -> TrajectoryEstimate:
    """TrajectoryEstimate of ``builder``'s pass from a (joint) solution."""
    return trajectory_from_solution(builder, graph, sol, o, notes, t_start, METHOD, prepare, stages)
