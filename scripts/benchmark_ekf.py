"""Benchmark of the EKF family (issue 3) on the simulated reference pipe: the
reproduction of thesis Table 6.2, and the speed figure.

    python scripts/benchmark_ekf.py                    # seeds 1-5, writes sample_runs/benchmarks/ekf_table.md
    python scripts/benchmark_ekf.py --seeds 1 2 3 --out /tmp/ekf.md
    python scripts/benchmark_ekf.py --speed-only
    python scripts/benchmark_ekf.py --smoothness --seeds 1 2 3 4 5 6 7 8 9 10 --jobs 2
        # issue 17: every EKF variant, ekf-tc-robust-fb's RTS option and fg-batch on both
        # pull styles (configs/thesis_w_pipe.yaml and configs/thesis_w_pipe_pull2.yaml),
        # slip / no slip: median max horizontal / height at the rope marks, the sawtooth
        # (RMS of the height error minus its 3 m moving average along chainage) and the
        # centreline length against the pipe's; writes sample_runs/benchmarks/ekf_smoothness.md

Each seed is simulated from configs/thesis_w_pipe.yaml twice: as configured (wheel
slip 96-102 s) and with the slip removed (same seed: the same sensor noise). Errors
are estimate - truth at the rope marks (markers.csv, every 2 m, as the thesis) with
``graphmap.evaluate.metrics``; "before the slip" is the thesis' basis for Table 6.2
(marks passed before 96 s). Per method: the mean over seeds of the N/E/H RMS, and
the mean and the worst over seeds of the N/E/H max |error|.

Two tunings: the thesis's (``EkfOptions()``, the defaults) and one matched to the
simulated IMU, whose accelerometer has a 2 mg turn-on bias and 500 ppm / 0.05 deg
scale and misalignment errors that the thesis's 0.0004 m/s^2 initial bias sigma
does not cover (``accel_bias_sigma_m_per_s2: 0.003``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from graphmap import ekf  # noqa: E402
from graphmap.ekf.options import EkfOptions  # noqa: E402
from graphmap.evaluate import metrics  # noqa: E402
from graphmap.sim import load_sim_config, simulate  # noqa: E402

CONFIG = ROOT / "configs" / "thesis_w_pipe.yaml"
OUT = ROOT / "sample_runs" / "benchmarks" / "ekf_table.md"
SLIP_START_S = 96.0
TUNINGS = {
    "thesis": {},
    "sim-matched": {"accel_bias_sigma_m_per_s2": 0.003},
}
SCENARIOS = (("before the slip (t <= 96 s), run with slip", True, SLIP_START_S),
             ("whole pull, run with the 96-102 s slip", True, None),
             ("whole pull, run without slip", False, None))


def _run(seed: int, with_slip: bool):
    cfg = load_sim_config(CONFIG)
    if not with_slip:
        cfg = dataclasses.replace(cfg, odometer=dataclasses.replace(cfg.odometer, slips_s=()))
    return simulate(cfg, seed=seed).forward


def _stats(run, est, until_s):
    es = metrics(est, run, until_s=until_s).primary
    return (np.array([es.north.rms_m, es.east.rms_m, es.height.rms_m]),
            np.array([es.north.max_m, es.east.max_m, es.height.max_m]),
            es.max_horizontal_m)


def benchmark(seeds: list[int], tuning: dict) -> tuple[dict, dict]:
    """{(scenario, method): (rms (S, 3), max (S, 3), max horizontal (S,))}, {method: runtimes}."""
    options = EkfOptions.from_dict(tuning)
    table: dict = {}
    runtimes: dict = {m: [] for m in ekf.METHODS}
    for seed in seeds:
        runs = {True: _run(seed, True), False: _run(seed, False)}
        for method in ekf.METHODS:
            ests = {slip: ekf.estimate(run, method, options) for slip, run in runs.items()}
            runtimes[method] += [e.runtime_s for e in ests.values()]
            for label, slip, until in SCENARIOS:
                rms, mx, mh = _stats(runs[slip], ests[slip], until)
                entry = table.setdefault((label, method), ([], [], []))
                entry[0].append(rms)
                entry[1].append(mx)
                entry[2].append(mh)
    return table, runtimes


def _fmt3(v) -> str:
    return " | ".join(f"{x:.3f}" for x in v)


def markdown(seeds: list[int], results: dict, speed: dict) -> str:
    lines = ["# EKF family on the simulated reference pipe (thesis Table 6.2)", "",
             f"Command: `python scripts/benchmark_ekf.py --seeds {' '.join(map(str, seeds))}`; "
             f"config `configs/thesis_w_pipe.yaml`, seeds {', '.join(map(str, seeds))}. "
             "Errors at the rope marks (every 2 m), estimate - truth, metres. "
             "RMS: mean over seeds; max: mean over seeds (worst seed in brackets for the "
             "horizontal).", "",
             "Thesis Table 6.2 (real data, forward EKF, before the slip; RMS N/E/H, max N/E/H): "
             "loosely coupled 0.49/0.41/0.14, 0.94/0.78/0.29; + scale 0.43/0.37/0.12, 0.86/0.73/0.20; "
             "tightly coupled 0.29/0.24/0.07, 0.52/0.52/0.13; + robust 0.28/0.23/0.06, 0.56/0.46/0.10. "
             "With the slip, robust: max 0.61 horizontal, 0.11 height. Forward-backward, no slip: "
             "max 0.10 horizontal, 0.04 height.", ""]
    for tuning, (table, runtimes) in results.items():
        lines += [f"## Tuning: {tuning} {TUNINGS[tuning] or '(EkfOptions defaults)'}", ""]
        for label, _, _ in SCENARIOS:
            lines += [f"### {label}", "",
                      "| method | N rms | E rms | H rms | N max | E max | H max | max horizontal (worst seed) |",
                      "|---|---:|---:|---:|---:|---:|---:|---:|"]
            for method in ekf.METHODS:
                rms, mx, mh = table[(label, method)]
                lines.append(f"| {method} | {_fmt3(np.mean(rms, axis=0))} | {_fmt3(np.mean(mx, axis=0))} | "
                             f"{np.mean(mh):.3f} ({np.max(mh):.3f}) |")
            lines.append("")
        lines += ["Runtime per run (mean over all runs of this tuning): " + ", ".join(
            f"{m} {np.mean(r):.2f} s" for m, r in runtimes.items()), ""]
    if speed:
        lines += ["## Speed", "",
                  f"One 160 s run (16 001 IMU samples at 100 Hz, 30 m pipe), best of "
                  f"{speed['repeats']} on this machine:", ""]
        lines += [f"- {m}: {t:.2f} s ({speed['duration_s'] / t:.0f}x real time)" for m, t in speed["times"].items()]
        lines.append("")
    return "\n".join(lines)


def speed_figure(repeats: int = 3) -> dict:
    run = _run(1, True)
    duration = float(run.imu.t_s[-1] - run.imu.t_s[0])
    times = {}
    for method in ekf.METHODS:
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            ekf.estimate(run, method)
            best = min(best, time.perf_counter() - t0)
        times[method] = best
    return {"times": times, "duration_s": duration, "repeats": repeats}


PULLS = {"reference W": ROOT / "configs" / "thesis_w_pipe.yaml",
         "pull 2": ROOT / "configs" / "thesis_w_pipe_pull2.yaml"}
SMOOTHNESS_OUT = ROOT / "sample_runs" / "benchmarks" / "ekf_smoothness.md"


def sawtooth_rms_m(run, est, window_m: float = 3.0, step_m: float = 0.05) -> float:
    """RMS of (height error - its ``window_m`` moving average) along the truth's chainage."""
    from graphmap.evaluate import arc_length, truth_trajectory_enu
    tt, pt = truth_trajectory_enu(run, est.frame)
    s = arc_length(pt)
    keep = np.concatenate([[True], np.diff(s) > 1e-6])
    grid = np.arange(s[0], s[-1], step_m)
    t_g = np.interp(grid, s[keep], tt[keep])
    e = np.interp(t_g, est.t_s, est.p_n_m[:, 2]) - np.interp(t_g, tt, pt[:, 2])
    w = int(round(window_m / step_m))
    r = (e - np.convolve(e, np.ones(w) / w, mode="same"))[w // 2:-(w // 2)]
    return float(np.sqrt(np.mean(r**2)))


SMOOTH_CASES = tuple((m, {}) for m in ekf.METHODS) + (("ekf-tc-robust-fb", {"smoother": "rts"}), ("fg-batch", {}))
"""(method, options) of --smoothness: every EKF variant with its defaults (ekf-tc-robust-fb: the
two-filter smoother), ekf-tc-robust-fb with the RTS smoother beside it, and fg-batch."""


def still_chainage_m(run, est) -> float:
    """Chainage the centreline gains where the probe stands still (the truth moves < 1 mm
    between the centreline's points): a fix's correction or a wandering still estimate."""
    from graphmap.evaluate import centreline, truth_trajectory_enu
    cl = centreline(est)
    tt, pt = truth_trajectory_enu(run, est.frame)
    ptr = np.column_stack([np.interp(cl.t_s, tt, pt[:, j]) for j in range(3)])
    still = np.linalg.norm(np.diff(ptr, axis=0), axis=1) < 1e-3
    return float(np.diff(cl.chainage_m)[still].sum())


def _smooth_job(job):
    """All SMOOTH_CASES on one simulated pass (pull, seed, slip)."""
    pull, seed, slip = job
    from graphmap import graph
    from graphmap.evaluate import centreline
    cfg = load_sim_config(PULLS[pull])
    if not slip:
        cfg = dataclasses.replace(cfg, odometer=dataclasses.replace(cfg.odometer, slips_s=()))
    run = simulate(cfg, seed=seed).forward
    out = {}
    for method, opts in SMOOTH_CASES:
        est = graph.estimate(run) if method == "fg-batch" else ekf.estimate(run, method, EkfOptions.from_dict(opts))
        m = metrics(est, run)
        L = m.pipe_length_m
        out[(method, str(opts))] = (m.markers.max_horizontal_m, m.markers.height.max_m, sawtooth_rms_m(run, est),
                                    100.0 * (centreline(est).length_m - L) / L, 100.0 * still_chainage_m(run, est) / L)
    return job, out


def smoothness(seeds: list[int], jobs: int) -> str:
    from concurrent.futures import ProcessPoolExecutor
    work = [(p, s, sl) for p in PULLS for sl in (False, True) for s in seeds]
    res: dict = {}
    with ProcessPoolExecutor(jobs) as ex:
        for (pull, _, slip), out in ex.map(_smooth_job, work):
            for (method, opts), r in out.items():
                res.setdefault((pull, slip, method, opts), []).append(r)
    lines = ["# EKF family and fg-batch: accuracy, sawtooth and centreline length (issue 17)", "",
             f"Command: `python scripts/benchmark_ekf.py --smoothness --seeds {' '.join(map(str, seeds))} "
             f"--jobs {jobs}` ({len(seeds)} seeds). Pulls: reference W = configs/thesis_w_pipe.yaml, "
             "pull 2 = configs/thesis_w_pipe_pull2.yaml, each with its slip and with it removed (same seed). "
             "Medians over seeds; max at the rope marks; sawtooth: RMS of (height error - its 3 m moving "
             "average) along the truth's chainage; length: centreline(...).length_m against the pipe's "
             "(median, and the worst seed's |.|); still: the part of the length gained where the probe "
             "stands still (the exit fix's correction in a causal filter's output). Targets: no slip <= "
             "0.10 / 0.04 m, slip <= 0.15 / 0.06 m, sawtooth <= 5 mm, length within 0.3 %. "
             "ekf-tc-robust-fb with options {} is the default, the two-filter (Fraser-Potter) "
             "smoother; {'smoother': 'rts'} the Rauch-Tung-Striebel option.", "",
             "| pull | slip | method | options | max horizontal m | max height m | sawtooth mm | length % "
             "| worst length % | of it still % |",
             "|---|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for (pull, slip, method, opts), rs in res.items():
        r = np.array(rs)
        a = np.median(r, axis=0)
        worst = r[np.argmax(np.abs(r[:, 3])), 3]
        lines.append(f"| {pull} | {'yes' if slip else 'no'} | {method} | {opts} | {a[0]:.3f} | {a[1]:.3f} | "
                     f"{1000 * a[2]:.1f} | {a[3]:+.2f} | {worst:+.2f} | {a[4]:.2f} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--speed-only", action="store_true")
    ap.add_argument("--smoothness", action="store_true")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args()
    if args.smoothness:
        text = smoothness(args.seeds, args.jobs)
        out = SMOOTHNESS_OUT if args.out == OUT else args.out
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n", encoding="utf-8")
        print(text)
        return 0
    speed = speed_figure()
    if args.speed_only:
        print(markdown(args.seeds, {}, speed))
        return 0
    results = {name: benchmark(args.seeds, tuning) for name, tuning in TUNINGS.items()}
    text = markdown(args.seeds, results, speed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n", encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
