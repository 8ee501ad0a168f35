import dataclasses

import numpy as np
import pytest

from graphmap.alignment import coarse_alignment, detect_stationary, level, run_frame, stationary_windows
from graphmap.geodesy import R_nb_from_euler, euler_from_R_nb
from graphmap.rundata import ImuData
from graphmap.sim import load_sim_config, simulate


@pytest.fixture(scope="module")
def run():
    return simulate(load_sim_config("configs/thesis_w_pipe.yaml"), seed=2).forward


def test_levelling_closed_form():
    g = 9.79
    R = R_nb_from_euler(0.3, -0.1, 2.0)
    f_b = -R.T @ np.array([0.0, 0.0, -g])
    t = np.arange(0, 10, 0.01)
    imu = ImuData(t, np.zeros((len(t), 3)), np.tile(f_b, (len(t), 1)))
    roll, pitch, _, f = level(imu, (0.0, 10.0))
    assert roll == pytest.approx(0.3, abs=1e-12) and pitch == pytest.approx(-0.1, abs=1e-12)


def test_detected_still_windows_match_truth(run):
    undeclared = dataclasses.replace(run, config=dataclasses.replace(run.config, stationary_s=None))
    windows = stationary_windows(undeclared)
    truth = run.sim_truth.stationary_s
    assert len(windows) == 2
    for (a, b), (ta, tb) in zip(windows, truth):
        assert a >= ta - 1e-9 and b <= tb + 1e-9  # never claims motion as still
        assert (b - a) > 0.95 * (tb - ta)


def test_slip_is_not_detected_as_still(run):
    m = run.config.imu
    windows = detect_stationary(run.imu, m.gyro_noise_rad_per_s_rthz, m.accel_noise_m_per_s2_rthz)
    for a, b in windows:
        assert b < 96.0 or a > 102.0


def test_coarse_alignment_attitude_and_heading(run):
    frame = run_frame(run)
    al = coarse_alignment(run, frame)
    k = int(np.searchsorted(run.truth_trajectory.t_s, al.t_s))
    est = euler_from_R_nb(al.R_nb)
    true = run.truth_trajectory.rph_rad[k]
    assert abs(est[0] - true[0]) < np.radians(0.1)
    assert abs(est[1] - true[1]) < np.radians(0.1)
    assert abs(np.angle(np.exp(1j * (est[2] - true[2])))) < al.heading_sigma_rad
