"""RTKLIB .pos and NMEA GGA fixtures (hand-written, real formats) import with the
expected averages and sigmas; bad GNSS files fail with file and line."""

from __future__ import annotations

import math

import numpy as np
import pytest
from import_gnss_fixtures import ENTRY_INLIER_LINES, ENTRY_POS, ENTRY_POS_BODY, EXIT_NMEA, EXIT_POS_FLOAT, \
    POS_HEADER, SINGLE_ONLY_POS

from graphmap import io as runio
from graphmap.errors import InputError
from graphmap.importers import import_nmea, import_rtklib_pos, read_nmea, read_pos
from graphmap.importers.occupation import FLOAT_SIGMA_INFLATION
from graphmap.importers.timescales import utc_to_gpst_seconds

A, E2 = 6378137.0, 6.69437999014e-3


def _reference(lat, lon, h, sd_enu):
    """Independent expected values: arithmetic mean, ENU scatter by radii of curvature,
    sigma = sqrt(std^2 + median(sd)^2)."""
    lat, lon, h = map(np.asarray, (lat, lon, h))
    phi = math.radians(lat.mean())
    w = math.sqrt(1 - E2 * math.sin(phi) ** 2)
    M, N = A * (1 - E2) / w**3, A / w  # meridian and prime-vertical radii, at height h above them
    de = np.radians(lon - lon.mean()) * (N + h.mean()) * math.cos(phi)
    dn = np.radians(lat - lat.mean()) * (M + h.mean())
    du = h - h.mean()
    scatter = np.array([np.std(x, ddof=1) for x in (de, dn, du)])
    reported = np.median(np.asarray(sd_enu), axis=0)
    return lat.mean(), lon.mean(), h.mean(), np.sqrt(scatter**2 + reported**2)


def _pos_columns(body: str, rows):
    lines = body.splitlines()
    f = [lines[i].split() for i in rows]
    return ([float(x[2]) for x in f], [float(x[3]) for x in f], [float(x[4]) for x in f],
            [[float(x[8]), float(x[7]), float(x[9])] for x in f])  # sde, sdn, sdu


def test_rtklib_entry_fixed_average_rejects_wrong_fix(tmp_path):
    (tmp_path / "entry.pos").write_text(ENTRY_POS)
    rep = import_rtklib_pos(tmp_path / "entry.pos", "entry", tmp_path / "run")
    lat, lon, h, sigma = _reference(*_pos_columns(ENTRY_POS_BODY, ENTRY_INLIER_LINES))
    assert rep.n_epochs == 10 and rep.n_fix == 7 and rep.n_float == 2 and rep.n_single == 1
    assert rep.fix_percent == pytest.approx(70.0)
    assert rep.used_quality == "fix" and rep.n_rejected == 1 and rep.n_used == 6
    assert rep.sigma_inflation == 1.0
    assert rep.fix.lat_deg == pytest.approx(lat, abs=1e-10)  # ~0.01 mm
    assert rep.fix.lon_deg == pytest.approx(lon, abs=1e-10)
    assert rep.fix.h_m == pytest.approx(h, abs=1e-6)
    np.testing.assert_allclose(rep.fix.sigma_enu_m, sigma, rtol=1e-6)
    # the design values of the fixture: scatter (2.8, 2.7, 7.1) mm, reported sd (4, 5, 10) mm
    np.testing.assert_allclose(rep.fix.sigma_enu_m, [0.00490, 0.00567, 0.01225], atol=5e-5)
    assert rep.fix.t_s is None and rep.t_tie.startswith("none")
    assert rep.t_mid_gpst_s == pytest.approx(utc_to_gpst_seconds(
        __import__("datetime").datetime(2026, 3, 14, 2, 13, 8)) - 18.0)
    fixes = _read_gnss_rows(tmp_path / "run" / "gnss.csv")
    assert list(fixes) == ["entry"]
    assert float(fixes["entry"]["lat"]) == rep.fix.lat_deg


def _read_gnss_rows(path):
    import csv
    with open(path, newline="") as fh:
        return {r["name"]: r for r in csv.DictReader(fh)}


def test_rtklib_float_fallback_inflates_sigma(tmp_path):
    (tmp_path / "exit.pos").write_text(EXIT_POS_FLOAT)
    rep = import_rtklib_pos(tmp_path / "exit.pos", "exit", tmp_path / "run")
    body = EXIT_POS_FLOAT[len(POS_HEADER):]
    lat, lon, h, sigma = _reference(*_pos_columns(body, (0, 1, 2)))
    assert rep.used_quality == "float" and rep.fix_percent == 0.0
    assert rep.sigma_inflation == FLOAT_SIGMA_INFLATION == 3.0
    assert any("no fixed epochs" in w for w in rep.warnings)
    assert rep.fix.lat_deg == pytest.approx(lat, abs=1e-10)
    np.testing.assert_allclose(rep.fix.sigma_enu_m, 3.0 * sigma, rtol=1e-6)


