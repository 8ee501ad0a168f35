#!/usr/bin/env python
"""Cost against pipe length (issue 20): 1, 3 and 10 km.

configs/pipe_1km.yaml, pipe_3km.yaml and pipe_10km.yaml (the 1 km piece list repeated;
same speeds and sensors). Per length and seed, each step a separate process measured
with ``/usr/bin/time -v`` (wall time, peak RSS), one at a time:

- ``graphmap simulate CONFIG --seed N``;
- ``graphmap run RUN --method fg-batch`` end to end with the figures (``--figure-workers 0``:
  drawn in the same process, so its peak RSS includes them);
- ``graphmap online RUN``: wall time, real-time factor (pass duration / wall), and the
  p95 of ``online.csv``'s per-keyframe ``update_ms`` over the first and the last tenth of
  the pass (flat = the same);
- optionally other ``graphmap run`` methods (``--methods``).

Medians over the seeds, side by side, and per km, into sample_runs/benchmarks/scale.md
(the machine's load average before and after each length is written too: the 2 cores
are shared). Usage:

    python scripts/benchmark_scale.py [--lengths 1 3 10] [--seeds 1] [--out sample_runs/benchmarks]
        [--work DIR] [--methods fg-batch] [--no-online] [--note TEXT]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TIME = "/usr/bin/time"


TIMED_OUT = -9  # the exit status recorded for a step stopped at --timeout-s


def timed(cmd: list[str], log: Path, timeout_s: float | None = None) -> tuple[float, float, int]:
    """(wall s, peak RSS GB, exit status) of ``cmd`` under /usr/bin/time -v. A step still
    running after ``timeout_s`` is stopped (SIGTERM to its own process group, then SIGKILL):
    its wall time is then the timeout and its status TIMED_OUT; its log keeps its progress."""
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        proc = subprocess.Popen([TIME, "-v"] + cmd, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            rc = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            return time.perf_counter() - t0, float("nan"), TIMED_OUT
    return timed_report(log.read_text())[:2] + (rc,)


def timed_report(text: str) -> tuple[float, float, int]:
    """(wall s, peak RSS GB, 0) parsed from a /usr/bin/time -v report."""
    m = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", text)
    parts = [float(x) for x in m.group(1).split(":")] if m else [float("nan")]
    wall = sum(p * 60 ** i for i, p in enumerate(reversed(parts)))
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    rss = int(m.group(1)) / 1e6 if m else float("nan")
    return wall, rss, 0


def cpu_seconds(log: Path) -> float:
    """User + system CPU seconds of a step from its /usr/bin/time -v report (NaN if none):
    on the shared 2 cores a step's wall time depends on the others' load, its CPU time much less."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return float("nan")
    u = re.search(r"User time \(seconds\): ([\d.]+)", text)
    s = re.search(r"System time \(seconds\): ([\d.]+)", text)
    return float(u.group(1)) + float(s.group(1)) if u and s else float("nan")


