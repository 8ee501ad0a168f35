"""graphmap.io: run-directory round trips, validation messages (file:line), atomic writes."""

from __future__ import annotations

import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graphmap import io
from graphmap.config import (
    RUN_FORMAT,
    GnssConfig,
    ImuModel,
    OdometerModel,
    OutputConfig,
    RunConfig,
    SiteConfig,
)
from graphmap.errors import InputError
from graphmap.rundata import (
    GnssFix,
    ImuData,
    Markers,
    OdometerData,
    Run,
    SimulationTruth,
    TruthCentreline,
    TruthTrajectory,
)
from graphmap.units import DEG_PER_H_TO_RAD_PER_S, DEG_TO_RAD

N_IMU = 300


# --- builders ------------------------------------------------------------------------
def make_config(axes: str = "FRD", R: np.ndarray | None = None) -> RunConfig:
    R = io.NAMED_AXES[axes].copy() if R is None else R
    return RunConfig(
        format=RUN_FORMAT,
        name="synthetic: a \"quoted\" name",
        imu=ImuModel(R_body_from_sensor=R,
                     gyro_noise_rad_per_s_rthz=0.03 * DEG_TO_RAD,
                     gyro_bias_instability_rad_per_s=18.0 * DEG_PER_H_TO_RAD_PER_S,
                     accel_noise_m_per_s2_rthz=0.0008,
                     accel_bias_instability_m_per_s2=0.0004,
                     bias_correlation_time_s=100.0,
                     axes_label=axes if R is None or axes in io.NAMED_AXES else "matrix"),
        odometer=OdometerModel(metres_per_pulse=0.04313, velocity_noise_m_per_s=0.021,
                               scale_error=0.013, lever_arm_b_m=np.array([0.25, 0.05, 0.03])),
        gnss=GnssConfig(lever_arm_b_m=np.array([-0.272, 0.014, -0.043])),
        output=OutputConfig(crs="EPSG:32651"),
        site=SiteConfig(29.8030475, 121.5567167, 35.05),
        stationary_s=((0.0, 0.5), (2.0, 2.99)),
        pipe_section_m=6.0,
    )


def make_run(config: RunConfig | None = None, seed: int = 0, full: bool = True) -> Run:
    rng = np.random.default_rng(seed)
    t = np.arange(N_IMU) * 0.01 + 1e-9 * rng.random()  # non-round times
    imu = ImuData(t_s=t, omega_b_rad_per_s=rng.normal(0, 0.1, (N_IMU, 3)),
                  f_b_m_per_s2=rng.normal(0, 1, (N_IMU, 3)) + [0.0, 0.0, -9.79])
    t_odo = t[::5]
    count = np.cumsum(rng.integers(0, 4, t_odo.size)).astype(np.int64)
    odo = OdometerData(t_s=t_odo, count=count, count2=count + 3)
    gnss = (GnssFix("entry", 29.8030475, 121.5567167, 35.05, np.array([0.01, 0.012, 0.02]), t_s=0.25),
            GnssFix("exit", 29.8032, 121.5569, 35.3, np.array([0.011, 0.01, 0.025]), t_s=2.5),
            GnssFix("cp1", 29.8031, 121.5568, 35.1, np.array([0.05, 0.05, 0.1]), chainage_m=12.0))
    if not full:
        return Run(config=config or make_config(), imu=imu, odometer=odo, gnss=gnss)
    n = 30
    traj = TruthTrajectory(t_s=t[::10], lat_deg=29.8 + 1e-6 * rng.random(n), lon_deg=121.55 + 1e-6 * rng.random(n),
                           h_m=35 + rng.random(n), v_ned_m_per_s=rng.normal(0, 0.5, (n, 3)),
                           rph_rad=rng.uniform(-1, 1, (n, 3)))
    return Run(
        config=config or make_config(), imu=imu, odometer=odo, gnss=gnss,
        markers=Markers(t_s=np.array([0.7, 1.3, 2.1]), chainage_m=np.array([2.0, 4.0, 2.0])),
        truth=TruthCentreline(chainage_m=np.linspace(0, 30, 7), lat_deg=29.8 + 1e-5 * rng.random(7),
                              lon_deg=121.55 + 1e-5 * rng.random(7), h_m=35 + rng.random(7)),
        truth_trajectory=traj,
        sim_truth=SimulationTruth(odometer_scale_error=0.0131, mount_pitch_rad=0.3 * DEG_TO_RAD,
                                  mount_heading_rad=-0.7 * DEG_TO_RAD,
                                  gyro_bias_turn_on_rad_per_s=np.array([10.0, -5.0, 3.0]) * DEG_PER_H_TO_RAD_PER_S,
                                  accel_bias_turn_on_m_per_s2=np.array([1e-4, -2e-4, 3e-5]),
                                  slips_s=((1.0, 1.2),), stationary_s=((0.0, 0.5), (2.0, 2.99))),
    )


def assert_config_close(a: RunConfig, b: RunConfig) -> None:
    assert a.format == b.format and a.name == b.name
    assert a.imu.axes_label == b.imu.axes_label
    np.testing.assert_allclose(a.imu.R_body_from_sensor, b.imu.R_body_from_sensor, rtol=0, atol=1e-15)
    for f in ("gyro_noise_rad_per_s_rthz", "gyro_bias_instability_rad_per_s", "accel_noise_m_per_s2_rthz",
              "accel_bias_instability_m_per_s2", "bias_correlation_time_s"):
        assert getattr(a.imu, f) == pytest.approx(getattr(b.imu, f), rel=1e-15, abs=0), f
    assert a.odometer.metres_per_pulse == b.odometer.metres_per_pulse
    assert a.odometer.velocity_noise_m_per_s == b.odometer.velocity_noise_m_per_s
    assert a.odometer.scale_error == b.odometer.scale_error
    np.testing.assert_array_equal(a.odometer.lever_arm_b_m, b.odometer.lever_arm_b_m)
    np.testing.assert_array_equal(a.gnss.lever_arm_b_m, b.gnss.lever_arm_b_m)
    assert a.output == b.output and a.site == b.site
    assert a.stationary_s == b.stationary_s and a.pipe_section_m == b.pipe_section_m


