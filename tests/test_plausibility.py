"""graphmap.plausibility: the fault-injection suite of issue 13 (plausibility at load).

One clean simulated run (the thesis W pipe, seed 1: still 0-30 s and 130-160 s, moving
in between, 100 Hz) is written once per module; every test copies it, corrupts the files
on disk as a user's data could be corrupted, and loads it with ``graphmap.io.load_run``.
Each fault gets its documented behaviour: an InputError whose text names the file, the
line and the value, or a warning finding naming the cause.
"""

from __future__ import annotations

import logging
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from graphmap import io, plausibility
from graphmap.errors import InputError
from graphmap.plausibility import PlausibilityOptions, check_run

HYPOTHESIS = settings(max_examples=8, deadline=None,
                      suppress_health_check=[HealthCheck.function_scoped_fixture])
RATE_HZ = 100.0


@pytest.fixture(scope="module")
def clean_dir(tmp_path_factory) -> Path:
    from graphmap.sim import load_sim_config, simulate

    cfg = load_sim_config(Path(__file__).parents[1] / "graphmap" / "data" / "thesis_w_pipe.yaml")
    run = simulate(cfg, seed=1).forward
    run = replace(run, truth_trajectory=None)  # not needed here; keeps the copies small
    return io.write_run(run, tmp_path_factory.mktemp("clean") / "run")


@pytest.fixture
def run_dir(clean_dir, tmp_path) -> Path:
    return Path(shutil.copytree(clean_dir, tmp_path / "run"))


# --- helpers ----------------------------------------------------------------------------
def lines(d: Path, name: str) -> list[str]:
    return (d / name).read_text().splitlines()


def put(d: Path, name: str, rows: list[str]) -> None:
    (d / name).write_text("\n".join(rows) + "\n")


def set_cell(d: Path, name: str, line: int, column: str, value: str) -> None:
    rows = lines(d, name)
    header = rows[0].split(",")
    cells = rows[line - 1].split(",")
    cells[header.index(column)] = value
    rows[line - 1] = ",".join(cells)
    put(d, name, rows)


def imu_line_at(t_s: float) -> int:
    """The imu.csv line of the sample at t_s (100 Hz from t = 0)."""
    return int(round(t_s * RATE_HZ)) + 2


def load_error(d: Path) -> InputError:
    with pytest.raises(InputError) as exc:
        io.load_run(d)
    return exc.value


def warnings_of(run, check: str) -> list:
    return [f for f in run.findings if f.check == check]


# --- the clean run -----------------------------------------------------------------------
def test_clean_run_has_no_findings(run_dir, caplog):
    with caplog.at_level(logging.WARNING, logger="graphmap.plausibility"):
        run = io.load_run(run_dir)
    assert run.findings == ()
    assert caplog.records == []


def test_check_run_in_memory_without_directory(clean_dir):
    run = replace(io.load_run(clean_dir), directory=None)
    same, report = check_run(run)
    assert report.findings == () and report.repairs == ()
    assert same.imu is run.imu  # nothing repaired: the arrays are not copied


# --- IMU values ------------------------------------------------------------------------------
@HYPOTHESIS
@given(t_s=st.floats(31.0, 129.0), column=st.sampled_from(["wx", "wy", "wz", "fx", "fy", "fz"]),
       magnitude=st.floats(200.0, 1e12), sign=st.sampled_from([1.0, -1.0]))
def test_isolated_garbage_sample_is_repaired_and_reported(run_dir, t_s, column, magnitude, sign):
    line = imu_line_at(t_s)
    value = sign * magnitude
    original = (run_dir / "imu.csv").read_text()
    try:
        set_cell(run_dir, "imu.csv", line, column, repr(value))
        run = io.load_run(run_dir)
    finally:
        (run_dir / "imu.csv").write_text(original)
    (finding,) = warnings_of(run, "imu-spike-repaired")
    text = str(finding)
    assert f"imu.csv:{line}: " in text and column in text
    assert plausibility._fmt(value) in text and "replaced by" in text
    i, j = line - 2, "wx wy wz fx fy fz".split().index(column)
    a = run.imu.omega_b_rad_per_s if j < 3 else run.imu.f_b_m_per_s2
    neighbours = a[[i - 1, i + 1], j % 3]
    assert min(neighbours) - 1e-9 <= a[i, j % 3] <= max(neighbours) + 1e-9  # interpolated


