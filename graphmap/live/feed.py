"""What the live page shows, as messages (``LiveFeed``): one per keyframe update, the
status, and the final estimate. Pure Python: no web server, no asyncio (the server in
``graphmap.live.server`` listens to a feed and pushes its messages to the browsers).

Messages are JSON objects with a ``type`` and a sequence number ``seq``:

``point``   one live estimate (``LivePoint``): time [s], chainage [m], ENU position [m],
            1-sigma [m], speed [m/s], the robust odometer weights, update time and
            latency [ms], and the plan's +-2-sigma band edges (the track offset across
            its direction by twice the horizontal sigma across it; none where the live
            estimate jumped, e.g. when the exit fix turned the plan) [m]
``status``  fixes received and in the graph, the slip alarm, the provisional verdict
``final``   the final estimate after the stream (its track at about 1 Hz with its
            sigma), the integrity verdict and its reasons, where the outputs went

A new subscriber first gets ``snapshot()`` (every point so far, the status, the
final message if any) and then the messages after the snapshot's ``seq``.

The slip alarm: the newest odometer increment's robust weight below
``SLIP_WEIGHT`` (the robust kernel is rejecting what the wheel says, as a slipping
wheel makes it); ``recent_slip``: the lowest weight of the last
``OnlineOptions.weight_window_s`` below it.

The provisional verdict (before the final integrity verdict of
``graphmap.integrity``) is a quick look, not a test: ``pending`` until the exit fix is
in (the plan rests on dead reckoning from the entry), then ``on target`` /
``acceptable`` / ``poor`` by the largest horizontal 1-sigma against
``SIGMA_TARGET_M`` / ``SIGMA_ACCEPTABLE_M`` (the Mapping the Underworld 10 cm
requirement; 30 cm acceptable), with the seconds of rejected odometer increments.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["LiveFeed", "LivePoint", "SIGMA_ACCEPTABLE_M", "SIGMA_TARGET_M", "SLIP_WEIGHT"]

SLIP_WEIGHT = 0.5
SIGMA_TARGET_M = 0.10
SIGMA_ACCEPTABLE_M = 0.30
FINAL_POINTS_MAX = 2000
MIN_STEP_M = 0.05  # a shorter step of the live estimate keeps the direction of the one before
JUMP_M = 0.5  # a step of the live estimate longer than this and than 3x speed x time has no band edge


def _f(x) -> float | None:
    """A JSON-safe float (NaN/inf -> None)."""
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class LivePoint:
    """One live estimate as the page draws it (units in the names)."""

    t_s: float
    keyframe: int
    chainage_m: float
    e_m: float
    n_m: float
    u_m: float
    sigma_e_m: float | None
    sigma_n_m: float | None
    sigma_u_m: float | None
    sigma_h_m: float | None
    speed_m_per_s: float
    robust_weight: float | None
    robust_weight_min: float | None
    update_ms: float
    latency_ms: float | None
    band_left_en_m: tuple[float, float] | None
    band_right_en_m: tuple[float, float] | None
    gnss: tuple[str, ...]


class LiveFeed:
    """The live view's state and its listeners (thread-safe: published from the
    estimator's thread, read from the server's)."""

    def __init__(self, run_name: str, mode: str):
        self.run_name = run_name
        self.mode = mode  # "replay" or "follow"
        self._lock = threading.Lock()
        self._seq = 0
        self._points: list[LivePoint] = []
        self._status: dict = {"type": "status", "run": run_name, "mode": mode, "fixes_received": [],
                              "fixes_in_graph": [], "slip": False, "recent_slip": False, "rejected_s": 0.0,
                              "verdict_so_far": "pending: waiting for data", "level": "pending",
                              "ended": False, "message": ""}
        self._final: dict | None = None
        self._across = None  # unit vector across the direction of travel (the plan's band)
        self._listeners: dict[int, Callable[[dict], None]] = {}
        self._next_id = 0

    # --- listeners ------------------------------------------------------------------------
    def add_listener(self, callback: Callable[[dict], None]) -> int:
        """Call ``callback(message)`` for every message from now on; returns a token."""
        with self._lock:
            self._next_id += 1
            self._listeners[self._next_id] = callback
            return self._next_id

    def remove_listener(self, token: int) -> None:
        with self._lock:
            self._listeners.pop(token, None)

    def _emit(self, msg: dict) -> None:
        """Under the lock: number the message and hand it to every listener."""
        self._seq += 1
        msg["seq"] = self._seq
        for cb in list(self._listeners.values()):
            cb(msg)

    def snapshot(self) -> dict:
        """Everything so far: ``{"type": "snapshot", "seq", "points", "status", "final"}``."""
        with self._lock:
            return {"type": "snapshot", "seq": self._seq, "run": self.run_name, "mode": self.mode,
                    "points": [asdict(p) for p in self._points], "status": dict(self._status),
                    "final": self._final}

    @property
    def points(self) -> tuple[LivePoint, ...]:
        with self._lock:
            return tuple(self._points)

    # --- publishing ---------------------------------------------------------------------------
    def publish(self, live, latency_s: float | None = None, fixes_received=None) -> LivePoint:
        """A live estimate (``graphmap.online.LiveEstimate``); ``latency_s``: from the
        newest row it includes to now (default: its update time); ``fixes_received``:
        names of the fixes read so far (default: those in the graph)."""
        p = np.asarray(live.p_n_m, float)
        sig = np.asarray(live.sigma_p_n_m, float)
        with self._lock:
            left = right = None
            sigma_h = _f(np.hypot(sig[0], sig[1]))
            if self._points:
                q = self._points[-1]
                d = np.array([p[0] - q.e_m, p[1] - q.n_m])
                nd = float(np.hypot(*d))
                # a jump of the live estimate (a GNSS fix turned the plan) is no direction of travel
                travel = float(np.linalg.norm(live.v_n_m_per_s[:2])) * max(float(live.t_s) - q.t_s, 0.0)
                across = None
                if MIN_STEP_M <= nd <= max(JUMP_M, 3.0 * travel):
                    across = self._across = np.array([-d[1], d[0]]) / nd
                elif nd < MIN_STEP_M:  # standing (nearly) still: the direction of travel so far
                    across = self._across
                else:
                    self._across = None
                if across is not None and np.all(np.isfinite(sig[:2])):
                    s_across = float(np.sqrt(across[0] ** 2 * sig[0] ** 2 + across[1] ** 2 * sig[1] ** 2))
                    left = (float(p[0] + 2 * s_across * across[0]), float(p[1] + 2 * s_across * across[1]))
                    right = (float(p[0] - 2 * s_across * across[0]), float(p[1] - 2 * s_across * across[1]))
            upd = float(live.update_time_s)
            pt = LivePoint(t_s=float(live.t_s), keyframe=int(live.keyframe), chainage_m=float(live.chainage_m),
                           e_m=float(p[0]), n_m=float(p[1]), u_m=float(p[2]), sigma_e_m=_f(sig[0]),
                           sigma_n_m=_f(sig[1]), sigma_u_m=_f(sig[2]), sigma_h_m=sigma_h,
                           speed_m_per_s=float(np.linalg.norm(live.v_n_m_per_s)),
                           robust_weight=_f(live.robust_weight), robust_weight_min=_f(live.robust_weight_min),
                           update_ms=1e3 * upd, latency_ms=1e3 * (latency_s if latency_s is not None else upd),
                           band_left_en_m=left, band_right_en_m=right, gnss=tuple(live.gnss))
            if self._points and self._points[-1].keyframe == pt.keyframe:
                self._points[-1] = pt  # a second update of the same keyframe (a late fix)
            else:
                self._points.append(pt)
            st = self._status
            w, wmin = live.robust_weight, live.robust_weight_min
            st["slip"] = bool(math.isfinite(w) and w < SLIP_WEIGHT)
            st["recent_slip"] = bool(math.isfinite(wmin) and wmin < SLIP_WEIGHT)
            st["rejected_s"] = float(self._rejected_s())
            st["fixes_in_graph"] = list(live.gnss)
            st["fixes_received"] = list(fixes_received) if fixes_received is not None else list(live.gnss)
            st["verdict_so_far"], st["level"] = self._provisional()
            self._emit({"type": "point", "point": asdict(pt)})
            self._emit(dict(st))
            return pt

    def message(self, text: str) -> None:
        """A line for the status (e.g. "following /runs/pass1", "writing the outputs")."""
        with self._lock:
            self._status["message"] = text
            self._emit(dict(self._status))

    def finish(self, estimate, out_dir: str | None = None, ended_by: str | None = None) -> None:
        """The final estimate (``graphmap.results.TrajectoryEstimate``) with its verdict."""
        p = np.asarray(estimate.p_n_m, float)
        step = max(1, int(math.ceil(len(p) / FINAL_POINTS_MAX)))
        idx = np.arange(0, len(p), step)
        if idx[-1] != len(p) - 1:
            idx = np.append(idx, len(p) - 1)
        chain = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        sig = (np.asarray(estimate.sigma_p_n_m, float) if estimate.sigma_p_n_m is not None
               else np.full_like(p, np.nan))
        q = estimate.quality
        final = {"type": "final", "method": estimate.method, "ended_by": ended_by, "out_dir": out_dir,
                 "verdict": q.verdict if q is not None else None,
                 "verdict_line": q.line() if q is not None else "quality: not assessed",
                 "chainage_m": [float(chain[i]) for i in idx], "e_m": [float(p[i, 0]) for i in idx],
                 "n_m": [float(p[i, 1]) for i in idx], "u_m": [float(p[i, 2]) for i in idx],
                 "sigma_u_m": [_f(sig[i, 2]) for i in idx],
                 "sigma_h_m": [_f(np.hypot(sig[i, 0], sig[i, 1])) for i in idx],
                 "length_m": float(chain[-1])}
        with self._lock:
            self._final = final
            st = self._status
            st["ended"] = True
            if q is not None:
                st["verdict_so_far"] = f"final: {q.line().removeprefix('quality: ')}"
                st["level"] = {"PASS": "ok", "WARN": "warn", "FAIL": "fail"}.get(q.verdict, "pending")
            self._emit(final)
            self._emit(dict(st))

    # --- the quick look --------------------------------------------------------------------------
    def _rejected_s(self) -> float:
        pts = self._points
        out = 0.0
        for a, b in zip(pts, pts[1:]):
            if b.robust_weight is not None and b.robust_weight < SLIP_WEIGHT:
                out += b.t_s - a.t_s
        return out

    def _provisional(self) -> tuple[str, str]:
        pts = self._points
        last = pts[-1]
        rej = self._rejected_s()
        slip = f"; {rej:.0f} s of odometer rejected (slip)" if rej > 0 else ""
        if not all(math.isfinite(v) for v in (last.e_m, last.n_m, last.u_m)):
            return "so far: FAIL - the estimate is not finite", "fail"
        if "exit" not in last.gnss:
            s = f"; sigma h {last.sigma_h_m:.2f} m" if last.sigma_h_m is not None else ""
            return f"pending: exit fix not in yet (dead reckoning from the entry){s}{slip}", "pending"
        worst = max((p.sigma_h_m for p in pts if p.sigma_h_m is not None and "exit" in p.gnss), default=None)
        if worst is None:
            return f"exit fix in{slip}", "pending"
        if worst <= SIGMA_TARGET_M:
            word, level = "on target", "ok"
        elif worst <= SIGMA_ACCEPTABLE_M:
            word, level = "acceptable", "warn"
        else:
            word, level = "poor", "fail"
        return (f"so far: {word} - largest sigma h {worst:.3f} m since the exit fix (target "
                f"{SIGMA_TARGET_M:.2f} m){slip}; the final verdict follows the final estimate", level)
