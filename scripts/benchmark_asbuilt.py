#!/usr/bin/env python
"""Issue 15's as-built benchmark: bend radius / bending strain against their sigma
(graphmap.asbuilt, sigma from the smoother's joint posterior, graphmap.graph.joint), and
the hit and false-alarm rates of the limits check (graphmap.asbuilt.bend_violations).

Consistency (``--configs``, ``--seeds``): for each config and seed, simulate the A -> B
pass, estimate with fg-batch, and compare the curvature over the span at every station
with the truth's (the same chord curvature on truth.csv, the simulator's geometry, at
the same chainage). Strain = D/2 x curvature, so its error/sigma is the curvature's.
The radius is compared where the true curvature is > 5 sigma (elsewhere R = 1/kappa is
not linear in the error). Diagnostic columns ``*_matched``: the same against the truth's
curvature through the probe's true positions (truth_trajectory.csv) at the instants of the
estimate's three span points, i.e. at the same physical points rather than the same chainage.

Violation detector (``--violation-seeds``): the curved bore (configs/curved_bore.yaml)
with the limits of ``LIMITS`` (min bend radius 20 m; D 0.16 m and max strain 0.004, the
same curvature 0.05 /m) in three variants of its third piece (chainage 20-30 m):
  compliant  the config as it is (true span curvature <= 0.028 /m, R >= 35 m);
  near-limit a turn whose true span curvature peaks just below the limit (R ~ 20.6 m):
             compliant, the hardest case for false alarms;
  tight      a turn of R ~ 12 m, "one bend deliberately tighter than the limit".
Per run: the truth's violating stations (true span curvature > the limit); a *hit* is
a stretch reported significant at 95 % that overlaps them (+- span/2); a *false alarm*
is a significant stretch that does not. The compliant variant is the consistency run of
curved_bore with the limits applied (the limits do not change the estimate).

Rows are appended to <out>/asbuilt_runs.csv as they finish (``--resume`` skips the rows
already there); <out>/asbuilt.md is written from all rows.

    python scripts/benchmark_asbuilt.py --seeds 20 --violation-seeds 20 [--long-seeds 1]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from graphmap import asbuilt as A
from graphmap.config import PipeConfig
from graphmap.evaluate import centreline, truth_centreline_enu, truth_trajectory_enu
from graphmap.graph.options import GraphOptions
from graphmap.pipeline import EstimatorConfig, estimate
from graphmap.sim import load_sim_config, simulate

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIGS = ("configs/thesis_w_pipe.yaml", "configs/curved_bore.yaml")
LONG_CONFIG = "configs/pipe_1km.yaml"
BORE = "configs/curved_bore.yaml"
LIMITS = PipeConfig(outer_diameter_m=0.16, min_bend_radius_m=20.0, max_bending_strain=0.004)
# third piece of the curved bore (10 m, turn 8 deg): its turn in the variants. The smootherstep
# profile peaks at 1.875 x turn / length; the 3 m chord sees slightly less, the climb of the
# neighbouring pieces slightly more (the true span curvature is measured on truth.csv)
VARIANT_TURN_DEG = {"near-limit": 15.3, "tight": 25.5}
VARIANT_PIECE = 2


def _sim_config(config: str, variant: str | None = None):
    cfg = dataclasses.replace(load_sim_config(ROOT / config), return_pass=False)
    if variant in VARIANT_TURN_DEG:
        pieces = list(cfg.pieces)
        pieces[VARIANT_PIECE] = dataclasses.replace(pieces[VARIANT_PIECE],
                                                    turn_rad=float(np.radians(VARIANT_TURN_DEG[variant])))
        cfg = dataclasses.replace(cfg, pieces=tuple(pieces))
    return cfg


def _consistency(b: A.BendProfile, kt: np.ndarray) -> dict:
    sk = b.sigma_curvature_per_m
    z = (b.curvature_per_m - kt) / sk
    bend = kt > 5 * sk
    zr = (b.radius_m[bend] - 1 / kt[bend]) / b.sigma_radius_m[bend]
    zs = (b.strain - LIMITS.outer_diameter_m / 2 * kt) / b.sigma_strain if b.strain is not None else z
    return {"stations": len(z), "rms_z_curvature": float(np.sqrt(np.nanmean(z ** 2))),
            "rms_z_strain": float(np.sqrt(np.nanmean(zs ** 2))),
            "mean_z_curvature": float(np.nanmean(z)),
            "p95_abs_z": float(np.nanpercentile(np.abs(z), 95)),
            "rms_z_radius": float(np.sqrt(np.nanmean(zr ** 2))) if bend.any() else np.nan,
            "radius_stations": int(bend.sum()), "median_sigma_curv": float(np.nanmedian(sk)),
            "max_true_curv": float(np.nanmax(kt)), "rms_err_curv": float(np.sqrt(np.nanmean((b.curvature_per_m - kt) ** 2)))}


def _detector(b: A.BendProfile, kt: np.ndarray) -> dict:
    """Hits and false alarms of the limits check against the truth's span curvature."""
    k_lim = 1.0 / LIMITS.min_bend_radius_m
    truly = kt > k_lim
    h = 0.5 * b.span_m
    bad = b.chainage_m[truly]
    out = {"true_violating_stations": int(truly.sum()), "true_min_radius_m": float(1 / np.nanmax(kt))}
    i = int(np.nanargmax(kt))
    out["true_excess_in_sigma"] = float((kt[i] - k_lim) / b.sigma_curvature_per_m[i])
    for q in ("bend radius", "bending strain"):
        vs = [v for v in A.bend_violations(b, LIMITS) if v.quantity == q]
        sig = [v for v in vs if v.significant]
        hit = [v for v in sig if len(bad) and np.any((bad >= v.start_m - h) & (bad <= v.end_m + h))]
        tag = "radius" if q == "bend radius" else "strain"
        out[f"{tag}_stretches"] = len(vs)
        out[f"{tag}_significant"] = len(sig)
        out[f"{tag}_hit"] = bool(hit) if len(bad) else np.nan
        out[f"{tag}_false_alarms"] = len(sig) - len(hit)
        if q == "bend radius":
            out["hit_chainage_error_m"] = float(hit[0].worst_chainage_m - b.chainage_m[i]) if hit else np.nan
    return out


