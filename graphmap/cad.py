"""As-built CAD drawing and survey table.

``asbuilt.dxf`` (ezdxf, DXF R2013, units metres) in the run's projected CRS
(x, y = easting, northing of ``output.crs``; z = WGS 84 ellipsoidal height); a run
without a projected CRS is drawn in its local ENU frame (x, y = east, north from the
site origin, z = up) and the drawing's note says so. Layers:

==================  ==============================================================
``CENTRELINE``      the centreline, one 3-D polyline (vertices as centreline.csv)
``CHAINAGE``        a tick across the line and its station label every
                    ``pipe.tick_interval_m`` of chainage and at the end
``POINTS``          the GNSS fixes (entry, exit, control points): POINT + label
``SIGMA_BAND``      the +/- 2 sigma cross-track band, two 2-D offset polylines
                    (only for a method with sigma)
``NOTES``           one text: run, method, CRS, height reference, verdict
==================  ==============================================================

``asbuilt_survey.csv``: the HDD as-built table, one row every
``output.station_interval_m`` and at the end: ``station`` (km+m), ``chainage_m``,
``easting_m, northing_m`` (the CRS; local e/n without one), ``elevation_m`` (WGS 84
ellipsoidal), ``depth_of_cover_m`` (empty where not known), ``sigma_horizontal_m``
(sqrt(sigma_e^2 + sigma_n^2)), ``sigma_vertical_m``, ``bend_radius_m`` and
``sigma_bend_radius_m`` (empty where not known).

LandXML: not written. No maintained Python library writes LandXML alignments (the
PyPI packages found are viewers or unmaintained); a hand-written schema export was
left for later.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graphmap.asbuilt import AsBuilt, station_label
from graphmap.evaluate import Centreline
from graphmap.geodesy import project
from graphmap.io import atomic_write_text
from graphmap.results import TrajectoryEstimate
from graphmap.rundata import Run

LAYERS = {"CENTRELINE": 1, "CHAINAGE": 7, "POINTS": 3, "SIGMA_BAND": 5, "NOTES": 8}  # name -> ACI colour
BAND_K = 2.0
SURVEY_COLUMNS = ("station", "chainage_m", "easting_m", "northing_m", "elevation_m", "depth_of_cover_m",
                  "sigma_horizontal_m", "sigma_vertical_m", "bend_radius_m", "sigma_bend_radius_m")


def plan_xy(cl: Centreline) -> tuple[np.ndarray, np.ndarray, str]:
    """(x, y) of the drawing and a description: easting/northing of cl.crs, else local e/n."""
    if cl.easting_m is not None and cl.northing_m is not None:
        return np.asarray(cl.easting_m, float), np.asarray(cl.northing_m, float), f"{cl.crs} easting/northing"
    return cl.p_n_m[:, 0].copy(), cl.p_n_m[:, 1].copy(), "local ENU east/north from the site origin (no output.crs)"


def _normals(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    dx, dy = np.gradient(x), np.gradient(y)
    L = np.hypot(dx, dy)
    L[L == 0] = 1.0
    return np.column_stack([-dy / L, dx / L])


def write_dxf(path: str | Path, cl: Centreline, run: Run, est: TrajectoryEstimate) -> Path:
    import ezdxf

    x, y, where = plan_xy(cl)
    z = np.asarray(cl.h_m if cl.easting_m is not None else cl.p_n_m[:, 2], float)
    doc = ezdxf.new("R2013", setup=True)
    doc.units = ezdxf.units.M
    doc.header["$INSUNITS"] = 6
    for name, colour in LAYERS.items():
        doc.layers.add(name, color=colour)
    msp = doc.modelspace()
    msp.add_polyline3d(list(zip(x, y, z)), dxfattribs={"layer": "CENTRELINE"})
    nrm = _normals(x, y)
    interval = run.config.pipe.tick_interval_m
    s_ticks = np.arange(0.0, cl.length_m + 1e-9, interval)
    if cl.length_m - s_ticks[-1] > 1e-3:
        s_ticks = np.append(s_ticks, cl.length_m)
    size = max(0.02 * max(np.ptp(x), np.ptp(y), 1.0), 0.25)  # text height and tick length [m]
    for s in s_ticks:
        xi, yi = np.interp(s, cl.chainage_m, x), np.interp(s, cl.chainage_m, y)
        ne, nn = np.interp(s, cl.chainage_m, nrm[:, 0]), np.interp(s, cl.chainage_m, nrm[:, 1])
        L = np.hypot(ne, nn) or 1.0
        ne, nn = ne / L, nn / L
        msp.add_line((xi - size * ne, yi - size * nn), (xi + size * ne, yi + size * nn),
                     dxfattribs={"layer": "CHAINAGE"})
        msp.add_text(station_label(s), height=0.6 * size, dxfattribs={"layer": "CHAINAGE"}).set_placement(
            (xi + 1.3 * size * ne, yi + 1.3 * size * nn))
    for f in run.gnss:
        if cl.easting_m is not None:
            e, n = project(np.array([f.lat_deg]), np.array([f.lon_deg]), cl.crs)
            pt = (float(e[0]), float(n[0]), float(f.h_m))
        else:
            pt = tuple(float(v) for v in np.asarray(cl.frame.geodetic_to_enu(f.lat_deg, f.lon_deg, f.h_m)).reshape(3))
        msp.add_point(pt, dxfattribs={"layer": "POINTS"})
        msp.add_text(f.name, height=0.6 * size, dxfattribs={"layer": "POINTS"}).set_placement(
            (pt[0] + 0.5 * size, pt[1] + 0.5 * size))
    if cl.sigma_p_n_m is not None:
        sig = cl.sigma_p_n_m
        s_ct = np.sqrt((nrm[:, 0] * sig[:, 0]) ** 2 + (nrm[:, 1] * sig[:, 1]) ** 2)
        for sign in (1.0, -1.0):
            # the points as one array: add_lwpolyline(points) appends them one at a time, and ezdxf
            # copies the whole array on each append (quadratic: ~4 min of a 3 km run)
            band = msp.add_lwpolyline([], dxfattribs={"layer": "SIGMA_BAND"})
            band.lwpoints.set(np.column_stack([x + sign * BAND_K * s_ct * nrm[:, 0],
                                               y + sign * BAND_K * s_ct * nrm[:, 1], np.zeros((len(x), 3))]))
    verdict = "none" if est.quality is None else est.quality.verdict
    note = (f"{run.config.name} - {est.method} - x,y: {where}; z: "
            f"{'WGS84 ellipsoidal height' if cl.easting_m is not None else 'up'} [m]; verdict {verdict}; "
            f"band +/-{BAND_K:g} sigma cross-track")
    msp.add_text(note, height=0.6 * size, dxfattribs={"layer": "NOTES"}).set_placement(
        (float(np.min(x)), float(np.min(y)) - 4 * size))
    path = Path(path)
    doc.saveas(path)
    return path


def survey_table_csv(cl: Centreline, asb: AsBuilt, interval_m: float) -> str:
    from graphmap.outputs import station_chainages  # the GIS stations' spacing rule

    s = station_chainages(cl.length_m, interval_m)
    x, y, _ = plan_xy(cl)
    at = lambda a: np.interp(s, cl.chainage_m, np.asarray(a, float))  # noqa: E731
    sig = cl.sigma_p_n_m
    cols = {"station": [station_label(v) for v in s], "chainage_m": s, "easting_m": at(x), "northing_m": at(y),
            "elevation_m": at(cl.h_m)}
    nan = np.full(len(s), np.nan)
    if asb.depth is not None:
        d = asb.depth
        ok = np.isfinite(d.depth_m)
        dep = np.interp(s, d.chainage_m[ok], d.depth_m[ok]) if ok.any() else nan
        cov = np.interp(s, d.chainage_m, ok.astype(float)) > 0.999  # not across an uncovered stretch
        cols["depth_of_cover_m"] = np.where(cov, dep, np.nan)
    else:
        cols["depth_of_cover_m"] = nan
    cols["sigma_horizontal_m"] = nan if sig is None else at(np.hypot(sig[:, 0], sig[:, 1]))
    cols["sigma_vertical_m"] = nan if sig is None else at(sig[:, 2])
    b = asb.bends
    inside = (s >= b.chainage_m[0]) & (s <= b.chainage_m[-1]) if len(b.chainage_m) else np.zeros(len(s), bool)
    rad = np.where(inside, np.interp(s, b.chainage_m, b.radius_m), np.nan) if len(b.chainage_m) else nan
    cols["bend_radius_m"] = rad
    sr = b.sigma_radius_m
    cols["sigma_bend_radius_m"] = np.where(inside, np.interp(s, b.chainage_m, sr), np.nan) \
        if sr is not None and len(b.chainage_m) else nan

    def cell(v, d=4):
        if isinstance(v, str):
            return v
        return "" if not np.isfinite(v) or abs(v) > 1e7 else f"{v:.{d}f}"

    lines = [",".join(SURVEY_COLUMNS)]
    for i in range(len(s)):
        lines.append(",".join(cell(cols[c][i], 1 if c.startswith(("bend", "sigma_bend")) else 4)
                              for c in SURVEY_COLUMNS))
    return "\n".join(lines) + "\n"


def write_survey_table(path: str | Path, cl: Centreline, asb: AsBuilt, interval_m: float) -> Path:
    return atomic_write_text(path, survey_table_csv(cl, asb, interval_m))
