#!/usr/bin/env python
"""Reading and writing run directories: time per row at growing lengths (linear cost,
issue 20), measured side by side in one process. Replaces the timed unit tests that
tests/test_io.py had (a load time bound and a writer per-row ratio), which the shared
machine's load could fail.

    python scripts/benchmark_io.py                     # 15 000 / 150 000 / 1 500 000 IMU rows
    python scripts/benchmark_io.py --rows 15000 150000 --repeats 5

For each length: a run directory with that many IMU and odometer rows at 100 Hz is
written with ``graphmap.io.write_run`` and loaded with ``graphmap.io.load_run`` (its
plausibility checks included); median wall time of ``--repeats`` loads and writes.
Writes sample_runs/benchmarks/io.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from graphmap import io  # noqa: E402
from graphmap.rundata import ImuData, OdometerData  # noqa: E402
from graphmap.sim import load_sim_config, simulate  # noqa: E402


def run_of_length(base, n: int, rng: np.random.Generator):
    t = np.arange(n) * 0.01
    # plausible for load_run's checks: gravity in f, the odometer at ~0.2 m/s
    return replace(base, imu=ImuData(t, rng.normal(size=(n, 3)) * 0.01, rng.normal(size=(n, 3)) * 0.01
                                     + [0.0, 0.0, -9.8]),
                   odometer=OdometerData(t, np.arange(n) // 20), truth=None, truth_trajectory=None, markers=None,
                   config=replace(base.config, stationary_s=((0.0, 10.0),)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", nargs="+", type=int, default=[15_000, 150_000, 1_500_000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks" / "io.md"))
    args = ap.parse_args()
    base = simulate(load_sim_config(ROOT / "configs" / "thesis_w_pipe.yaml"), seed=1).forward
    rng = np.random.default_rng(3)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.rows:
            run = run_of_length(base, n, rng)
            writes, loads = [], []
            for i in range(args.repeats):
                t0 = time.perf_counter()
                d = io.write_run(run, Path(tmp) / f"r{n}_{i}")
                writes.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                loaded = io.load_run(d)
                loads.append(time.perf_counter() - t0)
                assert loaded.imu.t_s.size == n
            rows.append((n, statistics.median(writes), statistics.median(loads)))
            print(f"{n} rows: write {rows[-1][1]:.3f} s, load {rows[-1][2]:.3f} s", flush=True)
    n0, w0, l0 = rows[0]
    lines = ["# Run directories: write and load time against length", "",
             f"Command: `python scripts/benchmark_io.py --rows {' '.join(map(str, args.rows))} --repeats {args.repeats}`. "
             "IMU and odometer rows at 100 Hz (the reference run's config and fixes); median of the repeats, one "
             "process, the shared 2-core machine. `per row vs first`: time per row against the shortest file's "
             "(1.0 = linear).", "",
             "| IMU rows | write s | load s | write per row vs first | load per row vs first |",
             "|---:|---:|---:|---:|---:|"]
    for n, w, ld in rows:
        lines.append(f"| {n} | {w:.3f} | {ld:.3f} | {(w / n) / (w0 / n0):.2f} | {(ld / n) / (l0 / n0):.2f} |")
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
