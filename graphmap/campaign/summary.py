"""The campaign's summary, one row per pass: campaign.csv, campaign.geojson,
campaign.gpkg and campaign.html.

=====================  ===================================================================
``campaign.csv``       every pass (done, reused or failed), the columns of ``COLUMNS``
``campaign.geojson``   RFC 7946, WGS 84 ``[lon, lat, h]``: every centreline as a
                       LineString Z feature with the same properties (failed passes have
                       no centreline and appear in the CSV and the HTML only)
``campaign.gpkg``      layer ``centrelines``: the same features, EPSG:4979 (WGS 84 3-D)
``campaign.html``      self-contained: an overview plan of every centreline, coloured by
                       verdict, and the table sorted worst first (failed, FAIL, WARN,
                       PASS; then by largest sigma)
=====================  ===================================================================

The geometries are read from each pass's ``centreline.csv`` (lon, lat, h) on the
client: the tasks return scalars only. Written through ``graphmap.gis`` (GDAL).
"""

from __future__ import annotations

import base64
import csv
import html
import io
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from graphmap.campaign.task import FAILED, PassResult

CAMPAIGN_CSV = "campaign.csv"
CAMPAIGN_GEOJSON = "campaign.geojson"
CAMPAIGN_GPKG = "campaign.gpkg"
CAMPAIGN_HTML = "campaign.html"
SUMMARY_FILES = (CAMPAIGN_CSV, CAMPAIGN_GEOJSON, CAMPAIGN_GPKG, CAMPAIGN_HTML)
LAYER = "centrelines"
EARTH_RADIUS_M = 6_371_000.0  # the overview plan's local plane (a picture, not a survey product)

# (column, attribute of PassResult, meaning); names of at most 10 characters (GIS attributes)
COLUMNS = (
    ("pass", "name", "the pass's name; its outputs are in passes/<pass>/"),
    ("runs", "run_dirs", "its run directory (two, ';'-separated, for a pair fused two-way)"),
    ("method", "method", "estimator"),
    ("status", "status", "done (computed now), reused (stamp matched: not recomputed) or failed"),
    ("verdict", "verdict", "quality verdict PASS / WARN / FAIL (graphmap.integrity); empty: failed"),
    ("length_m", "length_m", "centreline length [m]"),
    ("runtime_s", "runtime_s", "wall time of the estimate [s] (as recorded when it was computed)"),
    ("k", "scale_error", "odometer scale error k estimated (measured = (1 + k) true)"),
    ("k_sigma", "scale_error_sigma", "its 1-sigma"),
    ("k_stale", "calibration_stale", "1 when k is beyond 3 sigma of run.yaml's (update run.yaml), 0 if not"),
    ("max_sig_m", "max_sigma_m", "largest 1-sigma of any axis (e, n, u) along the centreline [m]"),
    ("slips", "slips", "detected wheel slips (spans of rejected odometer increments)"),
    ("slip_s", "slip_s", "their total duration [s]"),
    ("reasons", "reasons", "the verdict's reasons, '; '-separated"),
    ("error", "error", "why the pass failed (file:line: message)"),
)
_FLOAT_DIGITS = {"length_m": 3, "runtime_s": 3, "k": 6, "k_sigma": 6, "max_sig_m": 4, "slip_s": 2}
_TYPES = {"pass": str, "runs": str, "method": str, "status": str, "verdict": str, "length_m": float,
          "runtime_s": float, "k": float, "k_sigma": float, "k_stale": int, "max_sig_m": float, "slips": int,
          "slip_s": float, "reasons": str, "error": str}
_VERDICT_COLOUR = {"PASS": "#1a7f37", "WARN": "#d4870b", "FAIL": "#c0262d"}


def row(r: PassResult) -> dict:
    """A pass's values by column name (None: unknown)."""
    out = {}
    for col, attr, _ in COLUMNS:
        v = getattr(r, attr)
        if col == "runs":
            v = ";".join(v)
        elif col == "reasons":
            v = "; ".join(v)
        elif col == "k_stale":
            v = None if v is None else int(bool(v))
        elif isinstance(v, float) and not math.isfinite(v):
            v = None
        out[col] = v
    return out


def severity(r: PassResult) -> tuple:
    """Sort key, worst first: failed, FAIL, WARN, unassessed, PASS; then the largest sigma."""
    rank = 0 if r.status == FAILED else {"FAIL": 1, "WARN": 2, None: 3}.get(r.verdict, 4)
    return (rank, -(r.max_sigma_m if r.max_sigma_m is not None else math.inf), r.name)


def _fmt(col: str, v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.{_FLOAT_DIGITS.get(col, 6)}f}"
    return str(v)