def _components(b: A.BendProfile, cl, est, tc) -> dict:
    """RMS(error/sigma) of the second difference d = p1 - 2 p2 + p3 of the span's points
    (kappa ~ 2 |d| / (span/2)^2), per component: along the chord, its horizontal normal
    and the normal in the vertical plane; sigma from the same joint posterior (linear in
    the points, so exact). Tells which direction's sigma is off."""
    if est.joint_position_cov is None or not len(b.chainage_m):
        return {}
    P = A.span_points(cl.chainage_m, cl.p_n_m, b.chainage_m, b.span_m)
    Pt = A.span_points(tc[0], tc[1], b.chainage_m, b.span_m)
    e = (P[:, 0] - 2 * P[:, 1] + P[:, 2]) - (Pt[:, 0] - 2 * Pt[:, 1] + Pt[:, 2])
    t = Pt[:, 2] - Pt[:, 0]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    lat = np.cross([0.0, 0.0, 1.0], t)
    lat /= np.linalg.norm(lat, axis=1, keepdims=True)
    ver = np.cross(t, lat)
    t_pts = A.span_times(cl, b.chainage_m, b.span_m)
    out = {}
    for name, u in (("along", t), ("lateral", lat), ("vertical", ver)):
        g = np.stack([u, -2 * u, u], axis=1)
        sig = A._curvature_sigma(est.joint_position_cov, t_pts, g)
        sig = np.where(sig > 0, sig, np.nan)
        out[f"rms_z_d2_{name}"] = float(np.sqrt(np.nanmean((np.einsum("mi,mi->m", e, u) / sig) ** 2)))
        out[f"median_sigma_d2_{name}_mm"] = float(1e3 * np.nanmedian(sig))
    return out


def _matched(b: A.BendProfile, cl, run) -> dict:
    """The comparison at the same physical points: the truth's chord curvature through the
    probe's true positions (truth_trajectory.csv) at the instants of the estimate's three
    span points (the instants the joint sigma is for, ``asbuilt.chainage_times``), not at
    the estimate's chainage on truth.csv. On the 1 km pipe the estimate's chainage drifts
    from the truth's, and at its sharp 2 m bends that shows as curvature error there."""
    tt = truth_trajectory_enu(run, cl.frame)
    if tt is None or not len(b.chainage_m):
        return {}
    t_pts = A.span_times(cl, b.chainage_m, b.span_m)
    P = np.stack([np.column_stack([np.interp(t_pts[:, i], tt[0], tt[1][:, ax]) for ax in range(3)])
                  for i in range(3)], axis=1)
    s = _consistency(b, A.menger_curvature(P[:, 0], P[:, 1], P[:, 2]))
    return {f"{k}_matched": s[k] for k in ("rms_z_curvature", "rms_z_radius", "rms_err_curv")}


