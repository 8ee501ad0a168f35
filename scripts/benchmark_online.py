#!/usr/bin/env python
"""Benchmark of the online estimator (fg-isam2): the operator's live view.

On the simulated reference pipe (configs/thesis_w_pipe.yaml, seed 1; slip 96-102 s):
update time per keyframe (p50 / p95 / max), replay speed against real time, agreement
of the final estimate with fg-batch, and the live error and sigma against time before
the exit fix arrives (figure); the same with the heading unknown (90 deg off). On the
simulated 1 km pipe (configs/pipe_1km.yaml, seed 1): update time against chainage
(figure) and per 100 m, replay speed, and agreement with fg-batch.

Writes sample_runs/benchmarks/online_benchmark.md, online_live_error.png and
online_1km_update_time.png. Usage:

    python scripts/benchmark_online.py [--out sample_runs/benchmarks] [--skip-1km] [--skip-1km-batch]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from graphmap import graph, online  # noqa: E402
from graphmap.evaluate import truth_trajectory_enu  # noqa: E402
from graphmap.io import atomic_write_text  # noqa: E402
from graphmap.graph.options import GraphOptions  # noqa: E402
from graphmap.online import OnlineOptions  # noqa: E402
from graphmap.solvers.lm import optimize  # noqa: E402
from graphmap.sim import load_sim_config, simulate  # noqa: E402


def _sim(name: str, seed: int = 1):
    cfg = dataclasses.replace(load_sim_config(ROOT / "configs" / name), return_pass=False)
    return simulate(cfg, seed=seed).forward


def _replay(run, options=None):
    lives = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        est = online.replay(run, tmp, options, progress=lives.append)
        wall = time.perf_counter() - t0
    return est, lives, wall


def _update_stats(lives) -> dict:
    u = np.array([x.update_time_s for x in lives]) * 1e3
    return {"n": len(u), "p50": float(np.median(u)), "p95": float(np.percentile(u, 95)), "max": float(u.max()),
            "t_max": lives[int(np.argmax(u))].t_s}


def _truth_at(run, frame, t):
    tt, p = truth_trajectory_enu(run, frame)
    return np.column_stack([np.interp(t, tt, p[:, i]) for i in range(3)])


def _agreement(est, batch) -> float:
    if est.t_s.shape != batch.t_s.shape or np.any(est.t_s != batch.t_s):
        p = np.column_stack([np.interp(batch.t_s, est.t_s, est.p_n_m[:, i]) for i in range(3)])
    else:
        p = est.p_n_m
    return float(np.max(np.linalg.norm(p - batch.p_n_m, axis=1)))


def _live_error(run, est, lives):
    t = np.array([x.t_s for x in lives])
    p = np.array([x.p_n_m for x in lives])
    s = np.array([x.sigma_p_n_m for x in lives])
    e = p - _truth_at(run, est.frame, t)
    exit_ = np.array(["exit" in x.gnss for x in lives])
    return t, e, s, exit_


def _truth_errors(run, est) -> str:
    d = est.p_n_m - _truth_at(run, est.frame, est.t_s)
    return f"{np.hypot(d[:, 0], d[:, 1]).max():.3f} / {np.abs(d[:, 2]).max():.3f}"


def _row(label, st, wall, duration, agree):
    return (f"| {label} | {st['n']} | {st['p50']:.1f} | {st['p95']:.1f} | {st['max']:.1f} (t = {st['t_max']:.0f} s) | "
            f"{wall:.1f} s for {duration:.0f} s ({duration / wall:.0f}x) | {1e3 * agree:.2f} mm |")


def _mismatch(builder, gb, sol, sm, go, bnotes, est) -> list[str]:
    """Why the final estimates differ: fg-batch's final graph evaluated at both solutions, and
    Levenberg-Marquardt on that graph continued from each."""
    import gtsam
    from gtsam.symbol_shorthand import X

    CAL = gtsam.symbol("c", 0)
    on = sm._isam.calculateBestEstimate()
    vals = gtsam.Values()
    for key in sol.keys():
        c = chr(gtsam.Symbol(key).chr())
        vals.insert(key, on.atPose3(key) if c == "x" else on.atConstantBias(key) if c == "b" else on.atVector(key))
    K = builder.n_keyframes
    lm = go.lm_settings(K)

    def dmax(a, b):
        return max(float(np.linalg.norm(a.atPose3(X(k)).translation() - b.atPose3(X(k)).translation()))
                   for k in range(K))

    from_b = optimize(gb, sol, lm, prepare=builder.prepare)
    from_o = optimize(gb, vals, lm, prepare=builder.prepare)
    return ["### Why fg-isam2's final differs from fg-batch's on 1 km", "",
            "fg-batch notes: " + "; ".join(bnotes) + ".", "",
            "The pipe factors are found on each method's own solution (graphmap.graph.pipefactors): fg-batch "
            "took a stretch as straight that fg-isam2's final did not (compare the two notes), so the two final "
            "graphs differ. On fg-batch's final graph (error = sum of squared whitened residuals / 2):", "",
            "| start | error at start | Levenberg-Marquardt on fg-batch's graph from there | "
            "keyframes moved (max) | then from fg-batch's solution (max) |", "|---|---|---|---|---|",
            f"| fg-batch's solution | {gb.error(sol):.4f} | {from_b.iterations} it., {from_b.final_error:.4f} | "
            f"{dmax(from_b.values, sol):.3f} m | {dmax(from_b.values, sol):.3f} m |",
            f"| fg-isam2's final | {gb.error(vals):.4f} | {from_o.iterations} it., {from_o.final_error:.4f} | "
            f"{dmax(from_o.values, vals):.3f} m | {dmax(from_o.values, sol):.3f} m |", "",
            f"Calibration [k, mount pitch, mount heading]: fg-batch {np.round(sol.atVector(CAL), 5).tolist()}, "
            f"fg-isam2 {np.round(vals.atVector(CAL), 5).tolist()}. fg-batch's graph is nearly flat on 1 km: "
            "solutions decimetres apart differ in error by ~1e-3, and fg-batch's LM stops inside that valley "
            "(continuing it moves the keyframes as shown). A 1 cm agreement on 1 km needs fg-batch's LM "
            "converged there and the straight-section decision made on the same solution; both are in "
            "graphmap.graph / graphmap.solvers, outside fg-isam2.", ""]


def agreement(seeds, out: Path) -> str:
    """fg-isam2's final estimate against fg-batch's, per seed of the reference pipe (with
    the slip), without and with control points (configs/thesis_w_pipe.yaml,
    control_points_every_m 7): the largest distance between the two at any output epoch."""
    import dataclasses

    from graphmap import pipeline
    from graphmap.sim import load_sim_config, simulate

    base = load_sim_config(ROOT / "configs" / "thesis_w_pipe.yaml")
    rows = {}
    for label, cfg in (("entry and exit fixes", base),
                       ("+ control points every 7 m", dataclasses.replace(base, control_points_every_m=7.0))):
        d = []
        for seed in seeds:
            run = simulate(cfg, seed=seed).forward
            a, b = pipeline.estimate(run, "fg-batch"), pipeline.estimate(run, "fg-isam2")
            n = min(len(a.t_s), len(b.t_s))
            assert np.allclose(a.t_s[:n], b.t_s[:n])
            d.append(1000.0 * float(np.max(np.linalg.norm(a.p_n_m[:n] - b.p_n_m[:n], axis=1))))
        rows[label] = d
        print(label, [round(x, 2) for x in d], flush=True)
    md = ["# fg-isam2's final estimate against fg-batch", "",
          f"`python scripts/benchmark_online.py --agreement-seeds {len(seeds)}`: seeds {seeds[0]}-{seeds[-1]} of "
          "configs/thesis_w_pipe.yaml with the 6 s slip, pass A; the largest distance between the two estimates "
          "at any output epoch (target: <= 10 mm at every chainage).", "",
          "| fixes | median [mm] | max [mm] | seeds over 10 mm |", "|---|---|---|---|"]
    for label, d in rows.items():
        md.append(f"| {label} | {np.median(d):.2f} | {max(d):.2f} | {sum(x > 10.0 for x in d)} |")
    md += ["", "Per seed [mm]:", ""] + [f"- {label}: " + ", ".join(f"{x:.2f}" for x in d) for label, d in rows.items()]
    text = "\n".join(md) + "\n"
    atomic_write_text(out / "online_agreement.md", text)
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks"))
    ap.add_argument("--skip-1km", action="store_true")
    ap.add_argument("--skip-1km-batch", action="store_true", help="no fg-batch on the 1 km pipe (slow)")
    ap.add_argument("--agreement-seeds", type=int, default=0, metavar="N",
                    help="only compare fg-isam2's final estimate with fg-batch on seeds 1..N "
                         "(writes online_agreement.md)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.agreement_seeds:
        print(agreement(list(range(1, args.agreement_seeds + 1)), out))
        return 0

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    md = ["# Online estimator (fg-isam2) benchmark", "",
          "`python scripts/benchmark_online.py`; one thread, the shared 2-core machine (other jobs running: "
          "timings are upper bounds). Update time = wall time of one keyframe's processing: preprocessing, "
          "iSAM2 update(s), newest estimate, its marginal sigma and the robust weights. Keyframes every 1 s "
          "(fg-batch's default).", ""]

    # --- the reference pipe -----------------------------------------------------------------
    run = _sim("thesis_w_pipe.yaml")
    duration = float(run.imu.t_s[-1] - run.imu.t_s[0])
    t0 = time.perf_counter()
    batch = graph.estimate(run)
    t_batch = time.perf_counter() - t0
    est, lives, wall = _replay(run)
    st = _update_stats(lives)
    agree = _agreement(est, batch)
    i30 = int(np.searchsorted(run.truth_trajectory.t_s, 30.0))
    true_heading = float(np.degrees(run.truth_trajectory.rph_rad[i30, 2]))
    opts_unknown = OnlineOptions(heading="given", initial_heading_deg=true_heading - 90.0)
    est_u, lives_u, wall_u = _replay(run, opts_unknown)
    st_u = _update_stats(lives_u)
    agree_u = _agreement(est_u, batch)

    md += ["## Reference pipe (thesis W pipe, seed 1)", "",
           "| heading | keyframe updates | p50 [ms] | p95 [ms] | max [ms] | replay (incl. final) "
           "| final vs fg-batch (max over every epoch) |",
           "|---|---|---|---|---|---|---|",
           _row("coarse alignment (default)", st, wall, duration, agree),
           _row("unknown (given 90 deg off)", st_u, wall_u, duration, agree_u), "",
           f"fg-batch on the same run: {t_batch:.1f} s. Targets: p95 <= 50 ms, max <= 250 ms, replay >= 10x real "
           "time, final within 10 mm of fg-batch.", "",
           f"Max horizontal / height error against truth [m]: fg-isam2 final {_truth_errors(run, est)}, "
           f"heading unknown {_truth_errors(run, est_u)}, fg-batch {_truth_errors(run, batch)}.", "",
           "Final estimate remarks: " + "; ".join(est.remarks), ""]

    t, e, s, has_exit = _live_error(run, est, lives)
    tu, eu, su, has_exit_u = _live_error(run, est_u, lives_u)
    pre = ~has_exit
    eh, sh = np.hypot(e[:, 0], e[:, 1]), np.hypot(s[:, 0], s[:, 1])
    md += ["### Live error before the exit fix (default heading)", "",
           "| | max | at the end of the pull (t = 130 s) | during/after the slip (96-108 s) |", "|---|---|---|---|",
           f"| horizontal error [m] | {eh[pre].max():.3f} | {np.interp(130.0, t, eh):.3f} | "
           f"{eh[(t >= 96) & (t <= 108)].max():.3f} |",
           f"| horizontal sigma [m] | {sh[pre].max():.3f} | {np.interp(130.0, t, sh):.3f} | |",
           f"| height error [m] | {np.abs(e[pre, 2]).max():.3f} | {abs(np.interp(130.0, t, e[:, 2])):.3f} | "
           f"{np.abs(e[(t >= 96) & (t <= 108), 2]).max():.3f} |",
           f"| height sigma [m] | {s[pre, 2].max():.3f} | {np.interp(130.0, t, s[:, 2]):.3f} | |",
           f"| after the exit fix: max horizontal / height error [m] | {eh[~pre].max():.3f} / "
           f"{np.abs(e[~pre, 2]).max():.3f} | | |", ""]

    fig, ax = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    ax[0].plot(t, eh, label="live horizontal error (coarse-alignment heading)")
    ax[0].plot(t, sh, "--", label="live horizontal 1-sigma")
    ax[0].plot(tu, np.hypot(eu[:, 0], eu[:, 1]), alpha=0.6,
               label="live horizontal error, heading unknown (90 deg off)")
    ax[0].set_yscale("log")
    ax[0].set_ylabel("m")
    ax[1].plot(t, np.abs(e[:, 2]), label="live |height error|")
    ax[1].plot(t, s[:, 2], "--", label="live height 1-sigma")
    ax[1].plot(tu, np.abs(eu[:, 2]), alpha=0.6, label="|height error|, heading unknown")
    ax[1].set_ylabel("m")
    ax[1].set_xlabel("time [s]")
    t_exit = t[np.argmax(has_exit)] if has_exit.any() else None
    for a in ax:
        a.axvspan(96, 102, color="orange", alpha=0.2, label="wheel slip")
        if t_exit is not None:
            a.axvline(t_exit, color="k", lw=0.8, label="exit fix enters")
        a.legend(fontsize=7, loc="upper left")
        a.grid(alpha=0.3)
    ax[0].set_title("fg-isam2 live estimate of the newest keyframe vs truth (reference pipe, seed 1)")
    fig.tight_layout()
    fig.savefig(out / "online_live_error.png", dpi=120)
    plt.close(fig)
    md += ["![live error](online_live_error.png)", ""]

    # --- the 1 km pipe --------------------------------------------------------------------------
    if not args.skip_1km:
        run = _sim("pipe_1km.yaml")
        duration = float(run.imu.t_s[-1] - run.imu.t_s[0])
        sm = online.smoother_for(run)
        lives = []
        t0 = time.perf_counter()
        est = online.run_stream(run, sm, progress=lives.append)
        wall = time.perf_counter() - t0
        st = _update_stats(lives)
        agree = float("nan")
        t_batch = None
        diag = []
        if not args.skip_1km_batch:
            t0 = time.perf_counter()
            go = GraphOptions()
            builder = graph.make_builder(run, go)
            gb, sol, bnotes, _ = graph.solve_pass(builder, go)
            batch = graph.trajectory_from_solution(builder, gb, sol, go, bnotes, t0)
            t_batch = time.perf_counter() - t0
            agree = _agreement(est, batch)
            diag = _mismatch(builder, gb, sol, sm, go, bnotes, est)
        ch = np.array([x.chainage_m for x in lives])
        u = np.array([x.update_time_s for x in lives]) * 1e3
        pull = np.array(["exit" not in x.gnss for x in lives])
        md += ["## 1 km pipe (configs/pipe_1km.yaml, seed 1)", "",
               "| heading | keyframe updates | p50 [ms] | p95 [ms] | max [ms] | replay (incl. final) | final vs fg-batch |",
               "|---|---|---|---|---|---|---|",
               _row("coarse alignment (default)", st, wall, duration, agree), "",
               f"fg-batch on the same run: {t_batch:.1f} s." if t_batch is not None else "fg-batch not run.", "",
               f"Max horizontal / height error against truth [m]: fg-isam2 final {_truth_errors(run, est)}"
               + (f", fg-batch {_truth_errors(run, batch)}" if t_batch is not None else "") + ".", "",
               "Update time against chainage during the pull (before the exit fix):", "",
               "| chainage [m] | keyframes | median [ms] | p95 [ms] | max [ms] |", "|---|---|---|---|---|"]
        edges = np.arange(0.0, ch[pull].max() + 100.0, 100.0)
        for a, b in zip(edges[:-1], edges[1:]):
            sel = pull & (ch >= a) & (ch < b)
            if sel.sum():
                md.append(f"| {a:.0f}-{b:.0f} | {int(sel.sum())} | {np.median(u[sel]):.1f} | "
                          f"{np.percentile(u[sel], 95):.1f} | {u[sel].max():.1f} |")
        slope = np.polyfit(ch[pull], u[pull], 1)[0] if pull.sum() > 2 else float("nan")
        md += ["", f"Least-squares slope of the update time over the pull: {100 * slope:.2f} ms per 100 m.",
               "Final estimate remarks: " + "; ".join(est.remarks), ""] + diag
        fig, axu = plt.subplots(figsize=(9, 4))
        axu.plot(ch[pull], u[pull], ".", ms=2, alpha=0.5, label="update time")
        k = 50
        if pull.sum() > k:
            med = np.array([np.median(u[pull][max(0, i - k):i + 1]) for i in range(int(pull.sum()))])
            axu.plot(ch[pull], med, "r-", label=f"running median ({k} keyframes)")
        axu.set_xlabel("chainage [m]")
        axu.set_ylabel("update time [ms]")
        axu.set_yscale("log")
        axu.grid(alpha=0.3)
        axu.legend()
        axu.set_title("fg-isam2 update time along the 1 km pipe (one update per 1 s keyframe)")
        fig.tight_layout()
        fig.savefig(out / "online_1km_update_time.png", dpi=120)
        plt.close(fig)
        md += ["![1 km update time](online_1km_update_time.png)", ""]

    atomic_write_text(out / "online_benchmark.md", "\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