def test_rtklib_no_usable_epochs_is_a_clear_error(tmp_path):
    (tmp_path / "single.pos").write_text(SINGLE_ONLY_POS)
    with pytest.raises(InputError, match="no usable epochs") as exc:
        import_rtklib_pos(tmp_path / "single.pos", "exit", tmp_path / "run")
    assert exc.value.path.endswith("single.pos")
    assert not (tmp_path / "run" / "gnss.csv").exists()


def test_nmea_exit_uses_gst_sd_and_ellipsoidal_height(tmp_path):
    (tmp_path / "exit.nmea").write_text(EXIT_NMEA)
    rep = import_nmea(tmp_path / "exit.nmea", "exit", tmp_path / "run")
    assert rep.n_epochs == 9 and rep.n_fix == 5 and rep.n_float == 2 and rep.n_single == 1 and rep.n_other == 1
    assert rep.fix_percent == pytest.approx(100 * 5 / 9)
    ggas = [ln.split(",") for ln in EXIT_NMEA.splitlines() if ln.startswith("$GNGGA") and ",4," in ln]
    lat = [int(g[2][:2]) + float(g[2][2:]) / 60 for g in ggas]
    lon = [int(g[4][:3]) + float(g[4][3:]) / 60 for g in ggas]
    h = [float(g[9]) + float(g[11]) for g in ggas]  # altitude + geoid separation
    ref = _reference(lat, lon, h, [[0.005, 0.006, 0.012]] * 5)  # GST: lon sd, lat sd, alt sd
    assert rep.fix.lat_deg == pytest.approx(ref[0], abs=1e-10)
    assert rep.fix.lon_deg == pytest.approx(ref[1], abs=1e-10)
    assert rep.fix.h_m == pytest.approx(ref[2], abs=1e-6)
    assert rep.fix.h_m == pytest.approx(34.05, abs=0.01)  # 23.927 + 10.123
    np.testing.assert_allclose(rep.fix.sigma_enu_m, ref[3], rtol=1e-5)


def test_nmea_without_gst_uses_nominal_sd(tmp_path):
    from graphmap.importers.nmea import NOMINAL_SD_ENU_M
    text = "\n".join(ln for ln in EXIT_NMEA.splitlines() if "GST" not in ln) + "\n"
    (tmp_path / "exit.nmea").write_text(text)
    rep = import_nmea(tmp_path / "exit.nmea", "exit", tmp_path / "run")
    np.testing.assert_array_equal(rep.reported_sd_enu_m, NOMINAL_SD_ENU_M)
    assert np.all(rep.fix.sigma_enu_m >= NOMINAL_SD_ENU_M)


def test_gnss_rows_add_and_replace_atomically(tmp_path):
    run = tmp_path / "run"
    (tmp_path / "entry.pos").write_text(ENTRY_POS)
    (tmp_path / "exit.nmea").write_text(EXIT_NMEA)
    import_rtklib_pos(tmp_path / "entry.pos", "entry", run)
    import_nmea(tmp_path / "exit.nmea", "exit", run)
    first = (run / "gnss.csv").read_text()
    import_rtklib_pos(tmp_path / "entry.pos", "entry", run, t_s=12.5)  # replace, now with a t
    rows = _read_gnss_rows(run / "gnss.csv")
    assert list(rows) == ["entry", "exit"]
    assert rows["entry"]["t"] == "12.5" and rows["exit"]["t"] == ""
    fixes = runio.read_gnss(run / "gnss.csv")
    assert [f.name for f in fixes] == ["entry", "exit"] and fixes[0].t_s == 12.5
    # a failing import leaves the file as it was
    (tmp_path / "bad.pos").write_text(SINGLE_ONLY_POS)
    before = (run / "gnss.csv").read_text()
    with pytest.raises(InputError):
        import_rtklib_pos(tmp_path / "bad.pos", "exit", run)
    assert (run / "gnss.csv").read_text() == before != first


def test_gnss_tie_from_spec_sets_t_on_log_clock(tmp_path):
    """A spec gnss_tie (GPS time of log t = 0) puts the occupation's middle on the log clock."""
    from graphmap.importers import import_log
    spec = tmp_path / "spec.yaml"
    spec.write_text("""\
file: {delimiter: whitespace, columns: 7}
time:
  rate_hz: 200
  gnss_tie: {log_zero: "2026/03/14 02:13:00", scale: GPST}
imu:
  gyro: {unit: deg/s, axes: [{column: 6, points: backward}, {column: 7, points: right}, {column: 5, points: down}]}
  accel: {unit: m/s^2, axes: [{column: 4, points: backward}, {column: 3, points: right}, {column: 2, points: down}]}
odometer: {metres_per_pulse: 0.04313, counters: [{column: 1, bits: 16}]}
""")
    log = tmp_path / "log.txt"
    log.write_text("".join(f"{k} -9.8 0 0 0 0 0\n" for k in range(200 * 60)))  # one minute
    import_log(log, spec, tmp_path / "run")
    (tmp_path / "entry.pos").write_text(ENTRY_POS)
    rep = import_rtklib_pos(tmp_path / "entry.pos", "entry", tmp_path / "run")
    assert rep.t_tie == "spec gnss_tie"
    assert rep.fix.t_s == pytest.approx(8.0)  # inliers 02:13:05 .. 02:13:11 GPST, middle 02:13:08
    (tmp_path / "exit.nmea").write_text(EXIT_NMEA)
    rep = import_nmea(tmp_path / "exit.nmea", "exit", tmp_path / "run")
    # fixed epochs 02:15:40 .. 02:15:44 UTC = 02:15:58 .. 02:16:02 GPST: middle 180 s after log zero
    assert rep.fix.t_s == pytest.approx(180.0)
    assert any("outside the log" in w for w in rep.warnings)


