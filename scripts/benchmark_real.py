#!/usr/bin/env python
"""Real logs with RTK truth: the estimators on run directories no simulator made.

The logs are not part of the project (their dataset states no licence for
redistribution); point the script at a directory of run directories, e.g. the
two car logs of the Wheel-Inertial Dataset converted as described in their README
(``../shared/real``). run.yaml states ``scale_error: 0`` (an uncalibrated wheel); the
reference k is what the README gives. Writes ``<out>/<tag>.md``::

    python scripts/benchmark_real.py ../shared/real --reference-k wid-trial08=0.0330 \\
        --reference-k wid-trial09=0.0324 --methods fg-batch ekf-tc-robust-fb
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from graphmap.evaluate import metrics
from graphmap.io import load_run
from graphmap.pipeline import METHODS, estimate, load_estimator_config

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("root", help="a directory of run directories")
    ap.add_argument("--reference-k", action="append", default=[], metavar="RUN=K",
                    help="the odometer scale error the log's documentation gives")
    ap.add_argument("--methods", nargs="+", default=["fg-batch"], choices=METHODS)
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks"))
    ap.add_argument("--tag", default="calibration_real")
    ap.add_argument("--config", default=None,
                    help="estimator options file (as graphmap run --config; default: the built-in defaults)")
    args = ap.parse_args()
    est_cfg = load_estimator_config(args.config)
    ref = {k: float(v) for k, v in (item.split("=", 1) for item in args.reference_k)}
    runs = sorted(p for p in Path(args.root).iterdir() if (p / "run.yaml").is_file())
    lines = ["| run | method | path [m] | k estimate ± σ [%] | reference k [%] | k error [%] "
             "| max horizontal [m] | [% of path] | max vertical [m] | RMS(err/σ) e / n / u | verdict | wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for d in runs:
        run = load_run(d)
        for method in args.methods:
            t0 = time.perf_counter()
            est = estimate(run, method, est_cfg)
            wall = time.perf_counter() - t0
            m = metrics(est, run)
            tr = m.trajectory if m.trajectory is not None else m.primary
            c = est.calibration
            k_ref = ref.get(d.name)
            sig = "" if c is None or c.scale_error_sigma is None else f" ± {c.scale_error_sigma * 100:.2f}"
            cons = ("—" if m.consistency is None else
                    f"{m.consistency.east:.2f} / {m.consistency.north:.2f} / {m.consistency.up:.2f}")
            lines.append(
                f"| {d.name} | {method} | {m.pipe_length_m:.0f} | "
                f"{'—' if c is None else f'{c.scale_error * 100:+.2f}{sig}'} | "
                f"{'—' if k_ref is None else f'{k_ref * 100:+.2f}'} | "
                f"{'—' if k_ref is None or c is None else f'{(c.scale_error - k_ref) * 100:+.2f}'} | "
                f"{tr.max_horizontal_m:.3f} | {tr.max_horizontal_pct:.2f} | {tr.max_height_m:.3f} | {cons} | "
                f"{est.quality.verdict if est.quality else '—'} | {wall:.1f} |")
            print(lines[-1], file=sys.stderr, flush=True)
    text = (f"# Real logs ({Path(args.root).name}: {', '.join(d.name for d in runs)})\n\n"
            "Errors against the RTK truth trajectory. run.yaml states k = 0 (uncalibrated wheel).\n\n"
            + "\n".join(lines) + "\n\nCommand: `python scripts/benchmark_real.py " + " ".join(sys.argv[1:]) + "`\n")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.tag}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