def one(config: str, seed: int, variant: str = "as-is", fg: dict | None = None, span_m: float | None = None) -> dict:
    run = simulate(_sim_config(config, variant), seed=seed).forward
    if span_m is not None:  # the joint covariance's band follows the span (graph/joint.py)
        run = dataclasses.replace(run, config=dataclasses.replace(
            run.config, pipe=dataclasses.replace(run.config.pipe, curvature_span_m=span_m)))
    t0 = time.perf_counter()
    est = estimate(run, "fg-batch", EstimatorConfig(fg=dataclasses.replace(GraphOptions(), **(fg or {}))))
    dt = time.perf_counter() - t0
    cl = centreline(est, None)
    b = A.bend_profile(cl, est, dataclasses.replace(LIMITS, curvature_span_m=run.config.pipe.curvature_span_m))
    tc = truth_centreline_enu(run, cl.frame)
    kt = A.menger_curvature(*np.moveaxis(A.span_points(tc[0], tc[1], b.chainage_m, b.span_m), 1, 0))
    row = {"config": Path(config).stem, "variant": variant, "seed": seed, "span_m": b.span_m}
    if b.sigma_curvature_per_m is None:  # the joint covariance failed: say why, no statistics
        row["sigma_source"] = "; ".join(r for r in est.remarks if "joint position covariance" in r) or b.sigma_source
        row["estimate_s"] = dt
        return row
    sk = b.sigma_curvature_per_m
    row.update({"sigma_source": b.sigma_source, "sigma_nan_stations": int(np.isnan(sk).sum()),
                # sigma 0: a degenerate window (|S^T g| = 0; the absolute-frame covariance before 28fa4bf had 538)
                "sigma_zero_stations": int((sk == 0).sum()), "joint_band": int(est.joint_position_cov.band),
                # graph/joint.py's elimination: "cholesky", or "qr" where Cholesky does not resolve a window
                "joint_elimination": est.joint_position_cov.elimination})
    if (sk == 0).any():  # those stations are left out of the statistics (counted above)
        b = dataclasses.replace(b, sigma_curvature_per_m=np.where(sk > 0, sk, np.nan))
    row.update({**_consistency(b, kt), **_components(b, cl, est, tc), **_matched(b, cl, run)})
    if Path(config).stem == Path(BORE).stem:
        row.update(_detector(b, kt))
    row["estimate_s"] = dt
    return row


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, float):
        return "–" if not np.isfinite(v) else f"{v:.4g}"
    return str(v)


def _table(df: pd.DataFrame) -> list[str]:
    return ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)] + \
           ["| " + " | ".join(_fmt(v) for v in r) + " |" for r in df.itertuples(index=False)]


def _in(x: float, lo: float = 0.7, hi: float = 1.5) -> str:
    return "–" if not np.isfinite(x) else ("met" if lo <= x <= hi else "**not met**")


