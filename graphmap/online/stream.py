"""A run directory replayed as a live stream: time-ordered measurement events.

``events(run, stationary_s)`` yields ``ImuEvent``, ``OdometerEvent`` and
``GnssEvent`` in time order (at equal times: IMU, odometer, GNSS). A GNSS fix is
released when its occupation has happened:

- a fix with a time ``t``: at ``t``;
- ``entry`` without a time: at the middle of the first still window (the probe
  sits at the entry; the estimator needs it before the pull, which starts at the
  window's end);
- ``exit`` without a time: at the middle of the last still window - only once the
  probe has arrived and has stood there for a while (the batch ties the exit fix to
  that instant too).

``paced(events, realtime)`` releases each event no earlier than its time after the
first one, on the wall clock (``--realtime``); without ``realtime`` it is the
identity (as fast as possible).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from graphmap.alignment import occupation_time_s
from graphmap.rundata import GnssFix, Run


@dataclass(frozen=True)
class ImuEvent:
    t_s: float
    omega_b_rad_per_s: np.ndarray
    f_b_m_per_s2: np.ndarray


@dataclass(frozen=True)
class OdometerEvent:
    t_s: float
    count: int


@dataclass(frozen=True)
class GnssEvent:
    t_s: float
    fix: GnssFix


Event = ImuEvent | OdometerEvent | GnssEvent


def release_time(fix: GnssFix, stationary_s, t_first_s: float, t_last_s: float) -> float | None:
    """When the stream hands out ``fix`` (None: never - a control point without a time)."""
    if fix.t_s is not None:
        return float(fix.t_s)
    if fix.name == "exit" and len(stationary_s) < 2:
        return t_last_s  # no still window at the exit (the first one is the entry's)
    t = occupation_time_s(fix.name, stationary_s)  # as fg-batch ties an untimed entry/exit
    return t_first_s if t is None and fix.name == "entry" else t


def events(run: Run, stationary_s) -> Iterator[Event]:
    """The run's measurements in time order (see the module docstring)."""
    imu, od = run.imu, run.odometer
    t_first, t_last = float(imu.t_s[0]), float(imu.t_s[-1])
    gnss = []
    for fix in run.gnss:
        t = release_time(fix, stationary_s, t_first, t_last)
        if t is not None:
            gnss.append((t, fix))
    gnss.sort(key=lambda x: x[0])
    times = np.concatenate([imu.t_s, od.t_s, np.array([g[0] for g in gnss], float)])
    kinds = np.concatenate([np.zeros(len(imu.t_s), int), np.ones(len(od.t_s), int), np.full(len(gnss), 2)])
    index = np.concatenate([np.arange(len(imu.t_s)), np.arange(len(od.t_s)), np.arange(len(gnss))])
    order = np.lexsort((kinds, times))
    om, f, count = imu.omega_b_rad_per_s, imu.f_b_m_per_s2, od.count
    for j in order:
        kind, i = kinds[j], index[j]
        if kind == 0:
            yield ImuEvent(float(times[j]), om[i], f[i])
        elif kind == 1:
            yield OdometerEvent(float(times[j]), int(count[i]))
        else:
            yield GnssEvent(float(times[j]), gnss[i][1])


def paced(stream: Iterable[Event], realtime: bool, speed: float = 1.0,
          clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> Iterator[Event]:
    """Hold each event back until ``(t - t_first) / speed`` has passed on ``clock``."""
    if not realtime:
        yield from stream
        return
    start = None
    for ev in stream:
        if start is None:
            start = (clock(), ev.t_s)
        wait = (ev.t_s - start[1]) / speed - (clock() - start[0])
        if wait > 0:
            sleep(wait)
        yield ev
