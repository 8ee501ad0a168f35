"""Tests of graphmap.evaluate on hand-built runs with closed-form expected errors.

The helpers here (``w_track``, ``make_run``, ``make_estimate``) are imported by
test_outputs.py and test_report.py too.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from graphmap.config import (GnssConfig, ImuModel, OdometerModel, OutputConfig, RunConfig,
                             SiteConfig)
from graphmap.evaluate import (MAX_STEP_M, Metrics, arc_length, centreline, comparison_table,
                               improvement_pct, metrics, metrics_to_dict, nearest_on_polyline,
                               slip_intervals)
from graphmap.geodesy import LocalFrame, enu_to_ned, ned_to_enu, project
from graphmap.results import OdometerCalibration, RobustWeights, TrajectoryEstimate
from graphmap.rundata import (GnssFix, ImuData, Markers, OdometerData, Run, SimulationTruth,
                              TruthCentreline, TruthTrajectory)
from graphmap.sim import load_sim_config, simulate

SITE = (29.8030475, 121.5567167, 35.05)  # thesis Ningbo roof
FRAME = LocalFrame(*SITE)
SPEED = 0.5  # m/s
STILL_S = 30.0
RATE_HZ = 10.0
TOL = 1e-7  # m: truth passes through geodetic lat/lon/h and back (pyproj round trip ~1e-9 m)


def w_track(n_sections: int = 5, section_m: float = 6.0, plan_deg: float = 20.0,
            slope_deg: float = 3.0, flat: bool = False) -> np.ndarray:
    """Vertices (n_sections + 1, 3) of a W-shaped pipe in ENU: each straight section
    turns +/- plan_deg about east and climbs/descends slope_deg."""
    p = [np.zeros(3)]
    for i in range(n_sections):
        sign = 1.0 if i % 2 == 0 else -1.0
        a, s = math.radians(sign * plan_deg), 0.0 if flat else math.radians(-sign * slope_deg)
        d = np.array([math.cos(s) * math.cos(a), math.cos(s) * math.sin(a), math.sin(s)])
        p.append(p[-1] + section_m * d)
    return np.array(p)


def sample_track(vertices: np.ndarray, rate_hz: float = RATE_HZ, speed: float = SPEED,
                 still_s: float = STILL_S):
    """Still, pull at constant speed along the polyline, still. Returns (t, p_n, v_n)."""
    s_v = arc_length(vertices)
    move_s = s_v[-1] / speed
    t = np.arange(0.0, 2 * still_s + move_s + 1e-9, 1.0 / rate_hz)
    s = np.clip((t - still_s) * speed, 0.0, s_v[-1])
    p = np.column_stack([np.interp(s, s_v, vertices[:, j]) for j in range(3)])
    v = np.gradient(p, t, axis=0)
    return t, p, v


def make_run(vertices: np.ndarray | None = None, *, crs: str | None = "EPSG:32651",
             with_trajectory: bool = True, with_truth_csv: bool = True,
             with_markers: bool = True, sim_truth: SimulationTruth | None = None) -> Run:
    if vertices is None:
        vertices = w_track()
    t, p, v = sample_track(vertices)
    lat, lon, h = FRAME.enu_to_geodetic(p)
    z3 = np.zeros(3)
    cfg = RunConfig(
        format="graphmap-run/1", name="w-pipe <test> & co",
        imu=ImuModel(np.eye(3), 1e-3, 1e-4, 1e-3, 4e-4, 100.0),
        odometer=OdometerModel(0.04313, 0.021, 0.0, np.array([0.25, 0.05, 0.03])),
        gnss=GnssConfig(z3), output=OutputConfig(crs), site=SiteConfig(*SITE))
    s_v = arc_length(vertices)
    truth = None
    if with_truth_csv:
        ch = np.arange(0.0, s_v[-1] + 1e-9, 0.5)
        pc = np.column_stack([np.interp(ch, s_v, vertices[:, j]) for j in range(3)])
        la, lo, hh = FRAME.enu_to_geodetic(pc)
        truth = TruthCentreline(ch, la, lo, hh)
    traj = None
    if with_trajectory:
        heading = np.mod(np.arctan2(v[:, 0], v[:, 1]), 2 * np.pi)
        rph = np.column_stack([np.zeros_like(t), np.zeros_like(t), heading])
        traj = TruthTrajectory(t, lat, lon, h, enu_to_ned(v), rph)
    markers = None
    if with_markers:
        ch_m = np.arange(0.0, s_v[-1] + 1e-9, 2.0)
        markers = Markers(STILL_S + ch_m / SPEED, ch_m)
    gnss = (GnssFix("entry", float(lat[0]), float(lon[0]), float(h[0]), np.full(3, 0.02)),
            GnssFix("exit", float(lat[-1]), float(lon[-1]), float(h[-1]), np.full(3, 0.02)))
    imu = ImuData(t, np.zeros((len(t), 3)), np.zeros((len(t), 3)))
    odo = OdometerData(t, np.zeros(len(t), dtype=np.int64))
    return Run(cfg, imu, odo, gnss, markers=markers, truth=truth, truth_trajectory=traj,
               sim_truth=sim_truth)


def make_estimate(run: Run, offset_enu=(0.0, 0.0, 0.0), *, method: str = "fg-batch",
                  sigma: float | None = None, rate_hz: float = RATE_HZ,
                  calibration: OdometerCalibration | None = None,
                  weights: RobustWeights | None = None, vertices: np.ndarray | None = None,
                  extra_p: np.ndarray | None = None) -> TrajectoryEstimate:
    """Truth (from the run's vertices) plus a constant ENU offset."""
    if vertices is None:
        vertices = w_track()
    t, p, v = sample_track(vertices, rate_hz=rate_hz)
    p = p + np.asarray(offset_enu, float)
    if extra_p is not None:
        p = p + extra_p
    sig = None if sigma is None else np.full((len(t), 3), sigma)
    R = np.repeat(np.eye(3)[None], len(t), axis=0)
    return TrajectoryEstimate(method=method, frame=FRAME, t_s=t, p_n_m=p, v_n_m_per_s=v, R_nb=R,
                              sigma_p_n_m=sig, calibration=calibration, robust_weights=weights,
                              stationary_s=((0.0, STILL_S), (t[-1] - STILL_S, t[-1])),
                              runtime_s=1.25)


# --- centreline ---------------------------------------------------------------------
def test_centreline_chainage_is_arc_length_and_spacing_at_most_0_1_m():
    run = make_run()
    cl = centreline(make_estimate(run), None)
    assert np.all(np.diff(cl.t_s) > 0)
    steps = np.linalg.norm(np.diff(cl.p_n_m, axis=0), axis=1)
    assert steps.max() <= MAX_STEP_M + TOL
    np.testing.assert_allclose(np.diff(cl.chainage_m), steps, atol=TOL)
    assert cl.chainage_m[0] == 0.0
    assert cl.length_m == pytest.approx(30.0, abs=1e-6)


def test_centreline_drops_still_repeats_even_with_jitter():
    run = make_run()
    t, _, _ = sample_track(w_track())
    rng = np.random.default_rng(1)
    jitter = np.zeros((len(t), 3))
    still = (t < STILL_S - 0.5)
    jitter[still] = rng.normal(0.0, 0.0005, (still.sum(), 3))  # 0.5 mm jitter while still
    cl = centreline(make_estimate(run, extra_p=jitter), None)
    # 300 still epochs at the start collapse to (almost) a single point
    assert np.sum(cl.t_s < STILL_S - 0.5) <= 2
    assert cl.length_m == pytest.approx(30.0, abs=0.01)


def test_centreline_densifies_a_coarse_estimate():
    run = make_run()
    cl = centreline(make_estimate(run, rate_hz=1.0), None)  # 0.5 m between epochs
    steps = np.linalg.norm(np.diff(cl.p_n_m, axis=0), axis=1)
    assert steps.max() <= MAX_STEP_M + TOL
    assert np.all(np.diff(cl.t_s) > 0)


def test_centreline_geodetic_and_projected_match_geodesy():
    run = make_run()
    est = make_estimate(run, sigma=0.05)
    cl = centreline(est, "EPSG:32651")
    np.testing.assert_allclose(FRAME.geodetic_to_enu(cl.lat_deg, cl.lon_deg, cl.h_m), cl.p_n_m,
                               atol=1e-6)
    e, n = project(cl.lat_deg, cl.lon_deg, "EPSG:32651")
    np.testing.assert_allclose(cl.easting_m, e)
    np.testing.assert_allclose(cl.northing_m, n)
    assert list(cl.columns()) == ["chainage", "t", "e", "n", "u", "lat", "lon", "h",
                                  "sigma_e", "sigma_n", "sigma_u", "easting", "northing"]
    np.testing.assert_allclose(cl.sigma_p_n_m, 0.05)


# --- metrics ------------------------------------------------------------------------
def test_metrics_none_without_truth():
    run = make_run(with_trajectory=False, with_truth_csv=False)
    assert metrics(make_estimate(run), run) is None


def test_constant_north_offset_gives_closed_form_errors():
    run = make_run()
    m = metrics(make_estimate(run, (0.0, 0.1, 0.0), sigma=0.1), run)
    assert isinstance(m, Metrics)
    for es in (m.markers, m.trajectory):
        assert es.north.rms_m == pytest.approx(0.1, abs=TOL)
        assert es.north.min_m == pytest.approx(0.1, abs=TOL)
        assert es.north.max_m == pytest.approx(0.1, abs=TOL)
        assert es.north.mean_m == pytest.approx(0.1, abs=TOL)
        assert es.east.rms_m == pytest.approx(0.0, abs=TOL)
        assert es.height.rms_m == pytest.approx(0.0, abs=TOL)
        assert es.max_horizontal_m == pytest.approx(0.1, abs=TOL)
        assert es.max_horizontal_pct == pytest.approx(100 * 0.1 / 30.0, abs=100 * TOL / 30.0)
        assert es.horizontal_rms_per_axis_m == pytest.approx(0.1 / math.sqrt(2), abs=TOL)
    assert m.markers.count == 16  # marks every 2 m on 30 m
    assert m.pipe_length_m == pytest.approx(30.0) and m.pipe_length_source == "truth.csv"
    assert m.consistency.basis == "trajectory"
    assert m.consistency.north == pytest.approx(1.0, abs=TOL)
    assert m.consistency.east == pytest.approx(0.0, abs=TOL)
    assert m.runtime_s == 1.25


def test_signed_errors_are_estimate_minus_truth():
    run = make_run()
    m = metrics(make_estimate(run, (-0.2, 0.0, 0.05)), run)
    es = m.trajectory
    assert es.east.mean_m == pytest.approx(-0.2, abs=TOL)
    assert es.east.max_m == pytest.approx(0.2, abs=TOL)  # |error|
    assert es.east.max_signed_m == pytest.approx(-0.2, abs=TOL)
    assert es.height.mean_m == pytest.approx(0.05, abs=TOL)
    assert es.max_height_m == pytest.approx(0.05, abs=TOL)


def test_markers_fall_back_to_truth_csv_at_marker_chainage():
    run = make_run(with_trajectory=False)
    m = metrics(make_estimate(run, (0.03, 0.0, -0.04)), run)
    assert m.trajectory is None and m.consistency is None
    assert m.markers.east.rms_m == pytest.approx(0.03, abs=1e-6)
    assert m.markers.height.rms_m == pytest.approx(0.04, abs=1e-6)
    assert m.markers.north.rms_m == pytest.approx(0.0, abs=1e-6)


def test_until_s_restricts_evaluation():
    run = make_run()
    ramp = np.zeros((len(sample_track(w_track())[0]), 3))
    t = sample_track(w_track())[0]
    ramp[:, 1] = np.where(t > 60.0, 1.0, 0.0)  # 1 m north error after t = 60 s
    est = make_estimate(run, extra_p=ramp)
    assert metrics(est, run).trajectory.north.max_m == pytest.approx(1.0)
    m = metrics(est, run, until_s=60.0)
    assert m.trajectory.north.max_m == pytest.approx(0.0, abs=TOL)
    assert m.markers.t_s.max() <= 60.0


def test_cross_track_vertical_on_flat_w():
    v = w_track(flat=True)
    run = make_run(v)
    m = metrics(make_estimate(run, (0.0, 0.0, 0.05), vertices=v), run)
    np.testing.assert_allclose(m.cross_track.vertical_m, 0.05, atol=TOL)
    np.testing.assert_allclose(m.cross_track.horizontal_m, 0.0, atol=TOL)
    assert m.cross_track.vertical.max_m == pytest.approx(0.05)


def test_cross_track_horizontal_on_straight_line():
    v = np.array([[0.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    run = make_run(v)
    m = metrics(make_estimate(run, (0.0, 0.1, 0.0), vertices=v), run)
    np.testing.assert_allclose(m.cross_track.horizontal_m, 0.1, atol=TOL)
    assert m.cross_track.horizontal_rms_m == pytest.approx(0.1)
    # along-track offset does not count as cross-track
    m2 = metrics(make_estimate(run, (0.3, 0.0, 0.0), vertices=v), run)
    assert np.median(m2.cross_track.horizontal_m) == pytest.approx(0.0, abs=TOL)


def test_nearest_on_polyline_closed_form():
    line = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    pts = np.array([[0.5, -0.2, 0.0], [1.3, 0.5, 0.1], [-1.0, 0.0, 0.0]])
    np.testing.assert_allclose(nearest_on_polyline(pts, line),
                               [[0.5, 0.0, 0.0], [1.0, 0.5, 0.0], [0.0, 0.0, 0.0]])


def test_calibration_against_sim_truth():
    st = SimulationTruth(0.013, math.radians(0.5), math.radians(-0.3), np.zeros(3), np.zeros(3),
                         ((96.0, 102.0),), ((0.0, 30.0),))
    run = make_run(sim_truth=st)
    cal = OdometerCalibration(0.012, math.radians(0.45), math.radians(-0.2), 0.001, 0.001, 0.002)
    m = metrics(make_estimate(run, calibration=cal), run)
    by = {c.name: c for c in m.calibration}
    assert by["odometer_scale_error"].error == pytest.approx(-0.001)
    assert by["mount_pitch_rad"].truth == pytest.approx(math.radians(0.5))
    assert by["mount_heading_rad"].error == pytest.approx(math.radians(0.1))
    assert by["mount_heading_rad"].sigma == 0.002
    # without sim_truth the estimates are still reported, with no truth
    m2 = metrics(make_estimate(make_run(), calibration=cal), make_run())
    assert all(c.truth is None and c.error is None for c in m2.calibration)


def test_slip_intervals_from_robust_weights():
    t = np.arange(0.0, 10.0, 1.0)
    w = np.array([1, 1, 0.2, 0.1, 1, 0.9, 0.4, 1, 1, 0.0])
    run = make_run()
    est = make_estimate(run, weights=RobustWeights(t, w))
    assert slip_intervals(est) == ((2.0, 3.0), (6.0, 6.0), (9.0, 9.0))
    assert metrics(est, run).slips_s == ((2.0, 3.0), (6.0, 6.0), (9.0, 9.0))
    assert slip_intervals(make_estimate(run)) == ()


def test_metrics_to_dict_is_json_ready():
    import json
    run = make_run()
    m = metrics(make_estimate(run, (0.0, 0.1, 0.0), sigma=0.1), run)
    d = json.loads(json.dumps(metrics_to_dict(m), allow_nan=False))
    assert d["markers"]["north"]["rms_m"] == pytest.approx(0.1)
    assert len(d["markers"]["points"]) == 16
    assert d["markers"]["points"][0]["err_n_m"] == pytest.approx(0.1)
    assert d["consistency"]["north"] == pytest.approx(1.0)
    assert d["cross_track"]["count"] == 61
    assert d["runtime_s"] == 1.25


# --- comparison table -------------------------------------------------------------------
def test_improvement_reproduces_thesis_percentages():
    def hor(n, e):
        return math.sqrt((n * n + e * e) / 2)
    ref = hor(0.49, 0.41)
    assert ref == pytest.approx(0.45, abs=0.005)  # the thesis's "horizontal error 0.45 m"
    assert round(improvement_pct(hor(0.43, 0.37), ref)) == 11
    assert round(improvement_pct(hor(0.29, 0.24), ref)) == 41
    assert round(improvement_pct(hor(0.28, 0.23), ref)) == 43
    assert [round(improvement_pct(h, 0.14)) for h in (0.12, 0.07, 0.06)] == [14, 50, 57]


def test_comparison_table_layout_and_improvements():
    run = make_run()
    rows = [(name, metrics(make_estimate(run, off, method=name), run)) for name, off in
            [("ekf-lc", (0.41, 0.49, 0.14)), ("ekf-lc-scale", (0.37, 0.43, 0.12)),
             ("fg-batch", (0.0, 0.05, 0.01))]]
    md, csv_text = comparison_table(rows)
    import csv
    import io
    recs = list(csv.DictReader(io.StringIO(csv_text)))
    assert [r["method"] for r in recs] == ["ekf-lc", "ekf-lc-scale", "fg-batch"]
    assert float(recs[0]["n_rms_m"]) == pytest.approx(0.49)
    assert float(recs[0]["horizontal_improvement_pct"]) == pytest.approx(0.0)
    assert round(float(recs[1]["horizontal_improvement_pct"])) == 11
    assert round(float(recs[1]["height_improvement_pct"])) == 14
    assert recs[1]["basis"] == "markers"
    lines = md.splitlines()
    assert lines[0].startswith("| Integration method | | N (m) | E (m) | H (m) |")
    assert "| ekf-lc | RMS | 0.49 | 0.41 | 0.14 |" in lines
    assert "|  | Min | 0.49 | 0.41 | 0.14 |" in lines
    assert any(line.startswith("| ekf-lc-scale | 0.40 |") and line.endswith("| 11 | 14 |")
               for line in lines)


def test_comparison_table_without_reference_has_blank_improvements():
    run = make_run()
    md, csv_text = comparison_table([("fg-batch", metrics(make_estimate(run, (0, 0.1, 0)), run))])
    header, row = csv_text.strip().splitlines()
    cells = dict(zip(header.split(","), row.split(",")))
    assert cells["horizontal_improvement_pct"] == "" and cells["n_rms_m"] == "0.1"
    assert "reference method 'ekf-lc'" in md


def test_consistency_near_one_for_gaussian_errors_of_stated_sigma():
    run = make_run()
    t = sample_track(w_track())[0]
    sigma = np.array([0.05, 0.08, 0.02])
    noise = np.random.default_rng(7).normal(0.0, 1.0, (len(t), 3)) * sigma
    est = make_estimate(run, extra_p=noise)
    est = dataclasses.replace(est, sigma_p_n_m=np.tile(sigma, (len(t), 1)))
    c = metrics(est, run).consistency
    assert c.count == len(t)
    for v in (c.east, c.north, c.up):  # 1500 samples: sampling sd of the RMS about 0.018
        assert abs(v - 1.0) < 0.06


def test_simulated_truth_as_estimate_has_no_error():
    cfg = Path(__file__).resolve().parents[1] / "configs" / "thesis_w_pipe.yaml"
    run = simulate(load_sim_config(cfg), seed=1).forward
    tt = run.truth_trajectory
    f = run.fix("entry")
    frame = LocalFrame(f.lat_deg, f.lon_deg, f.h_m)
    p = frame.geodetic_to_enu(tt.lat_deg, tt.lon_deg, tt.h_m)
    est = TrajectoryEstimate("truth", frame, tt.t_s, p, ned_to_enu(tt.v_ned_m_per_s),
                             np.repeat(np.eye(3)[None], len(p), axis=0))
    m = metrics(est, run)
    assert m.markers.count == len(run.markers.t_s)
    assert m.markers.max_horizontal_m < TOL and m.trajectory.max_horizontal_m < TOL
    # the markers' chainage and truth.csv agree with the trajectory at the marker times
    m2 = metrics(est, dataclasses.replace(run, truth_trajectory=None))
    assert m2.markers.max_horizontal_m < 1e-4 and m2.markers.max_height_m < 1e-4
    # the IMU between the wheel sets cuts the joints' corners by at most a couple of cm
    assert m.cross_track.horizontal_max_m < 0.02
    assert abs(centreline(est).length_m - m.pipe_length_m) < 0.05


@pytest.mark.parametrize("M, K", [(2, 40), (70, 300), (700, 900)])
def test_nearest_on_polyline_equals_brute_force(M, K):
    """The block-pruned search finds the nearest point as testing every segment does (the
    distance; the point itself may differ only where two are equally near)."""
    rng = np.random.default_rng(M)
    line = np.cumsum(rng.standard_normal((M, 3)), axis=0)
    pts = line[rng.integers(0, M, K)] + 2.0 * rng.standard_normal((K, 3))
    a, b = line[:-1], line[1:]
    ab = b - a
    u = np.clip(np.einsum("ksi,si->ks", pts[:, None, :] - a, ab) / np.einsum("si,si->s", ab, ab), 0.0, 1.0)
    q = a + u[..., None] * ab
    d_brute = np.min(np.linalg.norm(q - pts[:, None, :], axis=2), axis=1)
    d = np.linalg.norm(nearest_on_polyline(pts, line) - pts, axis=1)
    np.testing.assert_allclose(d, d_brute, atol=1e-12)


def test_gnss_residuals_at_the_still_periods_and_with_the_lever_arm():
    import dataclasses

    from graphmap.config import GnssConfig
    from graphmap.evaluate import gnss_residuals

    run = make_run()
    res = gnss_residuals(make_estimate(run, (0.01, -0.02, 0.1)), run)
    assert [r.name for r in res] == ["entry", "exit"]
    assert res[0].t_s == pytest.approx(0.5 * STILL_S)
    for r in res:
        np.testing.assert_allclose(r.residual_enu_m, [0.01, -0.02, 0.1], atol=1e-7)
        assert r.normalised == pytest.approx(0.1 / 0.02, rel=1e-5)
    lever = dataclasses.replace(run, config=dataclasses.replace(run.config, gnss=GnssConfig(np.array([0.0, 0.0, 1.0]))))
    res = gnss_residuals(make_estimate(lever), lever)  # R_nb = I here: the GNSS point is 1 m up
    np.testing.assert_allclose(res[1].residual_enu_m, [0.0, 0.0, 1.0], atol=1e-7)
