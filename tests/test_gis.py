"""Tests of graphmap.gis and the GIS deliverables (centreline.gpkg, centreline.geojson,
stations.geojson, centreline.kml), read back through GDAL (pyogrio.raw): layers,
geometry types, CRS, feature counts, coordinates against centreline.csv, and the
conversions a GIS user makes (GPKG -> Shapefile, GeoJSON -> GPKG) without a warning."""

from __future__ import annotations

import csv
import json
import struct
import warnings

import numpy as np
import pyogrio
import pyogrio.raw
import pyproj
import pytest

from graphmap import outdir
from graphmap.geodesy import project
from graphmap.gis import GEOJSON, GPKG, Layer, wkb, write_layers
from graphmap.outputs import station_chainages, write_method_outputs
from graphmap.results import Quality
from test_evaluate import make_estimate, make_run

CRS = "EPSG:32651"


def _outputs(tmp_path, crs=CRS, sigma=0.05, quality=None):
    run = make_run(crs=crs) if crs != CRS else make_run()
    est = make_estimate(run, (0.0, 0.1, 0.0), sigma=sigma)
    if quality is not None:
        import dataclasses

        est = dataclasses.replace(est, quality=quality)
    out = write_method_outputs(tmp_path / "out", run, est, {}, figures=False)
    return run, out


