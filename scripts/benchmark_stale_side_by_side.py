#!/usr/bin/env python
"""The same run directories through two revisions of graphmap, side by side: the stale-
calibration case of issue 12 (configs/curved_bore.yaml with the true k drawn 3 % (1 sigma)
from run.yaml's 1.3 %, seeds 1-3, simulated by the *older* revision so both see the same
data) and any real logs. Run it once per revision with that revision on PYTHONPATH::

    git worktree add /tmp/old 94f9aeda142f938069c148abdde7d409e461696a
    PYTHONPATH=/tmp/old python scripts/benchmark_stale_side_by_side.py simulate /tmp/side
    PYTHONPATH=/tmp/old python scripts/benchmark_stale_side_by_side.py estimate /tmp/side ../shared/real/* --tag old
    python scripts/benchmark_stale_side_by_side.py estimate /tmp/side ../shared/real/* --tag new

One line per (run, method): run.yaml's k, the true k, the estimate +- sigma, max horizontal
(and % of length) and max vertical error.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import graphmap
from graphmap.evaluate import metrics
from graphmap.io import load_run, write_run
from graphmap.pipeline import estimate

# the revision's own config (an older revision does not read a newer config's keys)
CONFIG = Path(graphmap.__file__).resolve().parents[1] / "configs" / "curved_bore.yaml"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("action", choices=("simulate", "estimate"))
    ap.add_argument("side_dir", help="where the simulated stale-calibration runs are (written by simulate)")
    ap.add_argument("real", nargs="*", help="further run directories (estimate)")
    ap.add_argument("--tag", default="")
    ap.add_argument("--methods", nargs="+", default=["fg-batch", "ekf-tc-robust-fb"])
    args = ap.parse_args()
    side = Path(args.side_dir)
    if args.action == "simulate":
        from graphmap.sim import load_sim_config, simulate

        cfg = load_sim_config(CONFIG)
        cfg = dataclasses.replace(cfg, return_pass=False,
                                  odometer=dataclasses.replace(cfg.odometer, scale_error_residual_sigma=0.03))
        for seed in (1, 2, 3):
            write_run(simulate(cfg, seed=seed).forward, side / f"curved_bore_stale_seed{seed}", overwrite=True)
        return 0
    for d in sorted(side.iterdir()) + [Path(p) for p in args.real]:
        try:
            run = load_run(d)
        except Exception as exc:  # an older revision may not read a newer run directory
            print(args.tag, d.name, "load failed:", str(exc).splitlines()[0][:100])
            continue
        for method in args.methods:
            est = estimate(run, method)
            tr = metrics(est, run).trajectory
            c = est.calibration
            k_true = run.sim_truth.odometer_scale_error * 100 if run.sim_truth else float("nan")
            sig = c.scale_error_sigma or 0.0
            print(args.tag, d.name, method, f"k run.yaml {run.config.odometer.scale_error * 100:+.2f} % true "
                  f"{k_true:+.2f} % estimate {c.scale_error * 100:+.2f} +- {sig * 100:.2f} %; max horizontal "
                  f"{tr.max_horizontal_m:.3f} m ({tr.max_horizontal_pct:.2f} %), max vertical {tr.max_height_m:.3f} m",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
