"""Physics of the simulator, checked by an independent strapdown integration in
ECEF (not the tangent frame the simulator works in) and by closed-form cases."""

import numpy as np
import pytest

from graphmap.geodesy import (EARTH_RATE_RAD_PER_S, R_ENU_FROM_NED, R_en_at, R_ned_b_from_euler, ecef_to_geodetic,
                              geodetic_to_ecef, normal_gravity_m_per_s2)
from graphmap.sim import load_sim_config, simulate

CONFIG = "configs/thesis_w_pipe.yaml"


def _skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def _gravity_e(p_e):
    lat, lon, h = ecef_to_geodetic(p_e)
    lat_r, lon_r = np.radians(lat), np.radians(lon)
    up = np.array([np.cos(lat_r) * np.cos(lon_r), np.cos(lat_r) * np.sin(lon_r), np.sin(lat_r)])
    return -normal_gravity_m_per_s2(lat, h) * up


def _R_eb(traj, k):
    R_ned_b = R_ned_b_from_euler(*traj.rph_rad[k])
    return R_en_at(traj.lat_deg[k], traj.lon_deg[k]) @ R_ENU_FROM_NED @ R_ned_b


def _orthonormalise(R):
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def _midpoints(x):
    """Samples half-way between x[k] and x[k+1], by 4-point (cubic) interpolation."""
    xp = np.vstack([2 * x[0] - x[1], x, 2 * x[-1] - x[-2]])
    return (-xp[:-3] + 9 * xp[1:-2] + 9 * xp[2:-1] - xp[3:]) / 16.0


def strapdown_ecef(run):
    """Fourth-order (RK4) strapdown in ECEF from the true initial state:
    dR/dt = R [w_ib x] - [W x] R,  dv/dt = R f + g(p) - 2 W x v,  dp/dt = v."""
    traj, imu = run.truth_trajectory, run.imu
    W = np.array([0.0, 0.0, EARTH_RATE_RAD_PER_S])
    Wx = _skew(W)
    p = geodetic_to_ecef(traj.lat_deg[0], traj.lon_deg[0], traj.h_m[0])
    v = R_en_at(traj.lat_deg[0], traj.lon_deg[0]) @ R_ENU_FROM_NED @ traj.v_ned_m_per_s[0]
    R = _R_eb(traj, 0)
    t, w, f = imu.t_s, imu.omega_b_rad_per_s, imu.f_b_m_per_s2
    w_mid, f_mid = _midpoints(w), _midpoints(f)

    def deriv(R, v, p, w_b, f_b):
        return R @ _skew(w_b) - Wx @ R, R @ f_b + _gravity_e(p) - 2 * np.cross(W, v), v

    out = [p]
    for k in range(len(t) - 1):
        dt = t[k + 1] - t[k]
        k1 = deriv(R, v, p, w[k], f[k])
        k2 = deriv(R + 0.5 * dt * k1[0], v + 0.5 * dt * k1[1], p + 0.5 * dt * k1[2], w_mid[k], f_mid[k])
        k3 = deriv(R + 0.5 * dt * k2[0], v + 0.5 * dt * k2[1], p + 0.5 * dt * k2[2], w_mid[k], f_mid[k])
        k4 = deriv(R + dt * k3[0], v + dt * k3[1], p + dt * k3[2], w[k + 1], f[k + 1])
        R = _orthonormalise(R + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]))
        v = v + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        p = p + dt / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        out.append(p)
    return np.array(out)


@pytest.fixture(scope="module")
def ideal_runs():
    return simulate(load_sim_config(CONFIG), seed=3, ideal=True)


@pytest.mark.parametrize("which", ["forward", "backward"])
def test_ideal_imu_reproduces_truth_by_independent_strapdown(ideal_runs, which):
    run = getattr(ideal_runs, which)
    p_int = strapdown_ecef(run)
    traj = run.truth_trajectory
    p_true = geodetic_to_ecef(traj.lat_deg, traj.lon_deg, traj.h_m)
    err = np.linalg.norm(p_int - p_true, axis=1)
    # 160 s of free inertial navigation with no aiding: exact synthesis keeps it at mm level
    assert err.max() < 0.001, f"max strapdown error {err.max():.4f} m"