def online_stats(out: Path) -> tuple[float, float, float]:
    """(pass duration s, p95 update ms over the first tenth, over the last tenth) from online.csv."""
    import csv

    with open(out / "online.csv") as fh:
        rows = list(csv.DictReader(fh))
    t = np.array([float(r["t"]) for r in rows])
    u = np.array([float(r["update_ms"]) for r in rows])
    n = max(1, len(u) // 10)
    return float(t[-1] - t[0]), float(np.percentile(u[:n], 95)), float(np.percentile(u[-n:], 95))


def online_stats_from_log(log: Path, wall_s: float) -> tuple[float, float, float, float]:
    """For a replay stopped before it wrote online.csv: (pass time reached / wall, p95 update
    ms over the first and the last tenth of the keyframes reached, pass time reached), from
    its per-keyframe progress lines (``t ... s ... update ... ms``)."""
    t, u = [], []
    for line in log.read_text(errors="replace").splitlines():
        m = re.match(r"t\s+([\d.]+) s .* update\s+([\d.]+) ms", line)
        if m:
            t.append(float(m.group(1)))
            u.append(float(m.group(2)))
    if len(u) < 10:
        return (float("nan"),) * 4
    n = len(u) // 10
    return (t[-1] - t[0]) / wall_s, float(np.percentile(u[:n], 95)), float(np.percentile(u[-n:], 95)), t[-1]


def load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def last_progress(log: Path) -> str:
    """The last line the step printed before /usr/bin/time's report (how far it got)."""
    try:
        lines = [x.strip() for x in log.read_text(errors="replace").splitlines()]
    except OSError:
        return ""
    if any(x.startswith("Command being timed") for x in lines):
        lines = lines[:next(i for i, x in enumerate(lines) if x.startswith("Command being timed"))]
    lines = [x for x in lines if x and not x.startswith(("Command terminated", "Command exited",
                                                          "graphmap: error: stopped by"))]
    return lines[-1][:200] if lines else ""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lengths", type=int, nargs="+", default=[1, 3, 10])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--methods", nargs="+", default=["fg-batch"])
    ap.add_argument("--no-online", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "sample_runs" / "benchmarks")
    ap.add_argument("--work", type=Path, default=None, help="keep the runs here (default: a temporary directory)")
    ap.add_argument("--note", default="", help="what else was running on the machine")
    ap.add_argument("--timeout-s", type=float, default=None,
                    help="stop a step running longer than this; the table records how far it got")
    ap.add_argument("--from-logs", action="store_true",
                    help="measure nothing: rebuild the table from the logs a run left in --work")
    a = ap.parse_args(argv)
    if a.from_logs:
        return table_from_logs(a)
    work = a.work or Path(tempfile.mkdtemp(prefix="graphmap-scale-"))
    work.mkdir(parents=True, exist_ok=True)
    gm = [sys.executable, "-m", "graphmap.cli"]
    rows: dict = {}  # (length, what) -> list of (wall, rss, rc, extra)
    loads: dict = {}
    notes: list[str] = []  # steps stopped or failed: how far they got

    def record(L, what, tag, w, r, rc, log, extra=None):
        rows.setdefault((L, what), []).append((w, r, rc, extra, cpu_seconds(log)))
        if rc:
            how = "stopped at the timeout" if rc == TIMED_OUT else f"exit status {rc}"
            notes.append(f"{tag} {what}: {how} after {w:.0f} s; its last progress line: `{last_progress(log)}`")
        write_table(a, rows, loads, notes)

    for L in a.lengths:
        loads[L] = [load(), ""]
        for seed in a.seeds:
            tag = f"{L}km-s{seed}"
            run = work / f"run-{tag}"
            if run.exists():
                shutil.rmtree(run)
            log = work / f"sim-{tag}.log"
            w, r, rc = timed(gm + ["-q", "simulate", str(ROOT / "configs" / f"pipe_{L}km.yaml"), "--out", str(run),
                                   "--seed", str(seed)], log, a.timeout_s)
            print(f"{tag} simulate {w:.1f} s {r:.2f} GB rc {rc}", flush=True)
            record(L, "simulate", tag, w, r, rc, log)
            if rc:
                continue
            for method in a.methods:
                out = work / f"{method}-{tag}"
                log = work / f"{method}-{tag}.log"
                w, r, rc = timed(gm + ["run", str(run), "--out", str(out), "--method", method, "--overwrite",
                                       "--figure-workers", "0"], log, a.timeout_s)
                print(f"{tag} {method} {w:.1f} s {r:.2f} GB rc {rc}", flush=True)
                record(L, method, tag, w, r, rc, log)
            if not a.no_online:
                out = work / f"online-{tag}"
                log = work / f"online-{tag}.log"
                w, r, rc = timed(gm + ["online", str(run), "--out", str(out), "--overwrite",
                                       "--figure-workers", "0"], log, a.timeout_s)
                try:
                    dur, p95a, p95b = online_stats(out)
                except (OSError, KeyError, ValueError, IndexError):
                    dur, p95a, p95b = float("nan"), float("nan"), float("nan")
                print(f"{tag} online {w:.1f} s {r:.2f} GB rc {rc} x{dur / w:.1f} real time, p95 {p95a:.0f} -> "
                      f"{p95b:.0f} ms", flush=True)
                record(L, "online", tag, w, r, rc, log, (dur / w, p95a, p95b))
        loads[L][1] = load()
        write_table(a, rows, loads, notes)
    print((a.out / "scale.md").read_text())
    print(f"runs and logs in {work}")
    return 0


def table_from_logs(a) -> int:
    """The table of an earlier run, from the /usr/bin/time reports its steps left in --work
    (load averages are not in the logs: state them with --note)."""
    if a.work is None or not a.work.is_dir():
        print("--from-logs needs the --work directory of an earlier run", file=sys.stderr)
        return 2
    rows: dict = {}
    notes: list[str] = []
    for L in a.lengths:
        for seed in a.seeds:
            tag = f"{L}km-s{seed}"
            steps = [("simulate", f"sim-{tag}.log")] + [(m, f"{m}-{tag}.log") for m in a.methods]
            steps += [] if a.no_online else [("online", f"online-{tag}.log")]
            for what, name in steps:
                log = a.work / name
                if not log.exists():
                    continue
                text = log.read_text(errors="replace")
                if "Command being timed" not in text:
                    notes.append(f"{tag} {what}: stopped (no /usr/bin/time report); its last progress line: "
                                 f"`{last_progress(log)}`")
                    rows.setdefault((L, what), []).append((a.timeout_s or float("nan"), float("nan"), TIMED_OUT,
                                                           None, float("nan")))
                    continue
                wall, rss, _ = timed_report(text)
                m = re.search(r"Exit status: (\d+)", text)
                rc = int(m.group(1)) if m else 0
                extra = None
                if what == "online":
                    try:
                        dur, p95a, p95b = online_stats(a.work / f"online-{tag}")
                        extra = (dur / wall, p95a, p95b)
                    except (OSError, KeyError, ValueError, IndexError):
                        rtf, p95a, p95b, reached = online_stats_from_log(log, wall)
                        extra = (rtf, p95a, p95b, reached)
                if rc:
                    notes.append(f"{tag} {what}: exit status {rc}; its last progress line: `{last_progress(log)}`")
                rows.setdefault((L, what), []).append((wall, rss, rc, extra, cpu_seconds(log)))
    write_table(a, rows, {}, notes)
    print((a.out / "scale.md").read_text())
    return 0


