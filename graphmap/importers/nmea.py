"""NMEA 0183 logs -> GNSS epochs, from GGA sentences (any talker: GP, GN, GL, ...).

* Every non-blank line must be a sentence ``$<talker><type>,...*hh``; the checksum
  (XOR of the characters between ``$`` and ``*``) is verified on every sentence,
  also those graphmap does not use.
* GGA quality: 4 RTK fixed, 5 RTK float, 1 single (2 DGPS, 3 PPS, 6 dead
  reckoning ... count as "other"; 0 invalid epochs are counted, not read).
* Height = altitude above mean sea level + geoid separation: the ellipsoidal
  height graphmap needs. An empty geoid separation is an error.
* GGA carries no standard deviation. A GST sentence with the same time supplies
  it (latitude/longitude/altitude sd); otherwise the nominal RTK sd
  ``NOMINAL_SD_ENU_M`` (1 cm horizontal, 2 cm vertical) stands in.
* GGA time is UTC time of day; the date comes from RMC or ZDA sentences when the
  log has them (needed only to tie the occupation to a GPS-time offset).
"""

from __future__ import annotations

import datetime as _dt
import re
from pathlib import Path

import numpy as np

from graphmap.errors import InputError
from graphmap.importers.columns import parse_number, read_text_lines
from graphmap.importers.occupation import FIX, FLOAT, OTHER, SINGLE, Epoch
from graphmap.importers.timescales import utc_to_gpst_seconds

NOMINAL_SD_ENU_M = np.array([0.01, 0.01, 0.02])
GGA_QUALITY = {4: FIX, 5: FLOAT, 1: SINGLE}
_SENTENCE = re.compile(r"\$([A-Z0-9]{2,6}),([\x20-\x7e]*)\*([0-9A-Fa-f]{2})", re.ASCII)
_TIME = re.compile(r"([0-9]{2})([0-9]{2})([0-9]{2}(?:\.[0-9]+)?)", re.ASCII)


def _checksum(body: str) -> int:
    x = 0
    for ch in body:
        x ^= ord(ch)
    return x


def _tod(path: Path, line_no: int, text: str) -> float:
    m = _TIME.fullmatch(text)
    if not m or int(m.group(1)) > 23 or int(m.group(2)) > 59 or float(m.group(3)) >= 61:
        raise InputError(path, line_no, f"time {text[:20]!r} is not hhmmss.ss")
    return int(m.group(1)) * 3600 + int(m.group(2)) * 60 + float(m.group(3))


def _angle(path: Path, line_no: int, text: str, hemi: str, what: str, pos: str, neg: str, limit: float) -> float:
    v = parse_number(path, line_no, text, what)
    deg = np.floor(v / 100.0)
    minutes = v - 100.0 * deg
    if v < 0 or minutes >= 60.0:
        raise InputError(path, line_no, f"{what}: {text[:20]!r} is not (d)ddmm.mmmm")
    if hemi not in (pos, neg):
        raise InputError(path, line_no, f"{what}: hemisphere {hemi[:5]!r} is not {pos} or {neg}")
    value = (deg + minutes / 60.0) * (1.0 if hemi == pos else -1.0)
    if abs(value) > limit:
        raise InputError(path, line_no, f"{what}: {value:.6f} deg is outside [-{limit:g}, {limit:g}]")
    return float(value)


