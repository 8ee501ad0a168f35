"""The EKF driver on simulated runs of the reference pipe (one seed: the multi-seed
Table 6.2 reproduction is scripts/benchmark_ekf.py)."""

from pathlib import Path

import dataclasses

import numpy as np
import pytest

from graphmap import ekf
from graphmap.ekf.mechanisation import EarthModel, NavState, gravity_ned, matrix_to_rotvec, propagate
from graphmap.ekf.options import EkfOptions
from graphmap.evaluate import metrics, truth_trajectory_enu
from graphmap.geodesy import R_ned_b_from_euler
from graphmap.sim import load_sim_config, simulate

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "thesis_w_pipe.yaml"


@pytest.fixture(scope="module")
def noisy_run():
    return simulate(load_sim_config(CONFIG), seed=1).forward


@pytest.fixture(scope="module")
def ideal_run():
    return simulate(load_sim_config(CONFIG), seed=1, ideal=True).forward


def _errors(run, est):
    t, p = truth_trajectory_enu(run, est.frame)
    truth = np.column_stack([np.interp(est.t_s, t, p[:, i]) for i in range(3)])
    return est.p_n_m - truth


def _moving(run, est):
    (_, a), (b, _) = run.sim_truth.stationary_s
    return (est.t_s > a) & (est.t_s < b)


def _blocks(state, t, omega, f, earth, n=100):
    for a in range(0, len(t) - 1, n):
        sl = slice(a, min(a + n, len(t) - 1) + 1)
        state = propagate(state, t[sl], omega[sl], f[sl], earth).state()
    return state


def test_time_reversed_mechanisation_returns_to_the_start():
    """Negated gyro readings, negated Earth rate and negated velocity integrate back
    (1 s blocks as in the filter. The transport rate is held over a block while the
    velocity changes by ~0.3 m/s in it: (0.3 / 6.4e6) rad/s x 1 s ~ 5e-8 rad per
    block separates the two directions, hence the 3e-7 rad tolerance over five.)"""
    lat, lon, h = np.radians(29.8), np.radians(121.5), 35.0
    R0 = R_ned_b_from_euler(0.0, 0.0, 1.0)  # level, turning about the vertical: f_z = -g throughout
    t = np.arange(0.0, 5.0 + 1e-9, 0.01)
    omega = np.column_stack([0 * t, 0 * t, 0.2 + 0.05 * np.sin(t)])
    f = np.column_stack([0.3 * np.cos(t), 0.1 + 0 * t, 0 * t]) - gravity_ned(lat, h)
    end = _blocks(NavState(0.0, lat, lon, h, np.array([0.3, 0.1, 0.0]), R0), t, omega, f, EarthModel())
    back = _blocks(NavState(-5.0, end.lat_rad, end.lon_rad, end.h_m, -end.v_ned_m_per_s, end.R_ned_b),
                   -t[::-1], -omega[::-1], f[::-1], EarthModel().reversed())
    assert np.linalg.norm(matrix_to_rotvec(end.R_ned_b @ R0.T)) > 0.5  # it did turn
    assert np.linalg.norm(matrix_to_rotvec(back.R_ned_b @ R0.T)) < 3e-7
    np.testing.assert_allclose(-back.v_ned_m_per_s, [0.3, 0.1, 0.0], atol=1e-5)
    assert abs(back.lat_rad - lat) * 6.4e6 < 1e-4 and abs(back.h_m - h) < 1e-4


def test_loosely_coupled_on_an_ideal_run_follows_the_truth(ideal_run):
    est = ekf.estimate(ideal_run, "ekf-lc")
    assert est.method == "ekf-lc" and est.calibration is None and est.robust_weights is None
    assert np.all(np.diff(est.t_s) > 0) and np.median(np.diff(est.t_s)) == pytest.approx(0.01)
    assert est.stationary_s == ideal_run.sim_truth.stationary_s
    e = _errors(ideal_run, est)
    # pulse quantisation (4.3 cm) is the only error left: a few cm along the track
    assert np.abs(e[:, :2]).max() < 0.12 and np.abs(e[:, 2]).max() < 0.02
    assert np.all(est.sigma_p_n_m > 0)
    # attitude and velocity are output in the run's ENU frame
    t, _ = truth_trajectory_enu(ideal_run, est.frame)
    v_true_enu = ideal_run.truth_trajectory.v_ned_m_per_s[:, [1, 0, 2]] * [1, 1, -1]
    v_err = est.v_n_m_per_s - np.column_stack([np.interp(est.t_s, t, v_true_enu[:, i]) for i in range(3)])
    assert np.sqrt(np.mean(v_err**2)) < 0.01


