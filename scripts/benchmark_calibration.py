#!/usr/bin/env python
"""Self-calibration benchmark (issue 12): does a pass recover its own odometer scale
error k whatever run.yaml's calibration says, at what accuracy, and with honest sigma?

For each config and seed the pass is simulated once (the simulator's default draws a
stale true k, see configs/*.yaml ``scale_error_residual_sigma``); then run.yaml's
``odometer.scale_error`` is set to ``true k - offset`` for each offset (a calibration
that many per cent stale) and the pass is estimated with each method. The "oracle"
case states the true k with ``odometer.scale_error_sigma: 1e-4`` (k known). Writes

    <out>/<tag>_runs.csv   one row per (config, seed, case, method)
    <out>/<tag>.md         per config, case and method: median |k error| and sigma(k),
                           median max horizontal / vertical error (and the ratio to the
                           oracle's), RMS(error / sigma) per axis, mount pitch error,
                           odometer increments rejected (and how many outside the true slips),
                           fg-isam2's largest distance from fg-batch's track

Usage (defaults: the cases of issue 12)::

    python scripts/benchmark_calibration.py --configs configs/thesis_w_pipe.yaml --seeds 20
    python scripts/benchmark_calibration.py --configs configs/curved_400m.yaml --seeds 3 \\
        --offsets -0.04 0.04 --tag calibration_400m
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
from graphmap.pipeline import METHODS, estimate, load_estimator_config
from graphmap.rundata import Run
from graphmap.sim import load_sim_config, simulate

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OFFSETS = (-0.04, -0.015, 0.015, 0.04)
ORACLE_SIGMA = 1e-4


def stated(run: Run, k: float, sigma: float | None) -> Run:
    """The run with run.yaml's odometer calibration replaced (k, its stated sigma)."""
    od = dataclasses.replace(run.config.odometer, scale_error=float(k), scale_error_sigma=sigma)
    return dataclasses.replace(run, config=dataclasses.replace(run.config, odometer=od))


def one_seed(args: tuple[str, int, tuple[float, ...], tuple[str, ...], str | None]) -> list[dict]:
    config_spec, seed, offsets, methods, estimator_config = args
    est_cfg = load_estimator_config(estimator_config)
    config_path, _, variant = config_spec.partition(":")
    cfg = dataclasses.replace(load_sim_config(config_path), return_pass=False)
    if variant == "nostops":  # the same pass without its intermediate stops
        cfg = dataclasses.replace(cfg, stops=())
    elif variant:
        raise SystemExit(f"{config_spec}: unknown variant {variant!r} (known: nostops)")
    name = Path(config_path).stem + (f":{variant}" if variant else "")
    t0 = time.perf_counter()
    base = simulate(cfg, seed=seed).forward
    sim_s = time.perf_counter() - t0
    k_true = base.sim_truth.odometer_scale_error
    cases = [("oracle", stated(base, k_true, ORACLE_SIGMA))]
    cases += [(f"{off * 100:+.1f} %", stated(base, k_true - off, base.config.odometer.scale_error_sigma))
              for off in offsets]
    rows = []
    slips = base.sim_truth.slips_s
    for case, run in cases:
        p_batch = None  # fg-batch's track of this case, for fg-isam2's agreement
        for method in methods:
            t1 = time.perf_counter()
            row = {"config": name, "seed": seed, "case": case, "method": method,
                   "k_true": k_true, "k_stated": run.config.odometer.scale_error, "sim_s": sim_s, "failed": ""}
            try:
                est = estimate(run, method, est_cfg)
            except Exception as exc:  # a failure is a result too
                rows.append({**row, "failed": repr(exc)})
                continue
            m = metrics(est, run)
            tr = m.trajectory
            row.update(wall_s=time.perf_counter() - t1, length_m=m.pipe_length_m,
                       max_horizontal_m=tr.max_horizontal_m, max_height_m=tr.max_height_m)
            if est.robust_weights is not None:
                w = est.robust_weights
                in_slip = np.zeros(len(w.t_s), bool)
                for a, b in slips:  # a rejected increment within 1 s of a true slip is a true rejection
                    in_slip |= (w.t_s >= a - 1.0) & (w.t_s <= b + 1.0)
                row.update(rejected=int(np.sum(w.weight < 0.5)),
                           rejected_outside_slips=int(np.sum((w.weight < 0.5) & ~in_slip)))
            if method == "fg-batch":
                p_batch = (est.t_s, est.p_n_m)
            elif method == "fg-isam2" and p_batch is not None:
                pb = np.column_stack([np.interp(est.t_s, p_batch[0], p_batch[1][:, j]) for j in range(3)])
                row["vs_fg_batch_max_m"] = float(np.max(np.linalg.norm(est.p_n_m - pb, axis=1)))
            if m.consistency is not None:
                row.update(nees_e=m.consistency.east, nees_n=m.consistency.north, nees_u=m.consistency.up)
            for cal in m.calibration:
                row[f"{cal.name}_est"] = cal.estimate
                row[f"{cal.name}_error"] = cal.error
                row[f"{cal.name}_sigma"] = cal.sigma
            q = getattr(est, "quality", None)
            if q is not None:
                row["verdict"] = q.verdict
            rows.append(row)
    print(f"{name} seed {seed} done", file=sys.stderr, flush=True)
    return rows