def assert_runs_equal(a: Run, b: Run, exact_imu: bool = True) -> None:
    assert_config_close(a.config, b.config)
    np.testing.assert_array_equal(a.imu.t_s, b.imu.t_s)
    if exact_imu:
        np.testing.assert_array_equal(a.imu.omega_b_rad_per_s, b.imu.omega_b_rad_per_s)
        np.testing.assert_array_equal(a.imu.f_b_m_per_s2, b.imu.f_b_m_per_s2)
    else:
        np.testing.assert_allclose(a.imu.omega_b_rad_per_s, b.imu.omega_b_rad_per_s, rtol=0, atol=1e-15)
        np.testing.assert_allclose(a.imu.f_b_m_per_s2, b.imu.f_b_m_per_s2, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(a.odometer.t_s, b.odometer.t_s)
    np.testing.assert_array_equal(a.odometer.count, b.odometer.count)
    assert b.odometer.count.dtype == np.int64
    if a.odometer.count2 is None:
        assert b.odometer.count2 is None
    else:
        np.testing.assert_array_equal(a.odometer.count2, b.odometer.count2)
    assert len(a.gnss) == len(b.gnss)
    for fa, fb in zip(a.gnss, b.gnss):
        assert (fa.name, fa.lat_deg, fa.lon_deg, fa.h_m, fa.t_s, fa.chainage_m) == \
               (fb.name, fb.lat_deg, fb.lon_deg, fb.h_m, fb.t_s, fb.chainage_m)
        np.testing.assert_array_equal(fa.sigma_enu_m, fb.sigma_enu_m)
    for name in ("markers", "truth"):
        xa, xb = getattr(a, name), getattr(b, name)
        assert (xa is None) == (xb is None)
        if xa is not None:
            for f in vars(xa):
                np.testing.assert_array_equal(getattr(xa, f), getattr(xb, f))
    ta, tb = a.truth_trajectory, b.truth_trajectory
    assert (ta is None) == (tb is None)
    if ta is not None:
        for f in ("t_s", "lat_deg", "lon_deg", "h_m", "v_ned_m_per_s"):
            np.testing.assert_array_equal(getattr(ta, f), getattr(tb, f))
        np.testing.assert_allclose(ta.rph_rad, tb.rph_rad, rtol=1e-15, atol=1e-16)
    sa, sb = a.sim_truth, b.sim_truth
    assert (sa is None) == (sb is None)
    if sa is not None:
        assert sa.odometer_scale_error == sb.odometer_scale_error
        assert sa.mount_pitch_rad == pytest.approx(sb.mount_pitch_rad, rel=1e-15)
        assert sa.mount_heading_rad == pytest.approx(sb.mount_heading_rad, rel=1e-15)
        np.testing.assert_allclose(sa.gyro_bias_turn_on_rad_per_s, sb.gyro_bias_turn_on_rad_per_s, rtol=1e-15)
        np.testing.assert_array_equal(sa.accel_bias_turn_on_m_per_s2, sb.accel_bias_turn_on_m_per_s2)
        assert sa.slips_s == sb.slips_s and sa.stationary_s == sb.stationary_s


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    return io.write_run(make_run(), tmp_path / "run")


def edit_line(path: Path, line: int, new: str | None) -> None:
    """Replace (or, with None, delete) 1-based line ``line`` of a text file."""
    lines = path.read_text().splitlines()
    if new is None:
        del lines[line - 1]
    else:
        lines[line - 1] = new
    path.write_text("\n".join(lines) + "\n")


def set_field(path: Path, line: int, column: str, value: str) -> None:
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    row = lines[line - 1].split(",")
    row[header.index(column)] = value
    edit_line(path, line, ",".join(row))


def expect_error(run_dir: Path, where: str, *fragments: str) -> InputError:
    with pytest.raises(InputError) as info:
        io.load_run(run_dir)
    msg = str(info.value)
    assert where in msg, msg
    for f in fragments:
        assert f in msg, msg
    return info.value


# --- round trips --------------------------------------------------------------------------
def test_round_trip_full_run(tmp_path):
    run = make_run()
    out = io.write_run(run, tmp_path / "run")
    assert out == tmp_path / "run"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["run.yaml", "imu.csv", "odometer.csv", "gnss.csv", "markers.csv", "truth.csv",
         "truth_trajectory.csv", "sim_truth.yaml"])
    loaded = io.load_run(out)
    assert loaded.directory == out
    assert_runs_equal(run, loaded)
    assert loaded.fix("cp1").chainage_m == 12.0 and loaded.fix("cp1").t_s is None
    # writing the loaded run again gives byte-identical files
    again = io.write_run(loaded, tmp_path / "again")
    for p in out.iterdir():
        assert (again / p.name).read_bytes() == p.read_bytes(), p.name


def test_round_trip_minimal_run_has_no_optional_files(tmp_path):
    run = make_run(full=False)
    run = replace(run, odometer=replace(run.odometer, count2=None),
                  gnss=tuple(replace(f, t_s=None, chainage_m=None) for f in run.gnss[:2]),
                  config=replace(run.config, site=None, stationary_s=None, pipe_section_m=None,
                                 output=OutputConfig(crs=None)))
    out = io.write_run(run, tmp_path / "run")
    assert sorted(p.name for p in out.iterdir()) == ["gnss.csv", "imu.csv", "odometer.csv", "run.yaml"]
    assert io.load_run(out).markers is None
    assert_runs_equal(run, io.load_run(out))
    assert (out / "gnss.csv").read_text().splitlines()[0] == ",".join(io.GNSS_COLUMNS)


def test_round_trip_flu_writes_sensor_axes_and_reproduces_body_arrays(tmp_path):
    run = make_run(make_config("FLU"))
    out = io.write_run(run, tmp_path / "run")
    assert "axes: FLU" in (out / "run.yaml").read_text()
    first = (out / "imu.csv").read_text().splitlines()[1].split(",")
    assert float(first[2]) == -run.imu.omega_b_rad_per_s[0, 1]  # wy in the file is the sensor's (left)
    assert float(first[6]) == -run.imu.f_b_m_per_s2[0, 2]
    assert_runs_equal(run, io.load_run(out))