def csv_text(results: Sequence[PassResult]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([c for c, _, _ in COLUMNS])
    for r in results:
        d = row(r)
        w.writerow([_fmt(c, d[c]) for c, _, _ in COLUMNS])
    return buf.getvalue()


def read_geometry(r: PassResult) -> np.ndarray | None:
    """(K, 3) lon, lat, h of a pass's centreline.csv; None if it has none."""
    import pandas as pd

    if r.status == FAILED:
        return None
    try:
        cl = pd.read_csv(Path(r.out_dir) / "centreline.csv", usecols=["lon", "lat", "h"])
    except (OSError, ValueError):
        return None
    xyz = cl[["lon", "lat", "h"]].to_numpy(float)
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if len(xyz) == 1:  # a one-vertex centreline: a zero-length line (as graphmap.outputs writes it)
        xyz = np.vstack([xyz, xyz])
    return xyz if len(xyz) >= 2 else None


def layer(results: Sequence[PassResult], geometries: Sequence[np.ndarray | None]):
    from graphmap.gis import Layer

    keep = [(r, g) for r, g in zip(results, geometries) if g is not None]
    cols = {c: [row(r)[c] for r, _ in keep] for c, _, _ in COLUMNS}
    return Layer(LAYER, "LineString Z", [g for _, g in keep], cols,
                 description="graphmap campaign: one centreline per pass; Z = WGS84 ellipsoidal height [m]",
                 types=_TYPES)


def write_summary(out: Path, results: Sequence[PassResult], title: str) -> list[str]:
    """Write the four summary files into ``out`` (each atomically); their names."""
    from graphmap.gis import GEOJSON, GPKG, WGS84_3D, write_layers
    from graphmap.io import atomic_write_text

    results = sorted(results, key=lambda r: r.name)
    geoms = [read_geometry(r) for r in results]
    atomic_write_text(out / CAMPAIGN_CSV, csv_text(results))
    lay = layer(results, geoms)
    if lay.geometries:
        write_layers(out / CAMPAIGN_GEOJSON, GEOJSON, WGS84_3D, [lay])
        write_layers(out / CAMPAIGN_GPKG, GPKG, WGS84_3D, [lay])
    else:  # every pass failed: no centreline to draw; stale files would mislead
        for name in (CAMPAIGN_GEOJSON, CAMPAIGN_GPKG):
            (out / name).unlink(missing_ok=True)
    atomic_write_text(out / CAMPAIGN_HTML, html_text(results, geoms, title))
    for name in SUMMARY_FILES:
        if (out / name).exists():
            (out / name).chmod(0o644)
    return [n for n in SUMMARY_FILES if (out / n).exists()]


# --- campaign.html -------------------------------------------------------------------
def plan_png(results: Sequence[PassResult], geometries: Sequence[np.ndarray | None]) -> bytes | None:
    """Every centreline on one plan (a local plane around the campaign's mean position),
    coloured by verdict; names at the start of each when there are few."""
    from graphmap.plots import png_bytes, thin
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    drawn = [(r, g) for r, g in zip(results, geometries) if g is not None]
    if not drawn:
        return None
    allpts = np.vstack([g[:, :2] for _, g in drawn])
    lon0, lat0 = np.mean(allpts, axis=0)
    c = math.cos(math.radians(lat0))

    def xy(g):
        return (np.radians(g[:, 0] - lon0) * c * EARTH_RADIUS_M, np.radians(g[:, 1] - lat0) * EARTH_RADIUS_M)

    fig = Figure(figsize=(8, 7))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for r, g in drawn:
        x, y = xy(g)
        idx = thin(len(x), x, y, max_points=400)
        ax.plot(x[idx], y[idx], color=_VERDICT_COLOUR.get(r.verdict, "#555"), lw=1.2)
        if len(drawn) <= 40:
            ax.annotate(r.name, (x[0], y[0]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(f"{len(drawn)} centrelines (around {lat0:.5f}, {lon0:.5f})")
    ax.grid(True, alpha=0.3)
    ax.legend(handles=[Line2D([], [], color=col, label=v) for v, col in _VERDICT_COLOUR.items()],
              loc="best", fontsize=8)
    fig.tight_layout()
    return png_bytes(fig)


_CSS = ("body{font-family:Helvetica,Arial,sans-serif;margin:2em auto;max-width:75em;color:#222}"
        "table{border-collapse:collapse;font-size:.85em}th,td{border:1px solid #bbb;padding:.2em .5em;"
        "text-align:right}th{background:#eef2f7}td.l{text-align:left}img{max-width:100%;border:1px solid #ddd}"
        ".PASS{color:#1a7f37}.WARN{color:#a60}.FAIL,.failed{color:#c0262d;font-weight:bold}")


def html_text(results: Sequence[PassResult], geometries: Sequence[np.ndarray | None], title: str) -> str:
    e = html.escape
    n = len(results)
    failed = sum(r.status == FAILED for r in results)
    verdicts = {v: sum(r.verdict == v for r in results) for v in ("PASS", "WARN", "FAIL")}
    png = plan_png(results, geometries)
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{e(title)}</h1>",
             f"<p>{n} passes: {n - failed} estimated, {failed} failed; verdicts "
             + ", ".join(f"{k} {v}" for k, v in verdicts.items()) + ".</p>"]
    if png is not None:
        parts.append(f"<figure><img alt='plan of every centreline' src='data:image/png;base64,"
                     f"{base64.b64encode(png).decode('ascii')}'><figcaption>Plan of every centreline "
                     "(local plane; green PASS, orange WARN, red FAIL).</figcaption></figure>")
    parts.append("<h2>Passes, worst first</h2><table><tr>" + "".join(f"<th>{e(c)}</th>" for c, _, _ in COLUMNS)
                 + "</tr>")
    for r in sorted(results, key=severity):
        d = row(r)
        cells = []
        for c, _, _ in COLUMNS:
            v = _fmt(c, d[c])
            if c == "pass" and r.status != FAILED:
                v_html = f"<a href='passes/{e(r.name)}/report.html'>{e(v)}</a>"
            else:
                v_html = e(v)
            cls = "l" if _TYPES[c] is str else ""
            if c == "verdict" and v:
                cls += f" {v}"
            if c == "status" and v == FAILED:
                cls += " failed"
            cells.append(f"<td class='{cls.strip()}'>{v_html}</td>")
        parts.append("<tr>" + "".join(cells) + "</tr>")
    parts.append("</table><h2>Columns</h2><dl>" + "".join(f"<dt>{e(c)}</dt><dd>{e(m)}</dd>" for c, _, m in COLUMNS)
                 + "</dl></body></html>\n")
    return "".join(parts)
