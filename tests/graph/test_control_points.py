"""Control points: the simulator's control_points_every_m option and the builder's
interpolated fix (graphmap.factors.control_point) at the true states."""

import dataclasses
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X

from graphmap import graph
from graphmap.evaluate import truth_trajectory_enu
from graphmap.geodesy import R_nb_from_euler, ned_to_enu
from graphmap.graph.options import GraphOptions
from graphmap.sim import load_sim_config, simulate

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "thesis_w_pipe.yaml"


def test_sim_writes_control_points_and_the_builder_ties_them_to_their_instant():
    cfg = dataclasses.replace(load_sim_config(CONFIG), return_pass=False, control_points_every_m=7.0)
    run = simulate(cfg, seed=5, ideal=True).forward
    cps = [f for f in run.gnss if f.name.startswith("cp")]
    # 7, 14, 21 m; none within half a spacing of the exit (28 m of 30)
    assert [f.name for f in cps] == ["cp1", "cp2", "cp3"]
    assert all(f.t_s is not None and f.chainage_m is None for f in cps)
    # the rope mark at 14 m passed at cp2's time
    assert abs(np.interp(14.0, run.markers.chainage_m, run.markers.t_s) - cps[1].t_s) < 1e-6

    builder = graph.make_builder(run, GraphOptions())
    priors = {p.name: p for p in builder.gnss_priors}
    assert set(priors) == {"entry", "exit", "cp1", "cp2", "cp3"}
    assert priors["entry"].t_s is None and priors["exit"].t_s is None
    t, p = truth_trajectory_enu(run, builder.frame)
    tt = run.truth_trajectory
    values = gtsam.Values()
    for name in ("cp1", "cp2", "cp3"):
        pr = priors[name]
        k = pr.keyframe
        assert builder.t_kf_s[k] <= pr.t_s < builder.t_kf_s[k + 1]  # the keyframe before the instant
        i = int(np.argmin(np.abs(tt.t_s - builder.t_kf_s[k])))
        R = R_nb_from_euler(*tt.rph_rad[i])
        values.insert(X(k), gtsam.Pose3(gtsam.Rot3(R), p[i]))
        values.insert(V(k), ned_to_enu(tt.v_ned_m_per_s[i]))
    # the control-point factors of those keyframes, evaluated at the true states
    errs = []
    for name in ("cp1", "cp2", "cp3"):
        fg = builder.keyframe_factors(priors[name].keyframe)
        for j in range(fg.size()):
            f = fg.at(j)
            if isinstance(f, gtsam.CustomFactor) and list(f.keys()) == [X(priors[name].keyframe),
                                                                         V(priors[name].keyframe)]:
                errs.append(np.linalg.norm(f.unwhitenedError(values)))
    assert len(errs) == 3
    # the instant's position to a few mm (ideal IMU; the snapped keyframe is up to 0.15 m away)
    assert max(errs) < 0.005

    off = graph.make_builder(run, GraphOptions(control_points=False))
    assert {p.name for p in off.gnss_priors} == {"entry", "exit"}


def test_a_control_point_by_chainage_is_tied_to_when_the_estimate_passed_it():
    """A gnss.csv row with a chainage and no time: placed at the instant the first
    solution's track passed that chainage (the rope mark at 14 m gives the truth)."""
    from graphmap.rundata import GnssFix

    cfg = dataclasses.replace(load_sim_config(CONFIG), return_pass=False, control_points_every_m=14.0)
    run = simulate(cfg, seed=6).forward
    cp = next(f for f in run.gnss if f.name == "cp1")
    by_chainage = GnssFix("mark14", cp.lat_deg, cp.lon_deg, cp.h_m, cp.sigma_enu_m, t_s=None, chainage_m=14.0)
    run = dataclasses.replace(run, gnss=tuple(f for f in run.gnss if f.name == "entry" or f.name == "exit")
                              + (by_chainage,))
    est = graph.estimate(run, GraphOptions(straight_sections=False, joints=False, marginals=False))
    note = next(n for n in est.notes if n.startswith("control points by chainage"))
    t_used = float(note.split("t ")[1].split(" s")[0])
    t_true = float(np.interp(14.0, run.markers.chainage_m, run.markers.t_s))
    # measured 0.20 s: 6 cm at 0.3 m/s, the first solution's along-track error there (its
    # chainage errs by -4.5..+3.6 cm along this run); before still periods were excluded
    # from the chainage, their jitter added 0.1 s more
    assert abs(t_used - t_true) < 0.3
    off = graph.estimate(run, GraphOptions(straight_sections=False, joints=False, control_points=False,
                                           marginals=False))
    assert not any("control points" in n for n in off.notes)