def test_round_trip_matrix_axes(tmp_path):
    a = 0.3
    R = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    run = make_run(make_config("matrix", R))
    out = io.write_run(run, tmp_path / "run")
    loaded = io.load_run(out)
    assert loaded.config.imu.axes_label == "matrix"
    assert_runs_equal(run, loaded, exact_imu=False)


def test_run_config_yaml_round_trip_is_exact():
    cfg = make_config("FLU")
    text = io.run_config_to_yaml(cfg)
    back = io.parse_run_config(text)
    assert_config_close(cfg, back)
    assert io.run_config_to_yaml(back) == text


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(min_value=1e-12, max_value=1e6, allow_nan=False, allow_infinity=False),
                min_size=8, max_size=8))
def test_run_config_yaml_round_trip_property(x):
    cfg = make_config()
    cfg = replace(cfg,
                  imu=replace(cfg.imu, gyro_noise_rad_per_s_rthz=x[0], gyro_bias_instability_rad_per_s=x[1],
                              accel_noise_m_per_s2_rthz=x[2], accel_bias_instability_m_per_s2=x[3],
                              bias_correlation_time_s=x[4]),
                  odometer=replace(cfg.odometer, metres_per_pulse=x[5], lever_arm_b_m=np.array(x[5:8])),
                  stationary_s=((x[6], x[6] * 2),))
    back = io.parse_run_config(io.run_config_to_yaml(cfg))
    assert back.imu.gyro_noise_rad_per_s_rthz == pytest.approx(x[0], rel=1e-15)
    assert back.imu.gyro_bias_instability_rad_per_s == pytest.approx(x[1], rel=1e-15)
    assert (back.imu.accel_noise_m_per_s2_rthz, back.imu.accel_bias_instability_m_per_s2,
            back.imu.bias_correlation_time_s, back.odometer.metres_per_pulse) == tuple(x[2:6])
    assert back.odometer.lever_arm_b_m.tolist() == x[5:8]
    assert back.stationary_s == ((x[6], x[6] * 2),)


def test_example_config_parses_with_units_converted():
    cfg = io.load_run_config(Path(__file__).parents[1] / "configs" / "run_example.yaml")
    assert cfg.imu.gyro_noise_rad_per_s_rthz == pytest.approx(0.03 * math.pi / 180)
    assert cfg.imu.gyro_bias_instability_rad_per_s == pytest.approx(18 * math.pi / 180 / 3600)
    assert cfg.odometer.metres_per_pulse == 0.04313
    assert cfg.output.crs == "EPSG:32651" and cfg.stationary_s == ((0.0, 30.0), (130.0, 160.0))
    assert cfg.site.origin_lat_deg == 29.8030475 and cfg.pipe_section_m == 6.0


def test_defaults_of_optional_keys():
    cfg = io.parse_run_config("format: graphmap-run/1\nname: x\nimu: {}\nodometer:\n  metres_per_pulse: 0.05\n")
    assert cfg.imu.axes_label == "FRD" and np.array_equal(cfg.imu.R_body_from_sensor, np.eye(3))
    assert cfg.imu.gyro_noise_rad_per_s_rthz == pytest.approx(io.DEFAULT_GYRO_NOISE_DEG_PER_S_RTHZ * DEG_TO_RAD)
    assert cfg.imu.bias_correlation_time_s == io.DEFAULT_BIAS_CORRELATION_TIME_S
    assert cfg.odometer.velocity_noise_m_per_s == io.DEFAULT_ODOMETER_VELOCITY_NOISE_M_PER_S
    assert cfg.odometer.scale_error == 0.0 and cfg.odometer.lever_arm_b_m.tolist() == [0, 0, 0]
    assert cfg.gnss.lever_arm_b_m.tolist() == [0, 0, 0]
    assert cfg.output.crs is None and cfg.site is None and cfg.stationary_s is None
    assert cfg.pipe_section_m is None


def test_yaml11_exponent_without_dot_is_a_number():
    cfg = io.parse_run_config("format: graphmap-run/1\nname: x\nimu:\n  accel_noise_m_per_s2_rthz: 8e-4\n"
                              "odometer:\n  metres_per_pulse: 4e-2\n")
    assert cfg.imu.accel_noise_m_per_s2_rthz == 8e-4 and cfg.odometer.metres_per_pulse == 4e-2


# --- IMU axes on load -------------------------------------------------------------------
def _write_imu_dir(tmp_path: Path, axes_yaml: str) -> Path:
    d = io.write_run(make_run(full=False), tmp_path / "run")
    text = (d / "run.yaml").read_text().replace("axes: FRD", f"axes: {axes_yaml}")
    (d / "run.yaml").write_text(text)
    (d / "imu.csv").write_text("t,wx,wy,wz,fx,fy,fz\n0.0,0.1,0.2,0.3,1.0,2.0,9.8\n0.01,0.4,0.5,0.6,4.0,5.0,6.0\n")
    return d


def test_axes_flu_rotates_into_frd(tmp_path):
    run = io.load_run(_write_imu_dir(tmp_path, "FLU"))
    np.testing.assert_array_equal(run.imu.omega_b_rad_per_s[0], [0.1, -0.2, -0.3])
    np.testing.assert_array_equal(run.imu.f_b_m_per_s2[1], [4.0, -5.0, -6.0])
    np.testing.assert_array_equal(run.config.imu.R_body_from_sensor, np.diag([1.0, -1.0, -1.0]))


def test_axes_matrix_rotates(tmp_path):
    # R_body_from_sensor: body x = sensor y, body y = -sensor x, body z = sensor z (a 90 deg yaw)
    run = io.load_run(_write_imu_dir(tmp_path, "[[0, 1, 0], [-1, 0, 0], [0, 0, 1]]"))
    np.testing.assert_allclose(run.imu.omega_b_rad_per_s[0], [0.2, -0.1, 0.3])
    np.testing.assert_allclose(run.imu.f_b_m_per_s2[0], [2.0, -1.0, 9.8])


def test_axes_frd_is_unchanged(tmp_path):
    run = io.load_run(_write_imu_dir(tmp_path, "FRD"))
    np.testing.assert_array_equal(run.imu.omega_b_rad_per_s[0], [0.1, 0.2, 0.3])


