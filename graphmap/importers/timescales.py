"""GNSS time scales: GPS time as seconds since the GPS epoch (1980-01-06 00:00:00),
from calendar dates in GPST, UTC or JST, with the leap-second table (GPS - UTC)."""

from __future__ import annotations

import datetime as _dt

GPS_EPOCH = _dt.datetime(1980, 1, 6)
SECONDS_PER_WEEK = 604800.0

# (first UTC day with this offset, GPS - UTC in seconds)
_LEAP_SECONDS = (
    (_dt.datetime(1981, 7, 1), 1), (_dt.datetime(1982, 7, 1), 2), (_dt.datetime(1983, 7, 1), 3),
    (_dt.datetime(1985, 7, 1), 4), (_dt.datetime(1988, 1, 1), 5), (_dt.datetime(1990, 1, 1), 6),
    (_dt.datetime(1991, 1, 1), 7), (_dt.datetime(1992, 7, 1), 8), (_dt.datetime(1993, 7, 1), 9),
    (_dt.datetime(1994, 7, 1), 10), (_dt.datetime(1996, 1, 1), 11), (_dt.datetime(1997, 7, 1), 12),
    (_dt.datetime(1999, 1, 1), 13), (_dt.datetime(2006, 1, 1), 14), (_dt.datetime(2009, 1, 1), 15),
    (_dt.datetime(2012, 7, 1), 16), (_dt.datetime(2015, 7, 1), 17), (_dt.datetime(2017, 1, 1), 18),
)


def gps_minus_utc_s(utc: _dt.datetime) -> int:
    """Leap seconds GPS - UTC at a UTC instant (18 s since 2017-01-01)."""
    offset = 0
    for start, value in _LEAP_SECONDS:
        if utc >= start:
            offset = value
    return offset


def gpst_seconds_from_datetime(gpst: _dt.datetime) -> float:
    """A calendar date and time already in GPS time -> seconds since the GPS epoch."""
    return (gpst - GPS_EPOCH).total_seconds()


def utc_to_gpst_seconds(utc: _dt.datetime) -> float:
    return (utc - GPS_EPOCH).total_seconds() + gps_minus_utc_s(utc)


def gpst_seconds_to_utc(gpst_s: float) -> _dt.datetime:
    """GPS seconds -> UTC calendar time (leap table applied)."""
    approx = GPS_EPOCH + _dt.timedelta(seconds=gpst_s)
    offset = gps_minus_utc_s(approx - _dt.timedelta(seconds=gps_minus_utc_s(approx)))
    return approx - _dt.timedelta(seconds=offset)