def targets(df: pd.DataFrame) -> list[str]:
    """Issue 15's benchmark targets against the medians over the seeds."""
    md = ["## Issue 15's targets", "", "| target | case | measured (median over seeds; runs in range) | verdict |",
          "|---|---|---|---|"]
    cons = df[df.variant == "as-is"]
    for c, g in cons.groupby("config", sort=False):
        for col, what in (("rms_z_curvature", "RMS(err/σ) strain (= curvature) in 0.7–1.5"),
                          ("rms_z_radius", "RMS(err/σ) bend radius in 0.7–1.5 (true κ > 5σ)"),
                          ("rms_z_curvature_matched", "RMS(err/σ) curvature in 0.7–1.5, truth at the same instants "
                                                      "(diagnostic)")):
            if col not in g:
                continue
            x = g[col].dropna()
            if col.endswith("_matched") and not len(x):
                continue
            radius = col == "rms_z_radius"
            if not len(x):
                md.append(f"| {what} | {c} | {'no station with true κ > 5σ' if radius else 'no joint σ'} | "
                          "not measurable |")
                continue
            n = int(((x >= 0.7) & (x <= 1.5)).sum())
            no_sigma = int(g.rms_z_curvature.isna().sum())
            zero = int(g.get("sigma_zero_stations", pd.Series(0, index=g.index)).fillna(0).sum())
            verdict = _in(float(x.median()))
            if radius and len(x) < len(g) / 2:  # the bends of this pipe are within 5 sigma of straight
                verdict = f"not measured: {len(x)}/{len(g)} runs have a station with true κ > 5σ"
            if no_sigma or zero:  # a figure over the runs and stations that had a sigma is not the target's
                verdict = (f"**not met**: {no_sigma}/{len(g)} runs without joint σ, {zero} stations with σ = 0 "
                           "left out")
            seeds = f"{len(x)} of {len(g)} seeds" + ("" if len(x) == len(g) else
                                                     " with such stations" if radius else " with a joint σ")
            md.append(f"| {what} | {c} ({seeds}) | {x.median():.3g} ({x.min():.3g}–{x.max():.3g}); "
                      f"{n}/{len(x)} in range | {verdict} |")
    det = df[df.config == Path(BORE).stem]
    if "radius_hit" in det:
        for v, g in det.groupby("variant", sort=False):
            if v == "tight":
                h = g.radius_hit.dropna()
                md.append(f"| tight bend detected, significant at 95 % | curved bore, tight (R ≈ "
                          f"{g.true_min_radius_m.median():.1f} m < 20 m) | hit {int(h.sum())}/{len(h)} (strain "
                          f"{int(g.strain_hit.dropna().sum())}/{len(g.strain_hit.dropna())}), "
                          f"false alarms elsewhere {int((g.radius_false_alarms > 0).sum())}/{len(g)} | "
                          f"{'met' if h.mean() >= 0.95 and not (g.radius_false_alarms > 0).any() else '**not met**'} |")
            else:
                fa = int((g.radius_false_alarms > 0).sum()) + int((g.strain_false_alarms > 0).sum())
                md.append(f"| no false alarm on a compliant pipe | curved bore, {v} (R ≈ "
                          f"{g.true_min_radius_m.median():.1f} m ≥ 20 m) | runs with a significant stretch: "
                          f"radius {int((g.radius_false_alarms > 0).sum())}/{len(g)}, strain "
                          f"{int((g.strain_false_alarms > 0).sum())}/{len(g)} | {'met' if fa == 0 else '**not met**'} |")
    md += ["", "Why the curved bore's sigma is too large (the non-holonomic factor's lateral freedom), and why the "
           "1 km pipe's was missing or zero on some stations before graph/joint.py computed the positions' "
           "covariance relative to each other (the banded joint covariance in the absolute frame): "
           "asbuilt_sigma.md.", "", "LandXML: `grep -ri landxml /work/.library/env/packages/` over the package index lists (PyPI: "
           "886k names with their summaries) finds one package, `survte` 0.3.0 (2024-10, \"A LandXML Viewer\", "
           "not among the 15,000 most downloaded): a viewer, not a writer of alignments. No maintained Python "
           "library makes a LandXML alignment easy, so none is written; the survey table (asbuilt_survey.csv) "
           "and the DXF are the deliverables.", ""]
    return md


