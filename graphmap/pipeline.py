"""The library API behind the command line: simulate, estimate, compare, demo.
Scripts call these too; the CLI only parses arguments and reports.

Every function here that writes takes an optional ``guard``
(``graphmap.outdir.OutputGuard``): the command line's rule for ``--out``, checked
before any work and again just before the finished directory replaces an existing
one. Without one the output directory is replaced as a whole (scripts regenerating
their own outputs). Every output directory gets a manifest (``graphmap.outdir``).

Estimator options come from an optional YAML file (``--config``; commented
example: configs/estimators.yaml) with one section per estimator family:
``fg`` (graphmap.graph.GraphOptions; fg-batch and fg-isam2), ``online``
(graphmap.online.OnlineOptions; fg-isam2), ``ekf`` (graphmap.ekf.EkfOptions).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphmap.ekf.options import EkfOptions
from graphmap.evaluate import comparison_table, metrics
from graphmap.figure_workers import DEFAULT_WORKERS, FigureWorkers
from graphmap.graph.options import GraphOptions
from graphmap.online.options import OnlineOptions
from graphmap.io import atomic_write_text, load_run, write_run
from graphmap.outdir import MANIFEST, OutputGuard, output_directory, read_manifest, write_manifest
from graphmap.outputs import write_method_outputs
from graphmap.results import TrajectoryEstimate
from graphmap.rundata import Run
from graphmap.sim import load_sim_config, simulate
from graphmap.yamlconf import read_yaml_file

log = logging.getLogger(__name__)

FG_METHODS = ("fg-batch", "fg-isam2")
EKF_METHODS = ("ekf-lc", "ekf-lc-scale", "ekf-tc", "ekf-tc-robust", "ekf-tc-robust-fb")
METHODS = FG_METHODS + EKF_METHODS
DEFAULT_METHOD = "fg-batch"
DEMO_CONFIG = Path(__file__).resolve().parent / "data" / "thesis_w_pipe.yaml"
DEMO_SEED = 1


@dataclass(frozen=True)
class EstimatorConfig:
    """Options of every estimator family (defaults when no file is given)."""

    fg: GraphOptions = GraphOptions()
    online: OnlineOptions = OnlineOptions()
    ekf: EkfOptions = EkfOptions()
    source: str | None = None  # the file they came from

    def resolved(self) -> dict:
        """Plain dict of every option in force, for the outputs' resolved configuration."""
        return {"source": self.source, "fg": _plain(dataclasses.asdict(self.fg)),
                "online": _plain(dataclasses.asdict(self.online)), "ekf": _plain(dataclasses.asdict(self.ekf))}


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def load_estimator_config(path: str | Path | None) -> EstimatorConfig:
    if path is None:
        return EstimatorConfig()
    root = read_yaml_file(path)
    fg = root.section("fg", required=False)
    on = root.section("online", required=False)
    ek = root.section("ekf", required=False)
    root.finish()
    return EstimatorConfig(GraphOptions.from_dict(fg.plain() if fg else None, path),
                           OnlineOptions.from_dict(on.plain() if on else None, path),
                           EkfOptions.from_dict(ek.plain() if ek else None, path), str(path))


def estimate(run: Run, method: str = DEFAULT_METHOD, config: EstimatorConfig | None = None) -> TrajectoryEstimate:
    """Run one method on one run."""
    config = config or EstimatorConfig()
    if method == "fg-batch":
        from graphmap import graph  # gtsam is imported only when a graph method runs

        return graph.estimate(run, config.fg)
    if method == "fg-isam2":
        from graphmap import online

        return online.estimate(run, config.online, config.fg)
    if method in EKF_METHODS:
        from graphmap import ekf

        return ekf.estimate(run, method, config.ekf)
    raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")


def _resolved(run: Run, method: str, config: EstimatorConfig) -> dict:
    return {"method": method, "run": str(run.directory) if run.directory else run.config.name,
            "estimators": config.resolved()}


