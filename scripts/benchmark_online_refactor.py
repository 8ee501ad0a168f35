#!/usr/bin/env python
"""Behaviour check of a refactor of the estimators (issue #16): the code at a baseline
commit against the working tree, side by side in one run.

For each seed of the reference W (configs/thesis_w_pipe.yaml, the A -> B pass) and
optionally the 1 km pipe (configs/pipe_1km.yaml, seed 1) the run is simulated once
(with the working tree's simulator, into a temporary run directory) and then estimated
by both trees, each in a subprocess of its own (``PYTHONPATH`` = that tree), the two
alternating seed by seed so that the machine's load falls on both alike:

- fg-batch (``graphmap.graph.estimate``) and fg-isam2 (``graphmap.online.live_replay``):
  max |p_n_m difference| over the output epochs [m] of each, against the 1e-6 m target;
- fg-isam2's update latency (online.csv ``update_ms``): p50 / p95 / max per tree, over
  every keyframe of every W seed (and of the 1 km run apart);
- the remarks (the report's text: the baseline's ``notes``, the working tree's
  ``remarks`` = the solver stages' rendering and the notes) compared line by line as
  sets, and the verdict and convergence.

Writes sample_runs/benchmarks/online_refactor.md. Usage:

    git worktree add /tmp/gm-base <commit>
    python scripts/benchmark_online_refactor.py --base /tmp/gm-base [--seeds 20] [--with-1km] [--skip-w]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TOL_M = 1e-6


# --- the worker: one tree, one run directory --------------------------------------------------
def worker(run_dir: str, out: str) -> None:
    import graphmap
    from graphmap import graph, online
    from graphmap.io import load_run

    run = load_run(run_dir)
    res = {"graphmap": str(Path(graphmap.__file__).resolve().parent)}
    arrays = {}
    for name, fn in (("fg-batch", lambda: graph.estimate(run)),
                     ("fg-isam2", lambda: online.live_replay(run))):
        t0 = time.perf_counter()
        r = fn()
        wall = time.perf_counter() - t0
        est = r if name == "fg-batch" else r.estimate
        remarks = list(getattr(est, "remarks", est.notes))
        q = est.quality
        res[name] = {"wall_s": wall, "remarks": remarks, "verdict": q.verdict if q else None,
                     "converged": q.converged if q else None, "reasons": list(q.reasons) if q else []}
        arrays[f"{name}/p_n_m"] = est.p_n_m
        arrays[f"{name}/t_s"] = est.t_s
        if name == "fg-isam2":
            arrays["fg-isam2/update_ms"] = np.array([1e3 * x.update_time_s for x in r.history])
    np.savez(out + ".npz", **arrays)
    Path(out + ".json").write_text(json.dumps(res))


# --- the driver ------------------------------------------------------------------------------
def _simulate(config: str, seed: int, run_dir: Path) -> None:
    subprocess.run([sys.executable, "-m", "graphmap.cli", "-q", "simulate", str(ROOT / "configs" / config),
                    "--out", str(run_dir), "--seed", str(seed)], check=True, cwd=ROOT)


def _estimate(tree: Path, run_dir: Path, out: Path) -> tuple[dict, dict]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", str(run_dir), str(out)],
                   check=True, env=env, cwd=tempfile.gettempdir())
    with np.load(str(out) + ".npz") as z:
        arrays = {k: z[k] for k in z.files}
    return json.loads(Path(str(out) + ".json").read_text()), arrays


def _dp(a: dict, b: dict, method: str) -> float:
    pa, pb = a[f"{method}/p_n_m"], b[f"{method}/p_n_m"]
    if pa.shape != pb.shape or not np.array_equal(a[f"{method}/t_s"], b[f"{method}/t_s"]):
        return float("inf")
    return float(np.max(np.linalg.norm(pa - pb, axis=1)))


def _stats(u: np.ndarray) -> str:
    return f"{np.median(u):.1f} / {np.percentile(u, 95):.1f} / {u.max():.1f}"


def _revision(tree: Path) -> str:
    """The tree's commit, and its uncommitted changes to graphmap/ (the estimators), if any."""
    rev = subprocess.run(["git", "-C", str(tree), "rev-parse", "HEAD"], capture_output=True, text=True,
                         check=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain", "--untracked-files=no", "--",
                            "graphmap"], capture_output=True, text=True, check=True).stdout.split("\n")
    dirty = [line[3:] for line in dirty if line.strip()]
    return f"`{rev}`" + (f" plus uncommitted changes to {', '.join(dirty)}" if dirty else "")


