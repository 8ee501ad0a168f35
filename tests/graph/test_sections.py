"""Straight sections, bends and joints (graphmap.graph.sections) on known geometry, and
the pipe factors in fg-batch: they help on the W pipe, a misdetected section cannot
wreck the solution, and a continuously curving bore is left alone."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from graphmap import graph
from graphmap.evaluate import truth_trajectory_enu
from graphmap.graph import pipefactors
from graphmap.graph.options import GraphOptions
from graphmap.graph.sections import (DEG, Bend, SectionDetection, StraightSection, detect_sections,
                                     joint_checkpoints)
from graphmap.graph import solve_pass
from graphmap.sim import load_sim_config, simulate
from graphmap.sim.pipe import PipeGeometry

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
PLAIN = dict(straight_sections=False, joints=False)


def _track(name, speed=0.3, heading_noise_rad_per_rts=0.0, seed=0):
    """Times, positions and FRD attitudes (x along the tangent) of a configured pipe at a
    constant speed, the attitude optionally with a heading random walk."""
    cfg = load_sim_config(CONFIGS / f"{name}.yaml")
    pipe = PipeGeometry(np.zeros(3), cfg.initial_heading_rad, cfg.initial_pitch_rad, cfg.pieces)
    s = np.append(np.arange(0.0, pipe.length_m, 0.01), pipe.length_m)
    d = pipe.tangent(s)
    if heading_noise_rad_per_rts:
        dt = 0.01 / speed
        psi = np.cumsum(np.random.default_rng(seed).normal(0.0, heading_noise_rad_per_rts * np.sqrt(dt), len(s)))
        c, sn = np.cos(psi), np.sin(psi)
        d = np.column_stack([c * d[:, 0] - sn * d[:, 1], sn * d[:, 0] + c * d[:, 1], d[:, 2]])
    y = np.cross(d, [0.0, 0.0, 1.0])
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    R = np.stack([d, y, np.cross(d, y)], axis=-1)
    return s / speed, pipe.position(s), R


def test_w_pipe_geometry_gives_five_sections_and_four_bends_at_the_joints():
    det = detect_sections(*_track("thesis_w_pipe"))
    assert len(det.sections) == 5
    for sec, (a, b) in zip(det.sections, [(0.0, 5.7), (6.3, 11.7), (12.3, 17.7), (18.3, 23.7), (24.3, 30.0)]):
        assert a - 1e-9 <= sec.s_start_m < a + 1.0 and b - 1.0 < sec.s_end_m <= b + 1e-9
        assert sec.turn_rad < 0.01 * DEG and sec.line_rms_m < 1e-4
    np.testing.assert_allclose([b.s_m for b in det.bends], [6.0, 12.0, 18.0, 24.0], atol=0.01)
    for b in det.bends:
        assert 30 * DEG < b.angle_rad < 31 * DEG  # 30 deg turn with a 6 deg climb change
    cps = joint_checkpoints(det.bends, 6.0)
    assert [c.n_sections for c in cps] == [1, 1, 1]
    np.testing.assert_allclose([c.estimated_length_m for c in cps], 6.0, atol=0.01)


def test_detection_survives_gyro_like_heading_noise():
    # 0.03 deg/s/rtHz (the simulated gyro's white noise), not smoothed by any estimator
    det = detect_sections(*_track("thesis_w_pipe", heading_noise_rad_per_rts=0.03 * DEG, seed=4))
    assert len(det.sections) == 5
    assert len(det.bends) == 4


def test_curved_bore_has_nothing_straight_and_no_bends():
    det = detect_sections(*_track("curved_bore"))
    assert det.sections == ()
    assert det.bends == ()
    assert det.rejected  # the low-curvature stretches where pieces meet were looked at and refused
    assert all(reason == "short" for *_, reason in det.rejected)
    assert np.min(det.curvature_rad_per_m[len(det.s_m) // 10:-len(det.s_m) // 10]) < 0.3 * DEG


def test_joint_checkpoints_skip_bends_off_the_pipe_length():
    bends = tuple(Bend(s, s / 0.3, 30 * DEG, s - 0.3, s + 0.3) for s in (6.0, 12.02, 15.0, 24.0, 30.1))
    cps = joint_checkpoints(bends, 6.0)
    # 6 -> 12.02: 1 length; 12.02 -> 15: 3 m, no; 15 -> 24: 9 m, no; 24 -> 30.1: 1.7 % off, yes
    assert [(c.first.s_m, c.second.s_m, c.n_sections) for c in cps] == [(6.0, 12.02, 1), (24.0, 30.1, 1)]
    assert joint_checkpoints(bends, None) == ()


@pytest.fixture(scope="module")
def w_run():
    cfg = dataclasses.replace(load_sim_config(CONFIGS / "thesis_w_pipe.yaml"), return_pass=False)
    run = simulate(cfg, seed=3).forward
    return dataclasses.replace(run, config=dataclasses.replace(run.config, pipe_section_m=6.0))


def _max_errors(run, est):
    t, p = truth_trajectory_enu(run, est.frame)
    e = est.p_n_m - np.column_stack([np.interp(est.t_s, t, p[:, i]) for i in range(3)])
    return float(np.max(np.hypot(e[:, 0], e[:, 1]))), float(np.max(np.abs(e[:, 2]))), e


def test_fg_batch_uses_sections_and_joints_and_gains_in_height(w_run):
    """The pipe factors hold the height where the odometer's sideways constraint is loose
    (non-holonomic sigma 0.01 m/s, the default before 8264ab4): measured on this seed max
    h / v 0.043 / 0.062 m plain, 0.043 / 0.019 m with sections and joints. At the default
    0.003 m/s the constraint observes the mount angles and holds the height itself
    (0.019 m plain, 0.018 m with the pipe factors): there they must not cost accuracy."""
    loose = dict(nonholonomic_sigma_m_per_s=0.01)
    plain = graph.estimate(w_run, GraphOptions(**PLAIN, **loose))
    est = graph.estimate(w_run, GraphOptions(**loose))
    notes = "\n".join(est.notes)
    assert "straight sections (chainage, m): " in notes and notes.count(" pts)") == 5
    assert "joints (bends as joints, pipe length 6 m)" in notes
    h0, v0, _ = _max_errors(w_run, plain)
    h1, v1, e1 = _max_errors(w_run, est)
    assert v1 < 0.6 * v0
    assert h1 < h0 + 0.01
    z = np.sqrt(np.mean((e1 / est.sigma_p_n_m) ** 2))
    assert 0.5 < z < 1.6
    default_plain, default = graph.estimate(w_run, GraphOptions(**PLAIN)), graph.estimate(w_run)
    h2, v2, _ = _max_errors(w_run, default_plain)
    h3, v3, e3 = _max_errors(w_run, default)
    assert v3 <= v2 + 0.002 and h3 < h2 + 0.01
    assert v3 < v1 + 0.002  # the tighter constraint is no worse in height than the pipe factors were
    z = np.sqrt(np.mean((e3 / default.sigma_p_n_m) ** 2))
    assert 0.5 < z < 1.6


def _solution(run, o):
    builder = graph.make_builder(run, o)
    g, sol, _, _ = solve_pass(builder, o)
    return builder, g, sol


def test_a_section_laid_over_a_bend_is_rejected_by_the_kernel(w_run):
    """Force a 'straight section' from 3 m to 9 m, across the 30 deg joint at 6 m. With
    the Tukey kernel the factors there are rejected and the track stays as it was; the
    same factors Gaussian drag it tens of centimetres off."""
    o = GraphOptions(**PLAIN)
    builder, g, sol = _solution(w_run, o)
    tr = pipefactors.pass_track(builder, sol, graph.CAL_KEY)
    t_of = lambda s: float(np.interp(s, tr.s_m, tr.t_s))  # noqa: E731
    d = tr.p_n_m[np.searchsorted(tr.s_m, 9.0)] - tr.p_n_m[np.searchsorted(tr.s_m, 3.0)]
    bogus = StraightSection(3.0, 9.0, t_of(3.0), t_of(9.0), d / np.linalg.norm(d), 0.0, 0.0)
    det = SectionDetection(np.zeros(0), np.zeros(0), (bogus,), (), ())
    base = dataclasses.replace(o, straight_sections=True)
    errors = {}
    for kernel in ("tukey", "none"):
        _, sol2, notes, pf = pipefactors.refine(builder, g, sol, dataclasses.replace(base, straight_kernel=kernel),
                                                graph.CAL_KEY, detection=det)
        assert len(pf.sections) == 1 and len(pf.sections[0].points) > 10
        p0 = np.array([sol.atPose3(X(k)).translation() for k in range(builder.n_keyframes)])
        p1 = np.array([sol2.atPose3(X(k)).translation() for k in range(builder.n_keyframes)])
        errors[kernel] = float(np.max(np.linalg.norm(p1 - p0, axis=1)))
    assert errors["none"] > 0.2
    assert errors["tukey"] < 0.05


def test_curved_bore_is_left_alone():
    """A bore (run.yaml straight_sections: false, as configs/curved_bore.yaml writes) gets
    no straightness; stated as straight lengths, the detector still finds no section."""
    cfg = dataclasses.replace(load_sim_config(CONFIGS / "curved_bore.yaml"), return_pass=False)
    run = simulate(cfg, seed=1).forward
    assert run.config.straight_sections is False and not run.config.straight_lengths
    plain = graph.estimate(run, GraphOptions(**PLAIN, marginals=False))
    est = graph.estimate(run, GraphOptions(marginals=False))
    assert any(n.startswith("straight sections: none assumed") for n in est.notes)
    assert not any(n.startswith("pipe factors") for n in est.notes)
    np.testing.assert_array_equal(est.p_n_m, plain.p_n_m)

    stated = dataclasses.replace(run, config=dataclasses.replace(run.config, straight_sections=True))
    est = graph.estimate(stated, GraphOptions(marginals=False))
    assert "straight sections: none detected" in est.notes
    assert not any(n.startswith("pipe factors") for n in est.notes)
    np.testing.assert_array_equal(est.p_n_m, plain.p_n_m)


@pytest.mark.parametrize("stated, section_m, expected", [(None, None, False), (None, 6.0, True), (True, None, True),
                                                         (False, 6.0, False), (False, None, False)])
def test_straight_lengths_follow_run_yaml(stated, section_m, expected):
    from graphmap.io import parse_run_config, run_config_to_yaml

    base = parse_run_config((CONFIGS / "run_example.yaml").read_text())
    run_cfg = dataclasses.replace(base, straight_sections=stated, pipe_section_m=section_m)
    assert run_cfg.straight_lengths is expected
    back = parse_run_config(run_config_to_yaml(run_cfg))  # run.yaml keeps the statement
    assert back.straight_sections is stated and back.straight_lengths is expected


def test_straight_sections_must_be_a_boolean():
    from graphmap.errors import InputError
    from graphmap.io import parse_run_config

    text = (CONFIGS / "run_example.yaml").read_text().replace("straight_sections: true", "straight_sections: 6")
    line = next(i for i, t in enumerate(text.splitlines(), 1) if t.startswith("straight_sections"))
    with pytest.raises(InputError, match="straight_sections must be true or false") as exc:
        parse_run_config(text, "run.yaml")
    assert f"run.yaml:{line}:" in str(exc.value)


def test_polyline_subset_keeps_bends_and_drops_straights():
    from graphmap.graph.pipefactors import _polyline_length, polyline_subset

    # 20 m straight, a 30 deg bend of 2 m radius, 20 m straight; points every 0.3 m
    s1 = np.column_stack([np.arange(0, 20, 0.3), np.zeros(67), np.zeros(67)])
    th = np.linspace(0, np.pi / 6, 8)[1:]
    bend = np.column_stack([20 + 2 * np.sin(th), 2 - 2 * np.cos(th), np.zeros(7)])
    d = np.array([np.cos(np.pi / 6), np.sin(np.pi / 6), 0.0])
    s2 = bend[-1] + np.arange(0.3, 20, 0.3)[:, None] * d
    p = np.vstack([s1, bend, s2])
    keep = polyline_subset(p, 0.001)
    assert keep[0] == 0 and keep[-1] == len(p) - 1 and np.all(np.diff(keep) > 0)
    assert len(keep) < 15  # the straights need only their ends
    assert abs(_polyline_length(p) - _polyline_length(p[keep])) < 1e-3
    for i in range(len(keep) - 1):  # every dropped point is within the tolerance of its chord
        a, b = p[keep[i]], p[keep[i + 1]]
        u = (b - a) / np.linalg.norm(b - a)
        mid = p[keep[i] + 1:keep[i + 1]] - a
        assert np.all(np.linalg.norm(mid - np.outer(mid @ u, u), axis=1) <= 1e-3 + 1e-12)


def test_joints_from_shocks_on_a_straight_duct():
    """configs/straight_joints.yaml: no bends, so the joints come from the wheel sets'
    jolts: each set's shocks at the nine joints pair up 6 m apart (16 checkpoints), and
    the checkpoints' chainages on the estimate are 6 m apart to the joint tolerance."""
    from graphmap.sim import load_sim_config, simulate

    cfg = load_sim_config(Path(__file__).resolve().parents[2] / "configs" / "straight_joints.yaml")
    run = simulate(cfg, seed=1).forward
    b = graph.make_builder(run, GraphOptions())
    _, sol, notes, pf = graph.solve_pass(b, GraphOptions())
    assert any("shocks as joints" in n for n in notes)
    assert len(pf.joints) == 16
    for use in pf.joints:
        assert use.checkpoint.n_sections == 1
        assert abs(use.checkpoint.estimated_length_m - 6.0) < 0.03 * 6.0
    _, _, notes_b, pf_b = graph.solve_pass(b, GraphOptions(joint_events="bends"))
    assert len(pf_b.joints) == 0 and any("none usable" in n for n in notes_b)
