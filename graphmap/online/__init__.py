"""Online estimation with iSAM2 (method ``fg-isam2``): the operator's live view.

The run is replayed as a time-ordered stream (``graphmap.online.stream``) into an
``OnlineSmoother`` (``graphmap.online.isam2``): the batch's factor graph
(``graphmap.graph``), one iSAM2 update per keyframe, GNSS priors entering as their
fixes arrive (the exit fix only when the probe has reached the exit).

API
    ``estimate(run, options, graph_options) -> TrajectoryEstimate``  (method fg-isam2)
    ``live_replay(run, options, graph_options, realtime, progress) -> OnlineResult`` (estimate,
    live history, online.csv text; writes nothing), and
    ``replay(run, out_dir, options, graph_options, realtime, progress) -> TrajectoryEstimate``,
    which also writes ``OUT_DIR/online.csv`` (atomically), one row per keyframe update:

    ==================  =========================================================
    ``t``               keyframe time [s]
    ``keyframe``        keyframe number
    ``chainage``        path length of the live estimate so far [m]
    ``e, n, u``         live IMU position in the run's local ENU frame [m]
    ``sigma_e/n/u``     its marginal 1-sigma [m]
    ``update_ms``       wall time of that keyframe's processing and iSAM2 update(s) [ms]
    ``robust_weight``   odometer weight of the newest increment (1 full, 0 rejected)
    ``robust_weight_min``  lowest weight over the last ``weight_window_s``
    ``relinearized``    variables iSAM2 relinearised in the update
    ``gnss``            fixes in the graph so far, ``+``-joined (``entry+exit``)
    ==================  =========================================================

    ``progress(live: LiveEstimate)`` is called after every keyframe update;
    ``format_progress(live)`` makes the terminal line of one.

The run directory is loaded whole (``graphmap.io.load_run``) and replayed; the
estimator itself (``OnlineSmoother``) takes measurements one at a time and needs,
up front, only the run's configuration, its frame, the still windows and - with
``OnlineOptions.heading = "alignment"`` - the coarse alignment (whose heading uses
the exit point's position, as fg-batch's does; the exit *fix* still enters only when
the probe arrives).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphmap import alignment as _alignment
from graphmap.graph.options import GraphOptions
from graphmap.io import atomic_write_text
from graphmap.online.isam2 import METHOD, LiveEstimate, OnlineSmoother
from graphmap.online.options import OnlineOptions
from graphmap.online.stream import GnssEvent, ImuEvent, OdometerEvent, events, paced
from graphmap.results import TrajectoryEstimate
from graphmap.rundata import Run

__all__ = ["METHOD", "LiveEstimate", "OnlineOptions", "OnlineResult", "OnlineSmoother", "ONLINE_CSV",
           "ONLINE_CSV_COLUMNS", "estimate", "format_progress", "live_replay", "online_csv", "replay", "run_stream",
           "smoother_for"]

log = logging.getLogger(__name__)

ONLINE_CSV = "online.csv"
ONLINE_CSV_COLUMNS = ("t", "keyframe", "chainage", "e", "n", "u", "sigma_e", "sigma_n", "sigma_u", "update_ms",
                      "robust_weight", "robust_weight_min", "relinearized", "gnss")


def smoother_for(run: Run, options: OnlineOptions | None = None,
                 graph_options: GraphOptions | None = None) -> OnlineSmoother:
    """An OnlineSmoother set up for ``run``: its frame and still windows (run.yaml's, else
    detected), and with heading = "alignment" the coarse alignment fg-batch uses."""
    options = options or OnlineOptions()
    frame = _alignment.run_frame(run)
    windows = _alignment.stationary_windows(run)
    al = _alignment.coarse_alignment(run, frame) if options.heading == "alignment" else None
    return OnlineSmoother(run.config, frame, windows, options, graph_options, alignment=al)


def apply_event(smoother: OnlineSmoother, ev) -> LiveEstimate | None:
    """Hand one stream event to ``smoother``; the live estimate it produced, if any."""
    if isinstance(ev, ImuEvent):
        return smoother.add_imu(ev.t_s, ev.omega_b_rad_per_s, ev.f_b_m_per_s2)
    if isinstance(ev, OdometerEvent):
        return smoother.add_odometer(ev.t_s, ev.count)
    if isinstance(ev, GnssEvent):
        return smoother.add_gnss(ev.fix, ev.t_s)
    raise TypeError(type(ev))  # pragma: no cover - the streams yield only these


def run_stream(run: Run, smoother: OnlineSmoother, realtime: bool = False,
               progress: Callable[[LiveEstimate], None] | None = None, speed: float = 1.0) -> TrajectoryEstimate:
    """Drive ``smoother`` with the run's measurements (paced at ``speed`` times the
    recording's own speed if ``realtime``); the final estimate."""
    for ev in paced(events(run, smoother.stationary_s), realtime, speed):
        live = apply_event(smoother, ev)
        if live is not None and progress is not None:
            progress(live)
    n_before = len(smoother.history)
    smoother.finish()
    if progress is not None and len(smoother.history) > n_before:
        progress(smoother.history[-1])
    return smoother.final_estimate()


def estimate(run: Run, options: OnlineOptions | None = None,
             graph_options: GraphOptions | None = None) -> TrajectoryEstimate:
    """Method fg-isam2: the run streamed through iSAM2 as fast as possible; the final estimate."""
    t0 = time.perf_counter()
    sm = smoother_for(run, options, graph_options)
    est = _with_quality(sm, run_stream(run, sm))
    return _with_runtime(est, time.perf_counter() - t0)


