"""Latency of ``graphmap online --follow``: a writer process appends the reference run's
rows at N x real time (``graphmap.live.logger``: gnss.csv appears at 20 s with the entry
fix, the exit fix arrives at 150 s, after its keyframe) while this process follows the
directory (``graphmap.online.follow.live_follow``). Latency of a live estimate: from the
writer's flush of the chunk holding its keyframe's IMU row to the moment the estimate
is handed to the live view (``on_update``), both on ``time.time``.

Two initial headings: the follow default (``heading_sigma_deg`` 180: the plan is
rotated onto the fixes when the exit fix arrives, one update that rebuilds iSAM2) and a
compass bearing of the pipe at the entry pit (60 deg +- 5 deg, the truth being 58.7 deg:
the exit fix then needs only Gauss-Newton steps). The final estimate is compared with
the replay's (``graphmap online`` without --follow).

    python scripts/benchmark_follow.py [--speed 20 [10 ...]] [--repeats 1] [--out sample_runs/benchmarks/follow.md]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from graphmap.io import load_run
from graphmap.online import live_replay
from graphmap.online.follow import FollowOptions, RunFollower, live_follow
from graphmap.online.options import OnlineOptions

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "sample_runs" / "thesis-w-pipe" / "run-a-to-b"
HEADINGS = {"default (heading unknown until the exit fix)": OnlineOptions(),
            "compass at the entry: 60 +- 5 deg": OnlineOptions(initial_heading_deg=60.0, heading_sigma_deg=5.0)}


def one(options: OnlineOptions, speed: float, replay_p: np.ndarray) -> dict:
    with tempfile.TemporaryDirectory(prefix="graphmap-follow-bench-") as tmp:
        run_dir, log = Path(tmp) / "live", Path(tmp) / "writer.csv"
        load0 = os.getloadavg()[0]
        writer = subprocess.Popen([sys.executable, "-m", "graphmap.live.logger", str(RUN), str(run_dir), "--speed",
                                   str(speed), "--entry-at", "20", "--exit-at", "150", "--log", str(log)])
        stamps = []
        cpu0, wall0 = time.process_time(), time.time()
        res = live_follow(RunFollower(run_dir, FollowOptions(idle_timeout_s=30)), options,
                          on_update=lambda u: stamps.append((u.live.t_s, time.time(), u.live.update_time_s)))
        cpu_s, wall_s = time.process_time() - cpu0, time.time() - wall0
        writer.wait()
        w = pd.read_csv(log)
        lat, upd = [], []
        for t, wall, u in stamps:
            i = int(np.searchsorted(w.t.to_numpy(), t - 1e-9))
            if i < len(w):
                lat.append(wall - w.wall.to_numpy()[i])
                upd.append(u)
        lat = np.array(lat)
        worst = sorted(zip(lat, [s[0] for s in stamps]), reverse=True)[:3]
        return {"n": len(lat), "p50": float(np.median(lat)), "p95": float(np.percentile(lat, 95)),
                "max": float(lat.max()), "worst": worst, "max_update": float(max(upd)),
                "diff_mm": 1e3 * float(np.abs(res.estimate.p_n_m - replay_p).max()),
                "verdict": res.estimate.quality.verdict, "load": (load0, os.getloadavg()[0]),
                "cpu_s": cpu_s, "wall_s": wall_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--speed", type=float, nargs="+", default=[20.0], help="times real time (one or more)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks" / "follow.md"))
    a = ap.parse_args()
    replay = live_replay(load_run(RUN)).estimate.p_n_m
    rows = []
    for speed in a.speed:
        for name, options in HEADINGS.items():
            for r in range(a.repeats):
                x = one(options, speed, replay)
                print(speed, name, r, {k: v for k, v in x.items() if k != "worst"}, flush=True)
                rows.append((speed, name, x))
    speeds = " ".join(f"{v:g}" for v in a.speed)
    lines = ["# graphmap online --follow: latency", "",
             f"`python scripts/benchmark_follow.py --speed {speeds} --repeats {a.repeats}` "
             f"({time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores shared with other work: the load average "
             "before/after each run is given, latency depends on it).", "",
             "Reference run `sample_runs/thesis-w-pipe/run-a-to-b` (160 s, 100 Hz IMU and odometer, keyframes "
             "every 1 s) appended by a writer process (`graphmap.live.logger`, 20 ms chunks, each ending inside "
             "a line first) while the follower polls every 20 ms. Latency: writer's flush of a keyframe's row "
             "-> that keyframe's estimate handed to the live view.", "",
             "CPU / wall: the follower's process time and wall time of `live_follow` (waiting for the writer to "
             "start, the final estimate and its verdict included; the estimator alone needs about "
             "two thirds of a core at 20x: a replay of this 160 s run costs ~5.3 s of CPU).", "",
             "| speed | initial heading | keyframes | p50 [s] | p95 [s] | max [s] | slowest (t of keyframe) "
             "| largest update [s] | CPU / wall | final vs replay [mm] | verdict | load avg before / after |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for speed, name, x in rows:
        worst = ", ".join(f"{lat:.2f} s ({t:.0f} s)" for lat, t in x["worst"])
        lines.append(f"| {speed:g}x | {name} | {x['n']} | {x['p50']:.3f} | {x['p95']:.3f} | {x['max']:.3f} | {worst} | "
                     f"{x['max_update']:.2f} | {x['cpu_s']:.1f} s / {x['wall_s']:.1f} s | {x['diff_mm']:.3f} | "
                     f"{x['verdict']} | {x['load'][0]:.1f} / {x['load'][1]:.1f} |")
    lines += ["", "The slowest keyframes are those right after the exit fix: the update that takes it (with the "
              "heading unknown, a rotation of the whole plan and a rebuild of iSAM2) and the keyframes queued "
              "behind it. Target of issue #19: p95 <= 0.5 s at 20x.", ""]
    Path(a.out).write_text("\n".join(lines))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
