"""A simulated run written out in each vendor layout and imported back gives the
simulator's own arrays, to the vendor format's printed precision; with GNSS
occupations added, the directory loads with graphmap.io.load_run."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from import_gnss_fixtures import ENTRY_POS, EXIT_NMEA
from import_vendor_layouts import (GX3_ACCEL_TOL, GX3_GYRO_TOL, WHITESPACE_ACCEL_TOL, WHITESPACE_GYRO_TOL,
                                   XSENS_TOL, write_gx3, write_whitespace_200hz, write_xsens)

from graphmap import io as runio
from graphmap.importers import import_log, import_nmea, import_rtklib_pos
from graphmap.sim import load_sim_config, simulate

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
FLOAT_EPS_TOL = 1e-12  # float64 arithmetic on top of the printed precision


@pytest.fixture(scope="module")
def sim100():
    return simulate(load_sim_config(CONFIGS / "thesis_w_pipe.yaml"), seed=1).forward


@pytest.fixture(scope="module")
def sim200():
    cfg = load_sim_config(CONFIGS / "thesis_w_pipe.yaml")
    cfg = dataclasses.replace(cfg, imu_rate_hz=200.0, odometer_rate_hz=200.0)
    return simulate(cfg, seed=1).forward


def _spec_with(tmp: Path, name: str, old: str, new: str) -> Path:
    text = (CONFIGS / name).read_text()
    assert old in text
    p = tmp / name
    p.write_text(text.replace(old, new))
    return p


def _add_gnss(tmp: Path, run_dir: Path) -> None:
    (tmp / "entry.pos").write_text(ENTRY_POS)
    (tmp / "exit.nmea").write_text(EXIT_NMEA)
    import_rtklib_pos(tmp / "entry.pos", "entry", run_dir)
    import_nmea(tmp / "exit.nmea", "exit", run_dir)


def _assert_imu(imu, orig, gyro_tol, accel_tol, t_tol):
    np.testing.assert_allclose(imu.t_s, orig.imu.t_s, rtol=0, atol=t_tol)
    np.testing.assert_allclose(imu.omega_b_rad_per_s, orig.imu.omega_b_rad_per_s, rtol=0,
                               atol=gyro_tol + FLOAT_EPS_TOL)
    np.testing.assert_allclose(imu.f_b_m_per_s2, orig.imu.f_b_m_per_s2, rtol=0,
                               atol=accel_tol + FLOAT_EPS_TOL)


def test_whitespace_200hz_round_trip(tmp_path, sim200):
    assert sim200.imu.t_s[1] == pytest.approx(0.005)
    offset = 65536 - 300  # the counter starts near its top and wraps during the pull
    assert sim200.odometer.count[-1] + offset > 65536
    write_whitespace_200hz(sim200, tmp_path / "probe.txt", count_offset=offset)
    out = tmp_path / "run"
    report = import_log(tmp_path / "probe.txt", CONFIGS / "import_whitespace_200hz.yaml", out)
    assert report.counter_wraps == (1,)
    assert report.n_samples == len(sim200.imu.t_s)
    _add_gnss(tmp_path, out)
    run = runio.load_run(out)
    _assert_imu(run.imu, sim200, WHITESPACE_GYRO_TOL, WHITESPACE_ACCEL_TOL, 1e-9)
    np.testing.assert_array_equal(run.odometer.count - offset, sim200.odometer.count)
    np.testing.assert_allclose(run.odometer.t_s, sim200.odometer.t_s, rtol=0, atol=1e-9)
    assert run.config.odometer.metres_per_pulse == 0.04313
    assert report.distance_m == pytest.approx(
        (sim200.odometer.count[-1] - sim200.odometer.count[0]) * 0.04313)


def test_xsens_round_trip_imu_only(tmp_path, sim100):
    tick0 = 2**32 - 50_000  # SampleTimeFine wraps 5 s into the log
    write_xsens(sim100, tmp_path / "MT_0080005B_000.csv", tick0)
    out = tmp_path / "run"
    report = import_log(tmp_path / "MT_0080005B_000.csv", CONFIGS / "import_xsens_mtmanager.yaml", out)
    assert report.time_wraps == 1
    assert not (out / "odometer.csv").exists()
    assert any("no odometer" in w for w in report.warnings)
    imu = runio.read_imu(out / "imu.csv")
    _assert_imu(imu, sim100, XSENS_TOL, XSENS_TOL, 1e-9)


def test_xsens_round_trip_with_odometer_column(tmp_path, sim100):
    write_xsens(sim100, tmp_path / "mt.csv", 123_456, with_odometer=True, count_offset=65_000)
    spec = _spec_with(tmp_path, "import_xsens_mtmanager.yaml", "  counters: []",
                      "  counters: [{column: Odometer, bits: 16}]")
    out = tmp_path / "run"
    import_log(tmp_path / "mt.csv", spec, out)
    _add_gnss(tmp_path, out)
    run = runio.load_run(out)
    _assert_imu(run.imu, sim100, XSENS_TOL, XSENS_TOL, 1e-9)
    np.testing.assert_array_equal(run.odometer.count - 65_000, sim100.odometer.count)


def test_microstrain_gx3_round_trip(tmp_path, sim100):
    write_gx3(sim100, tmp_path / "gx3.csv", tow0=490025.066688, with_odometer=True)
    spec = _spec_with(tmp_path, "import_microstrain_gx3.yaml", "  counters: []",
                      "  counters: [{column: Odometer, bits: 32}]")
    out = tmp_path / "run"
    import_log(tmp_path / "gx3.csv", spec, out)
    _add_gnss(tmp_path, out)
    run = runio.load_run(out)
    # GPS TOW is printed to 1 us; t is the difference of two printed values
    _assert_imu(run.imu, sim100, GX3_GYRO_TOL, GX3_ACCEL_TOL, 1e-6 + 1e-9)
    np.testing.assert_array_equal(run.odometer.count, sim100.odometer.count)


def test_microstrain_gx3_exact_layout_imu_only(tmp_path, sim100):
    write_gx3(sim100, tmp_path / "gx3.csv", tow0=1000.0)
    out = tmp_path / "run"
    import_log(tmp_path / "gx3.csv", CONFIGS / "import_microstrain_gx3.yaml", out)
    imu = runio.read_imu(out / "imu.csv")
    _assert_imu(imu, sim100, GX3_GYRO_TOL, GX3_ACCEL_TOL, 1e-6 + 1e-9)


@pytest.mark.parametrize("method", ["fg-batch", "ekf-tc-robust"])
def test_estimator_gives_the_same_centreline_from_the_imported_log(tmp_path, sim100, method):
    """The estimator on the imported arrays (with the simulator's config and GNSS) matches
    the estimator on the simulator's own arrays: the vendor format's rounding (5e-7 m/s^2,
    5e-7 rad/s, random) moves the centreline by well under 0.1 mm (seen: 2 um fg-batch,
    34 um ekf-tc-robust)."""
    from graphmap.pipeline import estimate
    from graphmap.rundata import OdometerData

    write_xsens(sim100, tmp_path / "mt.csv", 7, with_odometer=True, count_offset=65_000)
    spec = _spec_with(tmp_path, "import_xsens_mtmanager.yaml", "  counters: []",
                      "  counters: [{column: Odometer, bits: 16}]")
    import_log(tmp_path / "mt.csv", spec, tmp_path / "run")
    imu = runio.read_imu(tmp_path / "run" / "imu.csv")
    odo = runio.read_odometer(tmp_path / "run" / "odometer.csv")
    imported = dataclasses.replace(sim100, imu=imu, odometer=OdometerData(odo.t_s, odo.count - 65_000))
    native, again = estimate(sim100, method), estimate(imported, method)
    np.testing.assert_allclose(again.t_s, native.t_s, rtol=0, atol=1e-9)  # ticks x 1e-4 vs k x 0.01
    diff = np.abs(again.p_n_m - native.p_n_m).max()
    assert diff < 1e-4, diff