def test_gyro_1e9_in_one_row_is_repaired(run_dir, caplog):
    line = imu_line_at(80.0)
    set_cell(run_dir, "imu.csv", line, "wz", "1e9")
    with caplog.at_level(logging.WARNING, logger="graphmap.plausibility"):
        run = io.load_run(run_dir)
    (f,) = run.findings
    assert f.severity == "warning" and f.line == line and f.path.endswith("imu.csv")
    assert "wz = 1e+09 rad/s" in f.message
    assert np.all(np.abs(run.imu.omega_b_rad_per_s) < 1.0)
    assert any(f"imu.csv:{line}" in r.getMessage() for r in caplog.records)  # logged as well


def test_gyro_50_rad_per_s_in_one_row_is_repaired(run_dir):
    line = imu_line_at(100.0)
    set_cell(run_dir, "imu.csv", line, "wx", "50.0")
    run = io.load_run(run_dir)
    _, report = check_run(replace(run, findings=()))  # the repaired run is clean now
    assert report.findings == ()
    (f,) = run.findings
    assert f"imu.csv:{line}: wx = 50 rad/s (2865 deg/s)" in str(f)
    assert "10 rad/s" in f.message


def test_nan_is_an_error_naming_the_line(run_dir):
    line = imu_line_at(50.0)
    set_cell(run_dir, "imu.csv", line, "wy", "nan")
    err = load_error(run_dir)
    assert f"imu.csv:{line}: " in str(err) and "'wy'" in str(err) and "NaN" in str(err)


def test_nan_in_memory_is_an_error(clean_dir):
    run = io.load_run(clean_dir)
    w = run.imu.omega_b_rad_per_s.copy()
    w[500, 1] = np.inf
    with pytest.raises(InputError, match=r"imu.csv:502: column 'wy': value is not finite"):
        check_run(replace(run, imu=replace(run.imu, omega_b_rad_per_s=w)))


@HYPOTHESIS
@given(t_s=st.floats(35.0, 120.0), n=st.integers(4, 60))
def test_run_of_bad_samples_is_an_error(run_dir, t_s, n):
    first = imu_line_at(t_s)
    rows = lines(run_dir, "imu.csv")
    original = list(rows)
    for line in range(first, first + n):
        cells = rows[line - 1].split(",")
        cells[1] = "123.0"
        rows[line - 1] = ",".join(cells)
    put(run_dir, "imu.csv", rows)
    try:
        err = load_error(run_dir)
    finally:
        put(run_dir, "imu.csv", original)
    assert f"imu.csv:{first}: wx = 123 rad/s" in str(err)
    assert f"{n} consecutive samples" in str(err) and "not an isolated spike" in str(err)


def test_gyro_in_deg_per_s_is_an_error_with_a_hint(run_dir):
    rows = lines(run_dir, "imu.csv")
    out = [rows[0]]
    for r in rows[1:]:
        c = r.split(",")
        out.append(",".join([c[0]] + [repr(float(x) * 180 / np.pi) for x in c[1:4]] + c[4:]))
    put(run_dir, "imu.csv", out)
    err = load_error(run_dir)
    assert "imu.csv:" in str(err) and "deg/s? give rad/s" in str(err)


def test_swapped_gyro_and_accel_columns(run_dir):
    rows = lines(run_dir, "imu.csv")
    assert rows[0] == "t,wx,wy,wz,fx,fy,fz"
    rows[0] = "t,fx,fy,fz,wx,wy,wz"
    put(run_dir, "imu.csv", rows)
    err = load_error(run_dir)
    assert "imu.csv:1: wx..wz look like specific force (median |.| 9.79" in str(err)
    assert "columns swapped?" in str(err)


def test_accelerometer_in_g_is_an_error(run_dir):
    rows = lines(run_dir, "imu.csv")
    out = [rows[0]] + [",".join(c[:4] + [repr(float(x) / 9.80665) for x in c[4:]])
                       for c in (r.split(",") for r in rows[1:])]
    put(run_dir, "imu.csv", out)
    err = load_error(run_dir)
    assert "imu.csv: fx..fz: median |f| is 0.99" in str(err) and "in g?" in str(err)


