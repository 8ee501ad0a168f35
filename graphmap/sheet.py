"""The as-built sheet: one A3 landscape page (PDF, matplotlib), the page a surveyor signs.

Plan above profile on one shared chainage axis (ticks every ``pipe.tick_interval_m``):

* plan: the horizontal offset of the centreline from the straight line entry -> exit
  (positive to the left looking along it) against chainage, with the +/- 2 sigma
  cross-track band, the GNSS fixes and a north arrow (drawn at its true bearing
  relative to that line; the offset axis is exaggerated, said in the panel title);
* profile: the WGS 84 ellipsoidal height of the centreline with its +/- 2 sigma band,
  the crown when the diameter is known, the ground line from surface.csv, the fixes;
* a title block: run name, date, CRS, method, quality verdict, largest sigma, length,
  tightest bend and shallowest cover, with a signature line.
"""

from __future__ import annotations

import datetime as _dt
import io as _stdio

import numpy as np

from graphmap.asbuilt import AsBuilt, max_with_sigma, station_label
from graphmap.evaluate import Centreline
from graphmap.results import TrajectoryEstimate
from graphmap.rundata import Run

A3_LANDSCAPE_IN = (16.54, 11.69)
BAND_K = 2.0
MAX_TICKS = 40


def _chord_frame(cl: Centreline):
    p = cl.p_n_m[:, :2]
    d = p[-1] - p[0]
    L = float(np.hypot(*d))
    u = d / L if L > 0 else np.array([0.0, 1.0])
    left = np.array([-u[1], u[0]])
    return u, left, float(np.degrees(np.arctan2(u[0], u[1])) % 360.0)


