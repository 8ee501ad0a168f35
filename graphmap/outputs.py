"""Deliverables of one method in an output directory.

``write_method_outputs`` writes, atomically (built in a temporary sibling directory
by ``graphmap.io.atomic_directory`` and renamed into place; an existing directory is
replaced as a whole):

=========================  ==============================================================
``centreline.csv``         ``chainage, t, e, n, u, lat, lon, h`` [+ ``sigma_e, sigma_n,
                           sigma_u``] [+ ``easting, northing`` in ``config.output.crs``]
``centreline.geojson``     RFC 7946 FeatureCollection: one LineString (``[lon, lat, h]``,
                           WGS84) with per-vertex arrays ``chainage_m``, ``t_s``,
                           ``sigma_*_m`` in its properties, plus a Point "station" every
                           ``STATION_INTERVAL_M`` of chainage with its chainage/σ
``centreline.kml``         KML 2.2 Placemark LineString (``lon,lat,h``), altitude mode absolute
                           (EGM96 heights if PROJ has the geoid grid, else ellipsoidal, said
                           in its description; see ``centreline_kml``)
``metrics.json``           always: ``quality`` (the verdict, ``integrity.quality_to_dict``;
                           null for a method without one); with truth also
                           ``evaluate.metrics_to_dict``
``resolved_config.yaml``   the configuration the caller resolved (passed in as a dict)
``plan.png`` ...           figures from ``graphmap.plots.method_figures``
``report.html``            ``graphmap.report.render_report``, self-contained
=========================  ==============================================================

Units: metres, seconds, degrees (lat/lon). Heights are WGS84 ellipsoidal (the KML: see above).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import yaml

from graphmap.calibration import stated_calibration_check
from graphmap.evaluate import Centreline, Metrics, centreline, metrics, metrics_to_dict
from graphmap.io import atomic_directory, atomic_write_text
from graphmap.integrity import quality_to_dict
from graphmap.results import OdometerCalibration, Quality, TrajectoryEstimate
from graphmap.rundata import Run

log = logging.getLogger(__name__)

CENTRELINE_CSV = "centreline.csv"
CENTRELINE_GEOJSON = "centreline.geojson"
CENTRELINE_KML = "centreline.kml"
METRICS_JSON = "metrics.json"
RESOLVED_CONFIG = "resolved_config.yaml"
REPORT_HTML = "report.html"
STATION_INTERVAL_M = 1.0  # GeoJSON Point stations along the line
KML_NS = "http://www.opengis.net/kml/2.2"

# decimals per centreline.csv column (0.1 mm, 1e-10 deg ~ 0.01 mm)
_CSV_DECIMALS = {"chainage": 4, "t": 4, "e": 4, "n": 4, "u": 4, "lat": 10, "lon": 10, "h": 4,
                 "sigma_e": 4, "sigma_n": 4, "sigma_u": 4, "easting": 4, "northing": 4}


# --- centreline.csv -------------------------------------------------------------
def centreline_csv_text(cl: Centreline) -> str:
    cols = cl.columns()
    names = list(cols)
    fmts = [f"%.{_CSV_DECIMALS.get(n, 6)}f" for n in names]
    data = np.column_stack([np.asarray(cols[n], float) for n in names])
    lines = [",".join(names)]
    lines += [",".join(f % v for f, v in zip(fmts, row)) for row in data]
    return "\n".join(lines) + "\n"


def write_centreline_csv(path: str | Path, cl: Centreline) -> Path:
    return atomic_write_text(path, centreline_csv_text(cl))


# --- GeoJSON ---------------------------------------------------------------------
def _r(x: float, d: int) -> float | None:
    x = float(x)
    return round(x, d) if math.isfinite(x) else None


def centreline_geojson(cl: Centreline, run_name: str = "",
                       station_interval_m: float = STATION_INTERVAL_M) -> dict:
    """RFC 7946 FeatureCollection of the centreline (coordinates [lon, lat, h], WGS84)."""
    coords = [[_r(lo, 10), _r(la, 10), _r(h, 4)] for lo, la, h in zip(cl.lon_deg, cl.lat_deg, cl.h_m)]
    props: dict = {"method": cl.method, "run": run_name, "length_m": _r(cl.length_m, 4),
                   "height_reference": "WGS84 ellipsoid",
                   "chainage_m": [_r(c, 4) for c in cl.chainage_m],
                   "t_s": [_r(t, 4) for t in cl.t_s]}
    if cl.sigma_p_n_m is not None:
        for j, n in enumerate(("sigma_e_m", "sigma_n_m", "sigma_u_m")):
            props[n] = [_r(s, 4) for s in cl.sigma_p_n_m[:, j]]
    features = [{"type": "Feature", "id": "centreline", "properties": props,
                 "geometry": {"type": "LineString", "coordinates": coords}}]
    # stations: the first point at or after each multiple of the interval, and the end
    if station_interval_m > 0 and len(cl.chainage_m):
        targets = np.arange(0.0, cl.length_m + 1e-9, station_interval_m)
        idx = np.unique(np.concatenate([np.searchsorted(cl.chainage_m, targets - 1e-9),
                                        [len(cl.chainage_m) - 1]]))
        idx = idx[idx < len(cl.chainage_m)]
        for i in idx:
            p = {"kind": "station", "chainage_m": _r(cl.chainage_m[i], 4), "t_s": _r(cl.t_s[i], 4),
                 "h_m": _r(cl.h_m[i], 4)}
            if cl.sigma_p_n_m is not None:
                p.update(sigma_e_m=_r(cl.sigma_p_n_m[i, 0], 4), sigma_n_m=_r(cl.sigma_p_n_m[i, 1], 4),
                         sigma_u_m=_r(cl.sigma_p_n_m[i, 2], 4))
            if cl.easting_m is not None:
                p.update(easting_m=_r(cl.easting_m[i], 4), northing_m=_r(cl.northing_m[i], 4), crs=cl.crs)
            features.append({"type": "Feature", "properties": p,
                             "geometry": {"type": "Point", "coordinates": coords[i]}})
    return {"type": "FeatureCollection", "name": f"{run_name} {cl.method}".strip(), "features": features}


def write_centreline_geojson(path: str | Path, cl: Centreline, run_name: str = "") -> Path:
    return atomic_write_text(path, json.dumps(centreline_geojson(cl, run_name), allow_nan=False,
                                              separators=(",", ":")) + "\n")


# --- KML -----------------------------------------------------------------------------
def _orthometric_heights(cl: Centreline) -> np.ndarray | None:
    """EGM96 heights of the centreline (WGS84 ellipsoidal minus the geoid), when PROJ has
    the EGM96 grid (``us_nga_egm96_15.tif``) installed; None otherwise (no download)."""
    import warnings

    from pyproj.transformer import TransformerGroup

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "best transformation is not available": handled below
        group = TransformerGroup("EPSG:4979", "EPSG:4326+5773", always_xy=True)
    if not group.best_available or not group.transformers:
        return None
    _, _, h = group.transformers[0].transform(cl.lon_deg, cl.lat_deg, cl.h_m)
    h = np.asarray(h, float)
    return h if np.isfinite(h).all() else None


def centreline_kml(cl: Centreline, run_name: str = "") -> str:
    """KML 2.2 document with the centreline as a LineString (lon,lat,h) at
    ``altitudeMode absolute``: the line is drawn at its true depth, not on the ground.
    KML's absolute altitudes are above mean sea level, so the heights written are EGM96
    orthometric heights when PROJ has the EGM96 geoid grid; without it they stay WGS84
    ellipsoidal (tens of metres off mean sea level in most places) and the document's
    description says so. centreline.csv and the GeoJSON always hold ellipsoidal heights."""
    h_msl = _orthometric_heights(cl)
    heights = cl.h_m if h_msl is None else h_msl
    height_note = ("heights are EGM96 orthometric (above mean sea level, as KML's absolute altitude mode "
                   "expects); centreline.csv holds the WGS84 ellipsoidal ones" if h_msl is not None else
                   "heights are WGS84 ellipsoidal, NOT above mean sea level as KML's absolute altitude mode "
                   "expects (no geoid grid was available): the line is drawn higher or lower than its true "
                   "depth by the local geoid undulation")
    ET.register_namespace("", KML_NS)
    q = lambda tag: f"{{{KML_NS}}}{tag}"  # noqa: E731
    kml = ET.Element(q("kml"))
    doc = ET.SubElement(kml, q("Document"))
    ET.SubElement(doc, q("name")).text = f"{run_name} — {cl.method}".strip(" —")
    ET.SubElement(doc, q("description")).text = f"Pipe centreline; {height_note}."
    style = ET.SubElement(doc, q("Style"), id="centreline")
    ls = ET.SubElement(style, q("LineStyle"))
    ET.SubElement(ls, q("color")).text = "ff0000ff"  # aabbggrr: red
    ET.SubElement(ls, q("width")).text = "3"
    pm = ET.SubElement(doc, q("Placemark"))
    ET.SubElement(pm, q("name")).text = f"centreline ({cl.method})"
    ET.SubElement(pm, q("description")).text = (
        f"Estimated pipe centreline, {cl.length_m:.2f} m of chainage; {height_note}.")
    ET.SubElement(pm, q("styleUrl")).text = "#centreline"
    line = ET.SubElement(pm, q("LineString"))
    ET.SubElement(line, q("altitudeMode")).text = "absolute"
    ET.SubElement(line, q("coordinates")).text = " ".join(
        f"{lo:.10f},{la:.10f},{h:.4f}" for lo, la, h in zip(cl.lon_deg, cl.lat_deg, heights))
    for label, i in (("start", 0), ("end", len(cl.t_s) - 1)):
        p = ET.SubElement(doc, q("Placemark"))
        ET.SubElement(p, q("name")).text = f"{label} (chainage {cl.chainage_m[i]:.2f} m)"
        pt = ET.SubElement(p, q("Point"))
        ET.SubElement(pt, q("altitudeMode")).text = "absolute"
        ET.SubElement(pt, q("coordinates")).text = f"{cl.lon_deg[i]:.10f},{cl.lat_deg[i]:.10f},{heights[i]:.4f}"
    ET.indent(kml)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(kml, encoding="unicode") + "\n"


def write_centreline_kml(path: str | Path, cl: Centreline, run_name: str = "") -> Path:
    return atomic_write_text(path, centreline_kml(cl, run_name))


# --- metrics.json, resolved configuration ------------------------------------------------
def write_metrics_json(path: str | Path, m: Metrics | None, quality: Quality | None = None,
                       calibration: OdometerCalibration | None = None) -> Path:
    """``{"quality": ..., "calibration_vs_run_yaml": ..., <metrics_to_dict(m) when there is truth>}``."""
    chk = stated_calibration_check(calibration)
    d = {"quality": None if quality is None else quality_to_dict(quality),
         "calibration_vs_run_yaml": None if chk is None else dataclasses.asdict(chk)}
    if m is not None:
        d.update(metrics_to_dict(m))
    return atomic_write_text(path, json.dumps(d, indent=2, allow_nan=False) + "\n")


def _plain(x):
    """YAML/JSON-safe plain data (numpy arrays and scalars to lists and floats, tuples to lists)."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Path):
        return str(x)
    return x


