"""Follow a run directory while the probe's logger writes it (``graphmap online --follow``).

``RunFollower`` reads ``imu.csv``, ``odometer.csv`` and ``gnss.csv`` as they grow, as
``tail -f`` does, and ``RunFollower.events`` turns the rows into the same time-ordered
``ImuEvent`` / ``OdometerEvent`` / ``GnssEvent`` stream that ``graphmap.online.stream``
makes of a finished run; ``live_follow`` drives an ``OnlineSmoother`` with it.

The logger's side of the contract (written down in README.md, "Live view"):

- ``run.yaml`` is written first, whole (it is waited for, then read once; it
  must state ``stationary_s``: the still windows cannot be detected before the pull has
  ended, and the first one ends the alignment). ``gnss.pos_files`` are not followed.
- ``imu.csv`` and ``odometer.csv`` grow by appending lines; the header is the first line.
  A last line without its newline is a line still being written: it is waited for, not
  read as an error. A file that does not exist yet is waited for (and picked up when it
  appears). A file that shrinks or is replaced while followed is an error.
- ``gnss.csv`` may appear late and may grow or be replaced whole (``graphmap import
  rtklib-pos|nmea`` rewrite it): it is re-read whenever its size or modification time
  changes, its complete lines only. A fix is handed to the estimator when its occupation
  has happened (``graphmap.online.stream.release_time``: ``entry``/``exit`` without a
  time at the middle of the first/last still window), or at once if its row arrives
  later than that (a late exit fix; the smoother takes it in its own update). A fix that
  changes after it was handed out is ignored (with a warning).
- **End marker**: the logger creates the file ``END`` (``END_MARKER``; empty, any
  content) in the run directory when it has closed its files. Then every file is read to
  its end (an unterminated last line is then read as the last row, as ``load_run``
  does), the stream ends and the outputs are written as for a finished run.
- The stream also ends on ``stop`` (Ctrl-C on the command line) or when no file has
  grown for ``idle_timeout_s``; then an unterminated last line is dropped (with a
  warning): the logger may have been cut off in the middle of it.

Time order: an IMU row at ``t`` is released only when ``odometer.csv`` has reached ``t``
(and vice versa), so the smoother sees the same sequence as a replay (at equal times
IMU, odometer, GNSS), and the final estimate equals the replay's. One difference is
forced by the live setting: the replay's default initial heading (``OnlineOptions.heading
= "alignment"``) dead-reckons the whole pull before the first update, which a live pass
cannot; ``live_follow`` uses ``heading = "given"`` (``initial_heading_deg`` with
``heading_sigma_deg``) until the exit fix fixes the plan. Measured on the reference pipe:
final estimates 0.01 mm apart.

The growing files are read by ``graphmap.online.tail.CsvTail``.

``RunFollower.read_wall_s(t_s)`` is the wall time (``time.time``) at which the row of
time ``t_s`` was read: the live view's latency is measured from it.
"""

from __future__ import annotations

import bisect
import logging
import math
import os
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from graphmap.errors import InputError
from graphmap.geodesy import LocalFrame
from graphmap.graph.options import GraphOptions
from graphmap.io import (GNSS_CSV, IMU_COLUMNS, IMU_CSV, MARKERS_CSV, ODOMETER_COLUMNS, ODOMETER_CSV,
                         ODOMETER_OPTIONAL_COLUMNS, RUN_YAML, SIM_TRUTH_YAML, SURFACE_CSV, TRUTH_CSV,
                         TRUTH_TRAJECTORY_CSV, load_run_config, parse_sim_truth, read_gnss, read_markers,
                         read_surface, read_truth, read_truth_trajectory)
from graphmap.online.isam2 import LiveEstimate, OnlineSmoother
from graphmap.online.options import OnlineOptions
from graphmap.online.stream import Event, GnssEvent, ImuEvent, OdometerEvent, release_time
from graphmap.online.tail import CsvTail, csv_numbers
from graphmap.results import TrajectoryEstimate
from graphmap.rundata import GnssFix, ImuData, OdometerData, Run