def report(df: pd.DataFrame, command: str) -> str:
    md = ["# As-built benchmark (issue 15): bend radius / strain against sigma, violation detector", "",
          f"    {command}", "",
          "fg-batch, sigma from the joint posterior of neighbouring keyframes relative to each other "
          "(graph/joint.py), span 3 m, "
          "stations every 0.25 m. Truth: the same chord curvature on truth.csv at the same chainage. "
          "Seeds are the simulator's seeds.", ""]
    cons = df[df.variant == "as-is"]
    md += ["## RMS(error/sigma) per config (target 0.7-1.5)", "",
           "Per run the RMS over every station of (curvature - truth)/sigma (= the strain's: strain = D/2 x "
           "curvature), and of the radius where the true curvature > 5 sigma. Median and range over the seeds; "
           "*in target* = runs with RMS in 0.7-1.5.", ""]
    rows = []
    for c, g in cons.groupby("config", sort=False):
        zc, zr = g.rms_z_curvature.dropna(), g.rms_z_radius.dropna()
        rows.append({"config": c, "seeds": f"{g.seed.min()}-{g.seed.max()} ({len(g)})",
                     "runs with sigma": len(zc),
                     "median RMS z curv/strain": float(zc.median()), "min": float(zc.min()), "max": float(zc.max()),
                     "in target": f"{int(((zc >= 0.7) & (zc <= 1.5)).sum())}/{len(zc)}",
                     "median mean z": float(g.mean_z_curvature.median()),
                     "median RMS z radius": float(zr.median()) if len(zr) else np.nan,
                     "radius in target": f"{int(((zr >= 0.7) & (zr <= 1.5)).sum())}/{len(zr)}" if len(zr) else "–",
                     "median sigma curv [1/m]": float(g.median_sigma_curv.median()),
                     "median RMS err curv [1/m]": float(g.rms_err_curv.median()),
                     "median RMS z curv, truth at the same instants": float(g.rms_z_curvature_matched.median())
                     if "rms_z_curvature_matched" in g else np.nan,
                     "median RMS err curv, same instants [1/m]": float(g.rms_err_curv_matched.median())
                     if "rms_err_curv_matched" in g else np.nan,
                     "median estimate [s]": float(g.estimate_s.median())})
    md += _table(pd.DataFrame(rows)) + [""]
    det = df[df.config == Path(BORE).stem]
    if "radius_hit" in det and len(det):
        md += ["## Violation detector (curved bore, min bend radius 20 m = max strain 0.004 at D 0.16 m)", "",
               "Per variant over the seeds: hit rate = runs where a stretch significant at 95 % overlaps the truly "
               "violating stations; false-alarm rate = runs with at least one significant stretch that does not; "
               "true excess = (true span curvature - limit)/sigma at the true tightest station (the detector's "
               "power there is about Phi(excess - 1.645) at one station).", ""]
        rows = []
        for v, g in det.groupby("variant", sort=False):
            hits = g.radius_hit.dropna()
            rows.append({"variant": v, "runs": len(g), "median true min R [m]": float(g.true_min_radius_m.median()),
                         "runs truly violating": int((g.true_violating_stations > 0).sum()),
                         "median true excess [sigma]": float(g.true_excess_in_sigma.median()),
                         "radius hit rate": f"{int(hits.sum())}/{len(hits)}" if len(hits) else "–",
                         "strain hit rate": f"{int(g.strain_hit.dropna().sum())}/{len(g.strain_hit.dropna())}"
                         if len(g.strain_hit.dropna()) else "–",
                         "false-alarm rate (radius)": f"{int((g.radius_false_alarms > 0).sum())}/{len(g)}",
                         "false-alarm rate (strain)": f"{int((g.strain_false_alarms > 0).sum())}/{len(g)}",
                         "median abs chainage error of hit [m]": float(g.hit_chainage_error_m.abs().median())})
        md += _table(pd.DataFrame(rows)) + [""]
    md += targets(df)
    md += ["## Per run", ""] + _table(df) + [""]
    return "\n".join(md)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 of each --configs config")
    ap.add_argument("--configs", nargs="*", default=list(DEFAULT_CONFIGS))
    ap.add_argument("--violation-seeds", type=int, default=0, help="seeds 0..N-1 of the near-limit and tight bores")
    ap.add_argument("--long-seeds", type=int, default=0, help=f"seeds 0..N-1 of {LONG_CONFIG} (40-60 s each)")
    ap.add_argument("--out", default=str(ROOT / "sample_runs" / "benchmarks"))
    ap.add_argument("--fg", nargs="*", default=[], metavar="KEY=VALUE",
                    help="fg-batch option overrides (graphmap.graph.options.GraphOptions), e.g. "
                         "nonholonomic_sigma_m_per_s=0.003: for the sigma investigation")
    ap.add_argument("--span", type=float, default=None, help="curvature span [m] (default: run.yaml's, 3 m)")
    ap.add_argument("--resume", action="store_true", help="keep the rows already in asbuilt_runs.csv")
    a = ap.parse_args()
    fg = {k: type(getattr(GraphOptions(), k))(v) for k, v in (x.split("=", 1) for x in a.fg)}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "asbuilt_runs.csv"
    old = pd.read_csv(csv) if a.resume and csv.exists() else pd.DataFrame()
    done = set(zip(old.config, old.variant, old.seed)) if len(old) else set()
    jobs = [(c, s, "as-is") for c in a.configs for s in range(a.seeds)]
    jobs += [(BORE, s, v) for v in VARIANT_TURN_DEG for s in range(a.violation_seeds)]
    jobs += [(LONG_CONFIG, s, "as-is") for s in range(a.long_seeds)]
    rows = old.to_dict("records")
    for c, s, v in jobs:
        if (Path(c).stem, v, s) in done:
            continue
        r = one(c, s, v, fg, a.span)
        print(f"{r['config']} {v} seed {s}: RMS z {r.get('rms_z_curvature', np.nan):.3f}, "
              f"estimate {r['estimate_s']:.1f} s",
              file=sys.stderr, flush=True)
        rows.append(r)
        pd.DataFrame(rows).to_csv(csv, index=False)
    df = pd.DataFrame(rows)
    order = {"as-is": 0, "near-limit": 1, "tight": 2}
    df = df.sort_values(["variant", "config", "seed"], key=lambda x: x.map(order) if x.name == "variant" else x,
                        kind="stable")
    df.to_csv(csv, index=False)
    # the command that makes every row (--resume only skips those already made)
    command = "python scripts/benchmark_asbuilt.py " + " ".join(x for x in sys.argv[1:] if x != "--resume")
    (out / "asbuilt.md").write_text(report(df, command))
    print(report(df, command))


if __name__ == "__main__":
    main()
