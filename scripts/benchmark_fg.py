"""Benchmark of the factor-graph batch smoother (issue 7) on the simulated reference pipe.

    python scripts/benchmark_fg.py --seeds 20                 # accuracy, consistency, calibration
    python scripts/benchmark_fg.py --speed                    # `graphmap run` end to end: 30 m and 1 km runs
    python scripts/benchmark_fg.py --keyframes 0.5 1 2 --seeds 5   # keyframe interval study
    python scripts/benchmark_fg.py --km-seeds 1 2 3 4          # configs/pipe_1km.yaml per seed

Accuracy: each seed is simulated twice from configs/thesis_w_pipe.yaml, with the 6 s
wheel slip (96-102 s) and without it (same seed, so the same IMU and odometer noise);
errors are of the estimated IMU track against the simulator's truth trajectory at
the IMU rate. Results go to sample_runs/benchmarks/fg_*.md and .png.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from graphmap import graph  # noqa: E402
from graphmap.evaluate import arc_length, truth_trajectory_enu  # noqa: E402
from graphmap.graph.options import GraphOptions  # noqa: E402
from graphmap.sim import load_sim_config, simulate  # noqa: E402

CONFIG = ROOT / "configs" / "thesis_w_pipe.yaml"
OUT = ROOT / "sample_runs" / "benchmarks"


def _errors(run, est):
    t, p = truth_trajectory_enu(run, est.frame)
    truth = np.column_stack([np.interp(est.t_s, t, p[:, i]) for i in range(3)])
    e = est.p_n_m - truth
    return e, arc_length(truth)


def one_seed(args):
    seed, with_slip, opts_dict = args
    cfg = load_sim_config(CONFIG)
    if not with_slip:
        cfg = dataclasses.replace(cfg, odometer=dataclasses.replace(cfg.odometer, slips_s=()))
    run = simulate(cfg, seed=seed).forward
    est = graph.estimate(run, GraphOptions(**opts_dict))
    e, chain = _errors(run, est)
    st = run.sim_truth
    c = est.calibration
    w = est.robust_weights
    in_slip = np.zeros(len(w.t_s), bool)
    for a, b in st.slips_s:
        in_slip |= (w.t_s > a) & (w.t_s < b)
    return dict(
        seed=seed, slip=with_slip, max_h=float(np.max(np.hypot(e[:, 0], e[:, 1]))),
        max_v=float(np.max(np.abs(e[:, 2]))), rms_h=float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
        z=(e / est.sigma_p_n_m), k_err=c.scale_error - st.odometer_scale_error, k_sig=c.scale_error_sigma,
        pitch_err=c.mount_pitch_rad - st.mount_pitch_rad, pitch_sig=c.mount_pitch_sigma_rad,
        heading_err=c.mount_heading_rad - st.mount_heading_rad, heading_sig=c.mount_heading_sigma_rad,
        true_pitch=st.mount_pitch_rad, true_heading=st.mount_heading_rad,
        slip_w=w.weight[in_slip].tolist(), other_rejected=int(np.sum(w.weight[~in_slip] < 0.5)),
        runtime=est.runtime_s, e=e, chain=chain, sigma=est.sigma_p_n_m, t=est.t_s)


def accuracy(seeds, opts_dict, label, plot=True):
    jobs = [(s, slip, opts_dict) for s in seeds for slip in (True, False)]
    with Pool(2) as pool:
        res = pool.map(one_seed, jobs)
    slip = [r for r in res if r["slip"]]
    clean = [r for r in res if not r["slip"]]
    med = statistics.median

    def q(xs, p):
        return float(np.percentile(xs, p))

    lines = [f"# fg-batch accuracy: {label}", "",
             f"{len(seeds)} seeds ({seeds[0]}..{seeds[-1]}), configs/thesis_w_pipe.yaml, forward pass A->B "
             f"(30 m, 160 s). Options: `{opts_dict or 'defaults'}`.", "",
             "| figure | with slip: median | p90 | max | without slip: median | p90 | max |", "|---|---|---|---|---|---|---|"]
    for key, name, scale, unit in [("max_h", "max horizontal error", 1, "m"), ("max_v", "max vertical error", 1, "m"),
                                   ("rms_h", "RMS horizontal error", 1, "m")]:
        a = [r[key] for r in slip]
        b = [r[key] for r in clean]
        lines.append(f"| {name} [{unit}] | {med(a):.4f} | {q(a, 90):.4f} | {max(a):.4f} | {med(b):.4f} | "
                     f"{q(b, 90):.4f} | {max(b):.4f} |")
    for key, name, f, unit in [("k_err", "scale error k: estimate - truth", 100, "%"),
                               ("pitch_err", "mount pitch: estimate - truth", np.degrees(1), "deg"),
                               ("heading_err", "mount heading: estimate - truth", np.degrees(1), "deg")]:
        a = [abs(r[key]) * f for r in slip]
        b = [abs(r[key]) * f for r in clean]
        lines.append(f"| abs {name} [{unit}] | {med(a):.4f} | {q(a, 90):.4f} | {max(a):.4f} | {med(b):.4f} | "
                     f"{q(b, 90):.4f} | {max(b):.4f} |")
    cost = [s["max_h"] / c["max_h"] - 1 for s, c in zip(slip, clean)]
    cost_v = [s["max_v"] / c["max_v"] - 1 for s, c in zip(slip, clean)]
    lines += ["", f"Slip cost (per seed, max error with slip / without - 1): horizontal median "
                  f"{100 * med(cost):+.1f} %, vertical median {100 * med(cost_v):+.1f} %; ratio of medians: "
                  f"horizontal {100 * (med([r['max_h'] for r in slip]) / med([r['max_h'] for r in clean]) - 1):+.1f} %, "
                  f"vertical {100 * (med([r['max_v'] for r in slip]) / med([r['max_v'] for r in clean]) - 1):+.1f} %."]
    sw = np.concatenate([r["slip_w"] for r in slip])
    lines.append(f"Slip factors (those inside 96-102 s): {len(sw)} over {len(slip)} seeds, weight max "
                 f"{sw.max():.3f}, median {np.median(sw):.3f}; other factors with weight < 0.5: "
                 f"{sum(r['other_rejected'] for r in slip)} (with slip), {sum(r['other_rejected'] for r in clean)} "
                 f"(without).")
    for group, name in [(slip, "with slip"), (clean, "without slip")]:
        z = np.concatenate([r["z"] for r in group])
        rms = np.sqrt(np.mean(z ** 2, axis=0))
        per_seed = np.array([np.sqrt(np.mean(r["z"] ** 2, axis=0)) for r in group])
        lines.append(f"Consistency {name}: RMS(error / sigma) pooled over seeds and epochs: east {rms[0]:.2f}, "
                     f"north {rms[1]:.2f}, up {rms[2]:.2f} (per-seed median {np.median(per_seed[:, 0]):.2f} / "
                     f"{np.median(per_seed[:, 1]):.2f} / {np.median(per_seed[:, 2]):.2f}).")
    zk = np.array([r["k_err"] / r["k_sig"] for r in slip])
    zp = np.array([r["pitch_err"] / r["pitch_sig"] for r in slip])
    zh = np.array([r["heading_err"] / r["heading_sig"] for r in slip])
    lines.append(f"Calibration consistency (with slip): RMS(err/sigma) scale {np.sqrt(np.mean(zk ** 2)):.2f}, "
                 f"mount pitch {np.sqrt(np.mean(zp ** 2)):.2f}, mount heading {np.sqrt(np.mean(zh ** 2)):.2f}; "
                 f"median reported sigma: scale "
                 f"{100 * med([r['k_sig'] for r in slip]):.3f} %, pitch "
                 f"{np.degrees(med([r['pitch_sig'] for r in slip])):.3f} deg, heading "
                 f"{np.degrees(med([r['heading_sig'] for r in slip])):.3f} deg.")
    lines.append(f"Estimation time (estimate() alone, 2 processes sharing 2 cores): median "
                 f"{med([r['runtime'] for r in res]):.2f} s.")
    lines += ["", "| seed | max h (slip) | max v (slip) | max h (no slip) | max v (no slip) | k err % | pitch err deg "
                  "| heading err deg | true pitch, heading deg |",
              "|---|---|---|---|---|---|---|---|---|"]
    for s, c in zip(slip, clean):
        lines.append(f"| {s['seed']} | {s['max_h']:.4f} | {s['max_v']:.4f} | {c['max_h']:.4f} | {c['max_v']:.4f} | "
                     f"{100 * s['k_err']:+.3f} | {np.degrees(s['pitch_err']):+.3f} | {np.degrees(s['heading_err']):+.3f} "
                     f"| {np.degrees(s['true_pitch']):+.2f}, {np.degrees(s['true_heading']):+.2f} |")
    if plot:
        _plot(slip[:4], OUT / f"fg_{label}_error_sigma.png")
        lines += ["", f"![error and sigma](fg_{label}_error_sigma.png)"]
    return "\n".join(lines) + "\n", res


def _plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(3, len(results), figsize=(4 * len(results), 8), sharex=True, squeeze=False)
    for j, r in enumerate(results):
        for i, name in enumerate(("east", "north", "up")):
            ax = axes[i, j]
            ax.plot(r["chain"], r["e"][:, i], lw=1, label="error")
            ax.fill_between(r["chain"], -r["sigma"][:, i], r["sigma"][:, i], alpha=0.3, label="±σ")
            ax.set_ylabel(f"{name} [m]")
            if i == 0:
                ax.set_title(f"seed {r['seed']} (slip)")
            if i == 2:
                ax.set_xlabel("chainage [m]")
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _cli_run(run_dir: Path, out: Path, method: str, figure_workers: int) -> float:
    """Wall time [s] of ``graphmap run`` as a fresh process (interpreter start, imports,
    load, estimate, every output, exit)."""
    cmd = [sys.executable, "-m", "graphmap.cli", "-q", "run", str(run_dir), "--out", str(out),
           "--method", method, "--figure-workers", str(figure_workers)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT)
    return time.perf_counter() - t0


def _loadavg() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def speed(repeats: int, km: bool, km_seeds=(1, 2, 3)):
    """`graphmap run` end to end as fresh processes: on the 30 m run fg-batch (figures in
    one worker process, the default; in the main process; in two workers) and ekf-tc-robust-fb,
    interleaved repeat by repeat so that they see the same machine; on 1 km runs
    (configs/pipe_1km.yaml) fg-batch's wall time and the child's peak RSS."""
    from graphmap.io import write_run
    cfg = load_sim_config(CONFIG)
    cases = (("fg-batch", 1), ("fg-batch", 0), ("fg-batch", 2), ("ekf-tc-robust-fb", 1))
    lines = ["# `graphmap run` speed", "",
             f"`python scripts/benchmark_fg.py --speed --repeats {repeats}`: each run a fresh process "
             "(`python -m graphmap.cli run RUN --out OUT --method M --figure-workers N`: interpreter start, "
             "imports, load, estimate, all outputs incl. 5 figures and report.html), wall clock; the cases "
             "interleaved repeat by repeat. The machine has 2 cores shared with other jobs: load average "
             f"before {_loadavg()}.", ""]
    with tempfile.TemporaryDirectory() as tmp:
        run = simulate(cfg, seed=1).forward
        run_dir = write_run(run, Path(tmp) / "run")
        times = {c: [] for c in cases}
        for i in range(repeats):
            for c in cases:
                times[c].append(_cli_run(run_dir, Path(tmp) / f"out-{c[0]}-{c[1]}", *c))
        survey_s = float(run.imu.t_s[-1] - run.imu.t_s[0])
        lines += [f"## 30 m run (configs/thesis_w_pipe.yaml, seed 1: {survey_s:.0f} s survey, "
                  f"{len(run.imu.t_s)} IMU samples)", "",
                  "| method | figure workers | runs [s] | median [s] | survey time / median |", "|---|---|---|---|---|"]
        for (m, w), ts in times.items():
            med = statistics.median(ts)
            lines.append(f"| {m} | {w} | {', '.join(f'{t:.2f}' for t in ts)} | {med:.2f} | {survey_s / med:.0f}x |")
        lines += ["", f"Load average after: {_loadavg()}. Target (issue 7): >= 100x faster than the survey "
                  f"(<= 1.5 s for a 150 s run; {survey_s / 100:.2f} s for this {survey_s:.0f} s one).", ""]
    if km:
        big = dataclasses.replace(load_sim_config(ROOT / "configs" / "pipe_1km.yaml"), return_pass=False)
        lines += ["## 1 km run (configs/pipe_1km.yaml, forward pass), fg-batch", "",
                  "| seed | survey [s] | IMU samples | `graphmap run` wall [s] | peak RSS of the process [MB] |",
                  "|---|---|---|---|---|"]
        for seed in km_seeds:
            with tempfile.TemporaryDirectory() as tmp:
                run = simulate(big, seed=seed).forward
                run_dir = write_run(run, Path(tmp) / "run")
                cmd = [sys.executable, str(Path(__file__).resolve()), "--child-rss", str(run_dir),
                       str(Path(tmp) / "out")]
                wall, rss = (float(x) for x in subprocess.run(cmd, check=True, capture_output=True,
                                                              text=True).stdout.split())
                lines.append(f"| {seed} | {run.imu.t_s[-1] - run.imu.t_s[0]:.0f} | {len(run.imu.t_s)} | {wall:.1f} | "
                             f"{rss:.0f} |")
        lines += ["", "Target (issue 7): <= 30 s and <= 4 GB."]
    return "\n".join(lines) + "\n"


def _child_rss(run_dir: str, out: str) -> None:
    """Print the wall time of one `graphmap run` child and that child's peak RSS [MB]."""
    t = _cli_run(Path(run_dir), Path(out), "fg-batch", 1)
    print(f"{t:.3f} {resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0:.1f}")