__all__ = ["END_MARKER", "DEFAULT_POLL_S", "FollowOptions", "FollowResult", "FollowUpdate", "RunFollower", "live_follow"]

log = logging.getLogger(__name__)

END_MARKER = "END"
"""File the logger creates in the run directory when the pass is over."""
DEFAULT_POLL_S = 0.02
"""How often the files are looked at [s] (a part of the live view's latency)."""
LAG_WARNING_S = 5.0
"""Warn when one sensor file is this far behind the other [s of data]."""

ENDED_BY_MARKER = "end marker"
ENDED_BY_IDLE = "idle timeout"
ENDED_BY_STOP = "stopped"


@dataclass(frozen=True)
class FollowOptions:
    """How a run directory is followed."""

    poll_s: float = DEFAULT_POLL_S
    """Interval between looks at the files [s]."""
    idle_timeout_s: float | None = None
    """End the stream when no file has grown for this long [s] (None: wait for the end marker or a stop)."""
    end_marker: str = END_MARKER
    """Name of the file whose appearance in the run directory ends the pass."""

    def __post_init__(self) -> None:
        if not self.poll_s > 0:
            raise ValueError("poll_s must be positive")
        if self.idle_timeout_s is not None and not self.idle_timeout_s > 0:
            raise ValueError("idle_timeout_s must be positive")
        if not self.end_marker or os.sep in self.end_marker:
            raise ValueError(f"end_marker must be a file name, not {self.end_marker!r}")


def _check_increasing(path: Path, line: int, t: float, times: list[float]) -> None:
    """A row's time must come after the previous row's (as graphmap.io checks a whole file)."""
    if times and not t > times[-1]:
        raise InputError(path, line, f"column 't' must be strictly increasing: {t!r} "
                                     f"{'repeats' if t == times[-1] else 'goes backwards'} after {times[-1]!r}")


