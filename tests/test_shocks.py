"""graphmap.shocks: jolts found at their times; tugs along the pipe, bends, noise and
still windows are not shocks. graphmap.graph.sections.shock_checkpoints pairs each
wheel set's shocks a pipe length apart."""

import numpy as np
import pytest

from graphmap.graph.sections import shock_checkpoints
from graphmap.shocks import Shock, at_chainage, detect_shocks


def _signal(seed=0, n=20000, dt=0.01):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    f = np.zeros((n, 3))
    f[:, 2] = -9.79 + 0.02 * np.sin(2 * np.pi * 0.5 * t)  # gravity + the pull's oscillation
    f += 0.0008 / np.sqrt(dt) * rng.standard_normal((n, 3))  # the thesis IMU's white noise
    f[:, 0] += 0.7 * np.exp(-0.5 * ((t - 50.0) / 0.15) ** 2)  # a tug along the pipe
    f[:, 1] += 0.05 * ((t > 80) & (t < 86))  # a bend's centripetal acceleration
    return t, f


def _jolt(t, f, t0, peak=3.0, T=0.03):
    m = (t >= t0) & (t < t0 + T)
    f[m, 2] += peak * np.sin(2 * np.pi * (t[m] - t0) / T)


def test_jolts_are_found_and_nothing_else():
    t, f = _signal()
    times = [20.0, 23.3, 120.0, 123.31, 190.0]
    for t0 in times:
        _jolt(t, f, t0)
    _jolt(t, f, 5.0)  # inside a still window: placing the probe
    shocks = detect_shocks(t, f, stationary_s=[(0.0, 10.0)])
    assert len(shocks) == len(times)
    np.testing.assert_allclose([s.t_s for s in shocks], times, atol=0.03)
    assert all(s.peak_m_per_s2 > 2.0 for s in shocks)


def test_a_quiet_signal_has_no_shocks():
    t, f = _signal(seed=1)
    assert detect_shocks(t, f) == ()


def test_each_wheel_sets_shocks_pair_a_pipe_length_apart():
    # front set at 6, 12, 18 m; rear set 1 m behind; the rear shock at 12 m is missed
    s = [6.0, 7.0, 12.01, 18.0, 19.02]
    shocks = tuple(Shock(t_s=10.0 * x, peak_m_per_s2=3.0, s_m=x) for x in s)
    cps = shock_checkpoints(shocks, 6.0)
    pairs = [(c.first.s_m, c.second.s_m, c.n_sections) for c in cps]
    assert pairs == [(6.0, 12.01, 1), (7.0, 19.02, 2), (12.01, 18.0, 1)]
    assert shock_checkpoints(shocks, None) == ()


def test_shocks_are_placed_on_a_track():
    sh = at_chainage([Shock(2.5, 3.0)], np.array([0.0, 5.0]), np.array([0.0, 1.5]))
    assert sh[0].s_m == pytest.approx(0.75)
