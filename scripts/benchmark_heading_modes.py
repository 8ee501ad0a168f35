#!/usr/bin/env python
"""Heading-drift modes (graphmap.graph.modes, issue 12): fg-batch with and without the
mode search, side by side on the same simulated passes.

A pass fixed only at its two ends has other tracks that meet both fixes: the heading
turned by a + b t (a constant gyro-bias error b). On the 1 km pipe fg-batch settled in
the mirrored one on some seeds (54-58 m off with sigma 5-9 m). For each config, seed
and case (``oracle``: run.yaml states the true k with sigma 1e-4; ``-4.0 %`` / ``+4.0 %``:
run.yaml's k that far from the truth, with the default prior) the pass is estimated
with ``heading_modes`` false and true. Writes

    <out>/<tag>_runs.csv   one row per (config, seed, case, heading_modes)
    <out>/<tag>.md         per config, case and setting: median and worst max horizontal
                           error, RMS(err/sigma) east / north, how many runs a mode was
                           kept / found ambiguous, median wall time

Usage::

    python scripts/benchmark_heading_modes.py --configs configs/pipe_1km.yaml --seeds 6
    python scripts/benchmark_heading_modes.py --configs configs/thesis_w_pipe.yaml configs/curved_400m.yaml --seeds 4
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from benchmark_calibration import ORACLE_SIGMA, run_cases, stated  # noqa: E402
from graphmap.evaluate import metrics  # noqa: E402
from graphmap.graph import GraphOptions  # noqa: E402
from graphmap.pipeline import EstimatorConfig, estimate  # noqa: E402
from graphmap.sim import load_sim_config, simulate  # noqa: E402


def one_seed(args: tuple[str, int, tuple[float, ...]]) -> list[dict]:
    config_path, seed, offsets = args
    cfg = dataclasses.replace(load_sim_config(config_path), return_pass=False)
    base = simulate(cfg, seed=seed).forward
    k_true = base.sim_truth.odometer_scale_error
    cases = [("oracle", stated(base, k_true, ORACLE_SIGMA))]
    cases += [(f"{off * 100:+.1f} %", stated(base, k_true - off, base.config.odometer.scale_error_sigma))
              for off in offsets]
    rows = []
    for case, run in cases:
        for on in (False, True):
            t0 = time.perf_counter()
            est = estimate(run, "fg-batch", EstimatorConfig(fg=GraphOptions(heading_modes=on)))
            wall = time.perf_counter() - t0
            m = metrics(est, run)
            mode_note = next((n for n in est.remarks if n.startswith("heading-drift modes")), "")
            rows.append({"config": Path(config_path).stem, "seed": seed, "case": case, "heading_modes": on,
                         "wall_s": wall, "max_horizontal_m": m.trajectory.max_horizontal_m,
                         "max_height_m": m.trajectory.max_height_m,
                         "nees_e": m.consistency.east if m.consistency else np.nan,
                         "nees_n": m.consistency.north if m.consistency else np.nan,
                         "k_error": est.calibration.scale_error - k_true,
                         "verdict": est.quality.verdict if est.quality else "",
                         "mode_kept": "kept mode" in mode_note, "ambiguous": "AMBIGUOUS" in mode_note,
                         "modes_note": mode_note})
    print(f"{Path(config_path).stem} seed {seed} done", file=sys.stderr, flush=True)
    return rows


def summarise(df: pd.DataFrame) -> str:
    lines = ["| config | case | heading_modes | runs | max horiz p50 [m] | max horiz worst [m] | "
             "RMS(err/sigma) e / n | mode kept | ambiguous | verdicts | wall p50 [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (config, case, on), g in df.groupby(["config", "case", "heading_modes"], sort=False):
        cons = f"{np.sqrt(np.nanmean(g.nees_e ** 2)):.2f} / {np.sqrt(np.nanmean(g.nees_n ** 2)):.2f}"
        verdicts = ", ".join(f"{v} {n}" for v, n in g["verdict"].value_counts().items())
        lines.append(f"| {config} | {case} | {'on' if on else 'off'} | {len(g)} | {g.max_horizontal_m.median():.3f} | "
                     f"{g.max_horizontal_m.max():.3f} | {cons} | {int(g.mode_kept.sum())} | {int(g.ambiguous.sum())} | "
                     f"{verdicts} | {g.wall_s.median():.1f} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", nargs="+", default=[str(ROOT / "configs" / "pipe_1km.yaml")])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--offsets", nargs="+", type=float, default=[-0.04, 0.04],
                    help="run.yaml k = true k - offset (default: -0.04 0.04)")
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--tag", default="heading_modes", help="file name stem of the outputs")
    args = ap.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    work = [(c, s, tuple(args.offsets)) for c in args.configs for s in seeds]
    t0 = time.perf_counter()
    df = run_cases(one_seed, work, args.jobs, Path(args.out) / f"{args.tag}_runs.csv")
    out = Path(args.out)
    configs = [str(Path(c).resolve().relative_to(ROOT)) if ROOT in Path(c).resolve().parents else c
               for c in args.configs]
    cmd = " ".join(["python scripts/benchmark_heading_modes.py", "--configs", *configs, "--seeds", str(args.seeds),
                    "--first-seed", str(args.first_seed), "--offsets", *[f"{o:g}" for o in args.offsets],
                    "--tag", args.tag])
    text = (f"# Heading-drift modes: fg-batch with and without the mode search ({', '.join(configs)})\n\n"
            "Each pass is estimated twice, `heading_modes` off and on (graphmap.graph.modes). `oracle`: run.yaml "
            f"states the true k with sigma {ORACLE_SIGMA:g}; `-4.0 %` / `+4.0 %`: run.yaml's k = true k - offset "
            "with the default prior. Errors along the whole truth trajectory; RMS(err/sigma): RMS over seeds of "
            "each run's RMS(error / sigma). `mode kept`: runs where a re-solve from another mode had the lower "
            "cost; `ambiguous`: runs where the other mode was within 3 in cost (the verdict warns; sigma "
            "includes the modes' spread).\n\n"
            + summarise(df)
            + f"\nSeeds {seeds.start}-{seeds.stop - 1}; total wall time {time.perf_counter() - t0:.0f} s "
              f"({args.jobs} jobs on the shared 2-core machine). Command: `{cmd}`\n")
    (out / f"{args.tag}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
