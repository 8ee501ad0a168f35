"""Method figures drawn in worker processes, started before the estimate.

``graphmap run`` on the 30 m reference run spends as long on its five PNGs
(matplotlib's import ~0.25 s, ~0.05-0.1 s per figure) as on the estimate. A
``FigureWorkers`` started before the estimate has its processes import matplotlib
while the estimate runs, then draws a method's figures in parallel
(``method_pngs``); the bytes are those ``graphmap.plots.method_png`` returns in the
calling process. Where worker processes cannot be forked (platforms without
``fork``, or ``workers=0``) the figures are drawn in the calling process.

Workers are plain ``multiprocessing`` processes fed over pipes (no threads in the
parent, so forking after gtsam is loaded is safe). Each job is split with a twin the
worker forks for it, so that the figures are drawn on two cores once the estimate no
longer needs one.

No worker outlives the caller. Each worker leads its own process group (its twin is
in it), ignores SIGINT (a Ctrl-C reaches the caller, which stops the workers) and
has the default SIGTERM/SIGHUP (not the caller's handlers it was forked with). The
context manager ends them: on a normal exit by asking them to stop; on an exception
(an error, or the ``graphmap.cli.Interrupted`` of a signal) by SIGKILL to each
worker's group, worker and twin at once. A worker also stops when the caller dies
without cleaning up (SIGKILL): it holds no copy of the caller's pipe ends, so it reads
end-of-file, and a reply it cannot send ends it quietly.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import pickle
import signal
import traceback
from typing import Callable

from graphmap.plots import method_figure_stems, method_png

log = logging.getLogger(__name__)

# One worker: it imports matplotlib on the second core while the estimate runs, then draws
# (with a twin forked for the job, see _render_split) while the caller writes the other
# outputs. Measured on the 30 m run (2-core machine, before the twin): 1.98 s in process,
# 1.76 s with one worker, 1.72 s with two on an idle machine - but two cost 0.3 s more than
# none when another job held a core (two workers compete with the estimate).
DEFAULT_WORKERS = 1
# figures by drawing cost (the error figure has two panels), so the slowest go first
_COST_ORDER = ("error_chainage", "plan", "profile", "uncertainty", "robust_weights")


def _render(stems, args) -> list:
    """[(stem, png or None, traceback or None), ...] for the stems, drawn here."""
    reply = []
    for stem in stems:
        try:
            reply.append((stem, method_png(stem, *args), None))
        except Exception:  # the parent re-raises it with the worker's traceback
            reply.append((stem, None, traceback.format_exc()))
    return reply


def _render_split(stems, args) -> list:
    """As ``_render``, with every other figure drawn by a twin forked off here: by now
    matplotlib is imported and the parent is waiting, so the two draw on two cores
    without competing with the estimate (a second long-lived worker did)."""
    theirs = stems[1::2]
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the twin: draw, hand the reply over, leave without cleanup of the parent's state
        status = 0
        try:
            os.close(r)
            with os.fdopen(w, "wb") as f:
                pickle.dump(_render(theirs, args), f, protocol=pickle.HIGHEST_PROTOCOL)
        except BaseException:
            status = 1
        finally:
            os._exit(status)
    os.close(w)
    reply = _render(stems[0::2], args)
    try:
        with os.fdopen(r, "rb") as f:  # after drawing ours: the twin may block on a full pipe till then
            reply += pickle.load(f)
    except EOFError:
        reply += [(stem, None, "the process drawing it exited unexpectedly") for stem in theirs]
    finally:
        os.waitpid(pid, 0)
    return reply


def _worker(conn, split: bool, inherited=()) -> None:
    """Worker loop: import matplotlib (while the parent estimates), then render jobs
    (stems, args) into one reply [(stem, png or None, traceback or None), ...].
    ``inherited``: the parent's pipe ends forked into this process, closed here so that
    the parent's death is an end-of-file."""
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)  # its own group (the parent does it too: no race), see the module docstring
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_DFL)
    for c in inherited:
        c.close()
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401  (the import is the point)
    from matplotlib.figure import Figure  # noqa: F401

    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        stems, args = job
        reply = _render_split(stems, args) if split and len(stems) > 1 else _render(stems, args)
        try:
            conn.send(reply)
        except OSError:  # the parent is gone
            return


