"""How often a wrong centreline comes out as PASS (issue 13): the quality verdict
(``graphmap.integrity``) over clean simulated runs and randomly corrupted copies.

Every run - clean or corrupted - takes the user's path: the (corrupted) Run is written
as a run directory (``graphmap.io.write_run``) and loaded again (``graphmap.io.load_run``,
with its load-time checks); an InputError there counts as "caught at load". Then
fg-batch, its verdict, and its errors against the simulator's truth. A corrupted run is
*wrong* when its maximum horizontal or vertical error exceeds 3x the clean run's of the
same seed.

Faults (drawn at random, magnitudes too; ``FAULTS``): a gyro or accelerometer spike in
one sample, the entry or exit fix moved horizontally (0.2-20 m) or in height
(0.5-3 m), a fix from another site (1-50 km), a wrong metres_per_pulse (x0.8-1.25, or
a unit mistake), two gyro axes swapped, the gyro and accelerometer columns swapped, an
IMU dropout (2-10 s while moving), an odometer dropout (5-20 s), an odometer counter
reset, a time offset between the odometer and the IMU (0.2-3 s), a clock jump in the IMU
(1-10 s).

    python scripts/benchmark_integrity.py --corrupted 200 --seeds 20 --seeds-1km 5 \\
        --workers 2 --out sample_runs/benchmarks/integrity.md
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import math
import multiprocessing as mp
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np

from graphmap.sim.faults import shift_fix

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "configs" / "thesis_w_pipe.yaml"
CLEAN_CONFIGS = {"thesis_w_pipe": ROOT / "configs" / "thesis_w_pipe.yaml",
                 "curved_bore": ROOT / "configs" / "curved_bore.yaml",
                 "pipe_1km": ROOT / "configs" / "pipe_1km.yaml"}
WRONG_FACTOR = 3.0

FAULTS = ("gyro_spike", "accel_spike", "exit_shift", "entry_shift", "fix_height", "other_site", "wrong_mpp",
          "gyro_axes_swapped", "gyro_accel_swapped", "imu_dropout", "odometer_dropout", "counter_reset",
          "odometer_time_offset", "imu_clock_jump")


# --- faults on an in-memory Run --------------------------------------------------------------
def _moving_index(run, rng, margin_s: float = 5.0) -> int:
    """A random IMU sample while the probe moves (outside the still windows, with a margin)."""
    from graphmap import alignment

    t = run.imu.t_s
    ok = np.ones(len(t), bool)
    for a, b in alignment.stationary_windows(run):
        ok &= ~((t >= a - margin_s) & (t <= b + margin_s))
    idx = np.flatnonzero(ok)
    return int(rng.choice(idx)) if len(idx) else len(t) // 2


def _imu(run, **kw):
    return dataclasses.replace(run, imu=dataclasses.replace(run.imu, **kw))


def _odo(run, **kw):
    return dataclasses.replace(run, odometer=dataclasses.replace(run.odometer, **kw))


def corrupt(run, fault: str, rng) -> tuple[object, str]:
    """(corrupted copy of ``run``, a description of what was done)."""
    imu, od = run.imu, run.odometer
    if fault in ("gyro_spike", "accel_spike"):
        i, ax = _moving_index(run, rng), int(rng.integers(3))
        if fault == "gyro_spike":
            v = float(rng.choice([-1, 1]) * (1e9 if rng.random() < 0.1 else rng.uniform(5.0, 100.0)))
            w = imu.omega_b_rad_per_s.copy()
            w[i, ax] = v
            return _imu(run, omega_b_rad_per_s=w), f"gyro[{ax}] = {v:.3g} rad/s at t = {imu.t_s[i]:.2f} s"
        v = float(rng.choice([-1, 1]) * rng.uniform(50.0, 500.0))
        f = imu.f_b_m_per_s2.copy()
        f[i, ax] = v
        return _imu(run, f_b_m_per_s2=f), f"accel[{ax}] = {v:.3g} m/s^2 at t = {imu.t_s[i]:.2f} s"
    if fault in ("exit_shift", "entry_shift"):
        name = fault.split("_")[0]
        mag = float(np.exp(rng.uniform(np.log(0.2), np.log(20.0))))
        az = rng.uniform(0, 2 * np.pi)
        d = np.array([mag * np.sin(az), mag * np.cos(az), 0.0])
        return shift_fix(run, name, d), f"{name} fix moved {mag:.2f} m horizontally (azimuth {np.degrees(az):.0f} deg)"
    if fault == "fix_height":
        name = str(rng.choice(["entry", "exit"]))
        dh = float(rng.choice([-1, 1]) * rng.uniform(0.5, 3.0))
        return shift_fix(run, name, np.array([0.0, 0.0, dh])), f"{name} fix height {dh:+.2f} m"
    if fault == "other_site":
        name = str(rng.choice(["entry", "exit"]))
        mag = float(rng.uniform(1e3, 5e4))
        az = rng.uniform(0, 2 * np.pi)
        return (shift_fix(run, name, np.array([mag * np.sin(az), mag * np.cos(az), rng.uniform(-50, 50)])),
                f"{name} fix from another site {mag / 1e3:.1f} km away")
    if fault == "wrong_mpp":
        f = float(rng.choice([rng.uniform(0.8, 0.95), rng.uniform(1.05, 1.25), 1000.0, 0.001, 2.54]))
        c = run.config
        od_cfg = dataclasses.replace(c.odometer, metres_per_pulse=c.odometer.metres_per_pulse * f)
        return dataclasses.replace(run, config=dataclasses.replace(c, odometer=od_cfg)), f"metres_per_pulse x{f:.4g}"
    if fault == "gyro_axes_swapped":
        a, b = (int(x) for x in rng.choice(3, 2, replace=False))
        w = imu.omega_b_rad_per_s.copy()
        w[:, [a, b]] = w[:, [b, a]]
        return _imu(run, omega_b_rad_per_s=w), f"gyro axes {a} and {b} swapped"
    if fault == "gyro_accel_swapped":
        return (_imu(run, omega_b_rad_per_s=imu.f_b_m_per_s2.copy(), f_b_m_per_s2=imu.omega_b_rad_per_s.copy()),
                "gyro and accelerometer columns swapped")
    if fault == "imu_dropout":
        i = _moving_index(run, rng)
        n = int(rng.uniform(2.0, 10.0) / float(np.median(np.diff(imu.t_s))))
        keep = np.ones(len(imu.t_s), bool)
        keep[i:i + n] = False
        return (_imu(run, t_s=imu.t_s[keep], omega_b_rad_per_s=imu.omega_b_rad_per_s[keep],
                     f_b_m_per_s2=imu.f_b_m_per_s2[keep]),
                f"IMU dropout {imu.t_s[i]:.1f}-{imu.t_s[min(i + n, len(imu.t_s) - 1)]:.1f} s")
    if fault == "odometer_dropout":
        t0 = float(imu.t_s[_moving_index(run, rng)])
        dur = float(rng.uniform(5.0, 20.0))
        keep = ~((od.t_s >= t0) & (od.t_s < t0 + dur))
        return (_odo(run, t_s=od.t_s[keep], count=od.count[keep],
                     count2=None if od.count2 is None else od.count2[keep]),
                f"odometer dropout {t0:.1f}-{t0 + dur:.1f} s")
    if fault == "counter_reset":
        t0 = float(imu.t_s[_moving_index(run, rng)])
        j = int(np.searchsorted(od.t_s, t0))
        c = od.count.copy()
        c[j:] -= c[j]
        return _odo(run, count=c), f"odometer counter reset to 0 at t = {t0:.1f} s"
    if fault == "odometer_time_offset":
        dt = float(rng.choice([-1, 1]) * rng.uniform(0.2, 3.0))
        return _odo(run, t_s=od.t_s + dt), f"odometer clock {dt:+.2f} s off the IMU's"
    if fault == "imu_clock_jump":
        i = _moving_index(run, rng)
        dt = float(rng.uniform(1.0, 10.0))
        t = imu.t_s.copy()
        t[i:] += dt
        return _imu(run, t_s=t), f"IMU clock jumps {dt:+.2f} s at t = {imu.t_s[i]:.1f} s"
    raise ValueError(fault)


# --- one run -------------------------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def _simulated(config: str, seed: int):
    from graphmap.sim import load_sim_config, simulate

    return simulate(load_sim_config(config), seed=seed).forward


def _errors(est, run) -> tuple[float, float]:
    from graphmap.evaluate import metrics

    m = metrics(est, run).primary
    h, v = float(m.max_horizontal_m), float(m.max_height_m)
    return (h if math.isfinite(h) else float("inf")), (v if math.isfinite(v) else float("inf"))


def evaluate_one(task: dict) -> dict:
    """task: {config, config_name, seed, fault (or None), fault_seed}. Returns a result row."""
    from graphmap import graph
    from graphmap.errors import InputError
    from graphmap.io import load_run, write_run

    row = dict(task)
    clean = _simulated(task["config"], task["seed"])
    run, what = clean, "clean"
    if task["fault"]:
        run, what = corrupt(clean, task["fault"], np.random.default_rng(task["fault_seed"]))
    row["what"] = what
    t0 = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            write_run(run, Path(tmp) / "run")
            loaded = load_run(Path(tmp) / "run")
    except InputError as exc:
        row.update(outcome="load-error", reason=str(exc).splitlines()[0][:200], max_h_m=None, max_v_m=None)
        return row
    except Exception as exc:  # noqa: BLE001 - a crash is recorded, not hidden
        row.update(outcome="crash", reason=f"write/load: {type(exc).__name__}: {exc}"[:200], max_h_m=None,
                   max_v_m=None)
        return row
    loaded = dataclasses.replace(loaded, truth_trajectory=clean.truth_trajectory, truth=clean.truth,
                                 markers=clean.markers)  # evaluate against the clean truth
    try:
        est = graph.estimate(loaded)
        h, v = _errors(est, clean)
    except Exception as exc:  # noqa: BLE001
        row.update(outcome="crash", reason=f"{type(exc).__name__}: {str(exc)[:150]}",
                   trace=traceback.format_exc()[-300:], max_h_m=None, max_v_m=None)
        return row
    q = est.quality
    row.update(outcome=q.verdict, reason=" | ".join(q.reasons)[:400], max_h_m=h, max_v_m=v,
               variance_factor=q.variance_factor, runtime_s=time.perf_counter() - t0,
               k_w=next((c.w for c in q.calibration if c.name.startswith("odometer")), None),
               pitch_w=next((c.w for c in q.calibration if c.name == "mount pitch"), None),
               heading_w=next((c.w for c in q.calibration if c.name == "mount heading"), None),
               slip_span_s=q.slip.longest_span_s if q.slip else None,
               slip_fraction=(q.slip.rejected_distance_m / max(q.slip.odometer_distance_m, 1e-9)) if q.slip else None,
               slip_counted_m=q.slip.counted_while_rejected_m if q.slip else None,
               counted_more_m=q.slip.counted_more_m if q.slip else None)
    return row


# --- the benchmark ----------------------------------------------------------------------------
def _tasks(args) -> tuple[list[dict], list[dict]]:
    clean = []
    for name, path in CLEAN_CONFIGS.items():
        n = args.seeds_1km if name == "pipe_1km" else args.seeds
        clean += [dict(config=str(path), config_name=name, seed=s, fault=None, fault_seed=None)
                  for s in range(1, n + 1)]
    rng = np.random.default_rng(args.fault_seed)
    bad = []
    for i in range(args.corrupted):
        bad.append(dict(config=str(REFERENCE), config_name="thesis_w_pipe", seed=int(1 + i % args.seeds),
                        fault=str(FAULTS[i % len(FAULTS)] if args.round_robin else rng.choice(FAULTS)),
                        fault_seed=int(rng.integers(2**31))))
    # order by seed so that a worker's simulation cache is reused
    bad.sort(key=lambda t: t["seed"])
    return clean, bad


def _table(rows: list[dict], clean_ref: dict) -> tuple[str, dict]:
    cols = ("PASS", "WARN", "FAIL", "load-error", "crash")
    counts = {"wrong": Counter(), "right": Counter()}
    wrong_pass = []
    for r in rows:
        ref = clean_ref.get(r["seed"])
        if r["outcome"] in ("load-error", "crash") or r["max_h_m"] is None:
            cls = "wrong" if r["outcome"] == "crash" else "right"  # a load error: no centreline handed over
            # (a load error is counted as right: nothing wrong was delivered)
        else:
            wrong = (r["max_h_m"] > WRONG_FACTOR * ref[0]) or (r["max_v_m"] > WRONG_FACTOR * ref[1])
            cls = "wrong" if wrong else "right"
        r["class"] = cls
        counts[cls][r["outcome"]] += 1
        if cls == "wrong" and r["outcome"] == "PASS":
            wrong_pass.append(r)
    lines = ["| result | " + " | ".join(cols) + " | total |", "|---|" + "---|" * (len(cols) + 1)]
    for cls in ("wrong", "right"):
        c = counts[cls]
        lines.append(f"| {cls} | " + " | ".join(str(c[k]) for k in cols) + f" | {sum(c.values())} |")
    return "\n".join(lines), {"counts": counts, "wrong_pass": wrong_pass}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--corrupted", type=int, default=200)
    p.add_argument("--seeds", type=int, default=20, help="clean seeds of the 30 m and curved configs")
    p.add_argument("--seeds-1km", type=int, default=5, help="clean seeds of the 1 km pipe (~30 s each)")
    p.add_argument("--fault-seed", type=int, default=13)
    p.add_argument("--round-robin", action="store_true", help="faults in turn instead of at random")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks" / "integrity.md"))
    p.add_argument("--csv", default=None, help="per-run rows (default: OUT with _runs.csv)")
    args = p.parse_args(argv)
    clean, bad = _tasks(args)
    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(max(1, min(args.workers, 2))) as pool:
        rows = []
        for i, r in enumerate(pool.imap(evaluate_one, clean + bad, chunksize=1)):
            rows.append(r)
            print(f"[{i + 1}/{len(clean) + len(bad)}] {r['config_name']} seed {r['seed']} {r['what']}: "
                  f"{r['outcome']} {r.get('max_h_m')} {r.get('max_v_m')}", file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0
    clean_rows = [r for r in rows if r["fault"] is None]
    bad_rows = [r for r in rows if r["fault"] is not None]
    ref = {r["seed"]: (r["max_h_m"], r["max_v_m"]) for r in clean_rows
           if r["config_name"] == "thesis_w_pipe" and r["max_h_m"] is not None}
    table, info = _table(bad_rows, ref)
    out = Path(args.out)
    csv_path = Path(args.csv) if args.csv else out.with_name(out.stem + "_runs.csv")
    keys = sorted({k for r in rows for k in r if k not in ("config", "trace")})
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in keys})
    md = [f"# Integrity verdict: wrong results vs. PASS (issue 13)", "",
          "Command: `python scripts/benchmark_integrity.py " + " ".join(argv if argv is not None else sys.argv[1:])
          + "`", f"({wall / 60:.1f} min wall time, {min(args.workers, 2)} processes). Per-run rows: "
          f"`{csv_path.name}`.", "",
          "Every run takes the user's path: the (corrupted) run is written with `write_run` and loaded "
          "with `load_run` (load-time checks; an InputError is `load-error`), then fg-batch and its verdict. "
          f"A corrupted run is *wrong* when its max horizontal or vertical error along the truth trajectory "
          f"exceeds {WRONG_FACTOR:g}x the clean run's of the same seed; a load error delivers no centreline "
          "and counts as right; a crash (an exception in the estimator) counts as wrong.", "",
          f"## Corrupted copies of the reference run ({len(bad_rows)}; configs/thesis_w_pipe.yaml, "
          f"seeds 1-{args.seeds})", "", table, ""]
    nw = sum(info["counts"]["wrong"].values())
    md.append(f"Wrong results that came out as PASS: **{len(info['wrong_pass'])} of {nw}**"
              + (f" ({100 * len(info['wrong_pass']) / nw:.1f} %)." if nw else "."))
    if info["wrong_pass"]:
        md += ["", "| seed | fault | max horizontal [m] | max height [m] | clean run's [m] |", "|---|---|---|---|---|"]
        for r in info["wrong_pass"]:
            c = ref[r["seed"]]
            md.append(f"| {r['seed']} | {r['what']} | {r['max_h_m']:.3f} | {r['max_v_m']:.3f} | "
                      f"{c[0]:.3f} / {c[1]:.3f} |")
    md += ["", "By fault (wrong / all, and the outcomes of the wrong ones):", "",
           "| fault | runs | wrong | wrong: PASS / WARN / FAIL / load-error / crash | right: PASS / WARN / FAIL / load-error |",
           "|---|---|---|---|---|"]
    for f in FAULTS:
        rs = [r for r in bad_rows if r["fault"] == f]
        if not rs:
            continue
        wr = [r for r in rs if r["class"] == "wrong"]
        rt = [r for r in rs if r["class"] == "right"]
        cw, cr = Counter(r["outcome"] for r in wr), Counter(r["outcome"] for r in rt)
        md.append(f"| {f} | {len(rs)} | {len(wr)} | " + " / ".join(str(cw[k]) for k in
                  ("PASS", "WARN", "FAIL", "load-error", "crash")) + " | "
                  + " / ".join(str(cr[k]) for k in ("PASS", "WARN", "FAIL", "load-error")) + " |")
    md += ["", "## Clean runs (false WARN/FAIL)", "", "| config | runs | PASS | WARN | FAIL | load-error | crash | "
           "false alarms |", "|---|---|---|---|---|---|---|---|"]
    for name in CLEAN_CONFIGS:
        rs = [r for r in clean_rows if r["config_name"] == name]
        if not rs:
            continue
        c = Counter(r["outcome"] for r in rs)
        fa = len(rs) - c["PASS"]
        md.append(f"| {name} | {len(rs)} | {c['PASS']} | {c['WARN']} | {c['FAIL']} | {c['load-error']} | "
                  f"{c['crash']} | {100 * fa / len(rs):.0f} % |")
    alarms = [r for r in clean_rows if r["outcome"] != "PASS"]
    if alarms:
        md += ["", "False alarms on clean runs:", ""]
        md += [f"- {r['config_name']} seed {r['seed']}: {r['outcome']}: {r['reason'][:300]}" for r in alarms]
    out.write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