def _csv(out):
    with open(out / "centreline.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def _coords(g: bytes) -> np.ndarray:
    """Coordinates of an ISO WKB Point Z / LineString Z, as GDAL returns them."""
    order, code = struct.unpack_from("<BI", g)
    assert order == 1
    if code in (1001, 0x80000001):
        return np.frombuffer(g, "<f8", 3, 5)
    assert code in (1002, 0x80000002), hex(code)
    (n,) = struct.unpack_from("<I", g, 5)
    return np.frombuffer(g, "<f8", 3 * n, 9).reshape(n, 3)


def _read(path, layer=None):
    meta, _, geoms, data = pyogrio.raw.read(path, layer=layer)
    return meta, geoms, dict(zip(meta["fields"], data))


@pytest.fixture
def no_warnings():
    """Every warning, GDAL's included (pyogrio turns GDAL's CPLE_Warning into a Python
    RuntimeWarning through its error handler), collected; the test fails on any."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield caught
    assert not [str(w.message) for w in caught]


# --- the GeoPackage -----------------------------------------------------------------------
def test_gpkg_layers_crs_and_counts_projected(tmp_path, no_warnings):
    run, out = _outputs(tmp_path, quality=Quality("WARN", ("a reason",)))
    layers = pyogrio.list_layers(out / "centreline.gpkg")
    assert [tuple(x) for x in layers] == [("centreline", "LineString Z"), ("stations", "Point Z"),
                                          ("fixes", "Point Z")]
    csvc = _csv(out)

    meta, geoms, cols = _read(out / "centreline.gpkg", "centreline")
    assert meta["crs"] == CRS and len(geoms) == 1
    xyz = _coords(geoms[0])
    assert len(xyz) == len(csvc["chainage"])
    np.testing.assert_allclose(xyz[:, 0], csvc["easting"], atol=1e-3)
    np.testing.assert_allclose(xyz[:, 1], csvc["northing"], atol=1e-3)
    np.testing.assert_allclose(xyz[:, 2], csvc["h"], atol=1e-3)
    assert cols["run"][0] == run.config.name and cols["method"][0] == "fg-batch"
    assert cols["verdict"][0] == "WARN"
    assert cols["length_m"][0] == pytest.approx(csvc["chainage"][-1], abs=1e-4)
    assert cols["maxsig_u_m"][0] == pytest.approx(0.05)

    meta, geoms, cols = _read(out / "centreline.gpkg", "stations")
    assert meta["crs"] == CRS and meta["geometry_type"] == "Point Z"
    assert len(geoms) == 31  # every metre of the 30 m line, the end on the 30 m station
    s = cols["chainage_m"]
    np.testing.assert_allclose(s, station_chainages(csvc["chainage"][-1], 1.0), atol=1e-4)
    xyz = np.array([_coords(g) for g in geoms])
    for j, c in enumerate(("easting", "northing", "h")):
        np.testing.assert_allclose(xyz[:, j], np.interp(s, csvc["chainage"], csvc[c]), atol=1e-3)
    np.testing.assert_allclose(cols["easting_m"], xyz[:, 0], atol=1e-3)
    np.testing.assert_allclose(cols["sigma_n_m"], 0.05)
    assert "depth_cov" not in cols and "bend_r_m" not in cols  # not known yet: no column

    meta, geoms, cols = _read(out / "centreline.gpkg", "fixes")
    assert meta["crs"] == CRS and len(geoms) == len(run.gnss) == 2
    assert list(cols["name"]) == [f.name for f in run.gnss]
    xyz = np.array([_coords(g) for g in geoms])
    e, n = project([f.lat_deg for f in run.gnss], [f.lon_deg for f in run.gnss], CRS)
    np.testing.assert_allclose(xyz[:, :2], np.column_stack([e, n]), atol=1e-3)
    np.testing.assert_allclose(xyz[:, 2], [f.h_m for f in run.gnss], atol=1e-3)
    # the estimate is 0.1 m north of the truth the fixes were made from
    np.testing.assert_allclose(cols["res_n_m"], 0.1, atol=1e-4)
    np.testing.assert_allclose(cols["norm_res"], 0.1 / run.gnss[0].sigma_enu_m[1], atol=0.01)


def test_gpkg_in_wgs84_without_a_crs_and_nulls_without_sigma_or_verdict(tmp_path, no_warnings):
    _, out = _outputs(tmp_path, crs=None, sigma=None)
    csvc = _csv(out)
    assert "easting" not in csvc
    meta, geoms, cols = _read(out / "centreline.gpkg", "centreline")
    assert meta["crs"] == "EPSG:4979"
    xyz = _coords(geoms[0])
    np.testing.assert_allclose(xyz[:, 0], csvc["lon"], atol=1e-8)
    np.testing.assert_allclose(xyz[:, 1], csvc["lat"], atol=1e-8)
    np.testing.assert_allclose(xyz[:, 2], csvc["h"], atol=1e-3)
    assert cols["verdict"][0] is None and np.isnan(cols["maxsig_e_m"][0])
    meta, geoms, cols = _read(out / "centreline.gpkg", "stations")
    assert meta["crs"] == "EPSG:4979" and "easting_m" not in cols
    assert meta["dtypes"][list(meta["fields"]).index("sigma_e_m")] == "float64"
    assert np.isnan(cols["sigma_e_m"]).all()
    assert _read(out / "centreline.gpkg", "fixes")[0]["crs"] == "EPSG:4979"


# --- GeoJSON ----------------------------------------------------------------------------
def test_geojson_rfc7946_one_geometry_type_per_file_scalar_properties(tmp_path, no_warnings):
    _, out = _outputs(tmp_path)
    csvc = _csv(out)
    for name, layer, gtype, count in (("centreline.geojson", "centreline", "LineString Z", 1),
                                      ("stations.geojson", "stations", "Point Z", 31)):
        assert [tuple(x) for x in pyogrio.list_layers(out / name)] == [(layer, gtype)]
        meta, geoms, cols = _read(out / name)
        assert meta["crs"] in ("EPSG:4979", "EPSG:4326", "OGC:CRS84") and len(geoms) == count
        doc = json.loads((out / name).read_text())
        assert doc["type"] == "FeatureCollection" and "crs" not in doc  # RFC 7946: no crs member
        kinds = {f["geometry"]["type"] for f in doc["features"]}
        assert kinds == {gtype.split()[0]}
        for f in doc["features"]:
            assert all(v is None or isinstance(v, (str, int, float)) for v in f["properties"].values())
    # [lon, lat, h] to 1e-8 deg against centreline.csv
    line = np.array(json.loads((out / "centreline.geojson").read_text())["features"][0]["geometry"]["coordinates"])
    np.testing.assert_allclose(line[:, 0], csvc["lon"], atol=1e-8)
    np.testing.assert_allclose(line[:, 1], csvc["lat"], atol=1e-8)
    np.testing.assert_allclose(line[:, 2], csvc["h"], atol=1e-3)
    st = json.loads((out / "stations.geojson").read_text())["features"]
    s = np.array([f["properties"]["chainage_m"] for f in st])
    xyz = np.array([f["geometry"]["coordinates"] for f in st])
    np.testing.assert_allclose(xyz[:, 0], np.interp(s, csvc["chainage"], csvc["lon"]), atol=1e-8)
    np.testing.assert_allclose(xyz[:, 1], np.interp(s, csvc["chainage"], csvc["lat"]), atol=1e-8)


# --- KML --------------------------------------------------------------------------------
def test_kml_reads_through_gdal_as_a_line_and_points_at_absolute_altitude(tmp_path, no_warnings):
    run, out = _outputs(tmp_path)
    csvc = _csv(out)
    layers = [tuple(x)[0] for x in pyogrio.list_layers(out / "centreline.kml")]
    assert layers == [f"{run.config.name} — fg-batch", "ends"]  # the document's line, the ends' Folder
    meta, geoms, cols = _read(out / "centreline.kml", layers[0])
    assert meta["crs"] == "EPSG:4326" and len(geoms) == 1 and list(cols["altitudeMode"]) == ["absolute"]
    xyz = _coords(geoms[0])  # a LineString Z
    np.testing.assert_allclose(xyz[:, 0], csvc["lon"], atol=1e-8)
    np.testing.assert_allclose(xyz[:, 1], csvc["lat"], atol=1e-8)
    assert "ellipsoidal" in cols["description"][0]  # the height reference is said
    _, geoms, cols = _read(out / "centreline.kml", "ends")
    assert len(geoms) == 2 and set(cols["altitudeMode"]) == {"absolute"}


# --- conversions a GIS user makes ----------------------------------------------------------
def _convert(src, layer, dst, driver, dst_layer=None):
    meta, _, geoms, data = pyogrio.raw.read(src, layer=layer)
    pyogrio.raw.write(dst, geoms, data, meta["fields"], layer=dst_layer, driver=driver,
                      geometry_type=meta["geometry_type"], crs=meta["crs"], append=dst_layer is not None
                      and dst.exists())
    return meta, data


@pytest.mark.parametrize("crs", [CRS, None])
def test_gpkg_to_shapefile_and_geojson_to_gpkg_without_a_warning(tmp_path, crs, no_warnings):
    _, out = _outputs(tmp_path, crs=crs)
    shp = tmp_path / "shp"
    shp.mkdir()
    for layer in ("centreline", "stations", "fixes"):
        meta, data = _convert(out / "centreline.gpkg", layer, shp / f"{layer}.shp", "ESRI Shapefile")
        back, _, geoms, back_data = pyogrio.raw.read(shp / f"{layer}.shp")
        assert list(back["fields"]) == list(meta["fields"])  # no name laundered
        assert back["geometry_type"] == meta["geometry_type"]
        # the .prj is ESRI WKT: EPSG:4979 comes back as an equivalent "WGS_1984_3D" without its code
        assert pyproj.CRS(back["crs"]).equals(meta["crs"], ignore_axis_order=True)
        assert len(geoms) == len(data[0])
    gpkg = tmp_path / "from_geojson.gpkg"
    for name in ("centreline", "stations"):
        _convert(out / f"{name}.geojson", None, gpkg, GPKG, dst_layer=name)
    assert [tuple(x) for x in pyogrio.list_layers(gpkg)] == [("centreline", "LineString Z"),
                                                            ("stations", "Point Z")]


# --- manifest, configuration --------------------------------------------------------------
def test_the_manifest_lists_the_gis_files(tmp_path):
    run = make_run()
    with outdir.output_directory(tmp_path / "o", "run") as t:
        write_method_outputs(t, run, make_estimate(run), {}, figures=False)
    files = outdir.read_manifest(tmp_path / "o")["files"]
    assert {"centreline.gpkg", "centreline.geojson", "stations.geojson", "centreline.kml"} <= set(files)


def test_station_interval_from_run_yaml(tmp_path):
    import dataclasses

    run = make_run()
    run = dataclasses.replace(run, config=dataclasses.replace(
        run.config, output=dataclasses.replace(run.config.output, station_interval_m=7.0)))
    out = write_method_outputs(tmp_path / "o", run, make_estimate(run), {}, figures=False)
    _, geoms, cols = _read(out / "centreline.gpkg", "stations")
    np.testing.assert_allclose(cols["chainage_m"], [0, 7, 14, 21, 28, 30], atol=1e-4)


def test_station_chainages():
    np.testing.assert_allclose(station_chainages(2.5, 1.0), [0, 1, 2, 2.5])
    np.testing.assert_allclose(station_chainages(3.0004, 1.0), [0, 1, 2, 3.0004])  # the end, not 3 and 3.0004
    with pytest.raises(ValueError):
        station_chainages(3.0, 0.0)


# --- graphmap.gis -----------------------------------------------------------------------
def test_write_layers_rejects_what_a_gis_would_mangle(tmp_path):
    pt = [np.array([1.0, 2.0, 3.0])]
    with pytest.raises(ValueError, match="10 characters"):
        Layer("a", "Point Z", pt, {"chainage_metres": [1.0]})
    with pytest.raises(ValueError, match="values for 1 features"):
        Layer("a", "Point Z", pt, {"x": [1.0, 2.0]})
    with pytest.raises(ValueError, match="geometry type"):
        Layer("a", "MultiPoint", pt)
    with pytest.raises(TypeError, match="scalars"):
        write_layers(tmp_path / "a.gpkg", GPKG, CRS, [Layer("a", "Point Z", pt, {"x": [[1.0, 2.0]]})])
    with pytest.raises(ValueError, match="one layer"):
        write_layers(tmp_path / "a.geojson", GEOJSON, "EPSG:4979", [Layer("a", "Point Z", pt), Layer("b", "Point Z", pt)])
    with pytest.raises(ValueError, match="non-finite"):
        wkb("LineString Z", [[0, 0, 0], [1, np.nan, 0]])
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing half-written


def test_write_layers_types_nulls_and_an_empty_layer(tmp_path, no_warnings):
    p = write_layers(tmp_path / "t.gpkg", GPKG, CRS, [
        Layer("empty", "Point Z", [], {"x": []}),
        Layer("l", "LineString Z", [np.array([[0.0, 0, 0], [1, 1, 1]]), np.array([[2.0, 2, 2], [3, 3, 3]])],
              {"s": [None, "b"], "f": [np.nan, np.float64(2.5)], "i": [3, None], "none": [None, None]},
              types={"none": str})])
    assert [tuple(x) for x in pyogrio.list_layers(p)] == [("empty", "Point Z"), ("l", "LineString Z")]
    meta, geoms, cols = _read(p, "l")
    assert dict(zip(meta["fields"], meta["dtypes"])) == {"s": "object", "f": "float64", "i": "int64",
                                                        "none": "object"}
    assert list(cols["s"]) == [None, "b"] and np.isnan(cols["f"][0]) and cols["f"][1] == 2.5
    assert list(cols["none"]) == [None, None]
    np.testing.assert_array_equal(_coords(geoms[1]), [[2, 2, 2], [3, 3, 3]])
    assert _read(p, "empty")[1].size == 0
    assert sorted(x.name for x in tmp_path.iterdir()) == ["t.gpkg"]


def test_run_yaml_station_interval_parses_and_round_trips():
    from pathlib import Path

    from graphmap.io import parse_run_config, run_config_to_yaml

    text = (Path(__file__).parents[1] / "configs" / "run_example.yaml").read_text()
    assert parse_run_config(text).output.station_interval_m == 1.0
    cfg = parse_run_config(text.replace("station_interval_m: 1.0", "station_interval_m: 2.5"))
    assert cfg.output.station_interval_m == 2.5
    assert parse_run_config(run_config_to_yaml(cfg)).output.station_interval_m == 2.5
    assert "station_interval_m" not in run_config_to_yaml(parse_run_config(text))  # the default: not written
    with pytest.raises(Exception, match="station_interval_m"):
        parse_run_config(text.replace("station_interval_m: 1.0", "station_interval_m: 0"))
