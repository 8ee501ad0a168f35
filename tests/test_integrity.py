"""The adjustment's self-test (graphmap.integrity): a clean run passes, and each
corruption of the in-memory run (so that load-time checks do not repair it first)
comes out WARN or FAIL naming a cause. The 30 m reference run is simulated once."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from graphmap import graph, integrity
from graphmap.graph.options import GraphOptions
from graphmap.alignment import run_frame
from graphmap.evaluate import metrics
from graphmap.results import Quality, SlipCheck
from graphmap.sim import load_sim_config, simulate
from graphmap.sim.faults import shift_fix

REFERENCE = "graphmap/data/thesis_w_pipe.yaml"


@pytest.fixture(scope="module")
def sim_config():
    return load_sim_config(REFERENCE)


@pytest.fixture(scope="module")
def options():
    return GraphOptions()


@pytest.fixture(scope="module")
def run(sim_config):
    return simulate(sim_config, seed=1).forward


@pytest.fixture(scope="module")
def clean(run, options):
    return graph.estimate(run, options)


def _along_track(run) -> np.ndarray:
    """Unit vector entry -> exit (horizontal)."""
    frame = run_frame(run)
    a, b = (np.asarray(frame.geodetic_to_enu(f.lat_deg, f.lon_deg, f.h_m), float).reshape(3)
            for f in (run.fix("entry"), run.fix("exit")))
    d = (b - a) * np.array([1.0, 1.0, 0.0])
    return d / np.linalg.norm(d)


@pytest.fixture(scope="module")
def verdict(options):
    def f(run):
        est = graph.estimate(run, options)
        return est, est.quality
    return f


def test_clean_run_passes(run, clean):
    q = clean.quality
    assert isinstance(q, Quality)
    assert q.verdict == "PASS", q.reasons
    assert q.variance_factor is not None and 0.0 < q.variance_factor < q.chi2_limit / q.dof
    assert q.converged is True
    assert q.slip is not None and q.slip.rejected_increments > 0  # the simulated 6 s slip, judged plausible
    assert {f.name for f in q.fixes} == {"entry", "exit"}
    assert clean.sigma_p_n_m is not None and np.all(np.isfinite(clean.sigma_p_n_m))
    assert q.line() == "quality: PASS"


def test_an_ambiguous_plan_is_a_warning_and_a_clear_one_is_not(run, options):
    """graphmap.graph.modes: another track meeting both fixes within 3 in cost is a WARN
    naming how far apart the two are; one 12 higher is not mentioned."""
    from graphmap.graph.modes import HeadingMode, ModeCheck

    builder = graph.make_builder(run, options)
    ps = graph.solve_pass_stages(builder, options)
    X = builder.keys()[0]
    kept = np.array([ps.values.atPose3(X(k)).translation() for k in range(builder.n_keyframes)])
    rival = kept + np.array([0.0, 1.5, 0.0]) * np.sin(np.linspace(0.0, np.pi, len(kept)))[:, None]

    def check(gap):
        mc = ModeCheck(1.0, (HeadingMode(-30.0, 1.0, 1.5, 1.0 + gap),), -1, gap, kept_p_n_m=kept, rival_p_n_m=rival)
        return integrity.assess_graph(ps.graph, ps.values, builder, stages=ps.stages, modes=mc)

    close = check(1.0)
    assert close.verdict in ("WARN", "FAIL")
    assert any(r.startswith("ambiguous plan: another track, up to 1.5 m away") for r in close.reasons)
    assert not any("ambiguous" in r for r in check(12.0).reasons)


def test_verdict_reads_convergence_from_the_solver_stages(run, options):
    """The records, not text: a final stage that did not converge is a FAIL; a warm start
    that did not (its solution only starts the next stage) is not."""
    builder = graph.make_builder(run, options)
    ps = graph.solve_pass_stages(builder, options)
    assert [s.name for s in ps.stages][-1] == "pipe factors" and all(s.converged for s in ps.stages[2:])

    def assess(stages):
        return integrity.assess_graph(ps.graph, ps.values, builder, stages=stages)

    ok = assess(ps.stages)
    assert ok.converged is True and not any("did not converge" in r for r in ok.reasons)
    final = next(i for i, s in enumerate(ps.stages) if s.name == "final")
    stuck = ps.stages[:final] + (dataclasses.replace(ps.stages[final], converged=False),) + ps.stages[final + 1:]
    q = assess(stuck)
    assert q.verdict == "FAIL" and q.converged is False
    assert "the final Levenberg-Marquardt stage did not converge" in q.reasons
    warm = (dataclasses.replace(ps.stages[0], converged=False),) + ps.stages[1:]
    assert assess(warm).converged is True


def test_exit_fix_moved_5_m_along_the_pipe_is_flagged(run, clean, verdict):
    est, q = verdict(shift_fix(run, "exit", 5.0 * _along_track(run)))
    assert metrics(est, run).primary.max_horizontal_m > 1.0  # the result is wrong ...
    assert q.verdict in ("WARN", "FAIL")  # ... and says so
    text = " ".join(q.reasons)
    assert "slip" in text or "scale" in text
    assert "GNSS fix" in text or "fix" in text  # the cause is named (a fix, entry/exit not separable)


def test_exit_fix_moved_5_m_backwards_is_flagged(run, verdict):
    est, q = verdict(shift_fix(run, "exit", -5.0 * _along_track(run)))
    assert q.verdict in ("WARN", "FAIL"), q.reasons
    assert any("scale" in r or "odometer" in r for r in q.reasons)
    assert any("fix" in r for r in q.reasons)


@pytest.mark.parametrize("name", ["entry", "exit"])
def test_fix_height_off_2_m_is_flagged(run, name, verdict):
    est, q = verdict(shift_fix(run, name, np.array([0.0, 0.0, 2.0])))
    assert metrics(est, run).primary.max_height_m > 1.0
    assert q.verdict in ("WARN", "FAIL"), q.reasons
    assert any("mount pitch" in r or "GNSS fix" in r for r in q.reasons)


def test_fix_from_another_site_fails(run, verdict):
    _, q = verdict(shift_fix(run, "exit", np.array([3000.0, 1000.0, 0.0])))
    assert q.verdict == "FAIL"
    assert any("scale" in r for r in q.reasons)


def test_one_gyro_value_of_50_rad_per_s_is_not_a_pass(run, verdict):
    w = run.imu.omega_b_rad_per_s.copy()
    w[len(w) // 2, 2] = 50.0
    _, q = verdict(dataclasses.replace(run, imu=dataclasses.replace(run.imu, omega_b_rad_per_s=w)))
    assert q.verdict != "PASS"


def test_garbage_gyro_value_fails_without_nan_sigma(run, verdict):
    w = run.imu.omega_b_rad_per_s.copy()
    w[len(w) // 2, 2] = 1e9
    est, q = verdict(dataclasses.replace(run, imu=dataclasses.replace(run.imu, omega_b_rad_per_s=w)))
    assert q.verdict == "FAIL"
    assert est.sigma_p_n_m is None or np.all(np.isfinite(est.sigma_p_n_m))


def test_wrong_metres_per_pulse_is_not_a_pass(run, verdict):
    c = run.config
    bad = dataclasses.replace(c, odometer=dataclasses.replace(c.odometer,
                                                              metres_per_pulse=1.2 * c.odometer.metres_per_pulse))
    _, q = verdict(dataclasses.replace(run, config=bad))
    assert q.verdict != "PASS"
    assert any("scale" in r or "slip" in r for r in q.reasons)


# --- the pieces, closed-form ------------------------------------------------------------------
def test_chi2_quantile_matches_known_values():
    # chi2(100) upper 0.001: 149.449; chi2(1000) upper 0.001: 1143.917; chi2(15) upper 0.05: 24.996
    assert integrity.chi2_quantile(100, 1e-3) == pytest.approx(149.449, rel=2e-3)
    assert integrity.chi2_quantile(1000, 1e-3) == pytest.approx(1143.917, rel=1e-3)
    assert integrity.chi2_quantile(15, 0.05) == pytest.approx(24.996, rel=5e-3)


def test_slip_check_tells_a_stopped_wheel_from_a_turning_one():
    s = integrity.IntegritySettings()
    t = np.arange(101.0)
    moved = np.full(100, 0.3)
    counted = moved.copy()
    w = np.ones(100)
    # a real slip: 6 intervals where the wheel stopped (count 0), rejected
    counted_slip = counted.copy()
    counted_slip[10:16] = 0.0
    w_slip = w.copy()
    w_slip[10:16] = 0.0
    sc = integrity.slip_check(t, counted_slip, moved, w_slip, s)
    assert sc == SlipCheck(6, 6.0, pytest.approx(1.8), pytest.approx(28.2), 0.0, 0.0)
    assert integrity.slip_findings(sc, s) == []
    # the same rejection where the wheel kept counting: not a slip
    sc2 = integrity.slip_check(t, counted, moved * 1.3, w_slip, s)
    assert sc2.counted_while_rejected_m == pytest.approx(4 * 0.3)
    assert "FAIL" in [lvl for lvl, _ in integrity.slip_findings(sc2, s)]
    # a 15 s span: implausibly long
    w_long = w.copy()
    w_long[5:20] = 0.0
    counted_long = counted.copy()
    counted_long[5:20] = 0.0
    levels = [lvl for lvl, _ in integrity.slip_findings(integrity.slip_check(t, counted_long, moved, w_long, s), s)]
    assert levels and levels[0] in ("WARN", "FAIL")


def test_prior_check_normalises_by_the_prior_redundancy():
    c = integrity.prior_check("k", 0.05, 0.0, 0.01, 0.006)
    assert c.w == pytest.approx(0.05 / 0.008)
    levels = integrity.calibration_findings([c], integrity.IntegritySettings(), True)
    assert levels and levels[0][0] == "FAIL" and "cannot be told apart" in levels[0][1]


def test_verdict_is_the_worst_finding():
    assert integrity.verdict_of([]) == ("PASS", ())
    assert integrity.verdict_of([("WARN", "a"), ("FAIL", "b")]) == ("FAIL", ("b", "a"))


def test_quality_goes_to_json_without_nan(clean):
    d = integrity.quality_to_dict(clean.quality)
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text)["verdict"] == "PASS"
    assert d["dof"] > 0 and d["fixes"][0]["name"] in ("entry", "exit")


def test_cli_exits_3_on_fail_after_writing_and_prints_one_line(monkeypatch, capsys, clean, tmp_path):
    from graphmap import cli, pipeline

    failed = dataclasses.replace(clean, quality=Quality("FAIL", ("the final Levenberg-Marquardt stage did not "
                                                                 "converge",)))
    calls = []

    def fake_run_method(run_dir, out_dir, *a, **k):
        calls.append(out_dir)  # the outputs are written by run_method before the verdict decides the code
        return failed

    monkeypatch.setattr(pipeline, "run_method", fake_run_method)
    (tmp_path / "run").mkdir()
    code = cli.main(["run", str(tmp_path / "run"), "--out", str(tmp_path / "out")])
    assert code == cli.EXIT_QUALITY_FAIL == 3
    assert calls
    err = capsys.readouterr().err
    assert "quality: FAIL: the final Levenberg-Marquardt stage did not converge" in err
    monkeypatch.setattr(pipeline, "run_method", lambda *a, **k: clean)
    assert cli.main(["run", str(tmp_path / "run"), "--out", str(tmp_path / "out")]) == 0