def test_saturation_is_a_warning(run_dir):
    rows = lines(run_dir, "imu.csv")
    first = imu_line_at(70.0)
    for line in range(first, first + 15):  # wz pinned at +-300 deg/s during a turn
        cells = rows[line - 1].split(",")
        cells[3] = "5.235987755982989"
        rows[line - 1] = ",".join(cells)
    put(run_dir, "imu.csv", rows)
    run = io.load_run(run_dir)
    (f,) = warnings_of(run, "imu-saturation")
    assert f"imu.csv:{first}: wz pinned at 5.236 rad/s in 15 samples" in str(f)


# --- IMU times -----------------------------------------------------------------------------------
def _rewrite_times(d: Path, name: str, fn) -> None:
    rows = lines(d, name)
    out = [rows[0]]
    for r in rows[1:]:
        t, rest = r.split(",", 1)
        out.append(f"{fn(float(t))!r},{rest}")
    put(d, name, out)


@pytest.mark.parametrize("scale,unit,median", [(1e3, "milliseconds", "10"), (1e6, "microseconds", "1e+04"),
                                               (1e9, "nanoseconds", "1e+07")])
def test_times_in_other_units_are_an_error(run_dir, scale, unit, median):
    _rewrite_times(run_dir, "imu.csv", lambda t: t * scale)
    err = load_error(run_dir)
    assert str(err).startswith(f"{run_dir / 'imu.csv'}: column 't': IMU times look like {unit} "
                               f"(median interval {median}; expected 0.0002-0.1 s for a 10-5000 Hz IMU)")


def test_times_in_milliseconds_everywhere_are_an_error_before_any_solve(run_dir):
    for name in ("imu.csv", "odometer.csv"):
        _rewrite_times(run_dir, name, lambda t: t * 1e3)
    with pytest.raises(InputError, match="look like milliseconds"):
        io.load_run(run_dir)


def test_too_slow_imu_is_an_error(run_dir):
    rows = lines(run_dir, "imu.csv")
    put(run_dir, "imu.csv", rows[:1] + rows[1::50])  # 2 Hz
    err = load_error(run_dir)
    assert "median interval 0.5 s is implausible" in str(err)


def test_five_second_gap_while_moving_is_an_error(run_dir):
    rows = lines(run_dir, "imu.csv")
    a, b = imu_line_at(60.0), imu_line_at(65.0)
    put(run_dir, "imu.csv", rows[:a] + rows[b - 1:])  # keeps 60.00 s and 65.00 s, drops 60.01-64.99 s
    err = load_error(run_dir)
    assert f"imu.csv:{a + 1}: IMU gap of 5 s (60 -> 65 s, 499 samples missing) while the probe moves" in str(err)


@HYPOTHESIS
@given(t_s=st.floats(32.0, 125.0), missing=st.integers(60, 1000))
def test_imu_dropout_while_moving_is_an_error(run_dir, t_s, missing):
    rows = lines(run_dir, "imu.csv")
    a = imu_line_at(t_s)
    put(run_dir, "imu.csv", rows[:a] + rows[a + missing:])
    try:
        err = load_error(run_dir)
    finally:
        put(run_dir, "imu.csv", rows)
    assert f"imu.csv:{a + 1}: IMU gap of " in str(err) and f"{missing} samples missing" in str(err)
    assert "while the probe moves" in str(err)


def test_gap_while_still_is_a_warning(run_dir):
    rows = lines(run_dir, "imu.csv")
    a = imu_line_at(140.0)
    put(run_dir, "imu.csv", rows[:a] + rows[a + 300:])  # 3 s missing in the final still period
    run = io.load_run(run_dir)
    (f,) = warnings_of(run, "imu-gap-still")
    assert f"imu.csv:{a + 1}: IMU gap of 3.01 s" in str(f) and "still" in f.message


def test_small_gap_is_accepted(run_dir):
    rows = lines(run_dir, "imu.csv")
    a = imu_line_at(90.0)
    put(run_dir, "imu.csv", rows[:a] + rows[a + 20:])  # 0.21 s: below the 0.5 s limit
    assert io.load_run(run_dir).findings == ()


