"""report.html: one self-contained page per method (figures embedded as base64 PNG,
an inline stylesheet, no scripts and no external links) that a surveyor can send to
a client. Built by string assembly; every piece of text is escaped with
``html.escape``.

Sections: quality verdict (PASS / WARN / FAIL with its reasons and the statistics
behind it, ``graphmap.integrity``), summary (run, method, span, length, ends in WGS84 and the output CRS,
accuracy against the 10 cm / 30 cm / 0.5 %-of-length requirements when truth
exists), plan and profile with the 2-sigma band, errors (when truth exists),
uncertainty, calibration estimates, still periods and detected slips (robust
weight < 0.5), remarks, files delivered, resolved configuration.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import math
from collections.abc import Mapping, Sequence

import numpy as np

import graphmap
from graphmap.calibration import stated_calibration_check
from graphmap.evaluate import (SLIP_WEIGHT_THRESHOLD, AxisStats, Centreline, ErrorSet, Metrics,
                               gnss_residuals, slip_intervals)
from graphmap.results import TrajectoryEstimate
from graphmap.rundata import Run
from graphmap.units import RAD_TO_DEG

REQUIREMENT_M = 0.10  # Mapping the Underworld: pipe position to 10 cm
ACCEPTABLE_M = 0.30  # 30 cm acceptable
LENGTH_FRACTION = 0.005  # China: 0.5 % of length

FIGURE_CAPTIONS = {
    "bends": "Curvature, bend radius and bending strain along chainage with ±2σ (joint posterior), and the limits.",
    "plan": "Plan: estimated centreline with its ±2σ cross-track band, truth and GNSS fixes "
            "(local east/north at the site origin, equal scale).",
    "profile": "Profile: height along chainage with the ±2σ band.",
    "error_chainage": "Horizontal and height error (estimate − truth) along chainage.",
    "uncertainty": "1σ position uncertainty along chainage.",
    "robust_weights": "Robust weights of the odometer measurements; below 0.5 counts as a slip.",
}

_CSS = """
body{font-family:Helvetica,Arial,sans-serif;margin:2em auto;max-width:60em;color:#222;line-height:1.4}
h1{font-size:1.5em;border-bottom:2px solid #246;padding-bottom:.2em}
h2{font-size:1.2em;color:#246;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0}
th,td{border:1px solid #bbb;padding:.25em .6em;text-align:right}
th{background:#eef2f7}
td.l,th.l{text-align:left}
figure{margin:1em 0}
figure img{max-width:100%;border:1px solid #ddd}
figcaption{font-size:.9em;color:#555}
.ok{color:#161}.bad{color:#a11}.warn{color:#a60}
.verdict{font-size:1.4em;font-weight:bold}
pre{background:#f6f6f6;padding:.6em;overflow-x:auto;font-size:.85em}
.small{font-size:.85em;color:#555}
"""


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _f(x: float | None, digits: int = 3, unit: str = "") -> str:
    if x is None or not math.isfinite(float(x)):
        return "—"
    return f"{float(x):.{digits}f}{unit}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], left_cols: int = 1) -> str:
    """HTML table; cells are already-escaped strings."""
    h = "".join(f'<th class="l">{c}</th>' if i < left_cols else f"<th>{c}</th>"
                for i, c in enumerate(header))
    body = []
    for r in rows:
        body.append("<tr>" + "".join(f'<td class="l">{c}</td>' if i < left_cols else f"<td>{c}</td>"
                                     for i, c in enumerate(r)) + "</tr>")
    return f"<table><thead><tr>{h}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _kv(rows: Sequence[tuple[str, str]]) -> str:
    """Two-column key/value table; keys are escaped here, values must be escaped already."""
    return "<table><tbody>" + "".join(f'<tr><th class="l">{_e(k)}</th><td class="l">{v}</td></tr>'
                                      for k, v in rows) + "</tbody></table>"


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode("ascii")}">'


def _intervals(iv: Sequence[tuple[float, float]]) -> str:
    if not iv:
        return "none"
    return ", ".join(f"{a:.2f}–{b:.2f} s" for a, b in iv)


def _summary(run: Run, est: TrajectoryEstimate, cl: Centreline, m: Metrics | None) -> str:
    rows = [("Run", _e(run.config.name)), ("Method", _e(est.method))]
    if run.directory is not None:
        rows.append(("Run directory", _e(run.directory)))
    rows += [("Time span", _e(f"{est.t_s[0]:.2f} – {est.t_s[-1]:.2f} s ({len(est.t_s)} epochs)")),
             ("Centreline length (chainage)", _e(_f(cl.length_m, 3, " m")) +
              " <span class=small>(3-D arc length of the estimated track; an out-and-back pass counts twice)</span>")]
    if m is not None:
        rows.append(("Pipe length used for %", _e(f"{_f(m.pipe_length_m, 3, ' m')} (from {m.pipe_length_source})")))
    for label, i in (("Start", 0), ("End", -1)):
        txt = (f"lat {cl.lat_deg[i]:.9f}°, lon {cl.lon_deg[i]:.9f}°, h {cl.h_m[i]:.3f} m "
               f"(WGS84, ellipsoidal)")
        if cl.easting_m is not None:
            txt += f"; E {cl.easting_m[i]:.3f} m, N {cl.northing_m[i]:.3f} m ({cl.crs})"
        rows.append((label, _e(txt)))
    f = est.frame
    rows.append(("Local frame", _e(f"ENU at lat {f.origin_lat_deg:.9f}°, lon {f.origin_lon_deg:.9f}°, "
                                   f"h {f.origin_h_m:.3f} m")))
    if cl.sigma_p_n_m is not None:
        sh = np.hypot(cl.sigma_p_n_m[:, 0], cl.sigma_p_n_m[:, 1])
        rows.append(("Largest 1σ", _e(f"horizontal {sh.max():.3f} m, height {cl.sigma_p_n_m[:, 2].max():.3f} m")))
    rows.append(("Estimation runtime", _e(_f(est.runtime_s, 2, " s"))))
    es = None if m is None else m.primary
    if es is not None:
        lim = LENGTH_FRACTION * m.pipe_length_m
        worst = max(es.max_horizontal_m, es.max_height_m)

        def verdict(limit: float) -> str:
            ok = worst <= limit
            return f'<span class="{"ok" if ok else "bad"}">{"met" if ok else "not met"}</span>'

        where = {"markers": "rope marks", "trajectory": "truth trajectory"}.get(es.basis, es.basis)
        rows.append((f"Accuracy (largest error at the {where})",
                     _e(f"horizontal {es.max_horizontal_m:.3f} m ({es.max_horizontal_pct:.2f} % of length), "
                        f"height {es.max_height_m:.3f} m ({es.max_height_pct:.2f} % of length)")))
        rows.append(("Requirements",
                     f"10 cm: {verdict(REQUIREMENT_M)}; 30 cm: {verdict(ACCEPTABLE_M)}; "
                     f"0.5 % of length ({_e(_f(lim, 3, ' m'))}): {verdict(lim)}"))
    else:
        rows.append(("Accuracy", "no truth for this run: errors cannot be stated; see the 1σ uncertainty"))
    return _kv(rows)


def _axis_rows(es: ErrorSet) -> list[list[str]]:
    def row(name: str, a: AxisStats) -> list[str]:
        return [_e(name), _f(a.rms_m), _f(a.min_m), _f(a.max_m), _f(a.mean_m)]
    return [row("N", es.north), row("E", es.east), row("H", es.height)]


def _errors(m: Metrics) -> str:
    parts = ['<p class="small">Errors are estimate − truth in the local ENU frame, metres. '
             'Min and Max are of |error| (as in the thesis, Table 6.2); Mean is the signed bias.'
             + (_e(f" Evaluated for t ≤ {m.until_s:g} s.") if m.until_s is not None else "") + "</p>"]
    for es, title in ((m.markers, "At the rope marks (markers.csv)"),
                      (m.trajectory, "Along the whole truth trajectory (simulated run)")):
        if es is None:
            continue
        parts.append(f"<h3>{_e(title)} — {es.count} points</h3>")
        parts.append(_table(["axis", "RMS [m]", "Min [m]", "Max [m]", "Mean [m]"], _axis_rows(es)))
        parts.append(_kv([
            ("Horizontal RMS", _e(f"{es.horizontal_rms_m:.3f} m (2-D); {es.horizontal_rms_per_axis_m:.3f} m "
                                  f"per axis, √((N²+E²)/2), as the thesis quotes it")),
            ("Max horizontal", _e(f"{es.max_horizontal_m:.3f} m ({es.max_horizontal_pct:.2f} % of length)")),
            ("Max height", _e(f"{es.max_height_m:.3f} m ({es.max_height_pct:.2f} % of length)")),
        ]))
    if m.cross_track is not None:
        c = m.cross_track
        parts.append(f"<h3>Surveyed centreline to the estimated centreline — {len(c.chainage_m)} points</h3>")
        parts.append(_kv([
            ("Horizontal distance", _e(f"RMS {c.horizontal_rms_m:.3f} m, max {c.horizontal_max_m:.3f} m")),
            ("Vertical offset", _e(f"RMS {c.vertical.rms_m:.3f} m, max |·| {c.vertical.max_m:.3f} m, "
                                   f"mean {c.vertical.mean_m:+.3f} m")),
        ]))
    if m.consistency is not None:
        k = m.consistency
        parts.append(_kv([("Consistency RMS(error/σ)",
                           _e(f"E {k.east:.2f}, N {k.north:.2f}, U {k.up:.2f} "
                              f"({k.count} points, {k.basis}; about 1 when σ is realistic)"))]))
    return "".join(parts)


def _calibration(est: TrajectoryEstimate, m: Metrics | None) -> str:
    """run.yaml's value (the prior and its sigma), the estimate +- sigma, their difference
    in sigmas, the simulator's truth when known; a stale calibration is flagged with
    the run.yaml lines to paste (``graphmap.calibration``)."""
    c = est.calibration
    if c is None:
        return "<p>This method does not estimate the odometer calibration.</p>"
    checks = {k.name: k for k in (m.calibration if m is not None else ())}

    def row(label: str, name: str, stated: float | None, stated_sigma: float | None, value: float,
            sigma: float | None, scale: float, unit: str, d: int):
        t = checks.get(name)
        truth = None if t is None else t.truth
        err = None if t is None else t.error
        diff = (None if stated is None or sigma is None or not sigma > 0 else (value - stated) / sigma)
        return [_e(label),
                _e("—" if stated is None else _f(stated * scale, d) + unit
                   + ("" if stated_sigma is None else " ± " + _f(stated_sigma * scale, d) + unit)),
                _e(_f(value * scale, d) + unit), _e("—" if sigma is None else _f(sigma * scale, d) + unit),
                _e("—" if diff is None else f"{diff:+.1f}"),
                _e("—" if truth is None else _f(truth * scale, d) + unit),
                _e("—" if err is None else _f(err * scale, d) + unit)]

    rows = [row("odometer scale error k (measured = (1+k)·true)", "odometer_scale_error",
                c.stated_scale_error, c.stated_scale_error_sigma, c.scale_error, c.scale_error_sigma, 1.0, "", 5),
            row("mount pitch", "mount_pitch_rad", None, None, c.mount_pitch_rad, c.mount_pitch_sigma_rad,
                RAD_TO_DEG, "°", 3),
            row("mount heading", "mount_heading_rad", None, None, c.mount_heading_rad, c.mount_heading_sigma_rad,
                RAD_TO_DEG, "°", 3)]
    out = [_table(["parameter", "run.yaml (prior ± 1σ)", "estimate", "1σ", "difference [σ]",
                   "truth (simulator)", "error"], rows)]
    chk = stated_calibration_check(c)
    if chk is not None and chk.stale:
        out.append(f'<p class="verdict warn">{_e(chk.summary())}: run.yaml&#39;s calibration is stale. '
                   f"For the next pass with this wheel, paste into run.yaml:</p><pre>{_e(chk.run_yaml_lines)}</pre>")
    elif chk is not None:
        out.append(f"<p>{_e(chk.summary())}.</p>")
    return "".join(out)


_VERDICT_CLASS = {"PASS": "ok", "WARN": "warn", "FAIL": "bad"}


def _quality(est: TrajectoryEstimate) -> str:
    q = est.quality
    if q is None:
        return "<p>This method's result was not assessed.</p>"
    parts = [f'<p class="verdict {_VERDICT_CLASS.get(q.verdict, "")}">{_e(q.verdict)}</p>']
    if q.reasons:
        parts.append("<ul>" + "".join(f"<li>{_e(r)}</li>" for r in q.reasons) + "</ul>")
    else:
        parts.append("<p>Every test of the adjustment passed.</p>")
    rows = []
    if q.variance_factor is not None:
        rows.append(("Variance factor s0²", _e(f"{q.variance_factor:.3f} (χ² {q.chi2:.1f}, {q.dof} degrees of "
                                                f"freedom; bound {q.chi2_limit / q.dof:.3f})")))
    rows.append(("Rows rejected by the robust kernels", _e(str(q.rejected_rows))))
    if q.converged is not None:
        rows.append(("Converged", _e("yes" if q.converged else "no")))
    if q.slip is not None:
        sl = q.slip
        rows.append(("Rejected odometer increments",
                     _e(f"{sl.rejected_increments} ({sl.rejected_distance_m:.2f} m of "
                        f"{sl.odometer_distance_m:.2f} m counted; longest {sl.longest_span_s:.1f} s; wheel counted "
                        f"{sl.counted_while_rejected_m:.2f} m inside them, {sl.counted_more_m:.2f} m more than "
                        f"the probe moved)")))
    for c in q.calibration:
        deg = "mount" in c.name
        val = (lambda x: f"{math.degrees(x):.3f}°") if deg else (lambda x: f"{x:+.5f}")
        rows.append((f"{c.name} vs prior", _e(f"{val(c.estimate)} vs {val(c.prior)} ± {val(c.prior_sigma)}: "
                                              f"w = {c.w:+.2f}")))
    parts.append(_kv(rows))
    if q.fixes:
        def w3(t):
            return "—" if t is None else ", ".join("—" if x is None else f"{x:+.2f}" for x in t)
        parts.append(_table(["fix", "residual e/n/u [m]", "redundancy e/n/u", "w e/n/u"],
                            [[_e(f.name), _e(", ".join(f"{x:+.3f}" for x in f.residual_enu_m)),
                              _e("—" if f.redundancy_enu is None else ", ".join(f"{x:.2f}" for x in f.redundancy_enu)),
                              _e(w3(f.w_enu))] for f in q.fixes]))
    if q.groups:
        parts.append("<details><summary>fit by kind of factor</summary>" + _table(
            ["factor", "rows", "rejected", "χ²/row", "max |r|", "at t [s]"],
            [[_e(g.name), str(g.rows), str(g.rejected_rows),
              _f(g.chi2 / max(g.rows - g.rejected_rows, 1), 3), _f(g.max_abs_residual, 2),
              _f(g.worst_t_s, 1)] for g in q.groups]) + "</details>")
    if q.notes:
        parts.append('<p class="small">' + "<br>".join(_e(n) for n in q.notes) + "</p>")
    parts.append('<p class="small">Residuals are whitened with the base noise models (robust kernels taken '
                 "off); w is a residual over its own standard deviation. See graphmap.integrity.</p>")
    return "".join(parts)


GNSS_CHECK_LIMIT = 3.0  # a fix more than this many of its sigmas off the estimate is flagged


def _gnss_check(est: TrajectoryEstimate, run: Run) -> str:
    res = gnss_residuals(est, run)
    if not res:
        return "<p>No GNSS fix with a time to compare.</p>"
    rows = [[_e(r.name), _f(r.t_s, 1), *(_f(x, 3) for x in r.residual_enu_m),
             *(_f(x, 3) for x in r.sigma_enu_m), _f(r.normalised, 1),
             "check the fix" if r.normalised > GNSS_CHECK_LIMIT else "ok"] for r in res]
    return (_table(["fix", "t [s]", "Δe [m]", "Δn [m]", "Δu [m]", "σe [m]", "σn [m]", "σu [m]",
                    "max |Δ/σ|", ""], rows)
            + f'<p class="small">Estimate at the GNSS point minus the fix. A fix more than '
              f"{GNSS_CHECK_LIMIT:g}σ off is either wrong (antenna height, the wrong point) or fought by "
              "the rest of the data; the estimate uses every fix with its sigma.</p>")


def _asbuilt(a) -> str:
    """The bend/strain/cover section (``graphmap.asbuilt.AsBuilt``)."""
    from graphmap.asbuilt import Z95_ONE_SIDED, max_with_sigma, station_label

    b, p = a.bends, a.pipe
    i = max_with_sigma(b)
    has_sig = b.sigma_curvature_per_m is not None

    def pm(v, s, d, unit=""):
        return _f(v, d, unit) if s is None or not math.isfinite(s) else f"{v:.{d}f} ± {s:.{d}f}{unit}"

    rows = [("Curvature span", f"{b.span_m:g} m (circle through s − span/2, s, s + span/2; stations every "
                               f"{(b.chainage_m[1] - b.chainage_m[0]) if len(b.chainage_m) > 1 else 0:g} m)"),
            ("σ of curvature", _e("from the smoother's joint posterior of neighbouring positions" if has_sig
                                  else b.sigma_source))]
    if i is not None:
        sk = b.sigma_curvature_per_m[i] if has_sig else None
        rows.append(("Tightest bend", _e(f"R = {pm(b.radius_m[i], None if sk is None else b.sigma_radius_m[i], 1, ' m')}"
                                         f" at {station_label(b.chainage_m[i])} (curvature "
                                         f"{pm(b.curvature_per_m[i], sk, 4, ' 1/m')})")))
        if b.strain is not None:
            ss = None if b.sigma_strain is None else b.sigma_strain[i]
            rows.append(("Largest bending strain", _e(f"{pm(100 * b.strain[i], None if ss is None else 100 * ss, 3)} %"
                                                      f" (D = {p.outer_diameter_m:g} m)")))
    else:
        rows.append(("Tightest bend", "the centreline is shorter than the span"))
    lim = [f"min bend radius {p.min_bend_radius_m:g} m" if p.min_bend_radius_m is not None else None,
           f"max bending strain {100 * p.max_bending_strain:g} %" if p.max_bending_strain is not None else None,
           f"min cover {p.min_cover_m:g} m" if p.min_cover_m is not None else None]
    rows.append(("Limits (run.yaml pipe)", _e(", ".join(x for x in lim if x) or "none given")))
    if a.depth is not None:
        d = a.depth
        ok = np.isfinite(d.depth_m)
        if ok.any():
            j = int(np.nanargmin(d.depth_m))
            rows.append(("Shallowest cover", _e(f"{pm(d.depth_m[j], None if d.sigma_m is None else d.sigma_m[j], 2, ' m')}"
                                                f" at {station_label(d.chainage_m[j])}, over the "
                                                f"{'crown' if d.crown_offset_m else 'centreline'}")))
        rows.append(("Surface coverage", _e(f"{100 * ok.mean():.0f} % of the chainage; {d.points_used} of "
                                            f"{d.points_total} surface.csv points used")))
    else:
        rows.append(("Depth of cover", "no surface.csv in the run directory: not computed"))
    out = _kv(rows)
    if a.violations:
        vr = []
        for v in a.violations:
            d = 1 if v.quantity == "bend radius" else (5 if v.quantity == "bending strain" else 2)
            val = pm(v.value, v.sigma, d)
            sig = ("not available" if v.significant is None else ("yes" if v.significant else "no"))
            vr.append([_e(v.quantity), _e(f"{station_label(v.start_m)} – {station_label(v.end_m)}"),
                       _e(station_label(v.worst_chainage_m)), _e(val), _f(v.limit, d), sig])
        out += ("<h3>Stretches beyond a limit</h3>"
                + _table(["quantity", "chainage", "worst at", "worst value ± σ", "limit", "significant (95 %)"],
                         vr, left_cols=3)
                + f'<p class="small">Significant: (value − limit)/σ &gt; {Z95_ONE_SIDED} at the worst station '
                  "(one-sided 95 %; the radius tested on the curvature). A stretch that is not significant may be "
                  "noise; one that is, is beyond the limit with 95 % confidence.</p>")
    elif any(x for x in lim):
        out += "<p>No stretch beyond a limit.</p>"
    notes = list(a.notes) + (list(a.depth.notes) if a.depth is not None else [])
    if notes:
        out += "<ul>" + "".join(f"<li>{_e(n)}</li>" for n in notes) + "</ul>"
    return out


def render_report(run: Run, est: TrajectoryEstimate, cl: Centreline, m: Metrics | None,
                  figures: Mapping[str, bytes], *, resolved_config: Mapping | None = None,
                  files: Sequence[str] = (), generated_utc: _dt.datetime | None = None,
                  asbuilt=None) -> str:
    """The whole report page as a string. ``figures`` maps a figure stem (see
    ``FIGURE_CAPTIONS``) to PNG bytes; ``files`` lists the deliverables beside it."""
    when = generated_utc or _dt.datetime.now(_dt.timezone.utc)
    title = f"Pipe centreline — {run.config.name} — {est.method}"
    body = [f"<h1>{_e(title)}</h1>",
            f'<p class="small">graphmap {_e(graphmap.__version__)}, generated '
            f'{_e(when.strftime("%Y-%m-%d %H:%M UTC"))}</p>',
            "<h2>Quality verdict</h2>", _quality(est),
            "<h2>Summary</h2>", _summary(run, est, cl, m)]

    def fig(stem: str) -> None:
        if stem in figures:
            body.append(f"<figure>{_img(figures[stem], stem)}<figcaption>{_e(FIGURE_CAPTIONS.get(stem, stem))}"
                        f"</figcaption></figure>")

    body.append("<h2>Plan and profile</h2>")
    fig("plan")
    fig("profile")
    if m is not None and (m.primary is not None or m.cross_track is not None):
        body.append("<h2>Errors against the truth</h2>")
        body.append(_errors(m))
        fig("error_chainage")
    if "uncertainty" in figures:
        body.append("<h2>Uncertainty</h2>")
        fig("uncertainty")
    if asbuilt is not None:
        body.append("<h2>As-built: bend radius, bending strain, depth of cover</h2>")
        body.append(_asbuilt(asbuilt))
        fig("bends")
    body.append("<h2>GNSS fixes against the estimate</h2>")
    body.append(_gnss_check(est, run))
    body.append("<h2>Calibration estimates</h2>")
    body.append(_calibration(est, m))
    body.append("<h2>Still periods and slips</h2>")
    slips = slip_intervals(est)
    body.append(_kv([
        ("Still periods used", _e(_intervals(est.stationary_s))),
        (f"Detected slips (robust weight < {SLIP_WEIGHT_THRESHOLD:g})",
         _e(_intervals(slips)) if est.robust_weights is not None
         else "this method does not weight the odometer measurements"),
    ]))
    fig("robust_weights")
    if est.remarks:
        body.append("<h2>Remarks</h2><ul>" + "".join(f"<li>{_e(n)}</li>" for n in est.remarks) + "</ul>")
    if files:
        body.append("<h2>Files delivered</h2><ul>" + "".join(f"<li>{_e(f)}</li>" for f in files) + "</ul>")
    if resolved_config is not None:
        cfg = json.dumps(resolved_config, indent=2, sort_keys=False, default=str)
        body.append("<h2>Configuration</h2><details><summary>resolved configuration</summary>"
                    f"<pre>{_e(cfg)}</pre></details>")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>"
            + "\n".join(body) + "</body></html>\n")