def read_nmea(path: str | Path) -> list[Epoch]:
    """All GGA epochs of an NMEA log; InputError on any malformed line or bad checksum."""
    path = Path(path)
    sentences: list[tuple[int, str, list[str]]] = []
    for i, text in enumerate(read_text_lines(path)):
        line_no = i + 1
        s = text.strip()
        if not s:
            continue
        m = _SENTENCE.fullmatch(s)
        if not m:
            raise InputError(path, line_no, "not an NMEA sentence ('$TTSSS,field,...*hh' with a checksum)")
        body = s[1:s.rindex("*")]
        if _checksum(body) != int(m.group(3), 16):
            raise InputError(path, line_no, f"checksum mismatch: the sentence says {m.group(3).upper()}, its "
                             f"characters give {_checksum(body):02X}")
        sentences.append((line_no, m.group(1), m.group(2).split(",")))

    gst: dict[str, np.ndarray] = {}
    dates: list[tuple[int, str, _dt.date]] = []  # (line, time string, date)
    for line_no, kind, f in sentences:
        typ = kind[-3:]
        if typ == "GST":
            if len(f) < 8:
                raise InputError(path, line_no, f"GST: expected 8 fields, found {len(f)}")
            if f[5] and f[6] and f[7]:
                sd_lat = parse_number(path, line_no, f[5], "GST latitude sd")
                sd_lon = parse_number(path, line_no, f[6], "GST longitude sd")
                sd_alt = parse_number(path, line_no, f[7], "GST altitude sd")
                gst[f[0]] = np.array([sd_lon, sd_lat, sd_alt])
        elif typ == "RMC" and len(f) >= 9 and f[8]:
            d = f[8]
            if len(d) != 6 or not (d.isascii() and d.isdigit()):
                raise InputError(path, line_no, f"RMC date {d[:10]!r} is not ddmmyy")
            try:
                day = _dt.date(2000 + int(d[4:6]) if int(d[4:6]) < 80 else 1900 + int(d[4:6]), int(d[2:4]),
                               int(d[0:2]))
            except ValueError:
                raise InputError(path, line_no, f"RMC date {d[:10]!r} is not ddmmyy") from None
            dates.append((line_no, f[0], day))
        elif typ == "ZDA" and len(f) >= 4 and f[1] and f[2] and f[3]:
            if not all(x.isascii() and x.isdigit() for x in f[1:4]):
                raise InputError(path, line_no, "ZDA date fields are not day, month, year")
            try:
                day = _dt.date(int(f[3]), int(f[2]), int(f[1]))
            except ValueError:
                raise InputError(path, line_no, "ZDA date fields are not day, month, year") from None
            dates.append((line_no, f[0], day))
    date_at_time = {tstr: day for _, tstr, day in dates}

    epochs: list[Epoch] = []
    prev: tuple[float, int] | None = None
    for line_no, kind, f in sentences:
        if kind[-3:] != "GGA":
            continue
        if len(f) < 12:
            raise InputError(path, line_no, f"GGA: expected at least 12 fields, found {len(f)}")
        tod = _tod(path, line_no, f[0])
        q_text = f[5]
        if not (q_text.isascii() and q_text.isdigit()) or int(q_text) > 9:
            raise InputError(path, line_no, f"GGA quality {q_text[:10]!r} is not 0..9")
        q = int(q_text)
        if q == 0:
            epochs.append(Epoch(line=line_no, lat_deg=np.nan, lon_deg=np.nan, h_m=np.nan, quality=OTHER,
                                sd_enu_m=None, t_gpst_s=None, tod_utc_s=tod))
            continue
        lat = _angle(path, line_no, f[1], f[2], "GGA latitude", "N", "S", 90.0)
        lon = _angle(path, line_no, f[3], f[4], "GGA longitude", "E", "W", 180.0)
        if f[9] != "M" or f[11] != "M":
            raise InputError(path, line_no, "GGA altitude and geoid separation must be in metres ('M')")
        alt = parse_number(path, line_no, f[8], "GGA altitude")
        if f[10] == "":
            raise InputError(path, line_no, "GGA geoid separation is empty: the ellipsoidal height "
                             "(altitude + separation) cannot be formed")
        sep = parse_number(path, line_no, f[10], "GGA geoid separation")
        if not -1.0e4 <= alt + sep <= 1.0e5:
            raise InputError(path, line_no, f"GGA height {alt + sep!r} m is not a height on the Earth")
        day = date_at_time.get(f[0])
        if day is None:
            earlier = [d for ln, _, d in dates if ln < line_no]
            day = earlier[-1] if earlier else None
        t_gpst = None
        if day is not None:
            t_gpst = utc_to_gpst_seconds(_dt.datetime.combine(day, _dt.time()) + _dt.timedelta(seconds=tod))
        key = t_gpst if t_gpst is not None else tod
        if prev is not None and key <= prev[0] and not (t_gpst is None and prev[0] - key > 43200.0):
            raise InputError(path, line_no, f"time {'repeats' if key == prev[0] else 'goes backwards'} "
                             f"(after the GGA on line {prev[1]})")
        prev = (key, line_no)
        epochs.append(Epoch(line=line_no, lat_deg=lat, lon_deg=lon, h_m=alt + sep,
                            quality=GGA_QUALITY.get(q, OTHER), sd_enu_m=gst.get(f[0]), t_gpst_s=t_gpst,
                            tod_utc_s=tod))
    if not epochs:
        raise InputError(path, None, "no GGA sentences")
    return epochs
