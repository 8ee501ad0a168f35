"""Height on the 400 m field pass (issue 21): which field condition costs vertical accuracy.

    python scripts/benchmark_height.py --seeds 1 2 3 4 --jobs 2            # every condition, fg-batch
    python scripts/benchmark_height.py --conditions all --methods ekf-tc-robust-fb --seeds 1 2
    python scripts/benchmark_height.py --report                            # the note from the CSV only

The clean baseline is configs/curved_400m_field.yaml with every field condition off:
no roll drift, no roll wobble, no probe tilt in the pipe, no speed surges (jerks), no wheel run-on, no IMU turn-on
biases, scale factors or misalignments. What stays on in every row: the sensor noise and
in-run bias instability, the hand-over-hand speed oscillation, the two stops, the three
slips, the stale odometer calibration, the odometer mount errors, the GNSS noise. Each
condition then switches one of them on at the field config's value; "all" is the field
config itself.

Per run: max |vertical error| and vertical RMS(err / sigma) along the truth trajectory
(graphmap.evaluate.metrics), and the mount pitch error (estimate - truth) with its sigma.
Rows are appended to sample_runs/benchmarks/height_field_runs.csv as they finish (a
re-run of a (condition, method, seed, fg options) replaces it); the note
height_field.md is rewritten from the CSV.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from graphmap.evaluate import metrics  # noqa: E402
from graphmap.pipeline import EstimatorConfig, estimate  # noqa: E402
from graphmap.sim import load_sim_config, simulate  # noqa: E402
from graphmap.units import DEG_TO_RAD as DEG  # noqa: E402

OUT = ROOT / "sample_runs" / "benchmarks"
CSV = OUT / "height_field_runs.csv"
NOTE = OUT / "height_field.md"
CONFIGS = {"field400": "configs/curved_400m_field.yaml", "pipe1km": "configs/pipe_1km.yaml",
           "w": "configs/thesis_w_pipe.yaml"}


def _clean(cfg):
    imu = dataclasses.replace(cfg.imu, gyro_turn_on_bias_rad_per_s=0.0, accel_turn_on_bias_m_per_s2=0.0,
                              gyro_scale_factor_sigma=0.0, accel_scale_factor_sigma=0.0, misalignment_sigma_rad=0.0)
    od = dataclasses.replace(cfg.odometer, run_on_m=0.0)
    return dataclasses.replace(cfg, roll_drift_rad=0.0, roll_wobble_rad=0.0, jerks_per_minute=0.0, probe_tilt_rad=0.0,
                               imu=imu, odometer=od)


def _one_on(name):
    """A function (field cfg, clean cfg) -> cfg with only that condition on."""
    def imu(field, clean, *keys):
        return dataclasses.replace(clean, imu=dataclasses.replace(clean.imu, **{k: getattr(field.imu, k) for k in keys}))

    return {
        "clean": lambda f, c: c,
        "roll drift": lambda f, c: dataclasses.replace(c, roll_drift_rad=f.roll_drift_rad),
        "roll wobble": lambda f, c: dataclasses.replace(c, roll_wobble_rad=f.roll_wobble_rad),
        "probe tilt": lambda f, c: dataclasses.replace(c, probe_tilt_rad=f.probe_tilt_rad),
        "speed surges": lambda f, c: dataclasses.replace(c, jerks_per_minute=f.jerks_per_minute),
        "wheel run-on": lambda f, c: dataclasses.replace(c, odometer=dataclasses.replace(c.odometer, run_on_m=f.odometer.run_on_m)),
        "accel turn-on": lambda f, c: imu(f, c, "accel_turn_on_bias_m_per_s2"),
        "gyro turn-on": lambda f, c: imu(f, c, "gyro_turn_on_bias_rad_per_s"),
        "gyro scale": lambda f, c: imu(f, c, "gyro_scale_factor_sigma"),
        "accel scale": lambda f, c: imu(f, c, "accel_scale_factor_sigma"),
        "misalignment": lambda f, c: imu(f, c, "misalignment_sigma_rad"),
        "all": lambda f, c: f,
    }[name]


CONDITIONS = ("clean", "roll drift", "roll wobble", "probe tilt", "speed surges", "wheel run-on", "accel turn-on",
              "gyro turn-on", "gyro scale", "accel scale", "misalignment", "all")


def one(args):
    config, condition, method, seed, fg = args
    field = load_sim_config(ROOT / CONFIGS[config])
    cfg = _one_on(condition)(field, _clean(field)) if config == "field400" else field
    run = simulate(dataclasses.replace(cfg, return_pass=False), seed=seed).forward
    ec = EstimatorConfig()
    if fg:
        ec = dataclasses.replace(ec, fg=dataclasses.replace(ec.fg, **fg))
    t0 = time.perf_counter()
    est = estimate(run, method, ec)
    dt = time.perf_counter() - t0
    m = metrics(est, run)
    tr = m.trajectory
    z_up = np.nan
    if tr.sigma_n_m is not None:
        ok = tr.sigma_n_m[:, 2] > 0
        z_up = float(np.sqrt(np.mean((tr.err_n_m[ok, 2] / tr.sigma_n_m[ok, 2]) ** 2)))
    cal = est.calibration
    st = run.sim_truth
    pitch_err = (cal.mount_pitch_rad - st.mount_pitch_rad) / DEG if cal is not None else np.nan
    pitch_sig = cal.mount_pitch_sigma_rad / DEG if cal is not None and cal.mount_pitch_sigma_rad else np.nan
    head_err = (cal.mount_heading_rad - st.mount_heading_rad) / DEG if cal is not None else np.nan
    head_sig = cal.mount_heading_sigma_rad / DEG if cal is not None and cal.mount_heading_sigma_rad else np.nan
    # the row names the options that decide height whether or not they were overridden, so a
    # later change of their defaults does not relabel it
    label = {"bias_model": ec.fg.bias_model, "nonholonomic_sigma_m_per_s": ec.fg.nonholonomic_sigma_m_per_s,
             **(fg or {})} if method.startswith("fg") else (fg or {})
    return dict(config=config, condition=condition, method=method, seed=seed, fg=json.dumps(label, sort_keys=True),
                max_vertical_m=float(tr.max_height_m), rms_z_up=z_up,
                max_horizontal_m=float(tr.max_horizontal_m),
                mount_pitch_err_deg=float(pitch_err), mount_pitch_sigma_deg=float(pitch_sig),
                mount_heading_err_deg=float(head_err), mount_heading_sigma_deg=float(head_sig),
                accel_turn_on_x_mg=float(st.accel_bias_turn_on_m_per_s2[0] / 9.80665e-3),
                runtime_s=dt)


def _store(rows):
    new = pd.DataFrame(rows)
    if CSV.exists():
        old = pd.read_csv(CSV, dtype={"fg": str}).fillna({"fg": "{}"})
        key = ["config", "condition", "method", "seed", "fg"]
        old = old[~old.set_index(key).index.isin(new.set_index(key).index)]
        new = pd.concat([old, new], ignore_index=True)
    new.to_csv(CSV, index=False, float_format="%.6g")


def report() -> None:
    df = pd.read_csv(CSV, dtype={"fg": str}).fillna({"fg": "{}"})
    lines = ["# Height on the 400 m field pass (issue 21)", "",
             "`python scripts/benchmark_height.py` (per-run rows: `height_field_runs.csv`). Pass: "
             "`configs/curved_400m_field.yaml` (A -> B only). Clean = every field condition off; each row "
             "switches one on (see the script's docstring). Medians over the seeds listed; errors along the "
             "truth trajectory; mount pitch error = estimate - truth.", ""]
    for (config, method, fg), g in df.groupby(["config", "method", "fg"], sort=False):
        lines += [f"## {config}, {method}" + ("" if fg == "{}" else f", options {fg}"), "",
                  "| condition | seeds | median max vertical [m] | max vertical per seed [m] | "
                  "median vertical RMS(err/σ) | median mount pitch err [°] (σ) | median max horizontal [m] |",
                  "|---|---|---|---|---|---|---|"]
        order = {c: i for i, c in enumerate(CONDITIONS)}
        for cond, h in sorted(g.groupby("condition"), key=lambda kv: order.get(kv[0], 99)):
            h = h.sort_values("seed")
            lines.append(f"| {cond} | {' '.join(str(s) for s in h.seed)} | {h.max_vertical_m.median():.3f} | "
                         f"{' '.join(f'{v:.3f}' for v in h.max_vertical_m)} | {h.rms_z_up.median():.2f} | "
                         f"{h.mount_pitch_err_deg.median():+.3f} ({h.mount_pitch_sigma_deg.median():.3f}) | "
                         f"{h.max_horizontal_m.median():.3f} |")
        lines.append("")
    tail = NOTE.read_text().split("<!-- analysis -->", 1)[1] if NOTE.exists() and "<!-- analysis -->" in NOTE.read_text() else "\n"
    NOTE.write_text("\n".join(lines) + "\n<!-- analysis -->" + tail)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="field400", choices=sorted(CONFIGS))
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS))
    ap.add_argument("--methods", nargs="+", default=["fg-batch"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--fg", default="{}", help='GraphOptions overrides as JSON, e.g. \'{"accel_bias_prior_sigma_m_per_s2": 0.05}\'')
    ap.add_argument("--report", action="store_true", help="only rewrite the note from the CSV")
    a = ap.parse_args()
    if not a.report:
        conds = ["all"] if a.config != "field400" else a.conditions
        jobs = [(a.config, c, m, s, json.loads(a.fg)) for s in a.seeds for c in conds for m in a.methods]
        with Pool(a.jobs) as pool:
            for r in pool.imap_unordered(one, jobs):
                print(json.dumps(r), flush=True)
                _store([r])
    report()


if __name__ == "__main__":
    main()
