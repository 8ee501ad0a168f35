"""The column-map reader: axes, units, increments, unwrapping, and an InputError
naming file and line for every malformed log."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from graphmap.errors import InputError
from graphmap.importers import import_log
from graphmap.importers.columns import read_log
from graphmap.importers.spec import load_import_spec

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
WS_SPEC = CONFIGS / "import_whitespace_200hz.yaml"


def _log(tmp_path: Path, text: str, name: str = "log.txt") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _spec(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "spec.yaml"
    p.write_text(text)
    return p


def _err(path: Path, spec) -> InputError:
    with pytest.raises(InputError) as exc:
        read_log(path, spec)
    return exc.value


def test_whitespace_layout_axes_signs_and_units(tmp_path):
    # odometer accZ(down) accY(right) accX(backward) gyroZ(down) gyroX(backward) gyroY(right)
    log = _log(tmp_path, "10 -9.8 0.25 1.5 30.0 -60.0 90.0\n11 -9.7 0.5 -2.0 0.0 45.0 -90.0\n")
    d = read_log(log, load_import_spec(WS_SPEC))
    np.testing.assert_array_equal(d.imu.t_s, [0.0, 0.005])
    np.testing.assert_array_equal(d.imu.f_b_m_per_s2, [[-1.5, 0.25, -9.8], [2.0, 0.5, -9.7]])
    np.testing.assert_allclose(d.imu.omega_b_rad_per_s,
                               np.radians([[60.0, 90.0, 30.0], [-45.0, -90.0, 0.0]]), rtol=1e-15)
    np.testing.assert_array_equal(d.odometer.count, [10, 11])


def test_sixteen_bit_counter_unwraps(tmp_path):
    raw = [65530, 65535, 3, 100]
    lines = "".join(f"{c} -9.8 0 0 0 0 0\n" for c in raw)
    d = read_log(_log(tmp_path, lines), load_import_spec(WS_SPEC))
    np.testing.assert_array_equal(d.odometer.count, [65530, 65535, 65539, 65636])
    assert d.counter_wraps == (1,)


def test_counter_step_back_or_jump_beyond_wrap_is_an_error(tmp_path):
    spec = load_import_spec(WS_SPEC)
    e = _err(_log(tmp_path, "100 -9.8 0 0 0 0 0\n101 -9.8 0 0 0 0 0\n99 -9.8 0 0 0 0 0\n"), spec)
    assert e.line == 3 and "more than its wrap allows" in e.message and "101" in e.message
    e = _err(_log(tmp_path, "100 -9.8 0 0 0 0 0\n40000 -9.8 0 0 0 0 0\n"), spec)
    assert e.line == 2 and "39900" in e.message
    e = _err(_log(tmp_path, "100 -9.8 0 0 0 0 0\n65536 -9.8 0 0 0 0 0\n"), spec)
    assert e.line == 2 and "16-bit" in e.message
    e = _err(_log(tmp_path, "100 -9.8 0 0 0 0 0\n100.5 -9.8 0 0 0 0 0\n"), spec)
    assert e.line == 2 and "whole number" in e.message


def test_max_step_pulses_and_counter_without_bits(tmp_path):
    base = WS_SPEC.read_text()
    spec = load_import_spec(_spec(tmp_path, base.replace("{column: 1, bits: 16}",
                                                         "{column: 1, bits: 16, max_step_pulses: 50}")))
    e = _err(_log(tmp_path, "0 -9.8 0 0 0 0 0\n49 -9.8 0 0 0 0 0\n100 -9.8 0 0 0 0 0\n"), spec)
    assert e.line == 3 and "at most 50" in e.message
    spec = load_import_spec(_spec(tmp_path, base.replace("{column: 1, bits: 16}", "{column: 1}")))
    e = _err(_log(tmp_path, "7 -9.8 0 0 0 0 0\n6 -9.8 0 0 0 0 0\n"), spec)
    assert e.line == 2 and "decreases" in e.message


def test_signed_counter(tmp_path):
    base = WS_SPEC.read_text()
    spec = load_import_spec(_spec(tmp_path, base.replace("{column: 1, bits: 16}",
                                                         "{column: 1, bits: 8, signed: true}")))
    d = read_log(_log(tmp_path, "126 -9.8 0 0 0 0 0\n127 -9.8 0 0 0 0 0\n-127 -9.8 0 0 0 0 0\n"), spec)
    np.testing.assert_array_equal(d.odometer.count, [126, 127, 129])


def test_wrong_field_count_and_non_numeric(tmp_path):
    spec = load_import_spec(WS_SPEC)
    e = _err(_log(tmp_path, "1 -9.8 0 0 0 0 0\n2 -9.8 0 0 0 0\n"), spec)
    assert (e.line, e.message) == (2, "expected 7 fields, found 6")
    assert e.path.endswith("log.txt")
    e = _err(_log(tmp_path, "1 -9.8 0 0 0 0 0\n2 -9.8 0 abc 0 0 0\n"), spec)
    assert e.line == 2 and "'abc' is not a number" in e.message and "column 4" in e.message
    for bad in ("nan", "inf", "1_0", "0x10", "١"):
        e = _err(_log(tmp_path, f"1 -9.8 0 0 0 0 0\n2 -9.8 0 0 {bad} 0 0\n"), spec)
        assert e.line == 2, bad
    e = _err(_log(tmp_path, "1 -9.8 0 0 0 0 0\n2 1e999 0 0 0 0 0\n"), spec)
    assert e.line == 2 and "too large" in e.message
    e = _err(_log(tmp_path, "1 -9.8 0 0 0 0 0\n"), spec)
    assert "at least 2" in e.message


def test_not_utf8_names_the_line(tmp_path):
    p = tmp_path / "log.txt"
    p.write_bytes(b"1 -9.8 0 0 0 0 0\n2 -9.8 0 \xff 0 0 0\n")
    e = _err(p, load_import_spec(WS_SPEC))
    assert e.line == 2 and "UTF-8" in e.message


XSENS_HEAD = "// MT Manager\nPacketCounter,SampleTimeFine,Acc_X,Acc_Y,Acc_Z,Gyr_X,Gyr_Y,Gyr_Z\n"


def test_time_column_backwards_and_wrap(tmp_path):
    spec = load_import_spec(CONFIGS / "import_xsens_mtmanager.yaml")
    row = ",0.1,0.2,9.8,0.01,0.02,0.03\n"
    d = read_log(_log(tmp_path, XSENS_HEAD + f"1,4294967000{row}2,4294967200{row}3,104{row}", "a.csv"), spec)
    np.testing.assert_allclose(d.imu.t_s, [0.0, 0.02, 0.04], rtol=0, atol=1e-12)
    assert d.time_wraps == 1
    np.testing.assert_array_equal(d.imu.f_b_m_per_s2[0], [0.1, -0.2, -9.8])  # x fwd, y left, z up
    e = _err(_log(tmp_path, XSENS_HEAD + f"1,1000{row}2,1200{row}3,1100{row}", "b.csv"), spec)
    assert e.line == 5 and "time goes backwards" in e.message
    e = _err(_log(tmp_path, XSENS_HEAD + f"1,1000{row}2,1000{row}", "c.csv"), spec)
    assert e.line == 4 and "does not advance" in e.message
    e = _err(_log(tmp_path, XSENS_HEAD + f"1,1000{row}2,4294967296{row}", "d.csv"), spec)
    assert e.line == 4 and "outside" in e.message
    e = _err(_log(tmp_path, XSENS_HEAD + f"1,1000{row}2,,0.1,0.2,9.8,0.01,0.02,0.03\n", "e.csv"), spec)
    assert e.line == 4 and "SampleTimeFine" in e.message  # MT Manager leaves missing values empty


def test_time_column_without_wrap_backwards(tmp_path):
    spec = load_import_spec(CONFIGS / "import_microstrain_gx3.yaml")
    head = "p\np\np\np\n" + "a,b,GPS TOW,X Accel [x8004],Y Accel [x8004],Z Accel [x8004]," \
        "X Gyro [x8005],Y Gyro [x8005],Z Gyro [x8005]\n"
    e = _err(_log(tmp_path, head + "7,1970,10.00,0,0,-1,0,0,0\n7,1970,9.99,0,0,-1,0,0,0\n", "g.csv"), spec)
    assert e.line == 7 and "backwards" in e.message


def test_header_name_missing_points_at_the_spec(tmp_path):
    spec = load_import_spec(CONFIGS / "import_xsens_mtmanager.yaml")
    log = _log(tmp_path, "// x\nPacketCounter,SampleTimeFine,Acc_X,Acc_Y,Acc_Z,Gyr_X,Gyr_Y,GyrZ\n", "h.csv")
    e = _err(log, spec)
    assert e.path.endswith("import_xsens_mtmanager.yaml") and "'Gyr_Z'" in e.message and "line 2" in e.message


def test_increments_become_rates(tmp_path):
    spec = load_import_spec(_spec(tmp_path, """\
