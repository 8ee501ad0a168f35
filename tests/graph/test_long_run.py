"""fg-batch on long runs: the LM driver's second-order correction (a rejected step plus one
step from it), which keeps LM from crawling along a weakly observed curved valley (a long
run's heading-drift mode: on the 1 km pipe, seed 1, LM stopped 13.6 m off the truth at a
graph error 0.3 above the minimum 1.7 m off), and a shortened long run solved to its minimum."""

import dataclasses

import gtsam
import numpy as np
import pytest

import graphmap.graph as fg
from graphmap.evaluate import truth_trajectory_enu
from graphmap.sim import load_sim_config, simulate
from graphmap.solvers import lm as lm_mod
from graphmap.solvers.lm import LMSettings, optimize


def _valley(a: float = 10.0, b: float = 1.0):
    """r = [a (y - x^2), b (1 - x)]: a curved valley y = x^2, minimum at (1, 1)."""
    def err(this, values, H):
        x, y = values.atVector(0)
        if H is not None:
            H[0] = np.array([[-2 * a * x, a], [-b, 0.0]])
        return np.array([a * (y - x * x), b * (1 - x)])

    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2), [0], err))
    initial = gtsam.Values()
    initial.insert(0, np.array([-1.2, 1.0]))
    return graph, initial


def test_correction_step_shortcuts_a_curved_valley():
    graph, initial = _valley()
    tight = dict(max_iterations=200, relative_error_tol=1e-12, absolute_error_tol=1e-14)
    plain = optimize(graph, initial, LMSettings(correction=False, **tight))
    corr = optimize(graph, initial, LMSettings(correction=True, **tight))
    for r in (plain, corr):
        assert r.converged
        np.testing.assert_allclose(r.values.atVector(0), [1.0, 1.0], atol=1e-8)
        assert all(b < a for a, b in zip(r.error_history, r.error_history[1:]))  # accepted steps only
    assert plain.corrections == 0 and plain.linearizations == 27  # measured
    assert corr.corrections >= 1 and corr.linearizations <= 6  # measured: 4 (2 steps, one corrected)


def test_correction_guard_leaves_a_steep_overshoot_to_damping():
    """With the guard below the undamped trials' overshoot the valley above is solved as plain LM
    solves it: same steps, no extra linearisation."""
    graph, initial = _valley()
    tight = dict(max_iterations=200, relative_error_tol=1e-12, absolute_error_tol=1e-14)
    plain = optimize(graph, initial, LMSettings(correction=False, **tight))
    default = optimize(graph, initial, LMSettings(correction_max_error_ratio=1.0, **tight))
    assert default.linearizations == plain.linearizations
    assert default.error_history == plain.error_history


@pytest.fixture(scope="module")
def long_run():
    from pathlib import Path

    cfg = load_sim_config(Path(__file__).resolve().parents[2] / "configs" / "pipe_1km.yaml")
    cfg = dataclasses.replace(cfg.with_length_scaled(0.2), return_pass=False)  # 200 m, ~460 s
    return simulate(cfg, seed=1).forward


def test_shortened_long_run_is_solved_to_its_minimum(long_run, monkeypatch):
    calls = []

    def recording(graph, values, settings=None, ordering=None, prepare=None, **kw):
        r = lm_mod.optimize(graph, values, settings, ordering, prepare, **kw)
        calls.append((graph, r))
        return r

    monkeypatch.setattr(fg, "optimize", recording)
    est = fg.estimate(long_run)
    graph, final = calls[2]  # the final odometer stage (quantisation states; the pipe factors' solves follow)
    assert final.converged
    # no further descent: LM with corrections and no tolerance from the solution
    polish = optimize(graph, final.values, LMSettings(max_iterations=6, relative_error_tol=0.0,
                                                      absolute_error_tol=1e-9))
    assert final.final_error - polish.final_error < 0.01  # measured 2e-6
    t, p = truth_trajectory_enu(long_run, est.frame)
    d = est.p_n_m - np.column_stack([np.interp(est.t_s, t, p[:, i]) for i in range(3)])
    h = np.hypot(d[:, 0], d[:, 1])
    assert h.max() < 0.2  # measured 0.110 m on 200 m (with the pipe factors; 0.40 m without)
    assert np.sqrt(np.mean((d / est.sigma_p_n_m) ** 2)) < 1.5  # measured 0.67