def write_resolved_config(path: str | Path, resolved_config: Mapping) -> Path:
    text = "# graphmap resolved configuration (all defaults filled in)\n" + yaml.safe_dump(
        _plain(resolved_config), sort_keys=False, allow_unicode=True)
    return atomic_write_text(path, text)


def _make_readable(d: Path) -> None:
    """Deliverables are meant to be shared: rw-r--r-- files in an rwxr-xr-x directory
    (the temporary files and directory are created private)."""
    for p in d.iterdir():
        if p.is_file():
            p.chmod(0o644)
    d.chmod(0o755)


# --- everything for one method ------------------------------------------------------------
def write_method_outputs(out_dir: str | Path, run: Run, est: TrajectoryEstimate,
                         resolved_config: Mapping, *, figures: bool = True, figure_workers=None) -> Path:
    """Write all deliverables of ``est`` on ``run`` into ``out_dir`` atomically (the
    directory appears complete or not at all; an existing one is replaced). Returns
    ``out_dir``. ``figure_workers``: a ``graphmap.figure_workers.FigureWorkers`` to draw
    the figures in while the other files are written (default: drawn here)."""
    out_dir = Path(out_dir)
    cl = centreline(est, run.config.output.crs)
    m = metrics(est, run, cl=cl)
    name = run.config.name
    draw = None
    if figures:
        from graphmap.figure_workers import FigureWorkers  # matplotlib only when figures are wanted

        draw = (figure_workers or FigureWorkers(workers=0)).submit(cl, run, m, est)
    with atomic_directory(out_dir) as tmp:
        files = [CENTRELINE_CSV, CENTRELINE_GEOJSON, CENTRELINE_KML]
        write_centreline_csv(tmp / CENTRELINE_CSV, cl)
        write_centreline_geojson(tmp / CENTRELINE_GEOJSON, cl, name)
        write_centreline_kml(tmp / CENTRELINE_KML, cl, name)
        write_metrics_json(tmp / METRICS_JSON, m, est.quality, est.calibration)
        files.append(METRICS_JSON)
        write_resolved_config(tmp / RESOLVED_CONFIG, resolved_config)
        files.append(RESOLVED_CONFIG)
        pngs: dict[str, bytes] = draw() if draw is not None else {}  # drawn meanwhile by the workers
        for stem, png in pngs.items():
            (tmp / f"{stem}.png").write_bytes(png)
            files.append(f"{stem}.png")
        from graphmap.report import render_report
        files.append(REPORT_HTML)
        atomic_write_text(tmp / REPORT_HTML, render_report(
            run, est, cl, m, pngs, resolved_config=_plain(resolved_config), files=files))
        _make_readable(tmp)
    log.info("%s: wrote %d files to %s", est.method, len(files), out_dir)
    return out_dir
