"""RTKLIB solution files (.pos, from RTKPOST / rnx2rtkp / RTKNAVI) -> GNSS epochs.

The layout is the one RTKLIB's ``outsolheads``/``outpos`` (src/solution.c) write
for the lat/lon/height solution format with the default space separator::

    % program   : RTKPOST ver.2.4.2
    % ...
    % (lat/lon/height=WGS84/ellipsoidal,Q=1:fix,2:float,3:sbas,4:dgps,5:single,6:ppp,ns=# of satellites)
    %  GPST                  latitude(deg) longitude(deg)  height(m)   Q  ns   sdn(m)   sde(m)   sdu(m)  sdne(m)  sdeu(m)  sdun(m) age(s)  ratio
    2016/01/06 00:00:00.000   47.480948244   19.056512467   177.0515   5   5   4.9465   2.9464   8.0844   2.3532   3.9166   4.0832   0.00    0.0

Supported: time as ``yyyy/mm/dd hh:mm:ss.sss`` or ``week tow``, in GPST, UTC or
JST (the column header's first word); latitude/longitude in decimal degrees,
ellipsoidal height; optional velocity columns after ``ratio``. Rejected, with a
clear message: no column header, ECEF x/y/z or e/n/u-baseline solutions,
degree-minute-second latitude, geodetic (mean-sea-level) height, the Tokyo datum.
The columns are located by their header names, so extra columns do not matter.
Q: 1 fix, 2 float, 5 single are named; 3 SBAS, 4 DGPS, 6 PPP count as "other".
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np

from graphmap.errors import InputError
from graphmap.importers.columns import NUMBER_RE, parse_number, read_text_lines
from graphmap.importers.occupation import FIX, FLOAT, OTHER, SINGLE, Epoch
from graphmap.importers.timescales import (GPS_EPOCH, SECONDS_PER_WEEK, gpst_seconds_from_datetime,
                                          utc_to_gpst_seconds)

TIME_SYSTEMS = ("GPST", "UTC", "JST")
Q_NAMES = {1: FIX, 2: FLOAT, 5: SINGLE}
_HOW_TO = ("export latitude/longitude in degrees (RTKPOST Options > Output: Solution Format "
           "'Lat/Lon/Height', Output of Lat/Lon 'ddd.ddddddd', Height 'Ellipsoidal')")


def read_pos(path: str | Path) -> list[Epoch]:
    """All solution epochs of an RTKLIB .pos file; InputError on anything malformed."""
    path = Path(path)
    lines = read_text_lines(path)
    header: list[str] | None = None
    time_system = None
    epochs: list[Epoch] = []
    prev_t = None
    prev_line = None
    for i, text in enumerate(lines):
        line_no = i + 1
        stripped = text.strip()
        if not stripped:
            continue
        if stripped.startswith("%"):
            body = stripped[1:].strip()
            if body.startswith("(") and "lat/lon/height=" in body:
                if "/geodetic" in body:
                    raise InputError(path, line_no, "heights are geodetic (above the geoid); graphmap needs "
                                     "ellipsoidal heights: " + _HOW_TO)
                if "Tokyo" in body:
                    raise InputError(path, line_no, "Tokyo datum; graphmap needs WGS84")
            tokens = body.split()
            if tokens and tokens[0] in TIME_SYSTEMS and len(tokens) > 1:
                if epochs:
                    raise InputError(path, line_no, "column header after solution lines")
                header, time_system = _check_header(path, line_no, tokens)
            continue
        if header is None:
            raise InputError(path, line_no, "solution line before any RTKLIB column header (a '%  GPST  "
                             "latitude(deg) longitude(deg) height(m)  Q ...' line); is this a .pos file?")
        fields = stripped.split()
        if len(fields) != 2 + len(header):
            raise InputError(path, line_no, f"expected {2 + len(header)} whitespace-separated fields "
                             f"(2 for the time, {len(header)} named in the header), found {len(fields)}")
        t = _parse_time(path, line_no, fields[0], fields[1], time_system)
        if prev_t is not None and t <= prev_t:
            raise InputError(path, line_no, f"time {'goes backwards' if t < prev_t else 'repeats'} "
                             f"(after line {prev_line})")
        prev_t, prev_line = t, line_no
        val = dict(zip(header, fields[2:]))

        def num(key: str) -> float:
            return parse_number(path, line_no, val[key], key)

        lat, lon, h = num("latitude(deg)"), num("longitude(deg)"), num("height(m)")
        if not -90.0 <= lat <= 90.0:
            raise InputError(path, line_no, f"latitude {lat!r} is outside [-90, 90]")
        if not -180.0 <= lon <= 180.0:
            raise InputError(path, line_no, f"longitude {lon!r} is outside [-180, 180]")
        if not -1.0e4 <= h <= 1.0e5:
            raise InputError(path, line_no, f"height {h!r} m is not a height on the Earth")
        q_text = val["Q"]
        if not q_text.isascii() or not q_text.isdigit() or not 0 <= int(q_text) <= 6:
            raise InputError(path, line_no, f"Q: {q_text[:20]!r} is not a solution quality 0..6 "
                             "(1 fix, 2 float, 3 sbas, 4 dgps, 5 single, 6 ppp)")
        sd = None
        if all(k in val for k in ("sde(m)", "sdn(m)", "sdu(m)")):
            sd = np.array([num("sde(m)"), num("sdn(m)"), num("sdu(m)")])
            if np.any(sd < 0):
                raise InputError(path, line_no, "a standard deviation sdn/sde/sdu is negative")
        epochs.append(Epoch(line=line_no, lat_deg=lat, lon_deg=lon, h_m=h,
                            quality=Q_NAMES.get(int(q_text), OTHER), sd_enu_m=sd, t_gpst_s=t))
    if header is None:
        raise InputError(path, None, "no RTKLIB column header (a '%  GPST  latitude(deg) longitude(deg) "
                         "height(m)  Q ...' line); is this a .pos file?")
    if not epochs:
        raise InputError(path, None, "no solution lines after the header")
    return epochs


def _check_header(path: Path, line_no: int, tokens: list[str]) -> tuple[list[str], str]:
    names = tokens[1:]
    if "x-ecef(m)" in names:
        raise InputError(path, line_no, "ECEF x/y/z solutions are not supported; " + _HOW_TO)
    if "e-baseline(m)" in names:
        raise InputError(path, line_no, "e/n/u-baseline solutions are not supported; " + _HOW_TO)
    if any(n.startswith("latitude(d'") for n in names):
        raise InputError(path, line_no, "latitude/longitude in degrees-minutes-seconds are not supported; "
                         + _HOW_TO)
    missing = [k for k in ("latitude(deg)", "longitude(deg)", "height(m)", "Q") if k not in names]
    if missing:
        raise InputError(path, line_no, f"column header lacks {', '.join(missing)}; " + _HOW_TO)
    if len(set(names)) != len(names):
        raise InputError(path, line_no, "column header names a column twice")
    return names, tokens[0]


def _parse_time(path: Path, line_no: int, a: str, b: str, system: str) -> float:
    if "/" in a:
        try:
            when = _dt.datetime.strptime(f"{a} {b}", "%Y/%m/%d %H:%M:%S.%f" if "." in b else "%Y/%m/%d %H:%M:%S")
        except ValueError:
            raise InputError(path, line_no, f"time {a[:20]!r} {b[:20]!r} is not 'yyyy/mm/dd hh:mm:ss.sss'") \
                from None
        if system == "GPST":
            return gpst_seconds_from_datetime(when)
        if system == "JST":
            when = when - _dt.timedelta(hours=9)
        return utc_to_gpst_seconds(when)
    if not (a.isascii() and a.isdigit()) or not NUMBER_RE.fullmatch(b) or not 0 <= float(b) < SECONDS_PER_WEEK:
        raise InputError(path, line_no, f"time {a[:20]!r} {b[:20]!r} is neither 'yyyy/mm/dd hh:mm:ss.sss' "
                         "nor 'GPS-week seconds-of-week'")
    t = int(a) * SECONDS_PER_WEEK + float(b)
    if system == "GPST":
        return t
    try:
        utc = GPS_EPOCH + _dt.timedelta(seconds=t)
    except OverflowError:
        raise InputError(path, line_no, f"GPS week {a[:20]!r} is out of range") from None
    if system == "JST":
        utc -= _dt.timedelta(hours=9)
    return utc_to_gpst_seconds(utc)
