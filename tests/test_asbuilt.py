"""As-built deliverables (graphmap.asbuilt, graph.joint, cad, sheet): closed-form bends
through the whole pipeline, depth of cover on a sloping surface, DXF and PDF read back."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from graphmap import asbuilt as A
from graphmap.config import PipeConfig
from graphmap.evaluate import centreline, truth_centreline_enu
from graphmap.rundata import GroundSurface
from graphmap.sim.config import parse_sim_config
from graphmap.sim.simulate import simulate

SIM = """
format: graphmap-sim/1
name: {name}
site: {{lat_deg: 29.8030475, lon_deg: 121.5567167, h_m: 35.05}}
pipe:
  initial_heading_deg: 20
  initial_pitch_deg: 0
  pieces:
{pieces}
timeline: {{still_start_s: 10, still_end_s: 10, pull_speed_m_per_s: 0.4, imu_rate_hz: 100, odometer_rate_hz: 100, stops: []}}
"""
# the sensors, hand pull and GNSS of the curved-bore config, one pass
_TAIL = (Path(__file__).resolve().parents[1] / "configs" / "curved_bore.yaml").read_text().split("\nhand_pull:", 1)[1]
_TAIL = "hand_pull:" + _TAIL.replace("return_pass: true", "return_pass: false")


def _run_and_estimate(name, pieces):
    import graphmap.graph as G

    text = SIM.format(name=name, pieces="\n".join(f"    - {p}" for p in pieces)) + _TAIL
    cfg = parse_sim_config(text)
    run = simulate(cfg, seed=3).forward
    return run, G.estimate(run)


@pytest.fixture(scope="module")
def arc():
    # a turn of 1 rad over 20 m (smootherstep profile: peak curvature 1.875/20 at mid-piece)
    return _run_and_estimate("arc", ["{length_m: 4}", "{length_m: 20, turn_deg: 57.29578}", "{length_m: 4}"])


def test_arc_radius_within_sigma(arc):
    run, est = arc
    assert est.joint_position_cov is not None
    cl = centreline(est, run.config.output.crs)
    b = A.bend_profile(cl, est, run.config.pipe)
    i = int(np.argmin(np.abs(b.chainage_m - 14.0)))  # mid-arc: curvature stationary there
    R_true = 20.0 / 1.875
    z = (b.curvature_per_m[i] - 1.0 / R_true) / b.sigma_curvature_per_m[i]
    assert abs(z) < 3.0, (b.radius_m[i], b.sigma_radius_m[i], R_true)
    assert b.sigma_curvature_per_m[i] < 0.2 / R_true  # a useful sigma, not the per-point one
    # along the whole line against the truth's span curvature: consistent
    tc = truth_centreline_enu(run, cl.frame)
    kt = A.menger_curvature(*np.moveaxis(A.span_points(tc[0], tc[1], b.chainage_m, b.span_m), 1, 0))
    zz = (b.curvature_per_m - kt) / b.sigma_curvature_per_m
    assert np.sqrt(np.nanmean(zz ** 2)) < 2.0


def test_sigma_at_every_station_after_a_still_start(arc):
    # the 10 s still at the entry is one segment of the decimated centreline: the first
    # station's first point (chainage 0) lies on it and had the time the still began,
    # 10+ keyframes before the span's others, past the joint covariance's band: no sigma
    run, est = arc
    cl = centreline(est, None)
    b = A.bend_profile(cl, est, run.config.pipe)
    assert np.all(np.isfinite(b.sigma_curvature_per_m))
    assert A.chainage_times(cl, np.array([0.0]))[0] - cl.t_s[0] > 9.5  # when the probe left the entry
    mid = np.interp(1.0, cl.chainage_m, cl.t_s)
    assert A.chainage_times(cl, np.array([1.0]))[0] == pytest.approx(mid)  # moving: unchanged
    tc = truth_centreline_enu(run, cl.frame)
    kt = A.menger_curvature(*np.moveaxis(A.span_points(tc[0], tc[1], b.chainage_m[:1], b.span_m), 1, 0))
    assert abs(b.curvature_per_m[0] - kt[0]) < 3.0 * b.sigma_curvature_per_m[0]  # and consistent there


def test_straight_pipe_no_violation():
    run, est = _run_and_estimate("straight", ["{length_m: 20}"])
    run = dataclasses.replace(run, config=dataclasses.replace(
        run.config, pipe=PipeConfig(outer_diameter_m=0.16, min_bend_radius_m=20.0, max_bending_strain=0.004)))
    cl = centreline(est, None)
    a = A.as_built(cl, est, run)
    assert not [v for v in a.violations if v.significant]
    assert a.bends.sigma_source == "joint posterior"


def test_s_bend_strain_at_its_chainage():
    run, est = _run_and_estimate("sbend", ["{length_m: 4}", "{length_m: 8, turn_deg: 30}",
                                            "{length_m: 8, turn_deg: -30}", "{length_m: 4}"])
    D = 0.2
    cl = centreline(est, None)
    b = A.bend_profile(cl, est, PipeConfig(outer_diameter_m=D))
    # each bend peaks mid-piece: chainage 8 and 16, curvature 1.875 * (pi/6) / 8
    k_peak = 1.875 * np.radians(30) / 8
    for s0 in (8.0, 16.0):
        near = np.abs(b.chainage_m - s0) < 3.0
        j = np.flatnonzero(near)[np.argmax(b.strain[near])]
        assert abs(b.chainage_m[j] - s0) < 1.5
        assert abs(b.strain[j] - D / 2 * k_peak) < 3 * b.sigma_strain[j] + 0.1 * D / 2 * k_peak
    # between them (the inflection, chainage 12) the strain is near zero
    mid = int(np.argmin(np.abs(b.chainage_m - 12.0)))
    assert b.strain[mid] < 0.5 * D / 2 * k_peak


def test_ekf_sigma_not_available(arc):
    run, est = arc
    est2 = dataclasses.replace(est, method="ekf-tc", joint_position_cov=None)
    b = A.bend_profile(centreline(est2, None), est2, run.config.pipe)
    assert b.sigma_curvature_per_m is None and "not available" in b.sigma_source


def _sloped_surface(cl, s, offset_m=0.0, cover=1.2, slope=0.03):
    p = np.column_stack([np.interp(s, cl.chainage_m, cl.p_n_m[:, k]) for k in range(3)])
    lat, lon, h = cl.frame.enu_to_geodetic(p + [0.0, 0.0, cover] + [offset_m, 0.0, 0.0])
    return GroundSurface(np.asarray(lat), np.asarray(lon), np.asarray(h) + slope * s, np.full(len(s), 0.03))


def test_depth_against_sloping_surface(arc):
    run, est = arc
    cl = centreline(est, None)
    s = np.arange(2.0, 22.0, 1.0)
    dp = A.depth_of_cover(cl, _sloped_surface(cl, s), cl.frame, outer_diameter_m=0.16)
    ok = np.isfinite(dp.depth_m)
    expect = 1.2 + 0.03 * dp.chainage_m - 0.08
    assert np.max(np.abs(dp.depth_m[ok] - expect[ok])) < 0.01
    assert np.all(~ok[(dp.chainage_m < 1.9) | (dp.chainage_m > 21.1)])  # never extrapolated
    assert dp.uncovered_m and np.all(dp.sigma_m[ok] >= 0.03)
    far = A.depth_of_cover(cl, _sloped_surface(cl, s, offset_m=50.0), cl.frame)
    assert far.points_used == 0 and not np.isfinite(far.depth_m).any()
    v = A.depth_violations(dp, 1.5)
    assert v and v[0].start_m < 3.0 and v[0].significant


def test_dxf_and_pdf_read_back(arc, tmp_path):
    import ezdxf

    from graphmap.outputs import write_method_outputs

    run, est = arc
    s = np.arange(2.0, 22.0, 1.0)
    run = dataclasses.replace(run, surface=_sloped_surface(centreline(est, None), s),
                              config=dataclasses.replace(run.config, pipe=PipeConfig(outer_diameter_m=0.16,
                                                                                     min_bend_radius_m=15)))
    out = write_method_outputs(tmp_path / "out", run, est, {}, figures=True)
    doc = ezdxf.readfile(out / "asbuilt.dxf")
    names = {layer.dxf.name for layer in doc.layers}
    assert {"CENTRELINE", "CHAINAGE", "POINTS", "SIGMA_BAND"} <= names
    msp = doc.modelspace()
    poly = [e for e in msp if e.dxftype() == "POLYLINE" and e.dxf.layer == "CENTRELINE"]
    assert len(poly) == 1
    xyz = np.array([v.dxf.location for v in poly[0].vertices])
    cl = centreline(est, run.config.output.crs)
    if cl.easting_m is not None:
        assert np.allclose(xyz[:, 0], cl.easting_m, atol=1e-6) and np.allclose(xyz[:, 1], cl.northing_m, atol=1e-6)
    else:
        assert np.allclose(xyz[:, :2], cl.p_n_m[:, :2], atol=1e-6)
    labels = [e.dxf.text for e in msp if e.dxftype() == "TEXT" and e.dxf.layer == "POINTS"]
    assert {"entry", "exit"} <= set(labels)
    bands = [np.array(e.get_points("xy")) for e in msp if e.dxf.layer == "SIGMA_BAND"]
    assert len(bands) == 2 and all(len(b) == len(xyz) for b in bands)
    half = np.linalg.norm(bands[0] - bands[1], axis=1) / 2  # each band 2 sigma to one side of the line
    mid = (bands[0] + bands[1]) / 2
    assert np.allclose(mid, xyz[:, :2], atol=1e-6) and np.all(half > 0)
    assert half.max() < 2.0 * 2 * np.nanmax(cl.sigma_p_n_m[:, :2]) + 1e-9
    pdf = (out / "asbuilt_sheet.pdf").read_bytes()
    assert len(re.findall(rb"/Type\s*/Page\b(?!s)", pdf)) == 1
    table = (out / "asbuilt_survey.csv").read_text().splitlines()
    assert table[0].startswith("station,chainage_m,easting_m,northing_m,elevation_m,depth_of_cover_m")
    import json
    m = json.loads((out / "metrics.json").read_text())
    assert m["asbuilt"]["sigma_source"] == "joint posterior" and m["asbuilt"]["depth_of_cover"] is not None
    html = (out / "report.html").read_text()
    assert "As-built" in html and "Stretches beyond a limit" in html


def test_run_yaml_pipe_block_errors():
    from graphmap.errors import InputError
    from graphmap.io import parse_run_config

    base = "format: graphmap-run/1\nname: x\nimu: {}\nodometer: {metres_per_pulse: 0.04}\n"
    c = parse_run_config(base + "pipe: {outer_diameter_m: 0.2, min_cover_m: 1}\n")
    assert c.pipe.outer_diameter_m == 0.2 and c.pipe.curvature_span_m == 3.0
    with pytest.raises(InputError, match=r"run.yaml:6.*bend_radius_m"):
        parse_run_config(base + "pipe:\n  bend_radius_m: 3\n")
    with pytest.raises(InputError, match=r"run.yaml:6.*positive"):
        parse_run_config(base + "pipe:\n  outer_diameter_m: -1\n")


def test_surface_csv_errors(tmp_path):
    from graphmap.errors import InputError
    from graphmap.io import read_surface

    p = tmp_path / "surface.csv"
    p.write_text("lat,lon,h,sigma_u\n29.8,121.5,35,0.02\n29.8,121.5,abc,0.02\n")
    with pytest.raises(InputError, match=r"surface.csv:3.*'h'"):
        read_surface(p)
    p.write_text("lat,lon,h,sigma_u\n29.8,121.5,35,0.02\n29.8,121.5,35,0\n")
    with pytest.raises(InputError, match=r"surface.csv:3.*sigma"):
        read_surface(p)
