"""Intermediate stops in the pull (timeline.stops) and the odometer calibration modes
(odometer.calibration, SimOdometer.scale_error_offset): closed-form checks."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from graphmap.errors import InputError
from graphmap.geodesy import EARTH_RATE_RAD_PER_S, geodetic_to_ecef
from graphmap.sim import load_sim_config, parse_sim_config, simulate
from graphmap.sim.config import SimStop
from graphmap.sim.motion import Motion, PullProfile, stop_windows
from graphmap.sim.pipe import PipeGeometry

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
THESIS = CONFIGS / "thesis_w_pipe.yaml"
STOPS = (SimStop(0.33, 20.0), SimStop(0.67, 25.0))


def _motion(stops=((0.33, 20.0), (0.67, 25.0)), **kw):
    pull = PullProfile(30.0, 100.0, 30.0, jerk_times_s=(50.0, 88.0), roll_drift_rad=0.5, roll_wobble_rad=0.05,
                       stops_s=stop_windows(30.0, 100.0, stops), **kw)
    return Motion(pull, pull.end_s + 30.0)


def test_stop_windows_extend_the_pull_by_their_durations():
    m = _motion()
    np.testing.assert_allclose(m.pull.stops_s, ((63.0, 83.0), (117.0, 142.0)))
    assert m.pull.end_s == pytest.approx(30.0 + 100.0 + 45.0)
    np.testing.assert_allclose(m.still_windows(), ((0.0, 30.0), (63.0, 83.0), (117.0, 142.0), (175.0, 205.0)))


def test_speed_acceleration_and_roll_rate_are_exactly_zero_during_a_stop():
    m = _motion()
    for a, b in m.pull.stops_s:
        t = np.linspace(a, b, 2001)
        s, v, acc = m.chainage(t)
        assert np.max(np.abs(v)) <= 1e-12
        assert np.max(np.abs(acc)) <= 1e-12
        assert np.ptp(s) <= 1e-12
        roll, rate = m.roll(t)
        assert np.max(np.abs(rate)) <= 1e-12
        assert np.ptp(roll) <= 1e-12
        # and moving right around it
        assert m.chainage(np.array([a - 1.0, b + 1.0]))[1].min() > 0.01


def test_speed_is_c2_and_its_derivative_exact_across_the_stop_ramps():
    """a = dv/dt by central differences everywhere (the product rule through the notches),
    v and a continuous at the ramp ends, and the roll rate the derivative of the roll."""
    m = _motion()
    r = m.pull.ramp_s
    edges = [x for a, b in m.pull.stops_s for x in (a - r, a, b, b + r)]
    t = np.concatenate([np.arange(31.0, 174.0, 0.0137), np.array(edges) + 1e-4, np.array(edges) - 1e-4])
    h = 1e-6
    _, v, acc = m.chainage(t)
    _, vp, ap = m.chainage(t + h)
    _, vm, am = m.chainage(t - h)
    np.testing.assert_allclose((vp - vm) / (2 * h), acc, atol=2e-7)
    roll, rate = m.roll(t)
    np.testing.assert_allclose((m.roll(t + h)[0] - m.roll(t - h)[0]) / (2 * h), rate, atol=1e-8)
    # C2 at each ramp edge: speed, acceleration and jerk each change by no more than their
    # own rate of change allows across 2 d (a step would show as a jump of its own size)
    e = np.array(edges)
    d = 1e-7
    _, v1, a1 = m.chainage(e - d)
    _, v2, a2 = m.chainage(e + d)
    assert np.max(np.abs(v2 - v1)) < 2 * d * 1.0  # |a| < 1 m/s^2
    assert np.max(np.abs(a2 - a1)) < 2 * d * 5.0  # |jerk| < 5 m/s^3
    step = 1e-4
    jerk1 = (a1 - m.chainage(e - d - step)[2]) / step
    jerk2 = (m.chainage(e + d + step)[2] - a2) / step
    assert np.max(np.abs(jerk2 - jerk1)) < 2 * (step + d) * 50.0  # no step in the jerk: |d jerk/dt| < 50


def test_integral_of_speed_is_the_pipe_length_and_chainage_monotonic():
    m = _motion()
    t = np.linspace(0.0, m.t_end_s, 400_001)
    _, v, _ = m.chainage(t)
    dt = t[1] - t[0]
    integral = dt * (v.sum() - 0.5 * (v[0] + v[-1]))
    assert integral == pytest.approx(30.0, abs=1e-7)  # trapezoid on a 0.5 ms grid: exact to O(dt^2 a')
    s, _, _ = m.chainage(t[::200])
    assert s[-1] == pytest.approx(30.0, abs=1e-9)
    assert np.all(np.diff(s) >= -1e-12)
    assert m.min_pull_speed_m_per_s() > 0.02


def test_no_stops_is_the_pull_as_before():
    """Without stops the moving time is the clock since the pull start (the profile is unchanged)."""
    m = _motion(stops=())
    t = np.linspace(0.0, 160.0, 1001)
    tau, rate = m.moving_time(t)
    np.testing.assert_array_equal(tau, t - 30.0)
    assert rate == 1.0
    assert m.pull.end_s == 130.0


@pytest.mark.parametrize("stops,needle", [
    (((0.01, 5.0),), "overlaps the ramps of the pull start"),
    (((0.3, 5.0), (0.31, 5.0)), "previous stop"),
    (((0.99, 5.0),), "overlaps the end of the pull"),
])
def test_stops_too_close_to_the_ends_or_each_other_are_refused(stops, needle):
    with pytest.raises(ValueError, match=needle):
        _motion(stops=stops)


@pytest.fixture(scope="module")
def ideal_with_stops():
    cfg = dataclasses.replace(load_sim_config(THESIS), stops=STOPS)
    return cfg, simulate(cfg, seed=3, ideal=True)


def test_ideal_still_imu_reads_earth_rate_and_gravity_during_a_stop(ideal_with_stops):
    from test_sim_physics import _R_eb, _gravity_e

    cfg, sim = ideal_with_stops
    for run in (sim.forward, sim.backward):
        traj = run.truth_trajectory
        stops = run.sim_truth.stationary_s[1:-1]
        assert len(stops) == 2
        for a, b in stops:
            ks = np.flatnonzero((run.imu.t_s >= a + 1e-6) & (run.imu.t_s <= b - 1e-6))
            assert len(ks) > 1500
            for k in ks[::97]:
                R_eb = _R_eb(traj, k)
                p_e = geodetic_to_ecef(traj.lat_deg[k], traj.lon_deg[k], traj.h_m[k])
                np.testing.assert_allclose(run.imu.omega_b_rad_per_s[k],
                                           R_eb.T @ np.array([0.0, 0.0, EARTH_RATE_RAD_PER_S]), atol=1e-12)
                np.testing.assert_allclose(run.imu.f_b_m_per_s2[k], -R_eb.T @ _gravity_e(p_e), atol=1e-9)
            # the IMU is exactly constant: the attitude does not change while stopped
            assert np.ptp(run.imu.omega_b_rad_per_s[ks], axis=0).max() <= 1e-15
            sel = (traj.t_s >= a) & (traj.t_s <= b)
            assert np.max(np.abs(traj.v_ned_m_per_s[sel])) <= 1e-12
            c = run.odometer.count[(run.odometer.t_s >= a) & (run.odometer.t_s <= b)]
            assert c.min() == c.max()


def test_ideal_run_with_stops_reproduces_truth_by_independent_strapdown():
    """Free inertial navigation through two stops (and their four ramps) from the true
    initial state stays at the test integrator's own level (RK4 at 100 Hz: 0.6 mm here;
    it falls ~30 x at 200 Hz, so the synthesis itself is exact)."""
    from test_sim_physics import strapdown_ecef

    cfg = dataclasses.replace(load_sim_config(THESIS), stops=(SimStop(0.33, 5.0), SimStop(0.67, 5.0)),
                              return_pass=False, still_start_s=5.0, still_end_s=5.0)
    run = simulate(cfg, seed=3, ideal=True).forward
    assert run.imu.t_s[-1] == pytest.approx(120.0)
    p_int = strapdown_ecef(run)
    traj = run.truth_trajectory
    err = np.linalg.norm(p_int - geodetic_to_ecef(traj.lat_deg, traj.lon_deg, traj.h_m), axis=1)
    assert err.max() < 0.001, f"max strapdown error {err.max():.4f} m"


def test_stops_lengthen_the_run_and_are_declared_when_asked(ideal_with_stops):
    cfg, sim = ideal_with_stops
    fwd, back = sim.forward, sim.backward
    assert fwd.imu.t_s[-1] == pytest.approx(160.0 + 45.0)
    assert back.imu.t_s[0] == pytest.approx(fwd.imu.t_s[-1])
    windows = fwd.config.stationary_s
    np.testing.assert_allclose(windows, ((0.0, 30.0), (63.0, 83.0), (117.0, 142.0), (175.0, 205.0)))
    assert fwd.sim_truth.stationary_s == windows
    assert back.config.stationary_s[0] == pytest.approx((205.0, 235.0))
    assert len(back.config.stationary_s) == 4
    # the markers are passed in order, none during a stop, at the chainage they mark
    m = fwd.markers
    assert np.all(np.diff(m.t_s) > 0)
    for a, b in windows[1:-1]:
        assert not np.any((m.t_s > a) & (m.t_s < b))
    # the truth length is the pipe's, and the wheel travelled it
    assert abs(fwd.odometer.count[-1] * cfg.odometer.metres_per_pulse - 30.0) < cfg.odometer.metres_per_pulse + 0.01
    undeclared = simulate(dataclasses.replace(cfg, declare_stationary=False, return_pass=False), seed=3, ideal=True)
    assert undeclared.forward.config.stationary_s is None
    assert len(undeclared.forward.sim_truth.stationary_s) == 4


def test_noisy_odometer_does_not_count_during_a_stop():
    cfg = dataclasses.replace(load_sim_config(THESIS), stops=STOPS, return_pass=False)
    run = simulate(cfg, seed=2).forward
    for a, b in run.sim_truth.stationary_s:
        c = run.odometer.count[(run.odometer.t_s >= a) & (run.odometer.t_s <= b)]
        assert c.min() == c.max()


# ---------------------------------------------------------------- calibration modes


def _with_odometer(**changes):
    cfg = dataclasses.replace(load_sim_config(THESIS), return_pass=False)
    return dataclasses.replace(cfg, odometer=dataclasses.replace(cfg.odometer, **changes))


def test_stated_calibration_is_stale_by_the_configured_sigma():
    cfg = _with_odometer()
    assert cfg.odometer.calibration == "stated"
    assert cfg.odometer.scale_error_residual_sigma == 0.02
    assert np.degrees(cfg.odometer.mount_pitch_sigma_rad) == pytest.approx(1.0)
    ks = []
    for seed in range(6):
        run = simulate(cfg, seed=seed).forward
        assert run.config.odometer.scale_error == 0.013
        ks.append(run.sim_truth.odometer_scale_error)
    assert np.std(np.array(ks) - 0.013) > 0.005  # percent-level, not the 0.2 % of a fresh calibration


def test_uncalibrated_states_zero_and_draws_two_to_four_percent():
    cfg = _with_odometer(calibration="uncalibrated")
    ks = []
    for seed in range(8):
        run = simulate(cfg, seed=seed).forward
        assert run.config.odometer.scale_error == 0.0
        ks.append(run.sim_truth.odometer_scale_error)
    ks = np.array(ks)
    assert np.all((np.abs(ks) >= 0.02) & (np.abs(ks) <= 0.04))
    assert (ks > 0).any() and (ks < 0).any()


def test_uncalibrated_k_is_uniform():
    from graphmap.sim.simulate import odometer_scale_errors

    od = _with_odometer(calibration="uncalibrated").odometer
    rng = np.random.default_rng(0)
    ks = np.array([odometer_scale_errors(od, rng)[1] for _ in range(20000)])
    mag = (np.abs(ks) - 0.02) / 0.02
    hist, _ = np.histogram(mag, bins=10, range=(0, 1))
    assert np.all(np.abs(hist / 2000 - 1) < 0.1)
    assert abs(np.mean(ks > 0) - 0.5) < 0.02


@pytest.mark.parametrize("mode", ["stated", "uncalibrated"])
@pytest.mark.parametrize("offset", [-0.04, -0.015, 0.0, 0.015, 0.04])
def test_offset_states_true_k_minus_offset_exactly(mode, offset):
    from graphmap.sim.simulate import odometer_scale_errors

    od = _with_odometer(calibration=mode, scale_error_offset=offset).odometer
    stated, true = odometer_scale_errors(od, np.random.default_rng(7))
    assert stated == true - offset
    # the true k is the one drawn without the offset
    _, true_plain = odometer_scale_errors(dataclasses.replace(od, scale_error_offset=None), np.random.default_rng(7))
    assert true == true_plain


def test_offset_and_mode_change_only_the_odometer():
    """Same seed: the IMU, the truth and the GNSS are identical in every mode and offset;
    the run.yaml calibration and the counts follow the true k."""
    base = simulate(_with_odometer(), seed=4).forward
    for changes in ({"scale_error_offset": -0.04}, {"calibration": "uncalibrated"},
                    {"calibration": "uncalibrated", "scale_error_offset": 0.0}):
        run = simulate(_with_odometer(**changes), seed=4).forward
        np.testing.assert_array_equal(run.imu.omega_b_rad_per_s, base.imu.omega_b_rad_per_s)
        np.testing.assert_array_equal(run.imu.f_b_m_per_s2, base.imu.f_b_m_per_s2)
        assert run.sim_truth.mount_pitch_rad == base.sim_truth.mount_pitch_rad
        k = run.sim_truth.odometer_scale_error
        if changes.get("scale_error_offset") is not None:
            assert run.config.odometer.scale_error == k - changes["scale_error_offset"]
        if changes.get("calibration") != "uncalibrated":
            assert k == base.sim_truth.odometer_scale_error
            np.testing.assert_array_equal(run.odometer.count, base.odometer.count)


def test_ideal_ignores_the_calibration_but_keeps_an_offset():
    run = simulate(_with_odometer(calibration="uncalibrated"), seed=1, ideal=True).forward
    assert run.sim_truth.odometer_scale_error == 0.0 and run.config.odometer.scale_error == 0.0
    run = simulate(_with_odometer(scale_error_offset=0.015), seed=1, ideal=True).forward
    assert run.sim_truth.odometer_scale_error == 0.0 and run.config.odometer.scale_error == -0.015


# ---------------------------------------------------------------- configs


def _text_with(old: str, new: str) -> str:
    text = THESIS.read_text()
    assert old in text
    return text.replace(old, new, 1)


def _line_of(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


def test_stops_and_calibration_parse():
    text = _text_with("  stops: []", "  stops:\n    - {at_fraction: 0.33, duration_s: 20}\n"
                      "    - {at_fraction: 0.67, duration_s: 25.5}\n#")
    text = text.replace("  calibration: stated", "  calibration: uncalibrated", 1)
    cfg = parse_sim_config(text)
    assert cfg.stops == (SimStop(0.33, 20.0), SimStop(0.67, 25.5))
    assert cfg.odometer.calibration == "uncalibrated"
    assert load_sim_config(THESIS).stops == ()
    assert parse_sim_config(_text_with("  stops: []", "  stops: null")).stops == ()


@pytest.mark.parametrize("old,new,needle,message", [
    ("  stops: []", "  stops:\n    - {at_fraction: 1.2, duration_s: 20}\n#", "at_fraction: 1.2", "strictly between 0 and 1"),
    ("  stops: []", "  stops:\n    - {at_fraction: 0.5, duration_s: 20}\n    - {at_fraction: 0.4, duration_s: 5}\n#",
     "at_fraction: 0.4", "increasing at_fraction"),
    ("  stops: []", "  stops:\n    - {at_fraction: 0.5, duration_s: -2}\n#", "duration_s: -2", "must be positive"),
    ("  stops: []", "  stops:\n    - {at_fraction: 0.5, duration_s: 2, ramp: 1}\n#", "ramp: 1", "unknown key"),
    ("  stops: []", "  stops: 3", "stops: 3", "expected list"),
    ("  calibration: stated", "  calibration: guessed", "calibration: guessed", "expected one of stated, uncalibrated"),
])
def test_bad_stops_or_calibration_name_file_and_line(old, new, needle, message):
    text = _text_with(old, new)
    with pytest.raises(InputError) as err:
        parse_sim_config(text, "sim.yaml")
    assert f"sim.yaml:{_line_of(text, needle)}:" in str(err.value)
    assert message in str(err.value)


@pytest.mark.parametrize("name", ["thesis_w_pipe", "curved_bore", "pipe_1km", "straight_joints", "curved_400m"])
def test_every_config_has_a_stale_calibration_and_field_mount(name):
    cfg = load_sim_config(CONFIGS / f"{name}.yaml")
    assert cfg.odometer.scale_error_residual_sigma == 0.02
    assert cfg.odometer.calibration == "stated"
    assert np.degrees(cfg.odometer.mount_pitch_sigma_rad) == pytest.approx(1.0)
    assert np.degrees(cfg.odometer.mount_heading_sigma_rad) == pytest.approx(1.0)


def test_packaged_reference_config_is_the_repository_one():
    packaged = Path(__file__).resolve().parents[2] / "graphmap" / "data" / "thesis_w_pipe.yaml"
    assert packaged.read_text() == THESIS.read_text()


def test_curved_400m_geometry_and_timeline():
    cfg = load_sim_config(CONFIGS / "curved_400m.yaml")
    pipe = PipeGeometry(np.zeros(3), cfg.initial_heading_rad, cfg.initial_pitch_rad, cfg.pieces)
    assert pipe.length_m == pytest.approx(400.0)
    s = np.linspace(0.0, 400.0, 40001)
    heading, pitch, dh, dp = pipe.angles(s)
    radius = 1.0 / np.max(np.hypot(dh * np.cos(pitch), dp))
    assert 70.0 < radius < 80.0
    z = pipe.position(s)[:, 2]
    assert -2.0 <= z.min() and z.max() <= 2.0
    assert cfg.site_lat_deg == 52.0 and cfg.output_crs == "EPSG:32631"
    assert not cfg.declare_stationary and not cfg.return_pass
    assert cfg.imu.accel_turn_on_bias_m_per_s2 == 0.003
    assert [st.duration_s for st in cfg.stops] == [20.0, 25.0]
    moving = 400.0 / cfg.pull_speed_m_per_s
    stops = stop_windows(cfg.still_start_s, moving, tuple((st.at_fraction, st.duration_s) for st in cfg.stops))
    np.testing.assert_allclose(stops, ((470.0, 490.0), (943.333, 968.333)), atol=1e-3)
    ramp = PullProfile.ramp_s
    assert [b - a for a, b in cfg.odometer.slips_s] == [3.0, 4.0, 6.0]
    for a, b in cfg.odometer.slips_s:  # while moving: clear of the stops and their ramps, and of the ends
        assert cfg.still_start_s + ramp < a and b < cfg.still_start_s + moving + 45.0 - ramp
        for sa, sb in stops:
            assert b < sa - ramp or a > sb + ramp
