#!/usr/bin/env python
"""Regenerate sample_runs/thesis-w-pipe/: the reference experiment simulated with a
fixed seed (A->B with the 6 s slip, and the return pass B->A), and the output of
`graphmap compare` on each pass, and both passes fused in one graph (`graphmap run
A B`, in two-way/), so a reader sees results without running anything.

    python scripts/make_sample_runs.py [--seed 1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from graphmap.pipeline import compare, run_method, simulate_to_dir

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "thesis-w-pipe"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = simulate_to_dir(ROOT / "configs" / "thesis_w_pipe.yaml", out / "run-a-to-b", seed=args.seed,
                           overwrite=True)
    # simulate_to_dir names the return pass <out>-return
    back = out / "run-b-to-a"
    if back.exists():
        import shutil
        shutil.rmtree(back)
    runs[1].rename(back)
    for run_dir, name in ((runs[0], "compare-a-to-b"), (back, "compare-b-to-a")):
        comp = compare(run_dir, out / name, progress=lambda m: print(m, file=sys.stderr))
        print(f"## {name}\n\n{comp.table_markdown}")
    est = run_method([runs[0], back], out / "two-way")
    print(f"two-way: {est.method} in {est.runtime_s:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