class RunFollower:
    """The growing files of one run directory (see the module docstring).

    ``poll()`` reads what is new; ``events(stationary_s)`` is the time-ordered stream
    (it polls, sleeping ``options.poll_s`` between looks, until the end marker, ``stop``
    or the idle timeout); afterwards ``run()`` is the followed data as a ``Run`` and
    ``ended_by`` says why the stream ended."""

    def __init__(self, run_dir: str | Path, options: FollowOptions | None = None,
                 stop: threading.Event | None = None, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, wall: Callable[[], float] = time.time):
        self.directory = d = Path(run_dir)
        self.options = options or FollowOptions()
        self._stop = stop or threading.Event()
        self._clock, self._sleep, self._wall = clock, sleep, wall
        self._wait_for_start()
        self.config = load_run_config(d / RUN_YAML)
        if self.config.gnss.pos_files:
            raise InputError(d / RUN_YAML, None, "gnss.pos_files cannot be followed: give the fixes as gnss.csv "
                                                 "rows (graphmap import rtklib-pos adds them)")
        self._R = np.asarray(self.config.imu.R_body_from_sensor, float)
        self._imu = CsvTail(d / IMU_CSV, IMU_COLUMNS)
        self._odo = CsvTail(d / ODOMETER_CSV, ODOMETER_COLUMNS, ODOMETER_OPTIONAL_COLUMNS)
        self._gnss_path = d / GNSS_CSV
        self._gnss_stat = None
        # everything read, in file order
        self.imu_t: list[float] = []
        self.imu_omega_b: list[np.ndarray] = []
        self.imu_f_b: list[np.ndarray] = []
        self.odo_t: list[float] = []
        self.odo_count: list[int] = []
        self.odo_count2: list[int] = []
        self.fixes: dict[str, GnssFix] = {}
        self._imu_q: deque[ImuEvent] = deque()
        self._odo_q: deque[OdometerEvent] = deque()
        self._read_t: list[float] = []  # newest row time of each poll that read IMU rows ...
        self._read_wall: list[float] = []  # ... and the wall time of that poll
        self._last_growth = clock()
        self.ended_by: str | None = None

    def _wait_for_start(self) -> None:
        """Wait until the logger has created the run directory and its run.yaml (the
        operator may start following first); the idle timeout and ``stop`` apply."""
        d, t0, said = self.directory, self._clock(), False
        while not (d / RUN_YAML).is_file():
            if d.exists() and not d.is_dir():
                raise InputError(d, None, "not a directory")
            idle = self.options.idle_timeout_s
            if self._stop.is_set() or (idle is not None and self._clock() - t0 > idle):
                raise InputError(d / RUN_YAML, None, "did not appear: nothing to follow")
            if not said:
                log.info("waiting for %s to appear", d / RUN_YAML)
                said = True
            self._sleep(self.options.poll_s)

    # --- reading ----------------------------------------------------------------------
    def _imu_rows_fast(self, rows) -> bool:
        """The common case in one numpy pass: every row well-formed, times increasing
        (False: leave it to the row-by-row path, which names the bad line)."""
        cols = self._imu.columns
        if cols != list(IMU_COLUMNS) or any(len(f) != len(cols) for _, f in rows):
            return False
        try:
            a = np.array([f for _, f in rows], dtype=float)
        except ValueError:
            return False
        t = a[:, 0]
        if not np.isfinite(a).all() or np.any(np.diff(t) <= 0) or (self.imu_t and not t[0] > self.imu_t[-1]):
            return False
        omega = a[:, 1:4] @ self._R.T
        f = a[:, 4:7] @ self._R.T
        tl = t.tolist()
        om, fl = list(omega), list(f)
        self.imu_t.extend(tl)
        self.imu_omega_b.extend(om)
        self.imu_f_b.extend(fl)
        self._imu_q.extend(ImuEvent(ti, oi, fi) for ti, oi, fi in zip(tl, om, fl))
        return True

    def poll(self, final: bool = False) -> bool:
        """Read what the files gained; True if anything did."""
        grew = False
        now_wall = self._wall()
        rows = self._imu.poll(final)
        if rows and self._imu_rows_fast(rows):
            rows, grew = [], True
        for line, fields in rows:
            c = csv_numbers(self._imu.path, line, fields, self._imu.columns)
            t = c["t"]
            _check_increasing(self._imu.path, line, t, self.imu_t)
            omega = self._R @ np.array([c["wx"], c["wy"], c["wz"]])
            f = self._R @ np.array([c["fx"], c["fy"], c["fz"]])
            self.imu_t.append(t)
            self.imu_omega_b.append(omega)
            self.imu_f_b.append(f)
            self._imu_q.append(ImuEvent(t, omega, f))
            grew = True
        if grew:
            self._read_t.append(self.imu_t[-1])
            self._read_wall.append(now_wall)
        for line, fields in self._odo.poll(final):
            c = csv_numbers(self._odo.path, line, fields, self._odo.columns)
            t = c["t"]
            _check_increasing(self._odo.path, line, t, self.odo_t)
            counts = []
            for key in ("count", "count2"):
                if key not in c:
                    continue
                v = c[key]
                if v != round(v) or abs(v) > 2.0**53:
                    raise InputError(self._odo.path, line, f"column {key!r}: pulse count {v!r} is not an integer")
                prev = (self.odo_count if key == "count" else self.odo_count2)
                if prev and v < prev[-1]:
                    raise InputError(self._odo.path, line, f"column {key!r}: cumulative count goes backwards "
                                                           f"({prev[-1]:.0f} -> {v:.0f})")
                counts.append(int(v))
            self.odo_t.append(t)
            self.odo_count.append(counts[0])
            if len(counts) > 1:
                self.odo_count2.append(counts[1])
            self._odo_q.append(OdometerEvent(t, counts[0]))
            grew = True
        grew = self._poll_gnss() or grew
        if grew:
            self._last_growth = self._clock()
        return grew

    def _poll_gnss(self) -> bool:
        """Re-read gnss.csv (its complete lines) if it changed; True if a fix is new or changed."""
        try:
            st = os.stat(self._gnss_path)
        except FileNotFoundError:
            return False
        key = (st.st_ino, st.st_size, st.st_mtime_ns)
        if key == self._gnss_stat:
            return False
        self._gnss_stat = key
        try:
            data = self._gnss_path.read_bytes()
        except OSError as exc:
            raise InputError(self._gnss_path, None, f"cannot read: {exc}") from None
        complete = data[:data.rfind(b"\n") + 1] if b"\n" in data else b""
        if not complete:
            return False
        with tempfile.TemporaryDirectory(prefix="graphmap-follow-") as tmp:
            p = Path(tmp) / GNSS_CSV
            p.write_bytes(complete)
            try:
                fixes = read_gnss(p, require_ends=False)
            except InputError as exc:
                raise InputError(self._gnss_path, exc.line, exc.message) from None
        changed = False
        for fix in fixes:
            old = self.fixes.get(fix.name)
            if old is None or not _same_fix(old, fix):
                self.fixes[fix.name] = fix
                changed = True
        return changed

    def read_wall_s(self, t_s: float) -> float | None:
        """Wall time (``time.time``) at which the IMU row of time ``t_s`` had been read
        (None: not read yet)."""
        i = bisect.bisect_left(self._read_t, t_s - 1e-9)
        return self._read_wall[i] if i < len(self._read_wall) else None

    def fixes_received(self) -> tuple[str, ...]:
        """Names of the fixes read so far."""
        return tuple(self.fixes)

    # --- the stream ----------------------------------------------------------------------
    def _ended(self) -> str | None:
        if self._stop.is_set():
            return ENDED_BY_STOP
        if (self.directory / self.options.end_marker).exists():
            return ENDED_BY_MARKER
        idle = self.options.idle_timeout_s
        if idle is not None and self._clock() - self._last_growth > idle:
            return ENDED_BY_IDLE
        return None

    def events(self, stationary_s) -> Iterator[Event]:
        """The followed measurements in time order, until the stream ends (module docstring)."""
        released: set[str] = set()
        handed: dict[str, GnssFix] = {}
        t_now = -math.inf  # time of the newest event handed out
        lag_warned = False
        ended = None
        while True:
            if ended is None:
                ended = self._ended()
                if ended == ENDED_BY_MARKER:
                    self.poll(final=True)
                elif ended is not None:
                    self._imu.drop_unterminated()
                    self._odo.drop_unterminated()
                grew = self.poll() if ended is None else False
            else:
                grew = False
            # fixes whose occupation has happened, ordered by release time
            due = []
            t_first = self.imu_t[0] if self.imu_t else 0.0
            for name, fix in self.fixes.items():
                if name in released:
                    if not _same_fix(handed[name], fix):
                        log.warning("%s: fix %r changed after it was used; the change is ignored",
                                    self._gnss_path, name)
                        handed[name] = fix
                    continue
                rt = release_time(fix, stationary_s, t_first, math.inf)
                if rt is not None:
                    due.append((rt, name, fix))
            due.sort(key=lambda x: x[0])
            # late fixes first: their occupation is behind the stream
            for rt, name, fix in [x for x in due if x[0] <= t_now]:
                released.add(name)
                handed[name] = fix
                yield GnssEvent(t_now, fix)
            due = [x for x in due if x[0] > t_now]
            while True:
                heads = []
                if self._imu_q:
                    heads.append((self._imu_q[0].t_s, 0))
                if self._odo_q:
                    heads.append((self._odo_q[0].t_s, 1))
                if not heads:
                    break
                t, kind = min(heads)
                if ended is None:
                    other = self.odo_t if kind == 0 else self.imu_t
                    q_other = self._odo_q if kind == 0 else self._imu_q
                    if not q_other and (not other or other[-1] < t):
                        if not lag_warned and (not other and t - t_first > LAG_WARNING_S
                                               or other and t - other[-1] > LAG_WARNING_S):
                            log.warning("waiting for %s: it is %.0f s behind %s", ODOMETER_CSV if kind == 0
                                        else IMU_CSV, t - (other[-1] if other else t_first),
                                        IMU_CSV if kind == 0 else ODOMETER_CSV)
                            lag_warned = True
                        break
                while due and due[0][0] < t:
                    rt, name, fix = due.pop(0)
                    released.add(name)
                    handed[name] = fix
                    yield GnssEvent(rt, fix)
                ev = self._imu_q.popleft() if kind == 0 else self._odo_q.popleft()
                t_now = ev.t_s
                yield ev
            if ended is not None:
                t_last = self.imu_t[-1] if self.imu_t else 0.0
                for rt, name, fix in sorted(((rt if math.isfinite(rt) else t_last), name, fix)
                                            for rt, name, fix in due):
                    released.add(name)
                    yield GnssEvent(max(rt, t_now), fix)
                self.ended_by = ended
                self._imu.close()
                self._odo.close()
                log.info("followed %s to its end (%s): %d IMU rows, %d odometer rows, fixes %s", self.directory,
                         ended, len(self.imu_t), len(self.odo_t), ", ".join(self.fixes) or "none")
                return
            if not grew:
                self._sleep(self.options.poll_s)

    # --- afterwards ------------------------------------------------------------------------
    def run(self) -> Run:
        """The followed data as a Run (the optional files - markers, truth, ... - as
        ``load_run`` reads them), checked as ``load_run`` checks a run."""
        d = self.directory
        if len(self.imu_t) < 2 or len(self.odo_t) < 2:
            raise InputError(d / (IMU_CSV if len(self.imu_t) < 2 else ODOMETER_CSV), None,
                             "needs at least 2 data rows; the stream ended before them")
        imu = ImuData(t_s=np.array(self.imu_t), omega_b_rad_per_s=np.array(self.imu_omega_b),
                      f_b_m_per_s2=np.array(self.imu_f_b))
        odo = OdometerData(t_s=np.array(self.odo_t), count=np.array(self.odo_count, dtype=np.int64),
                           count2=np.array(self.odo_count2, dtype=np.int64) if self.odo_count2 else None)
        opt = {}
        if (d / MARKERS_CSV).exists():
            opt["markers"] = read_markers(d / MARKERS_CSV)
        if (d / TRUTH_CSV).exists():
            opt["truth"] = read_truth(d / TRUTH_CSV)
        if (d / TRUTH_TRAJECTORY_CSV).exists():
            opt["truth_trajectory"] = read_truth_trajectory(d / TRUTH_TRAJECTORY_CSV)
        if (d / SIM_TRUTH_YAML).exists():
            opt["sim_truth"] = parse_sim_truth((d / SIM_TRUTH_YAML).read_text(encoding="utf-8-sig"),
                                               d / SIM_TRUTH_YAML)
        if (d / SURFACE_CSV).exists():
            opt["surface"] = read_surface(d / SURFACE_CSV)
        config = self.config
        t1 = float(imu.t_s[-1])
        windows = config.stationary_s
        if windows and any(b > t1 for _, b in windows):  # a pass cut short: the still windows it reached
            kept = tuple((a, min(b, t1)) for a, b in windows if a < t1)
            log.warning("the followed data end at %.1f s: still windows %s used as %s for the outputs", t1,
                        list(windows), list(kept))
            config = replace(config, stationary_s=kept)
        run = Run(config=config, imu=imu, odometer=odo, gnss=tuple(self.fixes.values()), directory=d, **opt)
        from graphmap.plausibility import check_run
        return check_run(run)[0]


