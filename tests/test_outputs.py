"""Tests of graphmap.outputs: centreline.csv, KML (well-formed XML), metrics.json, atomic
output directory. The GIS files (centreline.gpkg, the GeoJSON) are tested in test_gis.py."""

from __future__ import annotations

import csv
import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml

from graphmap.evaluate import centreline
from graphmap.outputs import KML_NS, write_centreline_csv, write_centreline_kml, write_method_outputs
from graphmap.results import RobustWeights
from test_evaluate import FRAME, make_estimate, make_run


def _cl(sigma=0.05, crs="EPSG:32651"):
    run = make_run()
    return run, centreline(make_estimate(run, (0.0, 0.1, 0.0), sigma=sigma), crs)


def test_centreline_csv_columns_and_values(tmp_path):
    _, cl = _cl()
    p = write_centreline_csv(tmp_path / "c.csv", cl)
    with open(p, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["chainage", "t", "e", "n", "u", "lat", "lon", "h",
                             "sigma_e", "sigma_n", "sigma_u", "easting", "northing"]
    assert len(rows) == len(cl.t_s)
    last = rows[-1]
    assert float(last["chainage"]) == pytest.approx(cl.length_m, abs=1e-4)
    assert float(last["n"]) == pytest.approx(cl.p_n_m[-1, 1], abs=1e-4)
    assert float(last["lat"]) == pytest.approx(cl.lat_deg[-1], abs=1e-10)
    assert float(last["easting"]) == pytest.approx(cl.easting_m[-1], abs=1e-4)
    assert float(rows[0]["sigma_u"]) == pytest.approx(0.05)


def test_centreline_csv_without_sigma_or_crs(tmp_path):
    _, cl = _cl(sigma=None, crs=None)
    p = write_centreline_csv(tmp_path / "c.csv", cl)
    assert p.read_text().splitlines()[0] == "chainage,t,e,n,u,lat,lon,h"


def test_kml_is_well_formed_with_lon_lat_h(tmp_path):
    _, cl = _cl()
    p = write_centreline_kml(tmp_path / "c.kml", cl, "w-pipe <test> & co")
    root = ET.parse(p).getroot()
    ns = {"k": KML_NS}
    assert root.tag == f"{{{KML_NS}}}kml"
    assert root.find("k:Document/k:name", ns).text == "w-pipe <test> & co — fg-batch"
    text = root.find(".//k:LineString/k:coordinates", ns).text.split()
    assert len(text) == len(cl.t_s)
    lon, lat, h = map(float, text[-1].split(","))
    assert (lon, lat) == pytest.approx((cl.lon_deg[-1], cl.lat_deg[-1]), abs=1e-9)
    assert h == pytest.approx(cl.h_m[-1], abs=1e-4)


def test_write_method_outputs_writes_every_deliverable(tmp_path):
    run = make_run()
    t = make_estimate(run).t_s
    w = np.where((t > 50) & (t < 52), 0.1, 1.0)
    est = make_estimate(run, (0.0, 0.1, 0.0), sigma=0.1, weights=RobustWeights(t, w))
    out = write_method_outputs(tmp_path / "out", run, est, {"method": "fg-batch", "k": np.float64(0.5),
                                                            "lever": np.array([0.25, 0.05, 0.03])})
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(["centreline.csv", "centreline.gpkg", "centreline.geojson", "stations.geojson",
                            "centreline.kml", "metrics.json",
                            "resolved_config.yaml", "report.html", "plan.png", "profile.png",
                            "error_chainage.png", "uncertainty.png", "robust_weights.png", "bends.png",
                            "asbuilt.dxf", "asbuilt_survey.csv", "asbuilt_sheet.pdf"])
    m = json.loads((out / "metrics.json").read_text())
    assert m["markers"]["north"]["rms_m"] == pytest.approx(0.1, abs=1e-6)
    assert m["slips_s"] == [[pytest.approx(50.1), pytest.approx(51.9)]]
    assert yaml.safe_load((out / "resolved_config.yaml").read_text()) == {
        "method": "fg-batch", "k": 0.5, "lever": [0.25, 0.05, 0.03]}
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in tmp_path.iterdir() if p.name != "out"]  # no temporary left behind


def test_metrics_json_without_truth_holds_only_the_quality_and_calibration_check_and_no_figures_when_off(tmp_path):
    run = make_run(with_trajectory=False, with_truth_csv=False)
    out = write_method_outputs(tmp_path / "o", run, make_estimate(run), {}, figures=False)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["centreline.csv", "centreline.gpkg", "centreline.geojson", "stations.geojson", "centreline.kml",
         "metrics.json", "resolved_config.yaml", "report.html", "asbuilt.dxf", "asbuilt_survey.csv"])
    # this estimate has no verdict, and no prior on k to check against
    m = json.loads((out / "metrics.json").read_text())
    assert {k: m[k] for k in ("quality", "calibration_vs_run_yaml")} == {"quality": None, "calibration_vs_run_yaml": None}
    assert set(m) == {"quality", "calibration_vs_run_yaml", "asbuilt"}
    assert "not available" in m["asbuilt"]["sigma_source"]


def test_outputs_are_atomic_on_failure(tmp_path):
    run = make_run()
    good = write_method_outputs(tmp_path / "o", run, make_estimate(run), {"a": 1}, figures=False)
    before = {p.name: p.read_bytes() for p in good.iterdir()}

    class Unserialisable:
        pass
    with pytest.raises(Exception):
        write_method_outputs(tmp_path / "o", run, make_estimate(run, (1.0, 0, 0)),
                             {"a": Unserialisable()}, figures=False)
    assert {p.name: p.read_bytes() for p in (tmp_path / "o").iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def test_frame_of_outputs_is_the_estimate_frame():
    _, cl = _cl()
    assert cl.frame == FRAME
    assert math.isclose(cl.lat_deg[0], FRAME.origin_lat_deg + 0.1 / 110_850, abs_tol=2e-8)
