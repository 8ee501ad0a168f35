"""graphmap batch against a serial loop (issue 14): 16 simulated 30 m passes.

Side by side, in one run, each in a fresh process and a fresh output directory:

- ``serial graphmap run``: one ``graphmap run RUN --out OUT`` per pass, one after the
  other (what a user does by hand; each pays its process start and imports);
- ``bare run_method``: ``graphmap.pipeline.run_method(run, out, figure_workers=0)`` in a
  loop in one process: the work of a batch task without Dask (the "bare estimate");
- ``batch --workers 1`` and ``--workers 2``: ``graphmap.campaign.run_campaign`` (the
  library of ``graphmap batch``) with a LocalCluster of 1 or 2 worker processes;
- ``batch --workers 2, again``: the same campaign re-run over its output (every stamp
  matches: the cost of a resume with nothing to do).

Throughput is passes per wall-clock second, start to end of the process. The per-pass
overhead of batch is (batch --workers 1 - bare) / passes, whole (cluster start, worker
imports, summary) and inside the task (task time - bare time per pass: stamp, summary
row). Peak memory: each worker's peak resident set at the end. The load average
(``os.getloadavg``) is recorded around every phase: on a shared machine the ratios say
more than the times.

    python scripts/benchmark_campaign.py --passes 16 --out sample_runs/benchmarks/campaign.md
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "thesis_w_pipe.yaml"


def _load() -> str:
    return " / ".join(f"{x:.2f}" for x in os.getloadavg())


def _simulate(work: Path, n: int) -> Path:
    from dataclasses import replace

    from graphmap.io import write_run
    from graphmap.sim import load_sim_config, simulate

    camp = work / "campaign"
    camp.mkdir(parents=True)
    cfg = replace(load_sim_config(CONFIG), return_pass=False)
    for s in range(1, n + 1):
        write_run(simulate(cfg, seed=s).forward, camp / f"pass-{s:02d}")
    return camp


def _timed(cmd: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode not in (0, 3):
        raise RuntimeError(f"{' '.join(cmd)} exited {p.returncode}:\n{p.stderr[-3000:]}")
    return wall, p.stdout


# --- the phases, each run as `python benchmark_campaign.py --phase ...` in a fresh process ------
def _phase_bare(camp: Path, out: Path) -> dict:
    from graphmap.pipeline import run_method

    per = []
    for d in sorted(camp.iterdir()):
        t0 = time.perf_counter()
        run_method(d, out / d.name, figure_workers=0)
        per.append(time.perf_counter() - t0)
    return {"per_pass_s": per}


def _phase_batch(camp: Path, out: Path, workers: int) -> dict:
    from graphmap.campaign import run_campaign
    from graphmap.campaign.summary import write_summary

    res = run_campaign(camp, out, workers=workers, progress=False)
    # the client's summary, timed apart: for one pass (the fixed part: matplotlib, the files) and for all
    t0 = time.perf_counter()
    write_summary(out, res.results[:1], "benchmark")
    t1 = time.perf_counter()
    write_summary(out, res.results, f"graphmap campaign {camp.name}")  # and the files as they were
    summary_s = time.perf_counter() - t1
    per = (summary_s - (t1 - t0)) / max(1, len(res.results) - 1)
    return {"cluster_start_s": res.cluster_start_s, "wall_s": res.wall_s, "summary_s": summary_s,
            "summary_fixed_s": t1 - t0, "summary_per_pass_s": per,
            "task_s": [r.task_s for r in res.results], "runtime_s": [r.runtime_s for r in res.results],
            "status": [r.status for r in res.results], "rss_mb": sorted(res.worker_peak_rss_mb.values()),
            "result_bytes": max(len(pickle.dumps(r)) for r in res.results)}


def _phase(args) -> None:
    camp, out = Path(args.phase_args[0]), Path(args.phase_args[1])
    if args.phase == "bare":
        d = _phase_bare(camp, out)
    else:
        d = _phase_batch(camp, out, int(args.phase_args[2]))
    print(json.dumps(d))


# --- the benchmark ------------------------------------------------------------------------------
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--passes", type=int, default=16)
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks" / "campaign.md"))
    ap.add_argument("--work", default=None, help="scratch directory (default: a temporary one)")
    ap.add_argument("--phase", choices=("bare", "batch"), help=argparse.SUPPRESS)
    ap.add_argument("phase_args", nargs="*", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.phase:
        _phase(args)
        return
    work = Path(args.work or tempfile.mkdtemp(prefix="graphmap-campaign-bench-"))
    n = args.passes
    me = [sys.executable, str(Path(__file__).resolve())]
    graphmap = str(Path(sys.executable).with_name("graphmap"))
    loads = {}
    print(f"simulating {n} passes into {work}", file=sys.stderr)
    camp = _simulate(work, n)
    rows = {}

    loads["serial graphmap run (before)"] = _load()
    t0 = time.perf_counter()
    for d in sorted(camp.iterdir()):
        _timed([graphmap, "-q", "run", str(d), "--out", str(work / "serial" / d.name)])
    rows["serial"] = {"wall_s": time.perf_counter() - t0}
    loads["serial graphmap run (after)"] = _load()
    print(f"serial: {rows['serial']['wall_s']:.1f} s; load {_load()}", file=sys.stderr)

    wall, text = _timed(me + ["--phase", "bare", str(camp), str(work / "bare")])
    rows["bare"] = {"wall_s": wall, **json.loads(text)}
    loads["bare run_method (after)"] = _load()
    print(f"bare: {wall:.1f} s; load {_load()}", file=sys.stderr)

    for w in (1, 2):
        wall, text = _timed(me + ["--phase", "batch", str(camp), str(work / f"batch{w}"), str(w)])
        rows[f"batch{w}"] = {"wall_s": wall, **json.loads(text)}
        loads[f"batch --workers {w} (after)"] = _load()
        print(f"batch {w}: {wall:.1f} s; load {_load()}", file=sys.stderr)
    wall, text = _timed(me + ["--phase", "batch", str(camp), str(work / "batch2"), "2"])
    rows["resume"] = {"wall_s": wall, **json.loads(text)}
    loads["batch --workers 2 again (after)"] = _load()
    assert set(rows["resume"]["status"]) == {"reused"}, rows["resume"]["status"]
    Path(args.out).write_text(report(rows, loads, n))
    print(Path(args.out).read_text())


def report(rows: dict, loads: dict, n: int) -> str:
    import numpy as np

    serial = rows["serial"]["wall_s"]
    bare = rows["bare"]["wall_s"]
    bare_per = float(np.mean(rows["bare"]["per_pass_s"]))
    b1, b2, rs = rows["batch1"], rows["batch2"], rows["resume"]

    def thr(w):
        return n / w

    lines = [
        "# graphmap batch: a campaign on Dask against a serial loop",
        "",
        f"`python scripts/benchmark_campaign.py --passes {n}`: {n} simulated passes of "
        "`configs/thesis_w_pipe.yaml` (30 m W pipe, 30 s still at each end, ~160 s of 100 Hz data, "
        f"the 6 s slip; seeds 1..{n}, A->B only), method fg-batch, every output of `graphmap run` "
        f"(figures and report included). Machine: {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"{platform.platform()}. Each phase in a fresh process and a fresh output directory.",
        "",
        "| | wall [s] | passes/s | vs serial | per pass [s] |",
        "|---|---|---|---|---|",
        f"| serial `graphmap run` loop | {serial:.1f} | {thr(serial):.3f} | 1.00x | {serial / n:.2f} |",
        f"| bare `run_method` loop (one process, figures in process) | {bare:.1f} | {thr(bare):.3f} | "
        f"{serial / bare:.2f}x | {bare / n:.2f} |",
        f"| `batch --workers 1` | {b1['wall_s']:.1f} | {thr(b1['wall_s']):.3f} | {serial / b1['wall_s']:.2f}x | "
        f"{b1['wall_s'] / n:.2f} |",
        f"| `batch --workers 2` | {b2['wall_s']:.1f} | {thr(b2['wall_s']):.3f} | {serial / b2['wall_s']:.2f}x | "
        f"{b2['wall_s'] / n:.2f} |",
        f"| `batch --workers 2` again (every stamp matches) | {rs['wall_s']:.1f} | | | {rs['wall_s'] / n:.2f} |",
        "",
        "Load average (1 / 5 / 15 min) after each phase — the machine's two cores are shared "
        "with other jobs, so the times are not those of an idle machine:",
        "",
        *[f"- {k}: {v}" for k, v in loads.items()],
        "",
        "| batch | cluster start [s] | task mean [s] | estimate mean [s] | summary [s] | peak RSS per worker [MiB] |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in (("--workers 1", b1), ("--workers 2", b2), ("again", rs)):
        lines.append(f"| {name} | {r['cluster_start_s']:.1f} | {np.mean(r['task_s']):.2f} | "
                     f"{np.mean([x for x in r['runtime_s'] if x is not None]):.2f} | {r['summary_s']:.2f} | "
                     + ", ".join(f"{x:.0f}" for x in r["rss_mb"]) + " |")
    over_whole = (b1["wall_s"] - bare) / n
    over_task = float(np.mean(b1["task_s"])) - bare_per
    speedup = serial / b2["wall_s"]
    lines += [
        "",
        f"- **Throughput**, `--workers 2` against the serial loop: **{speedup:.2f}x** (target >= 1.7x: "
        f"{'met' if speedup >= 1.7 else 'NOT met'}). `--workers 2` against `--workers 1`: "
        f"{b1['wall_s'] / b2['wall_s']:.2f}x.",
        f"- **Per-pass overhead** of batch against the bare loop: {over_whole:+.2f} s per pass in all "
        f"(cluster start, the worker's imports, the summary, spread over {n} passes; target <= 0.3 s: "
        f"{'met' if over_whole <= 0.3 else 'NOT met'}); inside the task {over_task:+.2f} s (stamp hashing "
        "and the summary row, against the bare loop's mean pass; on a loaded machine this is mostly noise).",
        f"- **Peak memory** per worker: {max(b2['rss_mb']):.0f} MiB at most (a worker process after "
        f"{n // 2}+ passes: Python, GTSAM, numpy/pandas, matplotlib, GDAL).",
        f"- A task's result pickles to at most {b2['result_bytes']} bytes (scalars only); the campaign's "
        f"summary took {b2['summary_s']:.2f} s on the client for {n} passes.",
        f"- A resume with nothing to do costs {rs['wall_s']:.1f} s: the cluster start and one stamp "
        "check (hashing the run directory) per pass.",
    ]
    t_pass = float(np.mean(b2["task_s"]))
    per_summary = max(0.0, b2["summary_per_pass_s"])
    lines += [
        "",
        "## On paper: 10 000 passes",
        "",
        f"From these measurements, a 30 m pass costs ~{t_pass:.1f} s of one worker (task mean with 2 workers, "
        f"on this loaded machine; {bare_per:.1f} s bare), so 10 000 passes are ~{10000 * t_pass / 3600:.0f} "
        "worker-hours: "
        + ", ".join(f"{w} workers ~{10000 * t_pass / w / 3600:.1f} h" for w in (2, 16, 64, 256)) +
        " (for 1 km passes, fg_speed_1km.md measured 7-10 s per estimate against ~1.5-2 s for 30 m; the "
        "outputs grow with the length too).",
        "",
        "What limits the scheduler then:",
        "",
        "- **Task count:** 10 000 tasks is small for Dask's scheduler (about 1 ms of scheduler time per "
        "task, so ~10 s over a campaign of hours). The tasks are independent (no graph between them), "
        "submitted longest first; each is seconds to minutes long, so scheduling stays negligible up to "
        "hundreds of workers. Per-task futures on the client are a few hundred bytes each.",
        f"- **Result sizes:** a result is ~{b2['result_bytes']} bytes of scalars, ~{10000 * b2['result_bytes'] / 1e6:.0f} "
        "MB for 10 000 passes; the centrelines never cross the network (each worker writes its pass's "
        "directory; the client reads centreline.csv for the summary). Nothing large sits in worker "
        "or scheduler memory.",
        f"- **The client's summary** is serial: {b2['summary_fixed_s']:.2f} s fixed (matplotlib, the files) "
        f"+ ~{per_summary * 1000:.0f} ms per pass here, so ~{10000 * per_summary / 60:.0f} min for 10 000 (reading 10 000 centreline.csv files from the "
        "shared storage, GDAL writing 10 000 lines, the plan figure). campaign.geojson is ~12 kB per 30 m "
        "pass (~120 MB for 10 000, ~30x that for 1 km passes): big for a web map, fine for QGIS "
        "(the GeoPackage is the file to open).",
        "- **Shared storage:** each pass writes ~1 MB (PNG figures, report.html); 10 000 passes ~10 GB, and "
        "every worker reads its run directory (~2-3 MB for a 30 m pass). At hundreds of workers the file "
        "server, not the scheduler, is the bottleneck.",
        "- **Resume:** a re-run hashes every input again (sha256, ~0.5 GB/s per worker) and reads each "
        "stamp: minutes for 10 000 passes, spread over the workers.",
        "",
        "How the design holds: tasks are paths in and scalars out, so the scheduler's memory and "
        "network traffic do not grow with pass length; a dead worker costs only its running task "
        "(Dask re-runs it); finished passes survive any stop (atomic directories with stamps), so a "
        "long campaign can be stopped and resumed. What would change at 10 000+: the summary should "
        "be built incrementally (or in parallel on the workers), and campaign.geojson simplified.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