def test_gap_limit_is_an_option(clean_dir):
    run = io.load_run(clean_dir)
    keep = np.ones(run.imu.t_s.size, bool)
    keep[9001:9021] = False  # 0.21 s at 90 s, while moving
    imu = replace(run.imu, t_s=run.imu.t_s[keep], omega_b_rad_per_s=run.imu.omega_b_rad_per_s[keep],
                  f_b_m_per_s2=run.imu.f_b_m_per_s2[keep])
    check_run(replace(run, imu=imu))
    with pytest.raises(InputError, match="IMU gap of 0.21 s"):
        check_run(replace(run, imu=imu), PlausibilityOptions(gap_s=0.1))


def test_irregular_rate_is_a_warning(run_dir):
    rng = np.random.default_rng(0)
    rows = lines(run_dir, "imu.csv")
    t = np.array([float(r.split(",", 1)[0]) for r in rows[1:]])
    t0 = t.copy()
    t = t0 + rng.uniform(-0.002, 0.002, t.size)  # intervals within +-40 %
    put(run_dir, "imu.csv", rows[:1] + [f"{float(ti)!r},{r.split(',', 1)[1]}" for ti, r in zip(t, rows[1:])])
    run = io.load_run(run_dir)
    assert warnings_of(run, "imu-irregular") == []  # within +-50 %: not irregular
    t = t0.copy()
    t[1000::7] += 0.006  # now 2 intervals in 7 are 0.016 s and 0.004 s
    put(run_dir, "imu.csv", rows[:1] + [f"{float(ti)!r},{r.split(',', 1)[1]}" for ti, r in zip(t, rows[1:])])
    (f,) = warnings_of(io.load_run(run_dir), "imu-irregular")
    assert "irregular IMU rate" in str(f) and "imu.csv:" in str(f)


@pytest.mark.parametrize("name", ["imu.csv", "odometer.csv"])
def test_clock_jump_is_an_error(run_dir, name):
    k = imu_line_at(45.0)
    rows = lines(run_dir, name)
    out = rows[:k]
    for r in rows[k:]:
        t, rest = r.split(",", 1)
        out.append(f"{float(t) + 3600.0!r},{rest}")
    put(run_dir, name, out)
    err = load_error(run_dir)
    assert f"{name}:{k + 1}: column 't': time jumps by 3600 s (45 -> 3645)" in str(err)
    assert "clock jump?" in str(err)


@pytest.mark.parametrize("value,word", [("49.5", "goes backwards"), ("49.99", "repeats")])
def test_backward_and_repeated_times_are_errors_of_the_reader(run_dir, value, word):
    line = imu_line_at(50.0)
    set_cell(run_dir, "imu.csv", line, "t", value)
    err = load_error(run_dir)
    assert f"imu.csv:{line}: column 't' must be strictly increasing: {value} {word}" in str(err)


@HYPOTHESIS
@given(cut=st.integers(1, 60))
def test_truncated_last_line_of_imu_csv(run_dir, cut):
    text = (run_dir / "imu.csv").read_text()
    body = text.rstrip("\n")
    last_line = body.count("\n") + 1
    last = body.rsplit("\n", 1)[1]
    cut = min(cut, len(last) - 1)
    (run_dir / "imu.csv").write_text(body[:len(body) - cut] + "\n")
    try:
        try:
            run = io.load_run(run_dir)
        except InputError as err:  # fewer fields, or a number cut to '-' / '1e-'
            assert f"imu.csv:{last_line}: " in str(err)
        else:  # the cut fell inside the last number: still a valid, shorter number
            kept = last[:len(last) - cut]
            assert kept.count(",") == 6 and run.imu.t_s.size == last_line - 1
    finally:
        (run_dir / "imu.csv").write_text(text)


# --- odometer ------------------------------------------------------------------------------------------
def test_odometer_ending_60_s_before_the_imu_is_an_error(run_dir):
    rows = lines(run_dir, "odometer.csv")
    keep = rows[:imu_line_at(100.0)]  # the odometer has the IMU's rows; up to t = 100 s
    put(run_dir, "odometer.csv", keep)
    err = load_error(run_dir)
    assert f"odometer.csv:{len(keep)}: odometer data end at t = 100 s, 60 s before the IMU's (160 s)" in str(err)
    assert "the probe moves after the odometer ends" in str(err)