def run_cases(one_case, work: list, jobs: int, csv_path: Path) -> pd.DataFrame:
    """``one_case(w)`` (a list of row dicts) for every ``w`` of ``work``, on ``jobs``
    processes; the rows as a DataFrame, also written to ``csv_path``."""
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as pool:
            rows = [r for rs in pool.map(one_case, work) for r in rs]
    else:
        rows = [r for w in work for r in one_case(w)]
    df = pd.DataFrame(rows)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(csv_path, index=False)
    return df


def _med(s: pd.Series, scale: float = 1.0, fmt: str = "{:.3f}") -> str:
    s = pd.to_numeric(s, errors="coerce").dropna()
    return fmt.format(np.median(s) * scale) if len(s) else "—"


def _max(df: pd.DataFrame, col: str, fmt: str) -> str:
    s = pd.to_numeric(df[col], errors="coerce").dropna() if col in df else pd.Series(dtype=float)
    return fmt.format(s.max()) if len(s) else "—"


def summarise(df: pd.DataFrame) -> str:
    lines = ["| config | method | case | runs | failed | |k err| p50 [%] | sigma(k) p50 [%] | |pitch err| p50 [deg] "
             "| max horiz p50 [m] | vs oracle | max vert p50 [m] | vs oracle | RMS(err/sigma) e / n / u "
             "| rejected p50 | rejected outside the slips (max) | vs fg-batch max [m] | verdicts |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (config, method), g in df.groupby(["config", "method"], sort=False):
        ok_all = g[g["failed"] == ""]
        oracle = ok_all[ok_all.case == "oracle"]
        for case, c in g.groupby("case", sort=False):
            ok = c[c["failed"] == ""]

            def ratio(col: str) -> str:
                if not len(ok) or not len(oracle) or case == "oracle":
                    return "—"
                return f"{np.median(ok[col]) / np.median(oracle[col]):.2f}"

            cons = "—"
            if "nees_e" in ok and ok["nees_e"].notna().any():
                cons = " / ".join(f"{np.sqrt(np.nanmean(ok[k] ** 2)):.2f}" for k in ("nees_e", "nees_n", "nees_u"))
            kerr = (_med(ok["odometer_scale_error_error"].abs(), 100, "{:.3f}")
                    if "odometer_scale_error_error" in ok and case != "oracle" else "—")
            ksig = (_med(ok["odometer_scale_error_sigma"], 100, "{:.3f}")
                    if "odometer_scale_error_sigma" in ok and case != "oracle" else "—")
            perr = (_med(np.degrees(ok["mount_pitch_rad_error"].abs()), 1, "{:.3f}")
                    if "mount_pitch_rad_error" in ok else "—")
            verdicts = (", ".join(f"{v} {n}" for v, n in ok["verdict"].value_counts().items())
                        if "verdict" in ok else "—")
            lines.append(f"| {config} | {method} | {case} | {len(c)} | {len(c) - len(ok)} | {kerr} | {ksig} | {perr} | "
                         f"{_med(ok['max_horizontal_m'])} | {ratio('max_horizontal_m')} | "
                         f"{_med(ok['max_height_m'])} | {ratio('max_height_m')} | {cons} | "
                         f"{_med(ok['rejected'], 1, '{:.0f}') if 'rejected' in ok else '—'} | "
                         f"{_max(ok, 'rejected_outside_slips', '{:.0f}')} | {_max(ok, 'vs_fg_batch_max_m', '{:.4f}')} | "
                         f"{verdicts} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--configs", nargs="+", default=[str(ROOT / "configs" / "thesis_w_pipe.yaml")],
                    help="simulator configs; CONFIG:nostops runs CONFIG without its intermediate stops")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--offsets", nargs="+", type=float, default=list(DEFAULT_OFFSETS),
                    help="run.yaml k = true k - offset (default: -0.04 -0.015 0.015 0.04)")
    ap.add_argument("--methods", nargs="+", default=["fg-batch"], choices=METHODS)
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--tag", default="calibration", help="file name stem of the outputs")
    ap.add_argument("--config", default=None,
                    help="estimator options file (as graphmap run --config; default: the built-in defaults)")
    args = ap.parse_args()
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    work = [(c, s, tuple(args.offsets), tuple(args.methods), args.config) for c in args.configs for s in seeds]
    t0 = time.perf_counter()
    df = run_cases(one_seed, work, args.jobs, Path(args.out) / f"{args.tag}_runs.csv")
    out = Path(args.out)
    cmd = " ".join(["python scripts/benchmark_calibration.py", "--configs",
                    *[str(Path(c).relative_to(ROOT)) if Path(c).is_absolute() and ROOT in Path(c).parents else c
                      for c in args.configs],
                    "--seeds", str(args.seeds)]
                   + (["--first-seed", str(args.first_seed)] if args.first_seed != 1 else [])
                   + ["--offsets", *[f"{o:g}" for o in args.offsets],
                    "--methods", *args.methods, "--tag", args.tag] + (["--config", args.config] if args.config else []))
    text = (f"# Self-calibration: {', '.join(Path(c).name for c in args.configs)}\n\n"
            "run.yaml's k = true k - offset (a stale calibration) with the default prior; `oracle`: run.yaml "
            f"states the true k with sigma {ORACLE_SIGMA:g} (k known). Errors along the whole truth trajectory; "
            "p50 = median over seeds of each run's value; `vs oracle` = median / the oracle's median; "
            "RMS(err/sigma): RMS over seeds of each run's RMS(error / sigma).\n\n"
            + summarise(df)
            + f"\nSeeds {seeds.start}-{seeds.stop - 1}; total wall time {time.perf_counter() - t0:.0f} s "
              f"({args.jobs} jobs on the shared 2-core machine). Command: `{cmd}`\n")
    (out / f"{args.tag}.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