def km_runs(seeds) -> str:
    """configs/pipe_1km.yaml, forward pass, per seed: estimate() time, the process's peak RSS so far
    (ru_maxrss), max errors and RMS(error / sigma) per axis, the LM notes."""
    cfg = dataclasses.replace(load_sim_config(ROOT / "configs" / "pipe_1km.yaml"), return_pass=False)
    lines = ["# fg-batch on configs/pipe_1km.yaml", "",
             "| seed | estimate() [s] | peak RSS so far [MB] | max h [m] | max v [m] | RMS(err/sigma) e / n / u | notes |",
             "|---|---|---|---|---|---|---|"]
    for seed in seeds:
        run = simulate(cfg, seed=seed).forward
        t0 = time.perf_counter()
        est = graph.estimate(run)
        dt = time.perf_counter() - t0
        e, _ = _errors(run, est)
        z = np.sqrt(np.mean((e / est.sigma_p_n_m) ** 2, axis=0))
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        lines.append(f"| {seed} | {dt:.1f} | {rss:.0f} | {np.max(np.hypot(e[:, 0], e[:, 1])):.2f} | "
                     f"{np.max(np.abs(e[:, 2])):.2f} | {z[0]:.2f} / {z[1]:.2f} / {z[2]:.2f} | "
                     f"{'; '.join(n for n in est.remarks if 'LM' in n)} |")
    return "\n".join(lines) + "\n"