def run_method(run_dir: str | Path | list, out_dir: str | Path, method: str = DEFAULT_METHOD,
               config_path: str | Path | None = None, figure_workers: int = DEFAULT_WORKERS, *,
               guard: OutputGuard | None = None) -> TrajectoryEstimate:
    """graphmap run: load, estimate, write every deliverable to out_dir (atomically).

    Two run directories (an A -> B pass and the B -> A pass back) are solved in one
    graph (``graphmap.graph.twoway``, method fg-batch only); the centreline is on the
    first pass's clock and is evaluated against its truth. ``figure_workers``: processes
    drawing the figures (``graphmap.figure_workers``; 0: drawn in this process)."""
    run_dirs = [run_dir] if isinstance(run_dir, (str, Path)) else list(run_dir)
    if not 1 <= len(run_dirs) <= 2:
        raise ValueError("give one run directory, or two (both passes of a two-way survey)")
    if len(run_dirs) == 2 and method != "fg-batch":
        raise ValueError(f"two passes are fused by fg-batch only, not {method!r}")
    if len(run_dirs) == 2 and Path(run_dirs[0]).resolve() == Path(run_dirs[1]).resolve():
        raise ValueError(f"{run_dirs[0]} and {run_dirs[1]} are the same pass; give the A->B pass and the B->A pass")
    if guard is not None:
        guard.check(out_dir)
    config = load_estimator_config(config_path)
    runs = [load_run(d) for d in run_dirs]
    with FigureWorkers(figure_workers) as workers:  # they import matplotlib while the estimate runs
        if len(runs) == 2:
            from graphmap.graph.twoway import estimate_two_way

            est = estimate_two_way(runs[0], runs[1], config.fg)
        else:
            est = estimate(runs[0], method, config)
        with output_directory(out_dir, "run", guard) as tmp:
            write_method_outputs(tmp, runs[0], est, _resolved(runs[0], est.method, config),
                                 figure_workers=workers)
    return est


@dataclass(frozen=True)
class Comparison:
    estimates: tuple[TrajectoryEstimate, ...]
    table_markdown: str
    table_csv: str


def compare(run_dir: str | Path, out_dir: str | Path, methods: tuple[str, ...] = METHODS,
            config_path: str | Path | None = None, progress=None,
            figure_workers: int = DEFAULT_WORKERS, *, guard: OutputGuard | None = None) -> Comparison:
    """graphmap compare: every method on one run; comparison.md/.csv and figures at the
    top of out_dir, each method's deliverables in out_dir/<method>/."""
    from graphmap.plots import comparison_figures  # matplotlib only here

    if guard is not None:
        guard.check(out_dir)
    config = load_estimator_config(config_path)
    run = load_run(run_dir)
    with FigureWorkers(figure_workers) as workers:  # they import matplotlib while the estimates run
        estimates = []
        for i, method in enumerate(methods):
            if progress:
                progress(f"[{i + 1}/{len(methods)}] {method}")
            estimates.append(estimate(run, method, config))
        rows = [(e.method, metrics(e, run)) for e in estimates]
        md, csv = comparison_table(rows)
        with output_directory(out_dir, "compare", guard) as tmp:
            for e in estimates:
                write_method_outputs(tmp / e.method, run, e, _resolved(run, e.method, config),
                                     figure_workers=workers)
            atomic_write_text(tmp / "comparison.md", md)
            atomic_write_text(tmp / "comparison.csv", csv)
            comparison_figures(tmp, run, estimates)
    return Comparison(tuple(estimates), md, csv)


def online_replay(run_dir: str | Path, out_dir: str | Path, config_path: str | Path | None = None,
                  realtime: bool = False, progress=None, figure_workers: int = DEFAULT_WORKERS, *,
                  guard: OutputGuard | None = None, speed: float = 1.0) -> TrajectoryEstimate:
    """graphmap online: replay the run as a live stream through iSAM2; OUT_DIR gets
    online.csv (every incremental estimate and its latency) beside the final
    estimate's deliverables. ``progress(live)`` is called after every update.
    ``realtime``: at ``speed`` times the speed of the recording."""
    from graphmap import online

    if guard is not None:
        guard.check(out_dir)
    config = load_estimator_config(config_path)
    run = load_run(run_dir)
    res = online.live_replay(run, config.online, config.fg, realtime=realtime, progress=progress, speed=speed)
    _write_online_outputs(out_dir, run, res.estimate, res.csv_text, config, figure_workers, guard)
    return res.estimate