def _same_fix(a: GnssFix, b: GnssFix) -> bool:
    return (a.lat_deg, a.lon_deg, a.h_m, a.t_s, a.chainage_m) == (b.lat_deg, b.lon_deg, b.h_m, b.t_s, b.chainage_m) \
        and np.array_equal(a.sigma_enu_m, b.sigma_enu_m)


@dataclass(frozen=True)
class FollowResult:
    """A followed pass: the final estimate, every live estimate, online.csv's text, the
    followed data as a Run (for the outputs) and why the stream ended."""

    estimate: TrajectoryEstimate
    history: tuple[LiveEstimate, ...]
    csv_text: str
    run: Run
    ended_by: str
    options: OnlineOptions  # the options in force (heading "given" where "alignment" was asked for)


def _frame(follower: RunFollower) -> LocalFrame | None:
    """The run's local frame as ``graphmap.alignment.run_frame`` makes it: run.yaml's site,
    else the entry fix (None while it has not arrived)."""
    site = follower.config.site
    if site is not None:
        return LocalFrame(site.origin_lat_deg, site.origin_lon_deg, site.origin_h_m)
    entry = follower.fixes.get("entry")
    return None if entry is None else LocalFrame(entry.lat_deg, entry.lon_deg, entry.h_m)


@dataclass(frozen=True)
class FollowUpdate:
    """A live estimate of a followed pass, with what the live view shows beside it."""

    live: LiveEstimate
    latency_s: float | None  # wall time from reading the keyframe's IMU row to this estimate
    fixes_received: tuple[str, ...]  # names of the fixes read so far (in the graph or not yet)