# --- malformed GNSS files -------------------------------------------------------------
def _err(tmp_path, reader, text, name="x.pos"):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        reader(p)
    return exc.value


def test_pos_without_header(tmp_path):
    e = _err(tmp_path, read_pos, ENTRY_POS_BODY)
    assert e.line == 1 and "column header" in e.message


def test_pos_ecef_and_dms_and_geodetic_rejected(tmp_path):
    ecef = POS_HEADER.replace("latitude(deg) longitude(deg)  height(m)", "x-ecef(m) y-ecef(m) z-ecef(m)")
    assert "ECEF" in _err(tmp_path, read_pos, ecef).message
    dms = POS_HEADER.replace("latitude(deg) longitude(deg)", "latitude(d'\") longitude(d'\")")
    assert "degrees-minutes-seconds" in _err(tmp_path, read_pos, dms).message
    geo = POS_HEADER.replace("WGS84/ellipsoidal", "WGS84/geodetic")
    e = _err(tmp_path, read_pos, geo + ENTRY_POS_BODY)
    assert "geodetic" in e.message and e.line == 21


def test_pos_bad_lines_name_the_line(tmp_path):
    n0 = POS_HEADER.count("\n")
    lines = ENTRY_POS_BODY.splitlines()
    short = lines[:]
    short[2] = " ".join(short[2].split()[:-1])
    e = _err(tmp_path, read_pos, POS_HEADER + "\n".join(short) + "\n")
    assert e.line == n0 + 3 and "fields" in e.message
    swapped = lines[:]
    swapped[3], swapped[4] = swapped[4], swapped[3]
    e = _err(tmp_path, read_pos, POS_HEADER + "\n".join(swapped) + "\n")
    assert e.line == n0 + 5 and "backwards" in e.message
    bad_q = lines[:]
    bad_q[0] = bad_q[0].replace("   1  12", "   9  12")
    assert "quality" in _err(tmp_path, read_pos, POS_HEADER + "\n".join(bad_q) + "\n").message


def test_pos_utc_time_converts_to_gpst(tmp_path):
    utc = POS_HEADER.replace("%  GPST   ", "%  UTC    ")
    eps = read_pos(_write(tmp_path, "u.pos", utc + ENTRY_POS_BODY))
    gps = read_pos(_write(tmp_path, "g.pos", ENTRY_POS))
    assert eps[0].t_gpst_s - gps[0].t_gpst_s == 18.0  # GPS - UTC leap seconds in 2026


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_nmea_checksum_and_format_errors(tmp_path):
    lines = EXIT_NMEA.splitlines()
    bad = lines[:]
    bad[3] = bad[3][:-2] + "00"
    e = _err(tmp_path, read_nmea, "\n".join(bad) + "\n", "x.nmea")
    assert e.line == 4 and "checksum" in e.message
    no_sum = lines[:]
    no_sum[1] = no_sum[1].split("*")[0]
    assert _err(tmp_path, read_nmea, "\n".join(no_sum) + "\n", "x.nmea").line == 2
    junk = lines[:2] + ["hello"] + lines[2:]
    assert _err(tmp_path, read_nmea, "\n".join(junk) + "\n", "x.nmea").line == 3


def test_nmea_empty_geoid_separation_rejected(tmp_path):
    body = "GNGGA,021540.00,2948.1855574,N,12133.4154164,E,4,12,0.8,23.933,M,,M,1.0,0001"
    x = 0
    for ch in body:
        x ^= ord(ch)
    e = _err(tmp_path, read_nmea, f"${body}*{x:02X}\n", "x.nmea")
    assert "geoid separation" in e.message and e.line == 1


def test_reports_summarise(tmp_path):
    (tmp_path / "entry.pos").write_text(ENTRY_POS)
    text = import_rtklib_pos(tmp_path / "entry.pos", "entry", tmp_path / "run").summary()
    assert "7 fix (70.0 %)" in text and "rejected 1" in text and "4.9/5.7/12.2 mm" in text