def _write_online_outputs(out_dir, run: Run, estimate: TrajectoryEstimate, csv_text: str, config: EstimatorConfig,
                          figure_workers: int, guard: OutputGuard | None) -> None:
    """A `graphmap online` output directory: the deliverables and online.csv, atomically."""
    from graphmap import online

    with FigureWorkers(figure_workers) as workers, output_directory(out_dir, "online", guard) as tmp:
        write_method_outputs(tmp, run, estimate, _resolved(run, estimate.method, config), figure_workers=workers)
        atomic_write_text(tmp / online.ONLINE_CSV, csv_text)


def online_follow(run_dir: str | Path, out_dir: str | Path, config_path: str | Path | None = None,
                  follow_options=None, progress=None, on_update=None, stop=None,
                  figure_workers: int = DEFAULT_WORKERS, *, guard: OutputGuard | None = None):
    """graphmap online --follow: follow RUN_DIR while the logger writes it
    (``graphmap.online.follow``) until its end marker, ``stop`` (a threading.Event; the
    command line sets it on Ctrl-C) or the idle timeout; then OUT_DIR as ``online_replay``
    writes it, from the data followed. ``progress(live)`` and ``on_update(FollowUpdate)``
    after every update. Returns the ``FollowResult``."""
    from graphmap.online.follow import RunFollower, live_follow

    if guard is not None:
        guard.check(out_dir)
    config = load_estimator_config(config_path)
    follower = RunFollower(run_dir, follow_options, stop=stop)
    res = live_follow(follower, config.online, config.fg, progress=progress, on_update=on_update)
    config = dataclasses.replace(config, online=res.options)  # the resolved configuration as used
    _write_online_outputs(out_dir, res.run, res.estimate, res.csv_text, config, figure_workers, guard)
    return res


def simulate_to_dir(config_path: str | Path, out_dir: str | Path, seed: int = 0, ideal: bool = False,
                    overwrite: bool = False, *, guard: OutputGuard | None = None) -> list[Path]:
    """graphmap simulate: one run directory per pass. With a return pass, out_dir holds
    the A->B run and a sibling ``<out_dir>-return`` the B->A run. An existing directory
    is refused (FileExistsError) unless ``overwrite``, or as ``guard`` decides."""
    cfg = load_sim_config(config_path)
    out = Path(out_dir)
    targets = [out] + ([out.with_name(out.name + "-return")] if cfg.return_pass else [])
    for t in targets:
        if guard is not None:
            guard.check(t)
        elif os.path.lexists(t) and not overwrite:
            raise FileExistsError(f"{t} already exists; remove it, or overwrite it (overwrite=True, --overwrite "
                                  "on the command line) or choose another directory")
    result = simulate(cfg, seed=seed, ideal=ideal)
    passes = [result.forward] + ([result.backward] if result.backward is not None else [])
    for run, t in zip(passes, targets):
        with output_directory(t, "simulate", guard) as tmp:
            write_run(run, tmp)
    return targets[:len(passes)]


def demo(out_dir: str | Path = "graphmap-demo", progress=print, *, guard: OutputGuard | None = None) -> Comparison:
    """graphmap demo: simulate the reference pipe (seed 1), estimate it with every
    method, write results and figures to out_dir (out_dir/run, out_dir/results).

    out_dir gets a manifest (command ``demo``) when it is created, and the parts their
    own as each is written, so an interrupted demo can be run again over what it left.
    With ``guard``, an existing out_dir that is not a demo's (the guard found nothing in
    it that graphmap did not write, and --overwrite) is removed first."""
    out = Path(out_dir)
    if guard is not None:
        guard.check(out)
    t0 = time.perf_counter()
    manifest = read_manifest(out) if out.is_dir() else None
    if guard is not None and out.is_dir() and (manifest is None or manifest.get("command") != "demo"):
        shutil.rmtree(out)  # the guard checked: nothing in it but graphmap's, and --overwrite
    out.mkdir(parents=True, exist_ok=True)
    if not (out / MANIFEST).exists():
        write_manifest(out, "demo", [])
    progress(f"simulating the thesis W pipe (seed {DEMO_SEED}) into {out / 'run'}")
    runs = simulate_to_dir(DEMO_CONFIG, out / "run", seed=DEMO_SEED, overwrite=True)
    progress("estimating with every method")
    comp = compare(runs[0], out / "results", progress=progress)
    write_manifest(out, "demo")
    progress(comp.table_markdown)
    progress(f"done in {time.perf_counter() - t0:.1f} s: open {out / 'results' / 'fg-batch' / 'report.html'}")
    return comp
