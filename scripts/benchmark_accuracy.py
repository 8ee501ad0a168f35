#!/usr/bin/env python
"""Monte Carlo accuracy benchmark: N seeds of the reference pipe, with and without
the wheel slip, through every method. Writes

    <out>/accuracy_runs.csv   one row per (seed, slip, method)
    <out>/accuracy.md         median and 90th percentile of the max horizontal and
                              height errors per method, consistency (error / sigma),
                              scale-error recovery, runtime

Errors are taken along the whole truth trajectory (every IMU epoch), which is
stricter than the thesis's rope marks. Usage:

    python scripts/benchmark_accuracy.py --seeds 20 [--methods fg-batch ekf-tc-robust] [--jobs 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

from graphmap.evaluate import metrics
from graphmap.pipeline import METHODS, estimate
from graphmap.sim import load_sim_config, simulate

ROOT = Path(__file__).resolve().parents[1]


def one_seed(args: tuple[str, int, tuple[str, ...]]) -> list[dict]:
    config_path, seed, methods = args
    cfg = load_sim_config(config_path)
    no_slip = dataclasses.replace(cfg, odometer=dataclasses.replace(cfg.odometer, slips_s=()),
                                  return_pass=False)
    with_slip = dataclasses.replace(cfg, return_pass=False)
    rows = []
    for slip, c in (("slip", with_slip), ("no-slip", no_slip)):
        run = simulate(c, seed=seed).forward
        for method in methods:
            t0 = time.perf_counter()
            try:
                est = estimate(run, method)
            except Exception as exc:  # a failure is a result too: record it
                rows.append({"seed": seed, "slip": slip, "method": method, "failed": repr(exc)})
                continue
            wall = time.perf_counter() - t0
            m = metrics(est, run)
            tr = m.trajectory
            row = {"seed": seed, "slip": slip, "method": method, "failed": "",
                   "max_horizontal_m": tr.max_horizontal_m, "max_height_m": tr.max_height_m,
                   "rms_n_m": tr.north.rms_m, "rms_e_m": tr.east.rms_m, "rms_h_m": tr.height.rms_m,
                   "marker_max_horizontal_m": m.markers.max_horizontal_m if m.markers else np.nan,
                   "marker_max_height_m": m.markers.max_height_m if m.markers else np.nan,
                   "wall_s": wall}
            if m.consistency is not None:
                row.update(nees_e=m.consistency.east, nees_n=m.consistency.north, nees_u=m.consistency.up)
            for cal in m.calibration:
                if cal.error is not None:
                    row[f"{cal.name}_error"] = cal.error
                    row[f"{cal.name}_sigma"] = cal.sigma
            rows.append(row)
    print(f"seed {seed} done", file=sys.stderr, flush=True)
    return rows


def summarise(df: pd.DataFrame, seeds: int) -> str:
    lines = [f"# Accuracy over {seeds} seeds of the simulated reference pipe", "",
             "Errors along the whole truth trajectory (every 0.01 s), metres. "
             "`p50`/`p90`: median and 90th percentile over seeds of each run's maximum error. "
             "Consistency: RMS over seeds of each run's RMS(error / sigma) per axis (1 is ideal). "
             "Scale: median |k estimate - k true|.", "",
             "| method | slip | runs | failed | max horiz p50 | max horiz p90 | max height p50 | max height p90 "
             "| consistency e / n / u | scale err p50 | wall p50 [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (method, slip), g in df.groupby(["method", "slip"], sort=False):
        ok = g[g["failed"] == ""]
        cons = "—"
        if "nees_e" in ok and ok["nees_e"].notna().any():
            cons = " / ".join(f"{np.sqrt(np.nanmean(ok[c] ** 2)):.2f}" for c in ("nees_e", "nees_n", "nees_u"))
        scale = "—"
        if "odometer_scale_error_error" in ok and ok["odometer_scale_error_error"].notna().any():
            scale = f"{np.nanmedian(np.abs(ok['odometer_scale_error_error'])) * 100:.2f} %"
        q = lambda col, p: f"{np.nanpercentile(ok[col], p):.3f}" if len(ok) else "—"  # noqa: E731
        lines.append(f"| {method} | {slip} | {len(g)} | {len(g) - len(ok)} | {q('max_horizontal_m', 50)} | "
                     f"{q('max_horizontal_m', 90)} | {q('max_height_m', 50)} | {q('max_height_m', 90)} | {cons} | "
                     f"{scale} | {q('wall_s', 50)} |")
    slip_cost = []
    for method, g in df[df["failed"] == ""].groupby("method", sort=False):
        a = g[g.slip == "slip"].set_index("seed")["max_horizontal_m"]
        b = g[g.slip == "no-slip"].set_index("seed")["max_horizontal_m"]
        common = a.index.intersection(b.index)
        if len(common):
            slip_cost.append(f"| {method} | {np.median(a[common]) / np.median(b[common]) - 1:+.1%} |")
    lines += ["", "Cost of the 6 s slip (median max horizontal error, slip vs the same seeds without it):", "",
              "| method | change |", "|---|---|", *slip_cost]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--config", default=str(ROOT / "configs" / "thesis_w_pipe.yaml"))
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--tag", default="accuracy", help="file name stem of the outputs")
    args = ap.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    work = [(args.config, s, tuple(args.methods)) for s in seeds]
    t0 = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            rows = [r for rs in pool.map(one_seed, work) for r in rs]
    else:
        rows = [r for w in work for r in one_seed(w)]
    df = pd.DataFrame(rows)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / f"{args.tag}_runs.csv", index=False)
    text = summarise(df, args.seeds) + f"\nConfig `{Path(args.config).name}`, seeds {seeds.start}–{seeds.stop - 1}, " \
        f"total wall time {time.perf_counter() - t0:.0f} s. Command: `python scripts/benchmark_accuracy.py " \
        f"--seeds {args.seeds} --methods {' '.join(args.methods)}`\n"
    (out / f"{args.tag}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
