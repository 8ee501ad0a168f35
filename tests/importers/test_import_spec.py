"""Import specs: the shipped examples load; every mistake is an InputError on its line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graphmap.errors import InputError
from graphmap.importers.spec import load_import_spec

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
EXAMPLES = ("import_spec_example.yaml", "import_whitespace_200hz.yaml", "import_xsens_mtmanager.yaml",
            "import_microstrain_gx3.yaml")

MINIMAL = """\
format: graphmap-import/1
file:
  delimiter: whitespace
  columns: 7
time:
  rate_hz: 200
imu:
  gyro:
    unit: deg/s
    axes:
      - {column: 6, points: backward}
      - {column: 7, points: right}
      - {column: 5, points: down}
  accel:
    unit: m/s^2
    axes:
      - {column: 4, points: backward}
      - {column: 3, points: right}
      - {column: 2, points: down}
odometer:
  metres_per_pulse: 0.04313
  counters:
    - {column: 1, bits: 16}
"""


@pytest.mark.parametrize("name", EXAMPLES)
def test_shipped_specs_load(name):
    spec = load_import_spec(CONFIGS / name)
    for t in (spec.gyro, spec.accel):
        R = t.R_body_from_sensor
        np.testing.assert_array_equal(np.abs(R).sum(axis=0), [1, 1, 1])
        np.testing.assert_array_equal(R.T @ R, np.eye(3))


def _err(tmp_path, text) -> InputError:
    p = tmp_path / "spec.yaml"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        load_import_spec(p)
    assert exc.value.path == str(p)
    return exc.value


def test_minimal_spec_values(tmp_path):
    p = tmp_path / "spec.yaml"
    p.write_text(MINIMAL)
    s = load_import_spec(p)
    assert s.time.rate_hz == 200 and s.time.column is None
    assert s.odometer.counters[0].bits == 16 and s.odometer.counters[0].column.position == 1
    np.testing.assert_array_equal(s.gyro.R_body_from_sensor, np.diag([-1.0, 1.0, 1.0]))
    assert s.run.gyro_bias_instability_deg_per_h == 18.0


@pytest.mark.parametrize("old,new,line,words", [
    ("  columns: 7\n", "  columns: 7\n  colums: 8\n", 5, "unknown key 'colums'"),
    ("  rate_hz: 200\n", "  rate_hz: 200\n  column: 1\n", 5, "exactly one of"),
    ("{column: 7, points: right}", "{column: 7, points: left}", 12, None),  # still valid: y left
    ("{column: 7, points: right}", "{column: 7, points: forward}", 12, "same probe axis"),
    ("{column: 7, points: right}", "{column: 7, points: sideways}", 12, "not one of"),
    ("{column: 5, points: down}", "{column: 6, points: down}", 13, "already used"),
    ("{column: 5, points: down}", "{column: 9, points: down}", 13, "beyond the 7 columns"),
    ("{column: 5, points: down}", "{column: 0, points: down}", 13, "numbered from 1"),
    ("{column: 5, points: down}", "{column: gyroZ, points: down}", 13, "no header row"),
    ("    unit: deg/s\n", "    unit: degrees\n", 9, "not one of"),
    ("  metres_per_pulse: 0.04313\n", "  metres_per_pulse: -1\n", 21, "positive"),
    ("{column: 1, bits: 16}", "{column: 1, bits: 16, max_step_pulses: 40000}", 23, "half the counter"),
    ("  delimiter: whitespace\n", "  delimiter: spaces\n", 3, "not one of"),
    ("  columns: 7\n", "", 2, "needs 'columns'"),
    ("      - {column: 2, points: down}\n", "", 16, "expected 3 entries"),
    ("  rate_hz: 200\n", "  rate_hz: [200\n", None, "YAML syntax"),
    ("  rate_hz: 200\n", "  rate_hz: 200\n  gnss_tie: {log_zero: yesterday}\n", 7, "not a date"),
])
def test_spec_mistakes_name_their_line(tmp_path, old, new, line, words):
    assert old in MINIMAL
    text = MINIMAL.replace(old, new)
    if words is None:
        p = tmp_path / "ok.yaml"
        p.write_text(text)
        assert load_import_spec(p).gyro.R_body_from_sensor[1, 1] == -1.0
        return
    e = _err(tmp_path, text)
    assert words in e.message
    if line is not None:
        assert e.line == line, e
    else:
        assert e.line is not None


def test_gnss_tie_gpst_and_utc(tmp_path):
    p = tmp_path / "a.yaml"
    p.write_text(MINIMAL.replace("  rate_hz: 200\n", "  rate_hz: 200\n  gnss_tie: {log_zero: '1980/01/07 00:00:00'}\n"))
    assert load_import_spec(p).time.log_zero_gpst_s == 86400.0
    p.write_text(MINIMAL.replace("  rate_hz: 200\n", "  rate_hz: 200\n  gnss_tie: {log_zero: '2026-03-14 02:12:42', "
                                 "scale: UTC}\n"))
    q = tmp_path / "b.yaml"
    q.write_text(MINIMAL.replace("  rate_hz: 200\n", "  rate_hz: 200\n  gnss_tie: {log_zero: '2026/03/14 02:13:00'}\n"))
    assert load_import_spec(p).time.log_zero_gpst_s == load_import_spec(q).time.log_zero_gpst_s


def test_missing_and_empty_spec(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_import_spec(tmp_path / "nope.yaml")
    assert "empty" in _err(tmp_path, "").message
    assert "mapping" in _err(tmp_path, "- 1\n- 2\n").message