def compare(label: str, config: str, seeds, base: Path, head: Path, work: Path) -> tuple[list[str], dict]:
    rows, lat = [], {"base": [], "head": []}
    text_diffs, verdict_diffs = [], []
    trees = None
    for i, seed in enumerate(seeds):
        run_dir = work / f"{label}-{seed}"
        _simulate(config, seed, run_dir)
        order = [("base", base), ("head", head)] if i % 2 == 0 else [("head", head), ("base", base)]
        got = {}
        for which, tree in order:
            got[which] = _estimate(tree, run_dir, work / f"{label}-{seed}-{which}")
        (jb, ab), (jh, ah) = got["base"], got["head"]
        trees = (jb["graphmap"], jh["graphmap"])
        lat["base"].append(ab["fg-isam2/update_ms"])
        lat["head"].append(ah["fg-isam2/update_ms"])
        d_batch, d_isam = _dp(ab, ah, "fg-batch"), _dp(ab, ah, "fg-isam2")
        same_text = all(sorted(jb[m]["remarks"]) == sorted(jh[m]["remarks"]) for m in ("fg-batch", "fg-isam2"))
        if not same_text:
            for m in ("fg-batch", "fg-isam2"):
                sb, sh = set(jb[m]["remarks"]), set(jh[m]["remarks"])
                text_diffs.append(f"{label} seed {seed} {m}: only in base {sorted(sb - sh)}; only in head "
                                  f"{sorted(sh - sb)}")
        same_verdict = all((jb[m]["verdict"], jb[m]["converged"], jb[m]["reasons"])
                           == (jh[m]["verdict"], jh[m]["converged"], jh[m]["reasons"]) for m in ("fg-batch", "fg-isam2"))
        if not same_verdict:
            verdict_diffs.append(f"{label} seed {seed}: base {[(jb[m]['verdict'], jb[m]['converged']) for m in ('fg-batch', 'fg-isam2')]}"
                                 f", head {[(jh[m]['verdict'], jh[m]['converged']) for m in ('fg-batch', 'fg-isam2')]}")
        ub, uh = ab["fg-isam2/update_ms"], ah["fg-isam2/update_ms"]
        rows.append(f"| {seed} | {d_batch:.2e} | {d_isam:.2e} | {'yes' if max(d_batch, d_isam) <= TOL_M else 'NO'} "
                    f"| {jb['fg-isam2']['verdict']} / {jh['fg-isam2']['verdict']} | {'same' if same_text else 'DIFFERENT'} "
                    f"| {_stats(ub)} | {_stats(uh)} | {jb['fg-batch']['wall_s']:.1f} / {jh['fg-batch']['wall_s']:.1f} "
                    f"| {jb['fg-isam2']['wall_s']:.1f} / {jh['fg-isam2']['wall_s']:.1f} |")
        print(rows[-1], flush=True)
    lines = [f"### {label} ({config}, seeds {', '.join(str(s) for s in seeds)})", "",
             f"Trees: base `{trees[0]}` at {_revision(base)}, head `{trees[1]}` at {_revision(head)}.", "",
             "| seed | fg-batch max abs dp [m] | fg-isam2 max abs dp [m] | <= 1e-6 m | fg-isam2 verdict base / head "
             "| remarks (as sets) | latency base p50 / p95 / max [ms] | latency head p50 / p95 / max [ms] "
             "| fg-batch wall base / head [s] | fg-isam2 wall base / head [s] |",
             "|---|---|---|---|---|---|---|---|---|---|", *rows, ""]
    ub, uh = np.concatenate(lat["base"]), np.concatenate(lat["head"])
    lines += [f"All keyframe updates ({len(ub)} base, {len(uh)} head): p50 / p95 / max = base {_stats(ub)} ms, "
              f"head {_stats(uh)} ms.", ""]
    if text_diffs:
        lines += ["Remarks that differ:", ""] + [f"- {t}" for t in text_diffs] + [""]
    if verdict_diffs:
        lines += ["Verdicts that differ:", ""] + [f"- {t}" for t in verdict_diffs] + [""]
    return lines, {"base": ub, "head": uh}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worker", nargs=2, metavar=("RUN_DIR", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--base", type=Path, default=Path("/tmp/gm-base"), help="the baseline's worktree")
    ap.add_argument("--head", type=Path, default=ROOT, help="the tree to check (default: this one)")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--with-1km", action="store_true", help="also the 1 km pipe, seed 1 (minutes)")
    ap.add_argument("--skip-w", action="store_true", help="only the 1 km pipe (keeps the W section of --out)")
    ap.add_argument("--out", type=Path, default=ROOT / "sample_runs" / "benchmarks" / "online_refactor.md")
    a = ap.parse_args(argv)
    if a.worker:
        worker(*a.worker)
        return 0
    previous = a.out.read_text() if a.out.exists() else ""
    sections = {}
    marker = "### "
    for part in previous.split("\n" + marker)[1:]:
        sections[part.split(" ", 1)[0]] = marker + part.rstrip("\n") + "\n"
    with tempfile.TemporaryDirectory(prefix="gm-refactor-") as tmp:
        work = Path(tmp)
        if not a.skip_w:
            lines, _ = compare("W", "thesis_w_pipe.yaml", list(range(1, a.seeds + 1)), a.base, a.head, work)
            sections["W"] = "\n".join(lines)
        if a.with_1km:
            lines, _ = compare("1km", "pipe_1km.yaml", [1], a.base, a.head, work)
            sections["1km"] = "\n".join(lines)
    head = [
        "# Online smoother refactor (issue #16): baseline against the working tree", "",
        "`python scripts/benchmark_online_refactor.py --base /tmp/gm-base --seeds 20 --with-1km`: each run "
        "simulated once, then estimated by both trees in subprocesses, alternating. max abs dp: the largest "
        "distance between the two trees' output positions (`p_n_m`, every output epoch); target 1e-6 m. "
        "Latency: fg-isam2's `update_ms` (online.csv) per keyframe. Remarks: the report's text lines "
        "(baseline `notes`, head `remarks`), compared as sets (the order of a few lines changed: the solver "
        "stages come first).", "",
        "Each section names the commits it compared.", ""]
    text = "\n".join(head) + "\n" + "\n".join(sections[k].rstrip("\n") + "\n" for k in ("W", "1km") if k in sections)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(text)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
