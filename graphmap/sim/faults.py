"""Gross errors injected into a run, for fault-injection tests and benchmarks
(``tests/test_integrity.py``, ``scripts/benchmark_integrity.py``): what a wrong fix or an
operator's mistake does to a pass that was otherwise sound."""

from __future__ import annotations

import dataclasses

import numpy as np

from graphmap.alignment import run_frame
from graphmap.rundata import Run


def shift_fix(run: Run, name: str, d_enu_m) -> Run:
    """The run with GNSS fix ``name`` moved by ``d_enu_m`` (east, north, up, metres, in
    the run's local frame)."""
    frame = run_frame(run)
    fixes = []
    for f in run.gnss:
        if f.name == name:
            p = np.asarray(frame.geodetic_to_enu(f.lat_deg, f.lon_deg, f.h_m), float).reshape(3) + d_enu_m
            lat, lon, h = frame.enu_to_geodetic(p)
            f = dataclasses.replace(f, lat_deg=float(lat), lon_deg=float(lon), h_m=float(h))
        fixes.append(f)
    return dataclasses.replace(run, gnss=tuple(fixes))