# --- run.yaml validation -------------------------------------------------------------------
BASE_YAML = """\
format: graphmap-run/1
name: test
imu:
  axes: FRD
  gyro_noise_deg_per_s_rthz: 0.03
  gyro_bias_instability_deg_per_h: 18
  accel_noise_m_per_s2_rthz: 0.0008
  accel_bias_instability_m_per_s2: 0.0004
  bias_correlation_time_s: 100
odometer:
  metres_per_pulse: 0.04313
  velocity_noise_m_per_s: 0.021
  scale_error: 0.0
  lever_arm_b_m: [0.25, 0.05, 0.03]
gnss:
  lever_arm_b_m: [0.0, 0.0, 0.0]
output:
  crs: EPSG:32651
site:
  origin_lat_deg: 29.8
  origin_lon_deg: 121.5
  origin_h_m: 35.0
stationary_s: [[0, 30], [130, 160]]
pipe_section_m: 6
"""


def _yaml_with(line: int, new: str | None) -> str:
    lines = BASE_YAML.splitlines()
    if new is None:
        del lines[line - 1]
    else:
        lines[line - 1] = new
    return "\n".join(lines) + "\n"


def test_base_yaml_is_valid():
    assert io.parse_run_config(BASE_YAML).name == "test"


YAML_CASES = [
    # (line to change, new text, expected line in the error, message fragment)
    (1, "format: graphmap-run/2", 1, "format must be"),
    (1, "formt: graphmap-run/1", 1, "unknown key 'formt'"),
    (2, "name: test\ncolour: red", 3, "unknown key 'colour'"),
    (4, "  axis: FRD", 4, "unknown key 'axis'"),
    (4, "  axes: XYZ", 4, "imu.axes must be one of"),
    (4, "  axes: [[1, 0, 0], [0, 1, 0], [0, 0, -1]]", 4, "proper rotation"),
    (4, "  axes: [[1, 0, 0], [0, 1, 0], [0, 0.5, 1]]", 4, "proper rotation"),
    (4, "  axes: [[1, 0, 0], [0, 1, 0]]", 4, "3 elements"),
    (5, "  gyro_noise_deg_per_s_rthz: -0.03", 5, "must be >= 0"),
    (5, "  gyro_noise_deg_per_s_rthz: lots", 5, "must be a number"),
    (5, "  gyro_noise_deg_per_s_rthz: '0.03'", 5, "must be a number"),
    (5, "  gyro_noise_deg_per_s_rthz: true", 5, "must be a number"),
    (5, "  gyro_noise_deg_per_s_rthz: .nan", 5, "must be finite"),
    (6, "  gyro_bias_instability_deg_per_h: -1", 6, "must be >= 0"),
    (7, "  accel_noise_m_per_s2_rthz: [1]", 7, "must be a number"),
    (8, "  accel_bias_instability_m_per_s2: -0.1", 8, "must be >= 0"),
    (9, "  bias_correlation_time_s: 0", 9, "must be positive"),
    (11, "  metres_per_pulse: 0", 11, "must be positive"),
    (11, "  metres_per_pulse: -0.04", 11, "must be positive"),
    (11, None, 10, "missing required key 'metres_per_pulse'"),
    (12, "  velocity_noise_m_per_s: -0.021", 12, "must be >= 0"),
    (13, "  scale_error: -1.5", 13, "must be > -1"),
    (14, "  lever_arm_b_m: [0.25, 0.05]", 14, "3 elements"),
    (14, "  lever_arm_b_m: [0.25, 0.05, x]", 14, "must be a number"),
    (14, "  lever_arm_b_m: 0.25", 14, "must be a list"),
    (16, "  lever_arm_b_m: [0.0, 0.0, 0.0, 0.0]", 16, "3 elements"),
    (18, "  crs: EPSG:4326", 18, "not a projected CRS"),
    (18, "  crs: NOT-A-CRS", 18, "unknown CRS"),
    (18, "  crs: [1]", 18, "output.crs"),
    (20, "  origin_lat_deg: 91", 20, "<= 90"),
    (21, "  origin_lon_deg: -181", 21, ">= -180"),
    (22, None, 19, "missing required key 'origin_h_m'"),
    (23, "stationary_s: [[0, 30], [160, 130]]", 23, "must be after its start"),
    (23, "stationary_s: [[0, 30], [130, 130]]", 23, "must be after its start"),
    (23, "stationary_s: [[0, 30, 40]]", 23, "2 elements"),
    (23, "stationary_s: 30", 23, "must be a list"),
    (24, "pipe_section_m: -6", 24, "must be positive"),
    (12, "  metres_per_pulse: 0.05", 12, "duplicate key 'metres_per_pulse'"),
    (24, "pipe_section_m: {a: 1}", 24, "must be a number"),
    (9, "  bias_correlation_time_s: [100", None, "invalid YAML"),
]


@pytest.mark.parametrize("line,new,err_line,fragment", YAML_CASES)
def test_run_yaml_errors_name_the_line(line, new, err_line, fragment):
    with pytest.raises(InputError) as info:
        io.parse_run_config(_yaml_with(line, new), "some/run.yaml")
    err = info.value
    assert fragment in err.message, str(err)
    assert err.path == "some/run.yaml"
    if err_line is not None:
        assert err.line == err_line, str(err)
        assert f"some/run.yaml:{err_line}: " in str(err)
    else:
        assert err.line is not None  # a syntax error still points at a line


@pytest.mark.parametrize("key", ["format", "name", "imu", "odometer"])
def test_run_yaml_missing_required_top_key(key):
    text = "\n".join(ln for ln in BASE_YAML.splitlines()
                     if not ln.startswith(key + ":")
                     and not (key in ("imu", "odometer") and ln.startswith("  ")
                              and _section_of(ln) == key))
    with pytest.raises(InputError) as info:
        io.parse_run_config(text, "run.yaml")
    assert f"missing required key {key!r}" in str(info.value)
    assert str(info.value).startswith("run.yaml:1: ")


def _section_of(line: str) -> str:
    lines = BASE_YAML.splitlines()
    idx = lines.index(line)
    for prev in reversed(lines[:idx]):
        if not prev.startswith(" "):
            return prev.split(":")[0]
    return ""


