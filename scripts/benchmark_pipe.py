"""Benchmark of the pipe-aware factors (issue 8): straight sections, joints, two-way
passes, control points. Results go to sample_runs/benchmarks/pipe_*.md.

    python scripts/benchmark_pipe.py --ablation --seeds 20   # W pipe with the slip: each contribution
    python scripts/benchmark_pipe.py --curved --seeds 20     # curved bore: sections must add no error
    python scripts/benchmark_pipe.py --km --seeds 5          # 1 km with control points every 200 m
    python scripts/benchmark_pipe.py --gnss-floor --seeds 20 # sections alone vs the end fixes' sigma
    python scripts/benchmark_pipe.py --straight --seeds 20   # straight duct: joints from the shocks

Errors are of the estimated IMU track against the simulator's truth trajectory at the
output epochs (pass A, A -> B). The W pipe's run.yaml gets ``pipe_section_m: 6.0``
(the simulator does not write it), which is what enables the joint checkpoints.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from graphmap import graph  # noqa: E402
from graphmap.alignment import gnss_point_n  # noqa: E402
from graphmap.evaluate import arc_length, truth_trajectory_enu  # noqa: E402
from graphmap.geodesy import R_nb_from_euler  # noqa: E402
from graphmap.graph.options import GraphOptions  # noqa: E402
from graphmap.graph.twoway import estimate_two_way  # noqa: E402
from graphmap.sim import load_sim_config, simulate  # noqa: E402

OUT = ROOT / "sample_runs" / "benchmarks"
PLAIN = dict(straight_sections=False, joints=False)

ABLATION = [
    ("plain (no pipe factors)", False, PLAIN),
    ("+ straight sections", False, dict(joints=False)),
    ("+ joints", False, dict(straight_sections=False)),
    ("+ sections + joints (fg-batch default)", False, {}),
    ("two-way, no pipe factors", True, PLAIN),
    ("two-way + sections + joints", True, {}),
]


def one(args):
    config, seed, two_way, opts, sim_changes, section_m = args
    cfg = dataclasses.replace(load_sim_config(ROOT / "configs" / f"{config}.yaml"), **sim_changes)
    sim = simulate(cfg, seed=seed)

    def prep(r):
        return dataclasses.replace(r, config=dataclasses.replace(r.config, pipe_section_m=section_m))

    run = prep(sim.forward)
    o = GraphOptions(**opts)
    t0 = time.perf_counter()
    est = estimate_two_way(run, prep(sim.backward), o) if two_way else graph.estimate(run, o)
    runtime = time.perf_counter() - t0
    t, p = truth_trajectory_enu(run, est.frame)
    truth = np.column_stack([np.interp(est.t_s, t, p[:, i]) for i in range(3)])
    e = est.p_n_m - truth
    z2 = np.sum((e / est.sigma_p_n_m) ** 2, axis=0) if est.sigma_p_n_m is not None else np.full(3, np.nan)
    notes = "\n".join(est.notes)
    # the floor set by the end fixes' own noise: their errors (largest of the ends)
    tt = run.truth_trajectory
    fe = []
    for r_ in ([run] + ([prep(sim.backward)] if two_way else [])):
        for f in r_.gnss:
            if f.name not in ("entry", "exit"):
                continue
            t_f = 0.5 * sum(r_.sim_truth.stationary_s[0 if f.name == "entry" else -1])
            i = int(np.argmin(np.abs(r_.truth_trajectory.t_s - t_f)))
            tp = truth_trajectory_enu(r_, est.frame)[1][i] + R_nb_from_euler(*r_.truth_trajectory.rph_rad[i]) @ \
                r_.config.gnss.lever_arm_b_m
            fe.append(gnss_point_n(r_, est.frame, f.name)[0] - tp)
    fe = np.array(fe)
    if two_way:  # pass A's and pass B's fix of the same end, averaged
        fe = np.array([0.5 * (fe[0] + fe[3]), 0.5 * (fe[1] + fe[2])])
    del tt
    return dict(floor_h=float(np.max(np.hypot(fe[:, 0], fe[:, 1]))), floor_v=float(np.max(np.abs(fe[:, 2]))),
                seed=seed, max_h=float(np.max(np.hypot(e[:, 0], e[:, 1]))), max_v=float(np.max(np.abs(e[:, 2]))),
                z2=z2, n=len(e), runtime=runtime, length=float(arc_length(truth)[-1]),
                n_sections=notes.count(" pts)"), n_joints=notes.count("x)"),
                n_cp=sum(1 for f in run.gnss if f.name not in ("entry", "exit")),
                k_err=est.calibration.scale_error - run.sim_truth.odometer_scale_error,
                sections_note=next((n for n in est.notes if "straight sections" in n), ""))


def run_jobs(jobs):
    with Pool(2) as pool:
        return pool.map(one, jobs)


def q(xs, p):
    return float(np.percentile(xs, p))


def consistency(res):
    z2 = np.sum([r["z2"] for r in res], axis=0)
    n = sum(r["n"] for r in res)
    return np.sqrt(z2 / n)


def ablation(seeds):
    rows, per_seed = [], {}
    for name, two_way, opts in ABLATION:
        res = run_jobs([("thesis_w_pipe", s, two_way, opts, {}, 6.0) for s in seeds])
        per_seed[name] = res
        z = consistency(res)
        h = [r["max_h"] for r in res]
        v = [r["max_v"] for r in res]
        rows.append(f"| {name} | {statistics.median(h):.4f} | {q(h, 90):.4f} | {statistics.median(v):.4f} | "
                    f"{q(v, 90):.4f} | {z[0]:.2f} / {z[1]:.2f} / {z[2]:.2f} | "
                    f"{100 * statistics.median([abs(r['k_err']) for r in res]):.3f} | "
                    f"{statistics.median([r['runtime'] for r in res]):.1f} | "
                    f"{statistics.median([r['floor_h'] for r in res]):.4f} / "
                    f"{statistics.median([r['floor_v'] for r in res]):.4f} |")
        print(rows[-1], flush=True)
    lines = ["# Pipe factors on the W pipe: ablation", "",
             f"{len(seeds)} seeds ({seeds[0]}..{seeds[-1]}), configs/thesis_w_pipe.yaml with the 6 s wheel slip "
             "(96-102 s), run.yaml pipe_section_m 6.0; errors of pass A (A -> B) against the truth trajectory at "
             "the output epochs. Two-way: pass A and the B -> A return pass in one graph "
             "(graphmap.graph.twoway), pass A's trajectory reported. Joints are the detected bends (the simulator "
             "has no joint shocks), 6 m apart. `python scripts/benchmark_pipe.py --ablation --seeds 20`.", "",
             "| configuration | max horizontal: median [m] | p90 | max vertical: median [m] | p90 | "
             "RMS(err/sigma) e / n / u | abs k error median [%] | runtime median [s] | "
             "end-fix error h / v, median [m] |",
             "|---|---|---|---|---|---|---|---|---|"] + rows
    names = [n for n, _, _ in ABLATION]
    lines += ["", "Per seed, max horizontal / max vertical [m]:", "",
              "| seed | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for i, s in enumerate(seeds):
        lines.append(f"| {s} | " + " | ".join(f"{per_seed[n][i]['max_h']:.3f} / {per_seed[n][i]['max_v']:.3f}"
                                             for n in names) + " |")
    lines += ["", "End-fix error: the larger of the entry and exit GNSS fixes' own errors (simulated noise, "
                  "sigma 1 cm e/n, 2 cm u), the floor no pass-internal information can go below; two-way: the two "
                  "passes' fixes of each end averaged."]
    secs = [r["n_sections"] for r in per_seed[names[1]]]
    joints = [r["n_joints"] for r in per_seed[names[2]]]
    lines += ["", f"Sections detected per seed (of 5): {', '.join(map(str, secs))}. Joint checkpoints per seed "
                  f"(of 3): {', '.join(map(str, joints))}."]
    return "\n".join(lines) + "\n"


def curved(seeds):
    res = {}
    for name, opts in (("without pipe factors", PLAIN), ("fg-batch default (sections + joints on)", {})):
        res[name] = run_jobs([("curved_bore", s, False, opts, {}, None) for s in seeds])
    a, b = res["without pipe factors"], res["fg-batch default (sections + joints on)"]
    lines = ["# Pipe factors on the curved bore", "",
             f"{len(seeds)} seeds, configs/curved_bore.yaml (60 m, continuously curving, slip 120-126 s), "
             "forward pass. The straight-section logic must find nothing straight and change nothing. "
             "`python scripts/benchmark_pipe.py --curved --seeds 20`.", "",
             "| configuration | max horizontal: median [m] | p90 | max vertical: median [m] | p90 | "
             "RMS(err/sigma) e / n / u |", "|---|---|---|---|---|---|"]
    for name, r in res.items():
        z = consistency(r)
        h, v = [x["max_h"] for x in r], [x["max_v"] for x in r]
        lines.append(f"| {name} | {statistics.median(h):.4f} | {q(h, 90):.4f} | {statistics.median(v):.4f} | "
                     f"{q(v, 90):.4f} | {z[0]:.2f} / {z[1]:.2f} / {z[2]:.2f} |")
    worse = [y["max_h"] / x["max_h"] - 1 for x, y in zip(a, b)]
    worse_v = [y["max_v"] / x["max_v"] - 1 for x, y in zip(a, b)]
    n_sec = [y["n_sections"] for y in b]
    lines += ["", f"Sections detected: {sum(n_sec)} over {len(seeds)} seeds. Change with the pipe factors per "
                  f"seed: horizontal max {100 * max(worse):+.2f} % (worst), median {100 * statistics.median(worse):+.2f} %; "
                  f"vertical max {100 * max(worse_v):+.2f} %.",
              "", "Notes of the first seed: " + b[0]["sections_note"]]
    return "\n".join(lines) + "\n"


def km(seeds):
    res = {}
    cases = (("no control points, no pipe factors", PLAIN, {}),
             ("no control points, sections + joints", {}, {}),
             ("control points every 200 m, no pipe factors", PLAIN, dict(control_points_every_m=200.0)),
             ("control points every 200 m + sections + joints (default)", {}, dict(control_points_every_m=200.0)))
    for name, opts, simc in cases:
        res[name] = run_jobs([("pipe_1km", s, False, dict(opts, marginals=True), simc, 50.0) for s in seeds])
        print(name, [round(r["max_h"], 3) for r in res[name]], flush=True)
    lines = ["# 1 km pipe with control points", "",
             f"{len(seeds)} seeds, configs/pipe_1km.yaml (1000 m, slip 600-606 s), forward pass; control points "
             "from the simulator's `control_points_every_m: 200` (gnss.csv rows cp1..cp4 at 200, 400, 600, 800 m "
             "with their time t and the fixes' sigma 1 cm / 2 cm); run.yaml pipe_section_m 50. Target: max "
             "horizontal error within 0.1 % of the length (1.0 m). "
             "`python scripts/benchmark_pipe.py --km --seeds 5`.", "",
             "| configuration | max horizontal: median [m] | worst [m] | median [% of length] | "
             "max vertical: median [m] | worst [m] | RMS(err/sigma) e / n / u | runtime median [s] |",
             "|---|---|---|---|---|---|---|---|"]
    for name, r in res.items():
        z = consistency(r)
        h, v = [x["max_h"] for x in r], [x["max_v"] for x in r]
        L = statistics.median([x["length"] for x in r])
        lines.append(f"| {name} | {statistics.median(h):.3f} | {max(h):.3f} | {100 * statistics.median(h) / L:.3f} | "
                     f"{statistics.median(v):.3f} | {max(v):.3f} | {z[0]:.2f} / {z[1]:.2f} / {z[2]:.2f} | "
                     f"{statistics.median([x['runtime'] for x in r]):.0f} |")
    lines += ["", "Per seed, max horizontal [m]: "]
    for name, r in res.items():
        lines.append(f"- {name}: " + ", ".join(f"{x['max_h']:.3f}" for x in r))
    return "\n".join(lines) + "\n"


def gnss_floor(seeds):
    """Single pass, straight sections alone, with the end fixes' vertical sigma varied: how
    close the max vertical error comes to the floor the fixes set (their own error)."""
    from graphmap.sim.config import SimGnss

    base = load_sim_config(ROOT / "configs" / "thesis_w_pipe.yaml").gnss
    lines = ["# Straight sections alone: max vertical error against the end-fix floor", "",
             f"{len(seeds)} seeds, configs/thesis_w_pipe.yaml with the slip, pass A, straight sections on, joints off "
             "(the issue-8 'sections alone' row), only the GNSS fixes' sigma changed (simulated noise and the sigma "
             "in gnss.csv alike). Floor: the larger of the entry and exit fixes' own vertical error (nothing else "
             "in a pass observes absolute height). `python scripts/benchmark_pipe.py --gnss-floor --seeds 20`.", "",
             "| fixes' sigma e / n / u [m] | max vertical: median [m] | p90 | floor: median [m] | "
             "median of (max vertical - floor) [m] | max horizontal: median [m] | RMS(err/sigma) e / n / u |",
             "|---|---|---|---|---|---|---|"]
    for sig in ((0.01, 0.01, 0.02), (0.01, 0.01, 0.01), (0.005, 0.005, 0.005)):
        g = SimGnss(base.lever_arm_b_m, np.array(sig))
        r = run_jobs([("thesis_w_pipe", s_, False, dict(joints=False), dict(gnss=g), 6.0) for s_ in seeds])
        v = [x["max_v"] for x in r]
        fv = [x["floor_v"] for x in r]
        z = consistency(r)
        lines.append(f"| {sig[0]:g} / {sig[1]:g} / {sig[2]:g} | {statistics.median(v):.4f} | {q(v, 90):.4f} | "
                     f"{statistics.median(fv):.4f} | {statistics.median([a - b for a, b in zip(v, fv)]):.4f} | "
                     f"{statistics.median([x['max_h'] for x in r]):.4f} | {z[0]:.2f} / {z[1]:.2f} / {z[2]:.2f} |")
        print(lines[-1], flush=True)
    return "\n".join(lines) + "\n"


def straight(seeds):
    """configs/straight_joints.yaml: joints only from the wheel sets' shocks."""
    cases = (("no pipe factors", PLAIN),
             ("+ straight sections", dict(joints=False)),
             ("+ sections + joints from shocks (default)", {}),
             ("+ joints from shocks alone", dict(straight_sections=False)))
    lines = ["# Straight duct: joints from the accelerometer's shocks", "",
             f"{len(seeds)} seeds, configs/straight_joints.yaml (60 m straight, ten 6 m pipes, a 3 m/s^2 / 30 ms "
             "jolt as each wheel set crosses a joint, the 6 s slip), pass A. No bends: the joints can only come from "
             "the shocks (graphmap.shocks). `python scripts/benchmark_pipe.py --straight --seeds 20`.", "",
             "| configuration | max horizontal: median [m] | p90 | max vertical: median [m] | p90 | "
             "abs k error median [%] | p90 | RMS(err/sigma) e / n / u | joint checkpoints per seed (median) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, opts in cases:
        r = run_jobs([("straight_joints", s_, False, opts, {}, 6.0) for s_ in seeds])
        h, v = [x["max_h"] for x in r], [x["max_v"] for x in r]
        k = [abs(100 * x["k_err"]) for x in r]
        z = consistency(r)
        lines.append(f"| {name} | {statistics.median(h):.4f} | {q(h, 90):.4f} | {statistics.median(v):.4f} | "
                     f"{q(v, 90):.4f} | {statistics.median(k):.3f} | {q(k, 90):.3f} | "
                     f"{z[0]:.2f} / {z[1]:.2f} / {z[2]:.2f} | {statistics.median([x['n_joints'] for x in r]):.0f} |")
        print(lines[-1], flush=True)
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--ablation", action="store_true")
    ap.add_argument("--curved", action="store_true")
    ap.add_argument("--km", action="store_true")
    ap.add_argument("--gnss-floor", action="store_true", help="sections alone against the end fixes' sigma")
    ap.add_argument("--straight", action="store_true", help="straight duct, joints from shocks")
    a = ap.parse_args()
    seeds = list(range(1, a.seeds + 1))
    OUT.mkdir(parents=True, exist_ok=True)
    if a.ablation:
        (OUT / "pipe_ablation.md").write_text(ablation(seeds))
    if a.curved:
        (OUT / "pipe_curved.md").write_text(curved(seeds))
    if a.km:
        (OUT / "pipe_1km.md").write_text(km(seeds))
    if a.gnss_floor:
        (OUT / "pipe_gnss_floor.md").write_text(gnss_floor(seeds))
    if a.straight:
        (OUT / "pipe_straight_joints.md").write_text(straight(seeds))


if __name__ == "__main__":
    main()
