"""graphmap.figure_workers: figures drawn in worker processes are the figures drawn
here, byte for byte; a worker's failure reaches the caller with its traceback."""

from __future__ import annotations

import numpy as np
import pytest

from graphmap import figure_workers as fw
from graphmap.evaluate import centreline, metrics
from graphmap.results import RobustWeights
from test_evaluate import make_estimate, make_run

pytestmark = pytest.mark.skipif("fork" not in fw.mp.get_all_start_methods(), reason="needs fork")


def _results():
    run = make_run()
    t = make_estimate(run).t_s
    est = make_estimate(run, (0.0, 0.1, 0.0), sigma=0.1,
                        weights=RobustWeights(t, np.where((t > 50) & (t < 52), 0.1, 1.0)))
    cl = centreline(est, run.config.output.crs)
    return cl, run, metrics(est, run, cl=cl), est


@pytest.mark.parametrize("n_workers, split", [(2, False), (1, True), (2, True)])
def test_workers_draw_the_same_bytes_as_the_calling_process(n_workers, split):
    cl, run, m, est = _results()
    with fw.FigureWorkers(workers=0) as here:
        expected = here.method_pngs(cl, run, m, est)
    assert list(expected) == ["plan", "profile", "error_chainage", "uncertainty", "robust_weights", "bends"]
    with fw.FigureWorkers(workers=n_workers, split=split) as workers:
        assert len(workers._procs) == n_workers
        got = workers.method_pngs(cl, run, m, est)
        again = workers.method_pngs(cl, run, m, est)  # workers serve more than one method
        procs = list(workers._procs)
    assert got == expected and again == expected
    assert all(not p.is_alive() for p in procs)  # closed with the context


def test_a_failing_figure_raises_with_the_workers_traceback(monkeypatch):
    cl, run, m, est = _results()

    def broken(stem, *args):
        raise ValueError(f"cannot draw {stem}")

    monkeypatch.setattr(fw, "method_png", broken)  # the forked workers inherit it
    with fw.FigureWorkers(workers=1, split=True) as workers:  # the twin inherits it too
        with pytest.raises(RuntimeError, match=r"(?s)failed in a worker process.*ValueError: cannot draw"):
            workers.method_pngs(cl, run, m, est)


def test_replies_larger_than_a_pipe_buffer_come_through(monkeypatch):
    """Figures of megabytes (a long run's plan at high resolution) pass the pipes: each
    worker gets one job message and sends one reply, so neither side waits on the other."""
    cl, run, m, est = _results()
    monkeypatch.setattr(fw, "method_png", lambda stem, *args: stem.encode() * 400_000)
    with fw.FigureWorkers(workers=1, split=True) as workers:  # the twin's reply crosses an os.pipe
        got = workers.method_pngs(cl, run, m, est)
    assert {k: len(v) for k, v in got.items()} == {k: len(k) * 400_000 for k in got}


def test_an_uncollected_submission_does_not_leak_into_the_next():
    """A caller that fails between submit and collect (e.g. an output that cannot be
    written) leaves a reply in the pipe; the next submission must not read it as its own."""
    cl, run, m, est = _results()
    with fw.FigureWorkers(workers=1) as workers:
        workers.submit(cl, run, m, est)  # never collected
        cl2 = centreline(make_estimate(run, (0.5, -0.2, 0.0), sigma=0.1), run.config.output.crs)
        got = workers.method_pngs(cl2, run, m, est)
    with fw.FigureWorkers(workers=0) as here:
        assert got == here.method_pngs(cl2, run, m, est)