def test_run_yaml_section_must_be_a_mapping():
    text = BASE_YAML.replace("gnss:\n  lever_arm_b_m: [0.0, 0.0, 0.0]\n", "gnss: [1, 2]\n")
    with pytest.raises(InputError) as info:
        io.parse_run_config(text, "run.yaml")
    assert str(info.value).startswith("run.yaml:15: gnss must be a mapping"), str(info.value)


def test_run_yaml_empty_and_not_a_mapping():
    with pytest.raises(InputError, match=r"^run\.yaml:1: empty"):
        io.parse_run_config("")
    with pytest.raises(InputError, match=r"^run\.yaml:1: run\.yaml must be a mapping"):
        io.parse_run_config("- 1\n- 2\n")


def test_run_yaml_errors_in_a_run_directory_name_the_file(run_dir):
    edit_line(run_dir / "run.yaml", 6, "  gyro_bias_instability_deg_pr_h: 18")
    err = expect_error(run_dir, "run.yaml:6: ", "unknown key 'gyro_bias_instability_deg_pr_h'")
    assert err.path == str(run_dir / "run.yaml")


# --- CSV validation ------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["run.yaml", "imu.csv", "odometer.csv", "gnss.csv"])
def test_missing_required_file(run_dir, name):
    (run_dir / name).unlink()
    err = expect_error(run_dir, name, "file is missing")
    assert err.line is None


def test_missing_directory(tmp_path):
    with pytest.raises(InputError, match="run directory does not exist"):
        io.load_run(tmp_path / "nowhere")


@pytest.mark.parametrize("name,columns", [
    ("imu.csv", io.IMU_COLUMNS), ("odometer.csv", io.ODOMETER_COLUMNS), ("gnss.csv", io.GNSS_COLUMNS),
    ("markers.csv", io.MARKER_COLUMNS), ("truth.csv", io.TRUTH_COLUMNS),
    ("truth_trajectory.csv", io.TRUTH_TRAJECTORY_COLUMNS)])
def test_missing_column_is_line_1(run_dir, name, columns):
    header = (run_dir / name).read_text().splitlines()[0]
    assert header.split(",")[: len(columns)] == list(columns)
    col = columns[-1]
    edit_line(run_dir / name, 1, ",".join(c + "_x" if c == col else c for c in header.split(",")))
    expect_error(run_dir, f"{name}:1: ", f"missing column(s) {col!r}")


def test_unknown_column_is_rejected(run_dir):
    p = run_dir / "imu.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join([lines[0] + ",temp"] + [ln + ",20" for ln in lines[1:]]) + "\n")
    expect_error(run_dir, "imu.csv:1: ", "unknown column(s) 'temp'")


def test_duplicate_column_is_rejected(run_dir):
    p = run_dir / "markers.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join(["t,chainage,t"] + [ln + ",1" for ln in lines[1:]]) + "\n")
    expect_error(run_dir, "markers.csv:1: ", "duplicate column 't'")


def test_columns_in_any_order(run_dir):
    p = run_dir / "markers.csv"
    rows = [ln.split(",") for ln in p.read_text().splitlines()]
    p.write_text("\n".join(f"{b},{a}" for a, b in rows) + "\n")
    assert io.load_run(run_dir).markers.chainage_m.tolist() == [2.0, 4.0, 2.0]


@pytest.mark.parametrize("value,fragment", [
    ("abc", "non-numeric value 'abc'"), ("1.0.0", "non-numeric value '1.0.0'"), ("", "empty or NaN"),
    ("nan", "empty or NaN"), ("NaN", "empty or NaN"), ("inf", "not finite"), ("-inf", "not finite"),
    ("True", "non-numeric")])
def test_imu_bad_value_names_line(run_dir, value, fragment):
    set_field(run_dir / "imu.csv", 5, "wy", value)
    expect_error(run_dir, "imu.csv:5: ", "'wy'", fragment)


@pytest.mark.parametrize("name,column", [
    ("odometer.csv", "t"), ("odometer.csv", "count2"), ("markers.csv", "chainage"), ("truth.csv", "h"),
    ("truth_trajectory.csv", "heading"), ("gnss.csv", "h"), ("gnss.csv", "t")])
def test_non_numeric_in_other_tables(run_dir, name, column):
    set_field(run_dir / name, 3, column, "x1")
    expect_error(run_dir, f"{name}:3: ", f"column {column!r}", "non-numeric")


def test_nan_in_gnss(run_dir):
    set_field(run_dir / "gnss.csv", 2, "lat", "nan")
    expect_error(run_dir, "gnss.csv:2: ", "'lat'", "NaN")


def test_extra_field_in_a_row(run_dir):
    p = run_dir / "imu.csv"
    edit_line(p, 7, p.read_text().splitlines()[6] + ",1.0")
    expect_error(run_dir, "imu.csv:7: ", "expected 7 fields, saw 8")


def test_extra_field_in_every_row(run_dir):
    p = run_dir / "odometer.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join([lines[0]] + [ln + ",9" for ln in lines[1:]]) + "\n")
    expect_error(run_dir, "odometer.csv:2: ", "more fields than the header")


def test_short_row(run_dir):
    p = run_dir / "imu.csv"
    edit_line(p, 4, ",".join(p.read_text().splitlines()[3].split(",")[:5]))
    expect_error(run_dir, "imu.csv:4: ", "'fy'", "empty or NaN")


def test_blank_line_inside_csv(run_dir):
    edit_line(run_dir / "imu.csv", 6, "")
    expect_error(run_dir, "imu.csv:6: ", "empty line")


def test_header_only(run_dir):
    p = run_dir / "markers.csv"
    p.write_text(p.read_text().splitlines()[0] + "\n")
    expect_error(run_dir, "markers.csv:2: ", "at least 1 data row")


def test_empty_file(run_dir):
    (run_dir / "imu.csv").write_text("")
    expect_error(run_dir, "imu.csv:1: ", "empty header")


@pytest.mark.parametrize("name,column", [
    ("imu.csv", "t"), ("odometer.csv", "t"), ("markers.csv", "t"), ("truth_trajectory.csv", "t"),
    ("truth.csv", "chainage")])