@dataclass(frozen=True)
class OnlineResult:
    """A replay's outcome: the final estimate, every live estimate, and online.csv's text."""

    estimate: TrajectoryEstimate
    history: tuple[LiveEstimate, ...]
    csv_text: str


def live_replay(run: Run, options: OnlineOptions | None = None, graph_options: GraphOptions | None = None,
                realtime: bool | None = None,
                progress: Callable[[LiveEstimate], None] | None = None, speed: float = 1.0) -> OnlineResult:
    """Replay ``run`` as a live stream (at ``speed`` times real speed if ``realtime``,
    default ``options.realtime``: ``--realtime --speed X``, e.g. to demonstrate the live
    view) and return everything, writing nothing (a caller that writes its own output
    directory atomically puts ``csv_text`` in it as ONLINE_CSV)."""
    if not speed > 0:
        raise ValueError("speed must be positive")
    options = options or OnlineOptions()
    rt = options.realtime if realtime is None else realtime
    t0 = time.perf_counter()
    sm = smoother_for(run, options, graph_options)
    est = _with_quality(sm, run_stream(run, sm, rt, progress, speed))
    est = _with_runtime(est, time.perf_counter() - t0)
    return OnlineResult(est, sm.history, online_csv(sm.history))


def replay(run: Run, out_dir: str | Path, options: OnlineOptions | None = None,
           graph_options: GraphOptions | None = None, realtime: bool | None = None,
           progress: Callable[[LiveEstimate], None] | None = None) -> TrajectoryEstimate:
    """``live_replay``, writing OUT_DIR/online.csv (atomically); the final estimate."""
    res = live_replay(run, options, graph_options, realtime, progress)
    atomic_write_text(Path(out_dir) / ONLINE_CSV, res.csv_text)
    return res.estimate


def online_csv(history) -> str:
    """online.csv text of a sequence of LiveEstimate (columns: ONLINE_CSV_COLUMNS)."""
    lines = [",".join(ONLINE_CSV_COLUMNS)]
    for x in history:
        lines.append(",".join([
            f"{x.t_s:.3f}", str(x.keyframe), f"{x.chainage_m:.4f}",
            *(f"{v:.4f}" for v in x.p_n_m), *(f"{v:.4f}" for v in x.sigma_p_n_m),
            f"{1e3 * x.update_time_s:.3f}", f"{x.robust_weight:.4f}", f"{x.robust_weight_min:.4f}",
            str(x.relinearized), "+".join(x.gnss)]))
    return "\n".join(lines) + "\n"


def format_progress(live: LiveEstimate) -> str:
    """One terminal line for a live estimate (what the CLI's progress callback prints):
    time, chainage, position, horizontal and vertical 1-sigma, update latency, the
    lowest odometer weight of the last seconds (a slip shows as ~0) and the fixes in."""
    sh = float(np.hypot(live.sigma_p_n_m[0], live.sigma_p_n_m[1]))
    e, n, u = (float(x) for x in live.p_n_m)
    flag = "  SLIP?" if live.robust_weight_min < 0.5 else ""
    return (f"t {live.t_s:7.1f} s  chainage {live.chainage_m:8.2f} m  e {e:9.2f} n {n:9.2f} u {u:7.2f} m  "
            f"sigma h {sh:6.2f} v {float(live.sigma_p_n_m[2]):5.2f} m  update {1e3 * live.update_time_s:6.1f} ms  "
            f"w_min {live.robust_weight_min:4.2f}  [{'+'.join(live.gnss) or '-'}]{flag}")


def _with_quality(sm: OnlineSmoother, est: TrajectoryEstimate) -> TrajectoryEstimate:
    """The final estimate with fg-batch's verdict (``graphmap.integrity.assess_graph``) on
    the smoother's final graph (its live factors, the batch-equivalent graph after the
    final relinearisation) and final solution (with the heading-drift modes searched);
    the marginals are computed again for it, the modes' spread added."""
    from dataclasses import replace

    import gtsam

    from graphmap.graph import modes as _modes
    from graphmap.graph.builder import CAL_KEY
    from graphmap.integrity import assess_graph
    from graphmap.solvers.marginals import position_marginals

    b = sm.builder
    graph = gtsam.NonlinearFactorGraph()
    for f in sm.session.live_factors():
        graph.add(f)
    sol = sm.final_values if sm.final_values is not None else sm.session.isam.calculateBestEstimate()
    X = b.keys()[0]
    cov = cal = err = None
    try:
        m = position_marginals(graph, sol, [X(k) for k in range(b.n_keyframes)], [CAL_KEY])
        if sm.final_modes is not None:
            m = _modes.with_mode_spread(m, sm.final_modes)
        cov, cal = m.cov_p_n_m2, m.cov_other[CAL_KEY]
    except RuntimeError as exc:
        err = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    weights = est.robust_weights.weight if est.robust_weights is not None else None
    q = assess_graph(graph, sol, b, cov_p_n_m2=cov, cal_cov=cal, marginals_error=err, stages=est.stages,
                     prepare=lambda values: None, odometer_weights=weights, modes=sm.final_modes)
    return replace(est, quality=q)


def _with_runtime(est: TrajectoryEstimate, runtime_s: float) -> TrajectoryEstimate:
    from dataclasses import replace

    return replace(est, runtime_s=runtime_s)