def _kill_group(proc) -> None:
    """SIGKILL to the worker's process group (the worker and its twin), else to the worker."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except OSError:
        with contextlib.suppress(OSError):
            proc.kill()


class FigureWorkers:
    """Context manager: ``with FigureWorkers() as fw: ... fw.method_pngs(cl, run, m, est)``."""

    def __init__(self, workers: int = DEFAULT_WORKERS, split: bool | None = None):
        """``workers`` long-lived processes (0: draw in the caller). ``split``: each worker
        forks a twin per job to draw half of it (default: when the machine has two or more
        CPUs)."""
        self._procs = []
        self._conns = []
        self._pending = None  # the collect function of the last submission, until called
        if workers <= 0 or "fork" not in mp.get_all_start_methods():
            return
        ctx = mp.get_context("fork")
        if split is None:
            split = (os.cpu_count() or 1) >= 2
        for _ in range(workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, split, self._conns + [parent]), daemon=True)
            self._procs.append(proc)  # before start: an interrupt from here on still stops it
            proc.start()
            with contextlib.suppress(OSError):
                os.setpgid(proc.pid, proc.pid)
            child.close()
            self._conns.append(parent)

    def __enter__(self) -> FigureWorkers:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(kill=exc_type is not None)

    def method_pngs(self, cl, run, m, est) -> dict[str, bytes]:
        """PNG bytes of every figure of ``graphmap.plots.method_figure_stems``, by stem."""
        return self.submit(cl, run, m, est)()

    def submit(self, cl, run, m, est) -> Callable[[], dict[str, bytes]]:
        """Start drawing a method's figures; the returned function waits for them and
        returns ``method_pngs``' result (the caller can write other files meanwhile). Without
        workers the figures are drawn when it is called."""
        stems = method_figure_stems(cl, m, est)
        if not self._conns:
            return lambda: {stem: method_png(stem, cl, run, m, est) for stem in stems}
        if self._pending is not None:  # a submission nobody collected (its caller failed): drain it
            try:
                self._pending()
            except RuntimeError:
                pass
        jobs = sorted(stems, key=lambda s: _COST_ORDER.index(s) if s in _COST_ORDER else len(_COST_ORDER))
        per_worker = [jobs[i::len(self._conns)] for i in range(len(self._conns))]
        # one message each way per worker and method: a worker's reply never waits on a
        # parent that is still sending it work (a pipe holds ~200 KB; figures are larger)
        busy = [(conn, mine) for conn, mine in zip(self._conns, per_worker) if mine]
        for conn, mine in busy:
            conn.send((mine, (cl, run, m, est)))

        def collect() -> dict[str, bytes]:
            if self._pending is not collect:
                raise RuntimeError("figures already collected")
            self._pending = None
            out: dict[str, bytes] = {}
            errors = []
            for conn, _ in busy:
                try:
                    reply = conn.recv()
                except EOFError:
                    raise RuntimeError("a figure worker process exited unexpectedly") from None
                for stem, png, error in reply:
                    if error is not None:
                        errors.append(f"drawing figure {stem!r} failed in a worker process:\n{error}")
                    out[stem] = png
            if errors:
                raise RuntimeError(errors[0])
            return {stem: out[stem] for stem in stems}

        self._pending = collect
        return collect

    def close(self, kill: bool = False) -> None:
        """Stop the workers: ask them to (they finish a job first), or with ``kill``
        SIGKILL each worker's process group at once (the caller is failing or
        interrupted). Either way every worker is joined (reaped) before this returns."""
        self._pending = None
        procs, conns = self._procs, self._conns
        self._procs, self._conns = [], []
        if kill:
            for proc in procs:
                if proc.pid is not None:
                    _kill_group(proc)
        for conn in conns:
            if not kill:
                try:
                    conn.send(None)
                except (BrokenPipeError, OSError):
                    pass
            conn.close()
        for proc in procs:
            if proc.pid is None:  # never started
                continue
            proc.join(timeout=1 if kill else 5)
            if proc.is_alive():
                _kill_group(proc)
                proc.join()