@pytest.mark.parametrize("kind", ["repeats", "goes backwards"])
def test_time_not_strictly_increasing(run_dir, name, column, kind):
    p = run_dir / name
    lines = p.read_text().splitlines()
    col = lines[0].split(",").index(column)
    prev = float(lines[2].split(",")[col])  # line 3
    set_field(p, 4, column, repr(prev if kind == "repeats" else prev - 0.001))
    expect_error(run_dir, f"{name}:4: ", "strictly increasing", kind)


def test_odometer_count_not_integer(run_dir):
    set_field(run_dir / "odometer.csv", 6, "count", "12.5")
    expect_error(run_dir, "odometer.csv:6: ", "not an integer")


def test_odometer_integral_float_count_is_accepted(run_dir):
    p = run_dir / "odometer.csv"
    v = p.read_text().splitlines()[5].split(",")[1]
    set_field(p, 6, "count", v + ".0")
    assert io.load_run(run_dir).odometer.count.dtype == np.int64


@pytest.mark.parametrize("column", ["count", "count2"])
def test_odometer_count_backwards(run_dir, column):
    p = run_dir / "odometer.csv"
    lines = p.read_text().splitlines()
    col = lines[0].split(",").index(column)
    # make line 10 smaller than line 9
    set_field(p, 10, column, str(int(lines[8].split(",")[col]) - 1))
    expect_error(run_dir, "odometer.csv:10: ", f"'{column}'", "goes backwards")


def test_odometer_count_going_flat_is_fine(run_dir):
    p = run_dir / "odometer.csv"
    lines = p.read_text().splitlines()
    for ln in (10, 11):
        set_field(p, ln, "count", lines[8].split(",")[1])
        set_field(p, ln, "count2", str(int(lines[8].split(",")[1]) + 3))
    odo = io.load_run(run_dir).odometer
    assert odo.count[7] == odo.count[8] == odo.count[9]


@pytest.mark.parametrize("column,value", [("sigma_e", "0"), ("sigma_n", "-0.01"), ("sigma_u", "0.0")])
def test_gnss_sigma_must_be_positive(run_dir, column, value):
    set_field(run_dir / "gnss.csv", 3, column, value)
    expect_error(run_dir, "gnss.csv:3: ", f"'{column}'", "must be positive")


@pytest.mark.parametrize("column,value", [("lat", "90.5"), ("lat", "-91"), ("lon", "180.01"), ("lon", "-200")])
def test_gnss_lat_lon_range(run_dir, column, value):
    set_field(run_dir / "gnss.csv", 4, column, value)
    expect_error(run_dir, "gnss.csv:4: ", f"'{column}'", "outside")


@pytest.mark.parametrize("name", ["truth.csv", "truth_trajectory.csv"])
@pytest.mark.parametrize("column,value", [("lat", "95"), ("lon", "-181")])
def test_truth_lat_lon_range(run_dir, name, column, value):
    set_field(run_dir / name, 3, column, value)
    expect_error(run_dir, f"{name}:3: ", f"'{column}'", "outside")


@pytest.mark.parametrize("missing", ["entry", "exit"])
def test_gnss_needs_entry_and_exit(run_dir, missing):
    p = run_dir / "gnss.csv"
    text = p.read_text().replace(f"\n{missing},", "\nsomething,")
    p.write_text(text)
    expect_error(run_dir, "gnss.csv", f"needs a row named {missing!r}")


def test_gnss_duplicate_name(run_dir):
    set_field(run_dir / "gnss.csv", 4, "name", "entry")
    expect_error(run_dir, "gnss.csv:4: ", "duplicate name 'entry' (first on line 2)")


def test_gnss_empty_name_and_wrong_field_count(run_dir):
    set_field(run_dir / "gnss.csv", 3, "name", "")
    expect_error(run_dir, "gnss.csv:3: ", "'name' is empty")
    p = run_dir / "gnss.csv"
    edit_line(p, 3, "exit,1,2")
    expect_error(run_dir, "gnss.csv:3: ", "expected 9 fields, saw 3")


def test_sim_truth_errors_name_the_line(run_dir):
    p = run_dir / "sim_truth.yaml"
    lines = p.read_text().splitlines()
    idx = next(i for i, ln in enumerate(lines) if ln.startswith("slips_s"))
    lines[idx] = "slips_s: [[1.2, 1.0]]"
    p.write_text("\n".join(lines) + "\n")
    expect_error(run_dir, f"sim_truth.yaml:{idx + 1}: ", "must be after its start")
    lines[idx] = "slip_s: []"
    p.write_text("\n".join(lines) + "\n")
    expect_error(run_dir, f"sim_truth.yaml:{idx + 1}: ", "unknown key 'slip_s'")


def test_sim_truth_file_uses_degrees(run_dir):
    text = (run_dir / "sim_truth.yaml").read_text()
    assert "mount_pitch_deg: 0.3" in text and "mount_heading_deg: -0.7" in text
    assert "gyro_bias_turn_on_deg_per_h: [10.0, -5.0, 3.0" in text


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(garbage=st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12),
       table=st.sampled_from(["imu.csv", "odometer.csv", "gnss.csv", "truth.csv"]),
       line=st.integers(2, 4))
def test_garbage_in_a_field_is_input_error_or_accepted(run_dir, garbage, table, line):
    p = run_dir / table
    original = p.read_text()
    try:
        lines = original.splitlines()
        row = lines[line - 1].split(",")
        row[1] = garbage
        lines[line - 1] = ",".join(row)
        p.write_text("\n".join(lines) + "\n", encoding="utf-8")
        try:
            run = io.load_run(run_dir)
        except InputError as err:
            assert err.path is not None and table in err.path
        else:
            assert isinstance(run, Run)  # the garbage happened to be a valid value
    finally:
        p.write_text(original)