def _set_out(path) -> Path:
    global OUT
    OUT = Path(path)
    return OUT


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--speed", action="store_true", help="time the 30 m run and a 1 km run")
    ap.add_argument("--no-km", action="store_true")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--keyframes", type=float, nargs="*", help="keyframe intervals to compare [s]")
    ap.add_argument("--km-seeds", type=int, nargs="*", help="run configs/pipe_1km.yaml with these seeds "
                    "(writes fg_speed_1km.md)")
    ap.add_argument("--option", action="append", default=[], help="GraphOptions override key=value")
    ap.add_argument("--out", default=str(OUT), help="directory for the .md and .png results")
    ap.add_argument("--child-rss", nargs=2, metavar=("RUN_DIR", "OUT_DIR"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child_rss:
        _child_rss(*a.child_rss)
        return
    _set_out(a.out)
    OUT.mkdir(parents=True, exist_ok=True)
    opts = {}
    for kv in a.option:
        k, v = kv.split("=", 1)
        opts[k] = type(getattr(GraphOptions, k))(v) if not isinstance(getattr(GraphOptions, k), str) else v
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    if a.km_seeds:
        text = km_runs(a.km_seeds)
        (OUT / "fg_speed_1km.md").write_text(text)
        print(text)
        return
    if a.speed:
        text = speed(a.repeats, not a.no_km)
        (OUT / "fg_speed.md").write_text(text)
        print(text)
        return
    if a.keyframes:
        parts = []
        for kf in a.keyframes:
            text, _ = accuracy(seeds, dict(opts, keyframe_interval_s=kf), f"keyframes_{kf:g}s", plot=False)
            parts.append(text)
        (OUT / "fg_keyframes.md").write_text("\n".join(parts))
        print("\n".join(parts))
        return
    label = "accuracy" if not opts else "accuracy_" + "_".join(f"{k}-{v}" for k, v in opts.items())
    text, _ = accuracy(seeds, opts, label)
    (OUT / f"fg_{label}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