def test_odometer_starting_late_while_still_is_a_warning(run_dir):
    rows = lines(run_dir, "odometer.csv")
    put(run_dir, "odometer.csv", rows[:1] + rows[imu_line_at(10.0) - 1:])
    run = io.load_run(run_dir)
    (f,) = warnings_of(run, "odometer-span")
    assert "odometer.csv:2: odometer data start at t = 10 s, 10 s after the IMU's" in str(f)


def test_odometer_counter_reset_is_an_error(run_dir):
    rows = lines(run_dir, "odometer.csv")
    k = imu_line_at(90.0)
    before = int(rows[k - 2].split(",")[1])
    out = rows[:k - 1] + [f"{r.split(',')[0]},{int(r.split(',')[1]) - before}" for r in rows[k - 1:]]
    put(run_dir, "odometer.csv", out)
    err = load_error(run_dir)
    assert f"odometer.csv:{k}: column 'count': cumulative count goes backwards ({before} -> " in str(err)


def test_metres_per_pulse_in_mm_is_an_error(run_dir):
    text = (run_dir / "run.yaml").read_text()
    assert "metres_per_pulse: 0.04313" in text
    (run_dir / "run.yaml").write_text(text.replace("metres_per_pulse: 0.04313", "metres_per_pulse: 43.13"))
    line = next(i for i, s in enumerate(text.splitlines(), 1) if "metres_per_pulse" in s)
    err = load_error(run_dir)
    assert str(err).startswith(f"{run_dir / 'run.yaml'}:{line}: odometer.metres_per_pulse 43.13 gives a median "
                               "speed of ")
    speed = float(str(err).split("speed of ")[1].split(" m/s")[0])
    assert 250 < speed < 350  # 0.3 m/s x 1000
    assert "metres given in mm?" in str(err)


def test_odometer_distance_shorter_than_the_chord_is_an_error(run_dir):
    text = (run_dir / "run.yaml").read_text()
    (run_dir / "run.yaml").write_text(text.replace("metres_per_pulse: 0.04313", "metres_per_pulse: 0.01"))
    err = load_error(run_dir)
    assert "run.yaml:" in str(err) and "is shorter than 0.5 x the straight entry-exit distance 29.0" in str(err)


def test_odometer_distance_a_little_short_is_a_warning(run_dir):
    text = (run_dir / "run.yaml").read_text()
    (run_dir / "run.yaml").write_text(text.replace("metres_per_pulse: 0.04313", "metres_per_pulse: 0.035"))
    (f,) = warnings_of(io.load_run(run_dir), "odometer-chord")
    assert "run.yaml:" in str(f) and "shorter than the straight entry-exit distance" in str(f)


# --- GNSS and run.yaml against the data span -----------------------------------------------------------------
def test_stationary_s_past_the_end_is_an_error(run_dir):
    text = (run_dir / "run.yaml").read_text()
    (run_dir / "run.yaml").write_text(text.replace("[130.0, 160.0]", "[130.0, 200.0]"))
    line = next(i for i, s in enumerate(text.splitlines(), 1) if s.startswith("stationary_s"))
    err = load_error(run_dir)
    assert f"run.yaml:{line}: stationary_s[1] = [130, 200] s reaches outside the IMU's span 0-160 s" in str(err)


def test_gnss_time_outside_the_imu_span_is_an_error(run_dir):
    rows = lines(run_dir, "gnss.csv")
    header = rows[0].split(",")
    assert "t" not in header
    rows[0] += ",t"
    exit_line = next(i for i, r in enumerate(rows, 1) if r.startswith("exit,"))
    rows = [r + ("," if i > 1 else "") + ("500.0" if i == exit_line else "15.0" if i > 1 else "")
            for i, r in enumerate(rows, 1)]
    put(run_dir, "gnss.csv", rows)
    err = load_error(run_dir)
    assert f"gnss.csv:{exit_line}: GNSS fix 'exit': t = 500 s is outside the IMU's span 0-160 s" in str(err)


def test_short_runs_skip_the_span_checks_with_a_warning(clean_dir):
    run = io.load_run(clean_dir)
    n = 500  # 5 s
    imu = replace(run.imu, t_s=run.imu.t_s[:n], omega_b_rad_per_s=run.imu.omega_b_rad_per_s[:n],
                  f_b_m_per_s2=run.imu.f_b_m_per_s2[:n])
    _, report = check_run(replace(run, imu=imu))
    assert [f.check for f in report.findings] == ["short-run"]