# --- a long file ----------------------------------------------------------------------------------
def test_loading_15000_imu_rows_returns_every_row_exactly(tmp_path):
    """A file long enough to be read in more than one chunk comes back whole and bit-exact
    (its loading speed is scripts/benchmark_io.py's, not a unit test's)."""
    n = 15000
    rng = np.random.default_rng(3)
    run = make_run(full=False)
    t = np.arange(n) * 0.01
    # physically plausible, as load_run's checks (graphmap.plausibility) want: gravity in f, an
    # odometer covering the IMU at ~0.2 m/s (longer than the 25 m entry-exit chord)
    run = replace(run, imu=ImuData(t, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) + [0.0, 0.0, -9.8]),
                  odometer=OdometerData(t, np.arange(n) // 20))
    loaded = io.load_run(io.write_run(run, tmp_path / "big"))
    np.testing.assert_array_equal(loaded.imu.t_s, run.imu.t_s)
    np.testing.assert_array_equal(loaded.imu.omega_b_rad_per_s, run.imu.omega_b_rad_per_s)
    np.testing.assert_array_equal(loaded.imu.f_b_m_per_s2, run.imu.f_b_m_per_s2)
    np.testing.assert_array_equal(loaded.odometer.count, run.odometer.count)


# --- atomic writing ----------------------------------------------------------------------------
def _leftovers(parent: Path, name: str) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(f".{name}."))


