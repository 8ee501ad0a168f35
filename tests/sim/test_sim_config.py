import dataclasses
from pathlib import Path

import numpy as np
import pytest

from graphmap.alignment import run_frame
from graphmap.errors import InputError
from graphmap.evaluate import arc_length, truth_trajectory_enu
from graphmap.sim import load_sim_config, parse_sim_config, simulate

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "thesis_w_pipe.yaml"


def _text_with(old: str, new: str) -> str:
    text = CONFIG.read_text()
    assert old in text
    return text.replace(old, new, 1)


def _line_of(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


def test_reference_config_reproduces_the_thesis_pipe():
    cfg = load_sim_config(CONFIG)
    run = simulate(cfg, seed=1).forward
    assert run.truth.chainage_m[-1] == pytest.approx(30.0)
    assert run.config.odometer.metres_per_pulse == 0.04313
    assert run.config.odometer.scale_error == 0.013
    np.testing.assert_allclose(run.config.odometer.lever_arm_b_m, [0.25, 0.05, 0.03])
    assert run.sim_truth.slips_s == ((96.0, 102.0),)
    assert run.imu.t_s[-1] == pytest.approx(160.0)
    assert np.median(np.diff(run.imu.t_s)) == pytest.approx(0.01)
    # W in plan: the heading of travel alternates between two values along the pipe (the
    # velocity's, not the IMU's: the mount misalignment tilts the IMU off the pipe as it rolls)
    v = run.truth_trajectory.v_ned_m_per_s
    heading = np.degrees(np.arctan2(v[:, 1], v[:, 0]))
    moving = (run.truth_trajectory.t_s > 31) & (run.truth_trajectory.t_s < 129)
    assert heading[moving].max() - heading[moving].min() == pytest.approx(30.0, abs=0.5)


def test_seed_changes_errors_not_geometry():
    cfg = load_sim_config(CONFIG)
    a, b = simulate(cfg, seed=1).forward, simulate(cfg, seed=2).forward
    np.testing.assert_allclose(a.truth.lat_deg, b.truth.lat_deg)
    assert not np.allclose(a.imu.omega_b_rad_per_s, b.imu.omega_b_rad_per_s)
    again = simulate(cfg, seed=1).forward
    np.testing.assert_array_equal(a.imu.omega_b_rad_per_s, again.imu.omega_b_rad_per_s)


@pytest.mark.parametrize("old,new,needle,message", [
    ("  still_end_s: 30 ", "  still_end_s: -30 ", "still_end_s", "must be positive"),
    ("  imu_rate_hz: 100", "  imu_rate_hz: 100\n  gps_rate_hz: 1", "gps_rate_hz", "unknown key"),
    ("    - {length_m: 5.4}                                  # pipe 2",
     "    - {length_m: 0}", "{length_m: 0}", "must be positive"),
    ("  sigma_enu_m: [0.01, 0.01, 0.02]", "  sigma_enu_m: [0.01, 0.01]", "sigma_enu_m", "list of 3"),
    ("  slips_s: [[96, 102]]", "  slips_s: [[102, 96]]", "slips_s", "t_end > t_start"),
    ("  crs: EPSG:32651", "  crs: EPSG:4326", "crs: EPSG:4326", "not a projected CRS"),
    ("format: graphmap-sim/1", "format: graphmap-sim/9", "format:", "expected 'graphmap-sim/1'"),
    ("pipe_section_m: 6.0 ", "pipe_section_m: null\njoint_shocks:\n  peak_m_per_s2: 3.0\n#", "joint_shocks:",
     "need pipe_section_m"),
    ("pipe_section_m: 6.0 ", "pipe_section_m: 6.0\njoint_shocks:\n  peak_m_per_s2: -3.0\n#", "peak_m_per_s2: -3",
     "must be positive"),
])
def test_bad_config_names_file_and_line(old, new, needle, message):
    text = _text_with(old, new)
    with pytest.raises(InputError) as err:
        parse_sim_config(text, "sim.yaml")
    assert f"sim.yaml:{_line_of(text, needle)}:" in str(err.value)
    assert message in str(err.value)


def test_joint_shocks_jolt_each_wheel_set_at_each_joint():
    """configs/straight_joints.yaml: a one-period sine in body z when each wheel set
    reaches each joint (every 6 m; the times from the truth trajectory's own chainage),
    nothing else; no net velocity change."""
    cfg = load_sim_config(CONFIG.with_name("straight_joints.yaml"))
    run = simulate(cfg, seed=3, ideal=True).forward
    plain = simulate(dataclasses.replace(cfg, joint_shocks=None), seed=3, ideal=True).forward
    df = run.imu.f_b_m_per_s2 - plain.imu.f_b_m_per_s2
    np.testing.assert_array_equal(df[:, :2], 0.0)
    np.testing.assert_array_equal(run.imu.omega_b_rad_per_s, plain.imu.omega_b_rad_per_s)
    t = run.imu.t_s
    hit = np.abs(df[:, 2]) > 0
    starts = t[hit][np.concatenate([[True], np.diff(t[hit]) > 0.1])]
    _, p_n = truth_trajectory_enu(run, run_frame(run))
    s = arc_length(p_n)
    expected = sorted(float(np.interp(j - d, s, run.truth_trajectory.t_s))
                      for j in np.arange(6.0, 57.0, 6.0) for d in cfg.joint_shocks.wheel_offsets_m)
    assert len(starts) == len(expected) == 18
    np.testing.assert_allclose(starts, expected, atol=0.02)
    dt = float(np.median(np.diff(t)))
    for a in starts:  # each jolt integrates to no velocity change
        m = (t >= a - 1e-9) & (t < a + cfg.joint_shocks.duration_s)
        assert abs(np.sum(df[m, 2]) * dt) < 1e-9
    assert np.max(np.abs(df[:, 2])) == pytest.approx(cfg.joint_shocks.peak_m_per_s2, rel=0.05)