def test_robust_filter_rejects_the_slip_and_beats_the_plain_one(noisy_run):
    plain = ekf.estimate(noisy_run, "ekf-tc")
    robust = ekf.estimate(noisy_run, "ekf-tc-robust")
    w = robust.robust_weights
    (s0, s1), = noisy_run.sim_truth.slips_s
    in_slip = (w.t_s > s0 + 0.5) & (w.t_s < s1 - 0.5)
    assert in_slip.sum() >= 4 and np.all(w.weight[in_slip] < 0.05)
    assert np.mean(w.weight[~in_slip] > 0.9) > 0.9
    e_plain, e_robust = _errors(noisy_run, plain), _errors(noisy_run, robust)
    moving = _moving(noisy_run, robust)
    horiz = lambda e: np.hypot(e[moving, 0], e[moving, 1]).max()  # noqa: E731
    assert horiz(e_robust) < 0.6 * horiz(e_plain)
    cal = robust.calibration
    assert abs(cal.scale_error - noisy_run.sim_truth.odometer_scale_error) < 3 * cal.scale_error_sigma
    assert abs(cal.mount_pitch_rad) < np.radians(3) and cal.mount_heading_sigma_rad > 0


def test_forward_backward_is_best_and_consistent(noisy_run):
    fwd = ekf.estimate(noisy_run, "ekf-tc-robust")
    fb = ekf.estimate(noisy_run, "ekf-tc-robust-fb")
    moving = _moving(noisy_run, fb)
    e_f, e_fb = _errors(noisy_run, fwd)[moving], _errors(noisy_run, fb)[moving]
    assert np.hypot(e_fb[:, 0], e_fb[:, 1]).max() < 0.15  # thesis: 0.10 m
    assert np.abs(e_fb[:, 2]).max() < 0.08  # thesis: 0.04 m
    assert np.hypot(e_fb[:, 0], e_fb[:, 1]).max() < 0.5 * np.hypot(e_f[:, 0], e_f[:, 1]).max()
    nz = e_fb / fb.sigma_p_n_m[moving]
    assert np.all(np.sqrt(np.mean(nz**2, axis=0)) < 1.5)


def test_options_and_method_errors(noisy_run):
    with pytest.raises(ValueError, match="unknown EKF method"):
        ekf.estimate(noisy_run, "ekf-nope")
    est = ekf.estimate(noisy_run, "ekf-lc", EkfOptions(update_interval_s=0.5))
    assert est.method == "ekf-lc" and len(est.t_s) > 10000


def _with_stated_k(run, k, sigma=None):
    od = dataclasses.replace(run.config.odometer, scale_error=k, scale_error_sigma=sigma)
    return dataclasses.replace(run, config=dataclasses.replace(run.config, odometer=od))


def test_scale_error_state_recovers_a_stale_calibration(noisy_run):
    """run.yaml's k 3 % off the truth: the fused pass estimates k within a few sigma
    of the truth, and its track is about as good as with the exact k."""
    k_true = noisy_run.sim_truth.odometer_scale_error
    exact = ekf.estimate(_with_stated_k(noisy_run, k_true), "ekf-tc-robust-fb")
    stale_run = _with_stated_k(noisy_run, k_true + 0.03)
    stale = ekf.estimate(stale_run, "ekf-tc-robust-fb")
    cal = stale.calibration
    assert 0.0 < cal.scale_error_sigma < 0.01  # the pass determines k: well inside the 5 % prior
    assert abs(cal.scale_error - k_true) < 3 * cal.scale_error_sigma
    h_exact = metrics(exact, noisy_run).trajectory.max_horizontal_m
    h_stale = metrics(stale, stale_run).trajectory.max_horizontal_m
    assert h_stale < 1.2 * h_exact + 0.01


def test_scale_error_prior_from_run_yaml_and_known_k_of_the_loose_variants(noisy_run):
    """A stated calibration sigma is the initial sigma of k; ekf-lc-scale applies
    run.yaml's k as known (no state, no calibration output), ekf-lc none."""
    from graphmap import alignment
    frame = alignment.run_frame(noisy_run)
    align = alignment.coarse_alignment(noisy_run, frame)
    windows = alignment.stationary_windows(noisy_run)
    run = _with_stated_k(noisy_run, 0.02, 0.004)
    for method, n, sigma, k in (("ekf-tc", 19, 0.004, 0.02), ("ekf-lc-scale", 15, None, 0.02),
                                ("ekf-lc", 15, None, 0.0)):
        variant = ekf._VARIANTS[method]
        if n > 15:
            variant = dataclasses.replace(variant, n_states=n)
        setup = ekf._forward_setup(run, frame, align, windows, variant, EkfOptions())
        assert setup.n_states == n and setup.scale_error == k
        if sigma is not None:
            assert np.sqrt(setup.P0[17, 17]) == pytest.approx(sigma)
            mpp = run.config.odometer.metres_per_pulse
            assert np.sqrt(setup.P0[18, 18]) == pytest.approx(mpp / np.sqrt(12.0))
    thesis = ekf.estimate(run, "ekf-tc", EkfOptions(odometer_quantisation_state=False, scale_error_sigma=0.05))
    assert thesis.calibration.scale_error_sigma > 0.0
    cal = thesis.calibration
    assert cal.stated_scale_error == 0.02 and cal.stated_scale_error_sigma == 0.05