def write_table(a, rows: dict, loads: dict, notes: list[str]) -> None:
    """sample_runs/benchmarks/scale.md from what has been measured so far (rewritten after
    every step, so a stopped benchmark leaves its partial table)."""
    whats = ["simulate"] + list(a.methods) + ([] if a.no_online else ["online"])
    lines = ["# Cost against pipe length (issue 20)", "",
             f"`python scripts/benchmark_scale.py --lengths {' '.join(map(str, a.lengths))} --seeds "
             f"{' '.join(map(str, a.seeds))} --methods {' '.join(a.methods)}"
             + (" --no-online" if a.no_online else "")
             + (f" --timeout-s {a.timeout_s:g}" if a.timeout_s else "")
             + f"` ({time.strftime('%Y-%m-%d')}); configs/pipe_<L>km.yaml (the 1 km "
             "piece list repeated), each step a separate process under `/usr/bin/time -v`, one at a time; "
             "`graphmap run` and `graphmap online` end to end with the figures drawn in-process "
             f"(`--figure-workers 0`). Medians over {len(a.seeds)} seed(s).", ""]
    if a.note:
        lines += [f"Machine: 2 cores, shared. {a.note}", ""]
    if loads:
        lines += ["Load average (1, 5, 15 min) before / after each length: "
                  + "; ".join(f"{L} km: {b} / {e or '-'}" for L, (b, e) in loads.items()), ""]
    head = "| step: wall (CPU), peak RSS | " + " | ".join(f"{L} km" for L in a.lengths) + " | per km at " \
        f"{a.lengths[-1]} km / at {a.lengths[0]} km (wall (CPU), memory) |"
    lines += [head, "|" + "---|" * (len(a.lengths) + 2)]
    for what in whats:
        cells, per = [], []
        for L in a.lengths:
            v = rows.get((L, what), [])
            if not v:
                cells.append("-")
                per.append((np.nan, np.nan, np.nan))
                continue
            w = float(np.median([x[0] for x in v]))
            r = float(np.median([x[1] for x in v]))
            if any(x[2] == TIMED_OUT for x in v):
                cells.append(f"> {w:.0f} s (stopped)")
                per.append((np.nan, np.nan, np.nan))
                continue
            bad = any(x[2] for x in v)
            cpu = float(np.median([x[4] for x in v]))
            cell = f"{w:.0f} s ({cpu:.0f} s CPU), {r:.2f} GB" + (" (stopped or failed: see below)" if bad else "")
            if what == "online":
                ex = [x[3] for x in v]
                reached = [e[3] for e in ex if len(e) > 3]
                cell += (f"; {np.median([e[0] for e in ex]):.0f}x real time, p95 update "
                         f"{np.median([e[1] for e in ex]):.0f} -> {np.median([e[2] for e in ex]):.0f} ms"
                         + (f" (replay to t = {reached[0]:.0f} s, from its progress lines)" if reached else ""))
            cells.append(cell)
            per.append((w / L, r / L, cpu / L) if not bad else (np.nan, np.nan, np.nan))
        ratio = (f"{per[-1][0] / per[0][0]:.2f}x ({per[-1][2] / per[0][2]:.2f}x CPU), {per[-1][1] / per[0][1]:.2f}x"
                 if len(per) > 1 and np.all(np.isfinite(per[0])) and np.all(np.isfinite(per[-1])) else "-")
        lines.append(f"| {what} | " + " | ".join(cells) + f" | {ratio} |")
    lines += ["", "Memory per km includes the interpreter and libraries (~0.15 GB), so the ratio at the "
              "short end is pessimistic for small runs and optimistic for none.", ""]
    if notes:
        lines += ["Steps that did not finish:", ""] + [f"- {n}" for n in notes] + [""]
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "scale.md").write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