def test_still_imu_reads_minus_gravity_plus_earth_rate(ideal_runs):
    run = ideal_runs.forward
    traj = run.truth_trajectory
    k = 100  # 1 s into the first still period
    R_eb = _R_eb(traj, k)
    p_e = geodetic_to_ecef(traj.lat_deg[k], traj.lon_deg[k], traj.h_m[k])
    f_expected = -R_eb.T @ _gravity_e(p_e)
    w_expected = R_eb.T @ np.array([0.0, 0.0, EARTH_RATE_RAD_PER_S])
    np.testing.assert_allclose(run.imu.f_b_m_per_s2[k], f_expected, atol=1e-9)
    np.testing.assert_allclose(run.imu.omega_b_rad_per_s[k], w_expected, atol=1e-12)
    assert np.linalg.norm(run.imu.f_b_m_per_s2[k]) == pytest.approx(9.793, abs=1e-3)  # Ningbo


def test_pulse_count_matches_path_length(ideal_runs):
    run = ideal_runs.forward
    cfg = run.config.odometer
    distance = run.odometer.count[-1] * cfg.metres_per_pulse
    length = run.truth.chainage_m[-1]
    # ideal: no scale error; the wheel sits at a lever arm, so it travels slightly
    # more or less than the IMU on the bends (mm), plus one pulse of quantisation
    assert abs(distance - length) < cfg.metres_per_pulse + 0.01
    assert np.all(np.diff(run.odometer.count) >= 0)


def test_scale_error_and_slip_in_counts():
    cfg = load_sim_config(CONFIG)
    run = simulate(cfg, seed=5).forward
    k = run.sim_truth.odometer_scale_error
    t, c = run.odometer.t_s, run.odometer.count
    in_slip = (t >= 96.0) & (t < 102.0)
    assert c[in_slip].max() - c[in_slip].min() == 0  # frozen
    traj = run.truth_trajectory
    p = geodetic_to_ecef(traj.lat_deg, traj.lon_deg, traj.h_m)
    moved = np.linalg.norm(np.diff(p[(traj.t_s >= 96) & (traj.t_s <= 102)], axis=0), axis=1).sum()
    assert moved > 1.0  # the probe did move while the wheel slipped
    slip_free = (1 + k) * (run.truth.chainage_m[-1] - moved)
    assert abs(c[-1] * cfg.odometer.metres_per_pulse - slip_free) < 0.15


def test_return_pass_ends_where_forward_began(ideal_runs):
    fwd, back = ideal_runs.forward, ideal_runs.backward
    assert back.imu.t_s[0] == pytest.approx(fwd.imu.t_s[-1])
    a = geodetic_to_ecef(fwd.truth_trajectory.lat_deg[0], fwd.truth_trajectory.lon_deg[0], fwd.truth_trajectory.h_m[0])
    b = geodetic_to_ecef(back.truth_trajectory.lat_deg[-1], back.truth_trajectory.lon_deg[-1],
                         back.truth_trajectory.h_m[-1])
    assert np.linalg.norm(a - b) < 1e-6
    heading_a = fwd.truth_trajectory.rph_rad[0, 2]
    heading_b = back.truth_trajectory.rph_rad[-1, 2]
    assert abs(np.angle(np.exp(1j * (heading_b - heading_a - np.pi)))) < 1e-4


def test_probe_moves_along_the_odometer_axis_not_the_imu_axis():
    """Mount model (thesis Eq. 5.53): velocity is [v, 0, 0] in the odometer frame;
    in the IMU body it leans by the mount angles."""
    from graphmap.geodesy import R_bo_from_mount

    run = simulate(load_sim_config(CONFIG), seed=9).forward  # a seed with both angles large
    st = run.sim_truth
    assert abs(st.mount_pitch_rad) > 1e-3 and abs(st.mount_heading_rad) > 1e-3
    traj = run.truth_trajectory
    moving = np.linalg.norm(traj.v_ned_m_per_s, axis=1) > 0.1
    R_ned_b = np.array([R_ned_b_from_euler(*a) for a in traj.rph_rad[moving]])
    v_b = np.einsum("nji,nj->ni", R_ned_b, traj.v_ned_m_per_s[moving])
    v_o = v_b @ R_bo_from_mount(st.mount_pitch_rad, st.mount_heading_rad)
    speed = np.linalg.norm(v_o, axis=1)
    # 30 m of pipe subtend 5e-6 rad at the Earth's centre: local NED differs from n by that
    assert np.max(np.abs(v_o[:, 1:]) / speed[:, None]) < 1e-5
    lean = np.arctan2(v_b[:, 1], v_b[:, 0])  # sideways velocity in the IMU frame
    assert np.median(lean) == pytest.approx(st.mount_heading_rad, abs=1e-4)  # o x = Rz(h) e_x in b