def sheet_figure(cl: Centreline, run: Run, est: TrajectoryEstimate, asb: AsBuilt,
                 generated: _dt.datetime | None = None):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=A3_LANDSCAPE_IN)
    FigureCanvasAgg(fig)
    W, H = A3_LANDSCAPE_IN
    fig.patches.append(__import__("matplotlib").patches.Rectangle(
        (0.3 / W, 0.3 / H), 1 - 0.6 / W, 1 - 0.6 / H, transform=fig.transFigure, fill=False, lw=1.5))
    ax_p = fig.add_axes([1.3 / W, 6.9 / H, 1 - 2.9 / W, 4.1 / H])
    ax_z = fig.add_axes([1.3 / W, 3.0 / H, 1 - 2.9 / W, 3.0 / H], sharex=ax_p)
    ch = cl.chainage_m
    u, left, bearing = _chord_frame(cl)
    rel = cl.p_n_m[:, :2] - cl.p_n_m[0, :2]
    off = rel @ left
    sig = cl.sigma_p_n_m
    if sig is not None:
        s_off = np.sqrt((left[0] * sig[:, 0]) ** 2 + (left[1] * sig[:, 1]) ** 2)
        ax_p.fill_between(ch, off - BAND_K * s_off, off + BAND_K * s_off, color="tab:blue", alpha=0.25, lw=0,
                          label=f"±{BAND_K:g}σ cross-track")
    ax_p.plot(ch, off, color="tab:blue", lw=1.6, label=f"centreline ({est.method})")
    fixes = []
    for f in run.gnss:
        p = np.asarray(cl.frame.geodetic_to_enu(f.lat_deg, f.lon_deg, f.h_m), float).reshape(3)
        j = int(np.argmin(np.linalg.norm(cl.p_n_m - p, axis=1)))
        fixes.append((f.name, float(ch[j]), float((p[:2] - cl.p_n_m[0, :2]) @ left), float(f.h_m)))
    for i, (name, s, o, h) in enumerate(fixes):
        ax_p.plot(s, o, "^", color="tab:red", ms=10, label="GNSS fix" if i == 0 else None)
        ax_p.annotate(name, (s, o), textcoords="offset points", xytext=(6, 8), fontsize=11, color="tab:red")
        ax_z.plot(s, h, "^", color="tab:red", ms=10)
        ax_z.annotate(name, (s, h), textcoords="offset points", xytext=(6, 8), fontsize=11, color="tab:red")
    span = max(float(np.ptp(off)) if len(off) else 0.0, 0.5)
    ax_p.set_ylim(float(np.min(off)) - 0.4 * span, float(np.max(off)) + 0.4 * span)
    exag = (1.02 * cl.length_m / (ax_p.get_position().width * W)) / (
        (ax_p.get_ylim()[1] - ax_p.get_ylim()[0]) / (ax_p.get_position().height * H))
    ax_p.set_ylabel("offset from entry→exit line [m]\n(+ left)", fontsize=12)
    ax_p.set_title(f"PLAN — offset from the straight line entry→exit (bearing {bearing:.1f}°), "
                   f"offset axis exaggerated ×{exag:.1f}", fontsize=13, loc="left")
    # north arrow at its true bearing relative to the entry->exit line (along = +x, left = +y)
    a = np.radians(bearing)
    nx, ny = np.cos(a), np.sin(a)  # north in (along, left)
    ax_n = fig.add_axes([1 - 1.45 / W, 9.3 / H, 1.1 / W, 1.1 / H])  # square: true angles
    ax_n.set_xlim(-1, 1)
    ax_n.set_ylim(-1, 1)
    ax_n.axis("off")
    ax_n.annotate("", xy=(0.75 * nx, 0.75 * ny), xytext=(-0.6 * nx, -0.6 * ny),
                  arrowprops=dict(arrowstyle="-|>,head_width=0.5,head_length=0.8", lw=2.5, color="black"))
    ax_n.text(0.95 * nx, 0.95 * ny, "N", fontsize=18, fontweight="bold", ha="center", va="center")
    fig.text(1 - 0.9 / W, 9.15 / H, "north\n(true angle)", fontsize=9, ha="center", va="top")
    ax_p.legend(loc="best", fontsize=11)

    h = cl.h_m
    if sig is not None:
        ax_z.fill_between(ch, h - BAND_K * sig[:, 2], h + BAND_K * sig[:, 2], color="tab:blue", alpha=0.25, lw=0,
                          label=f"±{BAND_K:g}σ height")
    ax_z.plot(ch, h, color="tab:blue", lw=1.6, label="centreline")
    if asb.depth is not None and asb.depth.crown_offset_m:
        ax_z.plot(ch, h + asb.depth.crown_offset_m, color="tab:blue", lw=0.8, ls="--", label="crown")
    if asb.depth is not None:
        ax_z.plot(asb.depth.chainage_m, asb.depth.ground_h_m, color="saddlebrown", lw=1.8, label="ground (surface.csv)")
    ax_z.set_ylabel("ellipsoidal height h [m]\n(WGS 84)", fontsize=12)
    ax_z.set_xlabel("chainage [m]", fontsize=12)
    ax_z.set_title("PROFILE", fontsize=13, loc="left")
    ax_z.legend(loc="best", fontsize=11)
    interval = run.config.pipe.tick_interval_m
    if cl.length_m / interval <= MAX_TICKS:
        ticks = np.arange(0.0, cl.length_m + 1e-9, interval)
        ax_z.set_xticks(ticks)
        ax_z.set_xticklabels([station_label(t) for t in ticks], fontsize=10, rotation=0)
    for ax in (ax_p, ax_z):
        ax.grid(True, alpha=0.45)
        ax.tick_params(labelsize=10)
        ax.set_xlim(ch[0] - 0.01 * cl.length_m, ch[-1] + 0.01 * cl.length_m)
    ax_p.tick_params(labelbottom=True)

    # title block
    when = (generated or _dt.datetime.now(_dt.timezone.utc)).strftime("%Y-%m-%d")
    q = est.quality
    max_sig = "—" if sig is None else (f"{float(np.max(np.hypot(sig[:, 0], sig[:, 1]))):.3f} m horizontal, "
                                        f"{float(np.max(sig[:, 2])):.3f} m vertical (1σ)")
    b = asb.bends
    i = max_with_sigma(b)
    if i is None:
        tight = "—"
    else:
        sr = b.sigma_radius_m
        tight = (f"R = {b.radius_m[i]:.1f}" + ("" if sr is None or not np.isfinite(sr[i]) else f" ± {sr[i]:.1f}")
                 + f" m at {station_label(b.chainage_m[i])} (span {b.span_m:g} m)"
                 + ("" if sr is not None else "; σ not available"))
    cover = "no surface.csv"
    if asb.depth is not None and np.isfinite(asb.depth.depth_m).any():
        d = asb.depth
        j = int(np.nanargmin(d.depth_m))
        cover = (f"{d.depth_m[j]:.2f}" + ("" if d.sigma_m is None else f" ± {d.sigma_m[j]:.2f}")
                 + f" m at {station_label(d.chainage_m[j])}" + (" (not covered: "
                 + ", ".join(f"{a:.0f}–{c:.0f} m" for a, c in d.uncovered_m) + ")" if d.uncovered_m else ""))
    viol = list(asb.violations)
    n_sig = sum(1 for v in viol if v.significant)
    rows = [("Run", run.config.name), ("Method", est.method), ("Date", when),
            ("CRS", f"{cl.crs or 'local ENU (no output.crs)'}; heights WGS 84 ellipsoidal"),
            ("Quality verdict", "—" if q is None else q.verdict), ("Largest σ", max_sig),
            ("Length", f"{cl.length_m:.2f} m of chainage"), ("Tightest bend", tight),
            ("Shallowest cover", cover),
            ("Limit violations", f"{len(viol)} stretch(es), {n_sig} significant at 95 %" if viol else "none")]
    tb = fig.add_axes([1.1 / W, 0.45 / H, 1 - 1.6 / W, 1.95 / H])
    tb.set_xticks([])
    tb.set_yticks([])
    tb.set_xlim(0, 1)
    tb.set_ylim(0, 1)
    tb.text(0.01, 0.90, "AS-BUILT — PIPE CENTRELINE", fontsize=15, fontweight="bold", va="top")
    half = (len(rows) + 1) // 2
    for k, (key, val) in enumerate(rows):
        col, row = divmod(k, half)
        x0, y0 = 0.01 + 0.36 * col, 0.70 - 0.14 * row
        tb.text(x0, y0, f"{key}:", fontsize=11, fontweight="bold", va="top")
        tb.text(x0 + 0.105, y0, val, fontsize=11, va="top")
    tb.axvline(0.82, color="black", lw=1)
    tb.text(0.83, 0.90, "Surveyed by / signature / date", fontsize=11, va="top")
    tb.plot([0.84, 0.99], [0.25, 0.25], color="black", lw=0.8)
    tb.text(0.83, 0.12, f"graphmap; ±{BAND_K:g}σ bands", fontsize=9, va="top", color="0.3")
    return fig


def sheet_pdf_bytes(cl: Centreline, run: Run, est: TrajectoryEstimate, asb: AsBuilt,
                    generated: _dt.datetime | None = None) -> bytes:
    from matplotlib.backends.backend_pdf import PdfPages

    fig = sheet_figure(cl, run, est, asb, generated)
    buf = _stdio.BytesIO()
    with PdfPages(buf, metadata={"Title": f"As-built {run.config.name} {est.method}", "Creator": "graphmap"}) as pdf:
        pdf.savefig(fig)
    return buf.getvalue()


def sheet_png_bytes(cl: Centreline, run: Run, est: TrajectoryEstimate, asb: AsBuilt, dpi: int = 80) -> bytes:
    """The same page as PNG (to look at it without a PDF viewer)."""
    buf = _stdio.BytesIO()
    sheet_figure(cl, run, est, asb).savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()