def live_follow(follower: RunFollower, options: OnlineOptions | None = None,
                graph_options: GraphOptions | None = None,
                progress: Callable[[LiveEstimate], None] | None = None,
                on_update: Callable[[FollowUpdate], None] | None = None) -> FollowResult:
    """Drive an OnlineSmoother with the followed stream until it ends; then the final
    estimate with its verdict, as ``graphmap.online.live_replay`` returns it (writes
    nothing). ``progress(live)`` and ``on_update(FollowUpdate)`` after every update."""
    from graphmap.online import _with_quality, _with_runtime, apply_event, online_csv

    options = options or OnlineOptions()
    if options.heading == "alignment":
        log.info("following a live pass: the initial heading is online.initial_heading_deg %.1f deg "
                 "(sigma %.0f deg) until the exit fix (the coarse alignment needs the whole pull)",
                 options.initial_heading_deg, options.heading_sigma_deg)
        options = replace(options, heading="given")
    windows = follower.config.stationary_s
    if not windows:
        raise InputError(follower.directory / RUN_YAML, None, "--follow needs stationary_s (the still windows "
                         "at the entry and the exit): they cannot be detected before the pull has ended")
    t0 = time.perf_counter()
    sm: OnlineSmoother | None = None
    waiting: list[Event] = []

    def feed(ev: Event) -> None:
        live = apply_event(sm, ev)
        if live is not None:
            report(live)

    def report(live: LiveEstimate) -> None:
        if progress is not None:
            progress(live)
        if on_update is not None:
            read = follower.read_wall_s(live.t_s)
            on_update(FollowUpdate(live, None if read is None else time.time() - read, follower.fixes_received()))

    for ev in follower.events(windows):
        if sm is None:
            frame = _frame(follower)
            if frame is None:
                waiting.append(ev)
                continue
            sm = OnlineSmoother(follower.config, frame, windows, options, graph_options)
            for w in waiting:
                feed(w)
            waiting.clear()
        feed(ev)
    if sm is None:
        raise InputError(follower.directory / GNSS_CSV, None, "the stream ended before the entry fix arrived "
                         "(run.yaml has no site to place the frame)")
    n_before = len(sm.history)
    sm.finish()
    if len(sm.history) > n_before:
        report(sm.history[-1])
    run = follower.run()
    est = _with_quality(sm, sm.final_estimate())
    est = _with_runtime(est, time.perf_counter() - t0)
    return FollowResult(est, sm.history, online_csv(sm.history), run, follower.ended_by or ENDED_BY_STOP, options)
