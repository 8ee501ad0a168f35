#!/usr/bin/env python
"""Bend radius / bending strain against their sigma (graphmap.asbuilt, sigma from the
smoother's joint posterior, graphmap.graph.joint). For each config and seed: simulate
the A -> B pass, estimate with fg-batch, and compare the curvature over the span at
every station with the truth's (the same chord curvature on truth.csv, the simulator's
geometry, at the same chainage). Strain = D/2 x curvature, so its error/sigma is the
curvature's. The radius is compared where the true curvature is > 5 sigma (elsewhere
R = 1/kappa is not linear in the error). Writes <out>/asbuilt.md and asbuilt_runs.csv.

    python scripts/benchmark_asbuilt.py --seeds 2 [--configs configs/thesis_w_pipe.yaml ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd

from graphmap import asbuilt as A
from graphmap.evaluate import centreline, truth_centreline_enu
from graphmap.pipeline import estimate
from graphmap.sim import load_sim_config, simulate

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIGS = ("configs/thesis_w_pipe.yaml", "configs/curved_bore.yaml")


def one(config: str, seed: int) -> dict:
    cfg = dataclasses.replace(load_sim_config(ROOT / config), return_pass=False)
    run = simulate(cfg, seed=seed).forward
    t0 = time.perf_counter()
    est = estimate(run, "fg-batch")
    dt = time.perf_counter() - t0
    cl = centreline(est, None)
    b = A.bend_profile(cl, est, run.config.pipe)
    tc = truth_centreline_enu(run, cl.frame)
    kt = A.menger_curvature(*np.moveaxis(A.span_points(tc[0], tc[1], b.chainage_m, b.span_m), 1, 0))
    sk = b.sigma_curvature_per_m
    z = (b.curvature_per_m - kt) / sk
    bend = kt > 5 * sk
    zr = (b.radius_m[bend] - 1 / kt[bend]) / b.sigma_radius_m[bend]
    return {"config": Path(config).stem, "seed": seed, "stations": len(z), "rms_z_curvature": float(np.sqrt(np.nanmean(z ** 2))),
            "p95_abs_z": float(np.nanpercentile(np.abs(z), 95)), "rms_z_radius": float(np.sqrt(np.nanmean(zr ** 2))) if bend.any() else np.nan,
            "radius_stations": int(bend.sum()), "median_sigma_curv": float(np.nanmedian(sk)),
            "max_true_curv": float(np.nanmax(kt)), "rms_err_curv": float(np.sqrt(np.nanmean((b.curvature_per_m - kt) ** 2))),
            "estimate_s": dt}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--configs", nargs="*", default=list(DEFAULT_CONFIGS))
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks"))
    a = ap.parse_args()
    rows = [one(c, s) for c in a.configs for s in range(a.seeds)]
    df = pd.DataFrame(rows)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "asbuilt_runs.csv", index=False)
    md = ["# Bend radius / strain against sigma (fg-batch, joint posterior, span 3 m)", "",
          f"`python scripts/benchmark_asbuilt.py --seeds {a.seeds}`; per run: RMS(error/sigma) of the curvature "
          "(= of the strain) over every station, of the radius where the true curvature > 5 sigma.", "",
          "| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    md += ["| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in r) + " |"
           for r in df.itertuples(index=False)]
    (out / "asbuilt.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
