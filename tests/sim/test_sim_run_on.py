"""The wheel's run-on at a stop (odometer.run_on_m): extra counts while the IMU is still."""

import dataclasses

import numpy as np

from graphmap.sim import load_sim_config, simulate
from graphmap.sim.sensors import odometer_counts


def test_run_on_adds_distance_after_each_stop_only():
    t = np.arange(0.0, 10.0, 0.01)
    speed = np.where((t > 2) & (t < 5), 0.3, 0.0)
    rng = np.random.default_rng(0)
    base = odometer_counts(t, speed, 0.001, 0.0, 0.0, (), rng)
    runon = odometer_counts(t, speed, 0.001, 0.0, 0.0, (), np.random.default_rng(0),
                            run_on_at_s=(5.0,), run_on_m=0.04, run_on_s=1.0)
    d = runon - base
    assert np.all(d[t <= 5.0] == 0)
    assert d[-1] == 40  # 4 cm at 1 mm per pulse
    assert 15 <= d[np.searchsorted(t, 5.5)] <= 25  # spread over the second after the stop


def test_config_run_on_counts_at_the_stops_not_the_entry():
    cfg = load_sim_config("configs/curved_400m_field.yaml")
    assert cfg.odometer.run_on_m == 0.05
    w = load_sim_config("configs/thesis_w_pipe.yaml")
    assert w.odometer.run_on_m == 0.0
    on = dataclasses.replace(w, odometer=dataclasses.replace(w.odometer, run_on_m=0.2))
    a, b = simulate(w, seed=3).forward, simulate(on, seed=3).forward
    d = b.odometer.count - a.odometer.count
    still = a.sim_truth.stationary_s
    t = a.odometer.t_s
    assert np.all(d[t < still[-1][0]] == 0)  # the W pass has no intermediate stop; nothing before the exit
    assert abs(d[-1] * a.config.odometer.metres_per_pulse - 0.2) < 0.05
    assert np.array_equal(a.imu.f_b_m_per_s2, b.imu.f_b_m_per_s2)  # the IMU is unchanged (same draws)
