"""Deliverables of one method in an output directory.

``write_method_outputs`` writes, atomically (built in a temporary sibling directory
by ``graphmap.io.atomic_directory`` and renamed into place; an existing directory is
replaced as a whole):

=========================  ==============================================================
``centreline.csv``         ``chainage, t, e, n, u, lat, lon, h`` [+ ``sigma_e, sigma_n,
                           sigma_u``] [+ ``easting, northing`` in ``config.output.crs``]
``centreline.gpkg``        GeoPackage, the file to open in a GIS; three layers, CRS declared:
                           ``config.output.crs`` (x, y = easting, northing) when given, else
                           WGS 84 3-D EPSG:4979 (x, y = lon, lat); z = WGS84 ellipsoidal h.
                           ``centreline`` one LineString Z (vertices as centreline.csv):
                           run, method, length_m, verdict, maxsig_e/n/u_m; ``stations``
                           Point Z every ``output.station_interval_m`` of chainage and the
                           end: chainage_m, t_s, h_m, sigma_e/n/u_m [, easting_m,
                           northing_m]; ``fixes`` Point Z at each gnss.csv fix: name, t_s,
                           chainage_m, sigma_*_m, res_e/n/u_m (estimate − fix), norm_res
                           (``gis_layers``; null = unknown; no depth-of-cover or bend-radius
                           columns yet)
``centreline.geojson``     RFC 7946 (GDAL, ``RFC7946=YES``): WGS 84 ``[lon, lat, h]``, the
                           ``centreline`` layer alone (one LineString, scalar properties)
``stations.geojson``       the same for the ``stations`` layer (Points)
``centreline.kml``         KML 2.2 LineString (``lon,lat,h``) and the two ends (in a Folder
                           ``ends``: GDAL reads two layers), altitude mode absolute
                           (EGM96 heights if PROJ has the geoid grid, else ellipsoidal, said
                           in its description; see ``centreline_kml``)
``metrics.json``           always: ``quality`` (the verdict, ``integrity.quality_to_dict``;
                           null for a method without one); ``asbuilt`` (bend radius,
                           strain, depth of cover, limit violations:
                           ``asbuilt.as_built_to_dict``); with truth also
                           ``evaluate.metrics_to_dict``
``asbuilt.dxf``            the as-built drawing in the run's projected CRS (``graphmap.cad``)
``asbuilt_survey.csv``     the HDD as-built table: station, easting, northing, elevation,
                           depth of cover, sigma, bend radius (``graphmap.cad``)
``asbuilt_sheet.pdf``      one-page as-built sheet, plan above profile (``graphmap.sheet``;
                           with the figures only)
``resolved_config.yaml``   the configuration the caller resolved (passed in as a dict)
``plan.png`` ...           figures from ``graphmap.plots.method_figures``
``report.html``            ``graphmap.report.render_report``, self-contained
=========================  ==============================================================

Units: metres, seconds, degrees (lat/lon). Heights are WGS84 ellipsoidal (the KML: see above).
The GIS files are written by ``graphmap.gis`` (GDAL through pyogrio): one geometry type
per layer, scalar attributes of at most 10 characters' name (a Shapefile export keeps them).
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

from graphmap.asbuilt import as_built, as_built_to_dict
from graphmap.cad import write_dxf, write_survey_table
from graphmap.calibration import stated_calibration_check
from graphmap.config import DEFAULT_STATION_INTERVAL_M
from graphmap.evaluate import Centreline, Metrics, centreline, gnss_residuals, metrics, metrics_to_dict
from graphmap.geodesy import project
from graphmap.gis import GPKG, GEOJSON, WGS84_3D, Layer, write_layers
from graphmap.io import atomic_directory, atomic_write_text
from graphmap.integrity import quality_to_dict
from graphmap.results import OdometerCalibration, Quality, TrajectoryEstimate
from graphmap.rundata import Run

log = logging.getLogger(__name__)

CENTRELINE_CSV = "centreline.csv"
CENTRELINE_GEOJSON = "centreline.geojson"
STATIONS_GEOJSON = "stations.geojson"
CENTRELINE_GPKG = "centreline.gpkg"
GEOJSON_LAYERS = {"centreline": CENTRELINE_GEOJSON, "stations": STATIONS_GEOJSON}  # layer -> file
HEIGHT_REFERENCE = "WGS84 ellipsoidal"
CENTRELINE_KML = "centreline.kml"
ASBUILT_DXF = "asbuilt.dxf"
ASBUILT_SURVEY_CSV = "asbuilt_survey.csv"
ASBUILT_SHEET_PDF = "asbuilt_sheet.pdf"
METRICS_JSON = "metrics.json"
RESOLVED_CONFIG = "resolved_config.yaml"
REPORT_HTML = "report.html"
STATION_INTERVAL_M = DEFAULT_STATION_INTERVAL_M  # default spacing of the stations layer [m of chainage]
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


# --- GIS layers: centreline.gpkg, centreline.geojson, stations.geojson (graphmap.gis) ------------
def _r(x, d: int = 4) -> float | None:
    x = float(x)
    return round(x, d) if math.isfinite(x) else None


def station_chainages(length_m: float, interval_m: float = STATION_INTERVAL_M) -> np.ndarray:
    """0, interval, 2 interval, ... and the end of the line (a multiple within 1 mm of the
    end is the end)."""
    if not interval_m > 0:
        raise ValueError(f"station interval must be positive, got {interval_m!r}")
    s = np.arange(0.0, length_m + 1e-9, interval_m)
    if length_m - s[-1] > 1e-3:
        s = np.append(s, length_m)
    else:
        s[-1] = length_m
    return s


def _xyz(lon, lat, h, easting, northing, geographic: bool) -> np.ndarray:
    return np.column_stack([lon, lat, h] if geographic else [easting, northing, h]).astype(float)


def gis_layers(cl: Centreline, run: Run, est: TrajectoryEstimate, *, geographic: bool | None = None,
               station_interval_m: float = STATION_INTERVAL_M) -> list[Layer]:
    """The layers ``centreline``, ``stations`` and ``fixes`` (see ``graphmap.gis``), with
    coordinates (easting, northing, h) in ``cl.crs`` or, when ``geographic`` (default:
    when the run has no projected CRS), (lon, lat, h) in WGS 84. h is always the WGS 84
    ellipsoidal height. Attributes are rounded as centreline.csv (0.1 mm, 0.1 ms)."""
    geographic = cl.crs is None if geographic is None else geographic
    if not geographic and cl.crs is None:
        raise ValueError("projected GIS layers need a centreline with a CRS")
    where = ("x, y = lon, lat [deg] (WGS 84)" if geographic else f"x, y = easting, northing [m] ({cl.crs})")
    zref = f"z = h [m], {HEIGHT_REFERENCE} height"
    sig = cl.sigma_p_n_m
    nan3 = np.full(3, np.nan)
    max_sig = nan3 if sig is None or not len(sig) else np.nanmax(sig, axis=0)
    vertices = _xyz(cl.lon_deg, cl.lat_deg, cl.h_m, cl.easting_m, cl.northing_m, geographic)
    if len(vertices) == 1:  # an estimate that never moved: a zero-length line, still a line
        vertices = np.repeat(vertices, 2, axis=0)
    line = Layer(
        "centreline", "LineString Z", [vertices],
        {"run": [run.config.name], "method": [cl.method], "length_m": [_r(cl.length_m)],
         "verdict": [None if est.quality is None else est.quality.verdict],
         "maxsig_e_m": [_r(max_sig[0])], "maxsig_n_m": [_r(max_sig[1])], "maxsig_u_m": [_r(max_sig[2])],
         "height_ref": [HEIGHT_REFERENCE]},
        description=(f"Pipe centreline of {run.config.name}, {cl.method}: one line, vertices as centreline.csv; "
                     f"{where}, {zref}. verdict: graphmap's quality verdict (null: none for this method); "
                     "maxsig_*: the largest 1-sigma along the line (null: the method has no sigma)."),
        types={"verdict": str, "maxsig_e_m": float, "maxsig_n_m": float, "maxsig_u_m": float})

    s = station_chainages(cl.length_m, station_interval_m)
    at = lambda a: np.interp(s, cl.chainage_m, np.asarray(a, float))  # noqa: E731
    proj = cl.easting_m is not None and cl.northing_m is not None
    st_cols: dict[str, list] = {"chainage_m": [_r(x) for x in s], "t_s": [_r(x) for x in at(cl.t_s)],
                                "h_m": [_r(x) for x in at(cl.h_m)]}
    for j, c in enumerate(("sigma_e_m", "sigma_n_m", "sigma_u_m")):
        st_cols[c] = [None] * len(s) if sig is None else [_r(x) for x in at(sig[:, j])]
    if proj:
        st_cols["easting_m"] = [_r(x) for x in at(cl.easting_m)]
        st_cols["northing_m"] = [_r(x) for x in at(cl.northing_m)]
    stations = Layer(
        "stations", "Point Z",
        list(_xyz(at(cl.lon_deg), at(cl.lat_deg), at(cl.h_m), at(cl.easting_m) if proj else None,
                  at(cl.northing_m) if proj else None, geographic)),
        st_cols,
        description=(f"Stations every {station_interval_m:g} m of chainage and the end, on the centreline; "
                     f"{where}, {zref}. sigma_*_m: 1-sigma (null: the method has none)"
                     + (f"; easting_m, northing_m in {cl.crs}" if proj else "") + "."),
        types={c: float for c in ("sigma_e_m", "sigma_n_m", "sigma_u_m")})

    res = {r.name: r for r in gnss_residuals(est, run)}
    fx = list(run.gnss)
    lat = np.array([f.lat_deg for f in fx], float)
    lon = np.array([f.lon_deg for f in fx], float)
    h = np.array([f.h_m for f in fx], float)
    e = n = None
    if not geographic:
        e, n = project(lat, lon, cl.crs)
    fx_cols: dict[str, list] = {"name": [f.name for f in fx],
                                "t_s": [_r(res[f.name].t_s if f.name in res else
                                           (np.nan if f.t_s is None else f.t_s)) for f in fx],
                                "chainage_m": [None if f.chainage_m is None else _r(f.chainage_m) for f in fx]}
    for j, ax in enumerate("enu"):
        fx_cols[f"sigma_{ax}_m"] = [_r(f.sigma_enu_m[j]) for f in fx]
    for j, ax in enumerate("enu"):
        fx_cols[f"res_{ax}_m"] = [_r(res[f.name].residual_enu_m[j]) if f.name in res else None for f in fx]
    fx_cols["norm_res"] = [_r(res[f.name].normalised, 2) if f.name in res else None for f in fx]
    fixes = Layer(
        "fixes", "Point Z", list(_xyz(lon, lat, h, e, n, geographic)) if fx else [], fx_cols,
        description=(f"The GNSS fixes of gnss.csv at their surveyed position; {where}, {zref}. res_*_m: the "
                     "estimate at the GNSS point minus the fix, norm_res: max |res/sigma| over e, n, u (as "
                     "report.html's GNSS check); null where the fix has no time on this pass."),
        types={"t_s": float, "chainage_m": float, "res_e_m": float, "res_n_m": float, "res_u_m": float,
               "norm_res": float})
    return [line, stations, fixes]


def write_centreline_gpkg(path: str | Path, cl: Centreline, run: Run, est: TrajectoryEstimate,
                          station_interval_m: float = STATION_INTERVAL_M) -> Path:
    """centreline.gpkg: layers centreline, stations, fixes in the run's projected CRS
    (``cl.crs``), else WGS 84 3-D (EPSG:4979)."""
    return write_layers(path, GPKG, cl.crs or WGS84_3D,
                        gis_layers(cl, run, est, station_interval_m=station_interval_m))


def write_geojson(out_dir: str | Path, cl: Centreline, run: Run, est: TrajectoryEstimate,
                  station_interval_m: float = STATION_INTERVAL_M) -> list[str]:
    """centreline.geojson (the line) and stations.geojson (points): RFC 7946, WGS 84
    ``[lon, lat, h]``, one geometry type per file. Returns the file names."""
    names = []
    for lay in gis_layers(cl, run, est, geographic=True, station_interval_m=station_interval_m):
        if lay.name in GEOJSON_LAYERS:
            write_layers(Path(out_dir) / GEOJSON_LAYERS[lay.name], GEOJSON, WGS84_3D, [lay])
            names.append(GEOJSON_LAYERS[lay.name])
    return names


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
    # the ends in a Folder: GDAL reads the document as two layers, the line and the points
    ends = ET.SubElement(doc, q("Folder"))
    ET.SubElement(ends, q("name")).text = "ends"
    for label, i in (("start", 0), ("end", len(cl.t_s) - 1)):
        p = ET.SubElement(ends, q("Placemark"))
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
                       calibration: OdometerCalibration | None = None, asbuilt: Mapping | None = None) -> Path:
    """``{"quality": ..., "calibration_vs_run_yaml": ..., "asbuilt": ..., <metrics_to_dict(m) when
    there is truth>}``."""
    chk = stated_calibration_check(calibration)
    d = {"quality": None if quality is None else quality_to_dict(quality),
         "calibration_vs_run_yaml": None if chk is None else dataclasses.asdict(chk),
         "asbuilt": None if asbuilt is None else dict(asbuilt)}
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
    station_interval_m = run.config.output.station_interval_m
    draw = None
    if figures:
        from graphmap.figure_workers import FigureWorkers  # matplotlib only when figures are wanted

        draw = (figure_workers or FigureWorkers(workers=0)).submit(cl, run, m, est)
    with atomic_directory(out_dir) as tmp:
        files = [CENTRELINE_CSV, CENTRELINE_GPKG]
        write_centreline_csv(tmp / CENTRELINE_CSV, cl)
        write_centreline_gpkg(tmp / CENTRELINE_GPKG, cl, run, est, station_interval_m)
        files += write_geojson(tmp, cl, run, est, station_interval_m)
        write_centreline_kml(tmp / CENTRELINE_KML, cl, name)
        files.append(CENTRELINE_KML)
        asb = as_built(cl, est, run)
        write_dxf(tmp / ASBUILT_DXF, cl, run, est)
        write_survey_table(tmp / ASBUILT_SURVEY_CSV, cl, asb, station_interval_m)
        files += [ASBUILT_DXF, ASBUILT_SURVEY_CSV]
        if figures:
            from graphmap.sheet import sheet_pdf_bytes
            (tmp / ASBUILT_SHEET_PDF).write_bytes(sheet_pdf_bytes(cl, run, est, asb))
            files.append(ASBUILT_SHEET_PDF)
        write_metrics_json(tmp / METRICS_JSON, m, est.quality, est.calibration, as_built_to_dict(asb))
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
            run, est, cl, m, pngs, resolved_config=_plain(resolved_config), files=files, asbuilt=asb))
        _make_readable(tmp)
    log.info("%s: wrote %d files to %s", est.method, len(files), out_dir)
    return out_dir