file: {delimiter: ",", header: true}
time: {column: t, scale_s: 0.001}
imu:
  gyro: {unit: deg, axes: [{column: dthx, points: forward}, {column: dthy, points: right},
                           {column: dthz, points: down}]}
  accel: {unit: m/s, axes: [{column: dvx, points: forward}, {column: dvy, points: right},
                            {column: dvz, points: down}]}
odometer: {metres_per_pulse: 0.01, counters: []}
"""))
    # increments over the interval ending at each row; the first row uses the median interval (10 ms)
    log = _log(tmp_path, "t,dthx,dthy,dthz,dvx,dvy,dvz\n0,0.1,0,0,0,0,-0.098\n10,0.1,0.2,0,0,0,-0.098\n"
               "20,0.1,0,0,0,0,-0.098\n40,0.2,0,0,0.02,0,-0.196\n", "inc.csv")
    d = read_log(log, spec)
    np.testing.assert_allclose(d.imu.omega_b_rad_per_s[:, 0], np.radians([10.0] * 4), rtol=1e-12)
    np.testing.assert_allclose(d.imu.omega_b_rad_per_s[1, 1], math.radians(20.0), rtol=1e-12)
    np.testing.assert_allclose(d.imu.f_b_m_per_s2[:, 2], [-9.8] * 4, rtol=1e-12)
    np.testing.assert_allclose(d.imu.f_b_m_per_s2[3, 0], 1.0, rtol=1e-12)
    assert d.gaps == 1 and any("dropped" in w for w in d.warnings)
    assert d.odometer is None


def test_g_and_mg_units(tmp_path):
    text = WS_SPEC.read_text().replace("unit: m/s^2", "unit: g")
    d = read_log(_log(tmp_path, "0 -1 0 0 0 0 0\n0 -0.5 0 0 0 0 0\n"), load_import_spec(_spec(tmp_path, text)))
    np.testing.assert_allclose(d.imu.f_b_m_per_s2[:, 2], [-9.80665, -4.903325], rtol=1e-15)


def test_import_log_refuses_existing_directory_and_writes_nothing_on_error(tmp_path):
    good = _log(tmp_path, "1 -9.8 0 0 0 0 0\n2 -9.8 0 0 0 0 0\n")
    out = tmp_path / "run"
    out.mkdir()
    with pytest.raises(FileExistsError):
        import_log(good, WS_SPEC, out)
    assert list(out.iterdir()) == []
    bad = _log(tmp_path, "1 -9.8 0 0 0 0 0\n2 -9.8 0 0 0 0\n", "bad.txt")
    with pytest.raises(InputError):
        import_log(bad, WS_SPEC, tmp_path / "run2")
    assert not (tmp_path / "run2").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.txt", "log.txt", "run"]
    rep = import_log(good, WS_SPEC, out, overwrite=True)
    assert sorted(rep.files) == ["import.yaml", "imu.csv", "odometer.csv", "run.yaml"]
    assert math.isclose(rep.t_last_s, 0.005)


def test_origin_raw_start_s_comments_and_blank_lines(tmp_path):
    gx3 = (CONFIGS / "import_microstrain_gx3.yaml").read_text().replace("origin: first", "origin: raw")
    spec = load_import_spec(_spec(tmp_path, gx3))
    head = "p\np\np\np\n" + "a,b,GPS TOW,X Accel [x8004],Y Accel [x8004],Z Accel [x8004]," \
        "X Gyro [x8005],Y Gyro [x8005],Z Gyro [x8005]\n"
    d = read_log(_log(tmp_path, head + "7,1970,490025.01,0,0,-1,0,0,0\n\n7,1970,490025.02,0,0,-1,0,0,0\n",
                      "g.csv"), spec)
    np.testing.assert_array_equal(d.imu.t_s, [490025.01, 490025.02])
    ws = WS_SPEC.read_text().replace("  rate_hz: 200", "  rate_hz: 200\n  start_s: 2.5").replace(
        "  header: false", "  header: false\n  comment: '#'")
    d = read_log(_log(tmp_path, "# probe v2\n1 -9.8 0 0 0 0 0\n# pause\n\n2 -9.8 0 0 0 0 0\n"),
                 load_import_spec(_spec(tmp_path, ws)))
    np.testing.assert_array_equal(d.imu.t_s, [2.5, 2.505])
    assert (d.first_data_line, d.last_data_line) == (2, 5)