def test_write_failure_half_way_leaves_nothing(tmp_path, monkeypatch):
    def boom(run, d):
        (d / "gnss.csv").write_text("partial")
        raise RuntimeError("disk full")

    monkeypatch.setattr(io, "_write_gnss", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        io.write_run(make_run(), tmp_path / "run")
    assert not (tmp_path / "run").exists()
    assert list(tmp_path.iterdir()) == []


def test_write_failure_with_overwrite_keeps_the_old_directory(tmp_path, monkeypatch):
    d = io.write_run(make_run(seed=1), tmp_path / "run")
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    monkeypatch.setattr(io, "_write_truth", lambda run, d: (_ for _ in ()).throw(OSError("no")))
    with pytest.raises(OSError, match="no"):
        io.write_run(make_run(seed=2), d, overwrite=True)
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before
    assert _leftovers(tmp_path, "run") == []


def test_overwrite_false_refuses_existing_directory(tmp_path):
    d = io.write_run(make_run(), tmp_path / "run")
    with pytest.raises(FileExistsError, match="already exists"):
        io.write_run(make_run(seed=5), d)
    (tmp_path / "other").mkdir()
    with pytest.raises(FileExistsError, match="overwrite=True"):
        io.write_run(make_run(), tmp_path / "other")
    assert list((tmp_path / "other").iterdir()) == []
    assert _leftovers(tmp_path, "run") == [] and _leftovers(tmp_path, "other") == []


def test_overwrite_replaces_whole_directory(tmp_path):
    d = io.write_run(make_run(seed=1), tmp_path / "run")
    (d / "stray.txt").write_text("old")
    new = make_run(seed=2, full=False)
    io.write_run(new, d, overwrite=True)
    assert not (d / "stray.txt").exists() and not (d / "markers.csv").exists()
    assert_runs_equal(new, io.load_run(d))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_atomic_directory(tmp_path):
    target = tmp_path / "out" / "result"
    with pytest.raises(ValueError):
        with io.atomic_directory(target) as tmp:
            (tmp / "a.txt").write_text("a")
            raise ValueError("fail")
    assert not target.exists() and list((tmp_path / "out").iterdir()) == []
    with io.atomic_directory(target) as tmp:
        (tmp / "a.txt").write_text("1")
        assert not target.exists()
    assert (target / "a.txt").read_text() == "1"
    with io.atomic_directory(target) as tmp:  # overwrite=True is the default
        (tmp / "b.txt").write_text("2")
    assert sorted(p.name for p in target.iterdir()) == ["b.txt"]
    with pytest.raises(FileExistsError):
        with io.atomic_directory(target, overwrite=False):
            pass
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["result"]


def test_atomic_write_text(tmp_path, monkeypatch):
    p = tmp_path / "sub" / "metrics.json"
    io.atomic_write_text(p, "{}\n")
    assert p.read_text() == "{}\n"
    io.atomic_write_text(p, "{\"a\": 1}\n")
    assert p.read_text() == "{\"a\": 1}\n"

    def bad_replace(src, dst):
        raise OSError("rename failed")

    monkeypatch.setattr(os, "replace", bad_replace)
    with pytest.raises(OSError, match="rename failed"):
        io.atomic_write_text(p, "new")
    monkeypatch.undo()
    assert p.read_text() == "{\"a\": 1}\n"
    assert sorted(x.name for x in p.parent.iterdir()) == ["metrics.json"]


# --- fixes from RTKLIB .pos files named in run.yaml --------------------------------------
def _pos_fixtures():
    """tests/importers/import_gnss_fixtures.py (the .pos texts the importer tests use)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "import_gnss_fixtures", Path(__file__).parent / "importers" / "import_gnss_fixtures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _with_pos_files(run_dir: Path, mapping: str) -> Path:
    """run.yaml with gnss.pos_files (YAML flow mapping text) added under gnss:."""
    p = run_dir / "run.yaml"
    text = p.read_text()
    assert "\ngnss:\n" in text
    p.write_text(text.replace("\ngnss:\n", f"\ngnss:\n  pos_files: {mapping}\n", 1))
    return p


def _drop_gnss_rows(run_dir: Path, names) -> None:
    p = run_dir / "gnss.csv"
    lines = p.read_text().splitlines()
    p.write_text("\n".join([lines[0]] + [ln for ln in lines[1:] if ln.split(",")[0] not in names]) + "\n")


def test_fixes_from_pos_files_equal_the_importers_average(run_dir):
    from graphmap.importers import import_rtklib_pos

    fx = _pos_fixtures()
    (run_dir / "entry.pos").write_text(fx.ENTRY_POS)
    (run_dir / "exit.pos").write_text(fx.EXIT_POS_FLOAT)
    before = io.load_run(run_dir).gnss
    _drop_gnss_rows(run_dir, ("entry", "exit"))
    _with_pos_files(run_dir, "{entry: entry.pos, exit: exit.pos}")
    run = io.load_run(run_dir)
    assert [f.name for f in run.gnss] == [f.name for f in before if f.name not in ("entry", "exit")] + ["entry", "exit"]
    assert [p.name for p in run.config.gnss.pos_files] == ["entry", "exit"]
    for name, pos in (("entry", "entry.pos"), ("exit", "exit.pos")):
        ref = import_rtklib_pos(run_dir / pos, name, run_dir.parent / f"imported-{name}").fix
        got = next(f for f in run.gnss if f.name == name)
        assert (got.lat_deg, got.lon_deg, got.h_m) == (ref.lat_deg, ref.lon_deg, ref.h_m)
        np.testing.assert_array_equal(got.sigma_enu_m, ref.sigma_enu_m)
    (run_dir / "gnss.csv").unlink()  # with both ends from .pos files gnss.csv may be absent
    assert [f.name for f in io.load_run(run_dir).gnss] == ["entry", "exit"]
    out = io.write_run(run, run_dir.parent / "written")  # written out: every fix in gnss.csv
    again = io.load_run(out)
    assert again.config.gnss.pos_files == () and [f.name for f in again.gnss] == [f.name for f in run.gnss]


def test_pos_files_errors_name_run_yaml_and_the_line(run_dir):
    p = _with_pos_files(run_dir, "{exit: missing.pos}")
    line = next(i for i, ln in enumerate(p.read_text().splitlines(), 1) if "pos_files" in ln)
    expect_error(run_dir, f"run.yaml:{line}: ", "gnss.pos_files.exit", "does not exist")
    (run_dir / "missing.pos").write_text(_pos_fixtures().ENTRY_POS)
    expect_error(run_dir, f"run.yaml:{line}: ", "fix 'exit' is also a row of gnss.csv")
    _drop_gnss_rows(run_dir, ("entry", "exit"))  # exit from its .pos file; entry from nowhere
    expect_error(run_dir, "run.yaml", "no 'entry' fix")


def test_unit_conversions_are_written_as_their_decimal(run_dir):
    """0.03 deg/s/rtHz is written as 0.03 (not 0.029999999999999995, what rad -> deg
    division gives) and still reads back to the identical radians."""
    text = (run_dir / "run.yaml").read_text()
    assert "gyro_noise_deg_per_s_rthz: 0.03\n" in text or "gyro_noise_deg_per_s_rthz: 0.03 " in text
    assert "gyro_bias_instability_deg_per_h: 18.0" in text
    assert io.load_run(run_dir).config.imu.gyro_noise_rad_per_s_rthz == make_config().imu.gyro_noise_rad_per_s_rthz


# --- the CSV writer (issue 20: linear and fast, the bytes pandas wrote) ----------------------
def _pandas_csv(columns) -> bytes:
    import pandas as pd
    return pd.DataFrame(columns).to_csv(index=False, lineterminator="\n").encode()


@pytest.mark.parametrize("n", [0, 1, 3, io.CSV_CHUNK_ROWS, io.CSV_CHUNK_ROWS + 7])
def test_csv_writer_writes_what_pandas_wrote(tmp_path, n):
    rng = np.random.default_rng(n)
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, 1e16, 9999999999999998.0, 1e-4,
                        0.00009999, 123.0, 1e22, 0.1, 1 / 3, -2.5e-300, 1.7976931348623157e308])
    x = np.resize(np.concatenate([special, rng.normal(size=64) * 10.0 ** rng.integers(-12, 12, 64)]), n)
    cols = {"t": np.arange(n) * 0.01, "x": x, "y": rng.normal(size=n) * 1e-7,
            "count": rng.integers(-2**62, 2**62, n), "small": np.arange(n, dtype=np.int32)}
    io._write_csv(tmp_path / "a.csv", cols)
    assert (tmp_path / "a.csv").read_bytes() == _pandas_csv(cols)


def test_csv_writer_falls_back_to_pandas_for_other_tables(tmp_path):
    cols = {"x": np.array([1.0, np.nan]), }  # one column with an empty cell: csv quotes it
    io._write_csv(tmp_path / "a.csv", cols)
    assert (tmp_path / "a.csv").read_bytes() == _pandas_csv(cols)
    cols = {"f": np.array([0.1, 0.2], np.float32), "b": np.array([True, False])}
    io._write_csv(tmp_path / "b.csv", cols)
    assert (tmp_path / "b.csv").read_bytes() == _pandas_csv(cols)


@pytest.mark.parametrize("kind", ["normal", "small", "wide", "geodetic", "time", "integral", "powers of two",
                                  "few digits", "any bits", "negative"])
def test_vectorised_cells_are_python_repr(kind):
    """_format_cells finds repr's shortest digits for whole columns; every value, including
    the ones it leaves to repr, comes out as repr (NaN empty)."""
    rng = np.random.default_rng(abs(hash(kind)) % 2**32)
    n = 40_000
    x = {"normal": lambda: rng.normal(size=n), "small": lambda: rng.normal(size=n) * 1e-5,
         "wide": lambda: rng.choice([-1.0, 1.0], n) * 10 ** rng.uniform(-35, 65, n),
         "geodetic": lambda: 29.8 + rng.normal(size=n) * 1e-3, "time": lambda: np.arange(n) * 0.01 + 1234.5,
         "integral": lambda: rng.integers(-10**6, 10**6, n).astype(float),
         "powers of two": lambda: 2.0 ** rng.integers(-120, 220, n),
         "few digits": lambda: np.array([round(v, int(d)) for v, d in
                                         zip((rng.normal(size=n) * 100).tolist(), rng.integers(0, 8, n))]),
         "any bits": lambda: rng.integers(0x3800000000000000, 0x4800000000000000, n, dtype=np.uint64).view(np.float64),
         "negative": lambda: -np.abs(rng.normal(size=n))}[kind]()
    cells = [bytes(r).rstrip(b"\0").decode() for r in io._format_cells(x)]
    assert cells == ["" if v != v else repr(v) for v in x.tolist()]


def test_vectorised_cells_of_integers():
    v = np.array([0, 1, -1, 9, 10, -10, 99, 2**53 + 1, -2**63, 2**63 - 1], np.int64)
    assert [bytes(r).rstrip(b"\0").decode() for r in io._format_cells(v)] == [repr(int(a)) for a in v]
    u = np.array([0, 2**64 - 1, 5], np.uint64)
    assert [bytes(r).rstrip(b"\0").decode() for r in io._format_cells(u)] == [repr(int(a)) for a in u]