def test_gyro_is_the_derivative_of_the_attitude_with_mount_angles():
    """R^T dR/dt = [omega_nb_b x] at every epoch, with large mount angles (the IMU
    is rotated in the probe), by central differences of the simulated attitude."""
    from graphmap.sim.kinematics import true_states
    from graphmap.sim.motion import Motion, PullProfile
    from graphmap.sim.pipe import PipeGeometry

    cfg = load_sim_config(CONFIG)
    pipe = PipeGeometry(np.zeros(3), cfg.initial_heading_rad, cfg.initial_pitch_rad, cfg.pieces)
    motion = Motion(PullProfile(30.0, 100.0, pipe.length_m, jerk_times_s=(50.0,), roll_drift_rad=0.5,
                                roll_wobble_rad=0.05), 160.0)
    t = np.arange(31.0, 129.0, 0.37)
    h = 1e-5
    st, plus, minus = (true_states(pipe, motion, t + d, 0.05, -0.08) for d in (0.0, h, -h))
    dR = (plus.R_nb - minus.R_nb) / (2 * h)
    W = np.swapaxes(st.R_nb, 1, 2) @ dR
    omega_fd = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
    np.testing.assert_allclose(st.omega_nb_b_rad_per_s, omega_fd, atol=1e-8)


def test_probe_tilt_keeps_the_gyro_exact_and_gives_the_probe_a_sideways_velocity():
    """With the probe's axis tilted against the pipe's (ProbeTilt): R^T dR/dt = [omega x]
    still holds, and the velocity in the probe frame leans by the tilt angles (yaw
    sideways, pitch vertical), while the path stays on the centreline."""
    from graphmap.geodesy import R_bo_from_mount
    from graphmap.sim.kinematics import ProbeTilt, true_states
    from graphmap.sim.motion import Motion, PullProfile
    from graphmap.sim.pipe import PipeGeometry

    cfg = load_sim_config(CONFIG)
    pipe = PipeGeometry(np.zeros(3), cfg.initial_heading_rad, cfg.initial_pitch_rad, cfg.pieces)
    motion = Motion(PullProfile(30.0, 100.0, pipe.length_m, roll_drift_rad=0.5, roll_wobble_rad=0.05), 160.0)
    tilt = ProbeTilt.draw(np.radians(0.5), 3.0, np.random.default_rng(4))
    t = np.arange(31.0, 129.0, 0.37)
    h = 1e-5
    st, plus, minus = (true_states(pipe, motion, t + d, 0.05, -0.08, tilt) for d in (0.0, h, -h))
    dR = (plus.R_nb - minus.R_nb) / (2 * h)
    W = np.swapaxes(st.R_nb, 1, 2) @ dR
    omega_fd = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
    np.testing.assert_allclose(st.omega_nb_b_rad_per_s, omega_fd, atol=1e-8)
    plain = true_states(pipe, motion, t, 0.05, -0.08)
    np.testing.assert_allclose(st.p_n_m, plain.p_n_m, atol=1e-12)  # on the centreline
    R_no = st.R_nb @ R_bo_from_mount(0.05, -0.08)  # R_nb = R_no R_bo^T
    v_o = np.einsum("nji,nj->ni", R_no, st.v_n_m_per_s)
    ang, _ = tilt.angles(st.chainage_m)
    speed = np.linalg.norm(v_o, axis=1)
    # FRD: a probe yawed right by psi sees the pipe's direction at -psi (v_y < 0); pitched up, v_z > 0
    np.testing.assert_allclose(np.arcsin(-v_o[:, 1] / speed), ang[:, 1], atol=1e-5)
    assert np.std(ang[:, 0]) > np.radians(0.1)  # the draw tilts it by about its sigma
    np.testing.assert_allclose(np.arctan2(v_o[:, 2], v_o[:, 0]), ang[:, 0], atol=1e-5)
