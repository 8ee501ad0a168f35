"""Pieces of the online estimator: options, the replay stream and its pacing, the
vectorised interval preintegration against the batch's, the streaming builder's
factors against the batch builder's, and the measurement-by-measurement API."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from graphmap import alignment, graph, online
from graphmap.errors import InputError
from graphmap.factors.odometer import preintegrate_wheel
from graphmap.graph.options import GraphOptions
from graphmap.online import OnlineOptions, OnlineSmoother
from graphmap.online.preint import preintegrate_interval
from graphmap.online.stream import GnssEvent, ImuEvent, OdometerEvent, events, paced
from graphmap.sim import load_sim_config, simulate

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "thesis_w_pipe.yaml"


@pytest.fixture(scope="module")
def run():
    return simulate(dataclasses.replace(load_sim_config(CONFIG), return_pass=False), seed=2).forward


# --- options ---------------------------------------------------------------------------
def test_options_from_dict():
    o = OnlineOptions.from_dict({"relinearize_skip": 2, "final_relinearisation": False, "heading": "given",
                                 "initial_heading_deg": 45}, "cfg.yaml")
    assert (o.relinearize_skip, o.final_relinearisation, o.heading, o.initial_heading_deg) == (2, False, "given", 45.0)
    assert OnlineOptions.from_dict(None) == OnlineOptions()


@pytest.mark.parametrize("d, words", [
    ({"relinearise_skip": 1}, "unknown online option"),
    ({"relinearize_skip": 1.5}, "integer"),
    ({"final_relinearisation": "yes"}, "true or false"),
    ({"heading": "north"}, "heading"),
    ({"factorization": "LU"}, "factorization"),
    ({"relinearize_rot_rad": 0.0}, "positive"),
])
def test_options_reject_bad_input(d, words):
    with pytest.raises(InputError) as exc:
        OnlineOptions.from_dict(d, "cfg.yaml")
    assert words in str(exc.value) and "cfg.yaml" in str(exc.value)


# --- the stream -----------------------------------------------------------------------------
def test_stream_is_time_ordered_and_releases_the_exit_fix_at_the_exit(run):
    windows = alignment.stationary_windows(run)
    evs = list(events(run, windows))
    t = np.array([e.t_s for e in evs])
    assert np.all(np.diff(t) >= 0)
    assert sum(isinstance(e, ImuEvent) for e in evs) == len(run.imu.t_s)
    assert sum(isinstance(e, OdometerEvent) for e in evs) == len(run.odometer.t_s)
    fixes = {e.fix.name: e.t_s for e in evs if isinstance(e, GnssEvent)}
    assert fixes["entry"] == pytest.approx(0.5 * sum(windows[0]))
    assert fixes["exit"] == pytest.approx(0.5 * sum(windows[-1]))
    assert fixes["exit"] > windows[-1][0]  # only once the probe has arrived


def test_paced_waits_for_the_event_times():
    now = [100.0]
    slept = []

    def sleep(dt):
        slept.append(dt)
        now[0] += dt

    evs = [OdometerEvent(t, 0) for t in (5.0, 5.5, 7.0)]
    out = list(paced(evs, True, clock=lambda: now[0], sleep=sleep))
    assert out == evs
    assert slept == pytest.approx([0.5, 1.5])
    assert list(paced(evs, False, clock=lambda: 1 / 0, sleep=lambda dt: 1 / 0)) == evs


# --- preintegration -----------------------------------------------------------------------------
def test_interval_preintegration_equals_the_batch_one():
    rng = np.random.default_rng(3)
    n = 100
    om = rng.normal(0, 0.3, (n, 3))
    f = rng.normal(0, 1.0, (n, 3)) + [0.0, 0.0, -9.8]
    dt = 0.01 + rng.uniform(0, 1e-3, n)
    lever, ba = np.array([0.25, 0.05, 0.03]), np.array([1e-3, -2e-3, 5e-4])
    ref = preintegrate_wheel(om[None], f[None], dt[None], lever, ba[None])[0][0]
    got = preintegrate_interval(om, f, dt, lever, ba)
    assert got.dt_s == pytest.approx(ref.dt_s, abs=1e-14)
    for name in ("A", "B", "c", "c_H_ba", "lever_term", "dR_end", "accel_bias_hat_m_per_s2"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=0, atol=1e-12, err_msg=name)


# --- the streaming builder is the batch builder -------------------------------------------------
@pytest.mark.parametrize("gravity_correction, sigmas", [(False, 1e-3), (True, 2e-2)])
def test_streaming_builder_factors_equal_the_batch_builders(run, gravity_correction, sigmas):
    """Same keyframes, same factor errors at the online solution (GNSS priors aside: online
    they enter as their fixes arrive), keyframe by keyframe. With the gravity correction
    the anomaly is evaluated along different tracks (online: the live estimate; batch:
    its dead reckoning bent to the exit, ~1 m apart), which moves an IMU factor's
    velocity increment by ~2e-6 m/s. Compared as whitened residuals: error = r^2 / 2, so
    |d error| <= sigmas x |r| bounds the residual difference by ``sigmas`` of a sigma."""
    go = GraphOptions(gravity_correction=gravity_correction)
    sm = online.smoother_for(run, graph_options=go)
    online.run_stream(run, sm)
    ref = graph.make_builder(run, go)
    ref.gnss_priors = []
    b = sm.builder
    b.gnss_priors = []
    assert b.n_keyframes == ref.n_keyframes
    np.testing.assert_array_equal(b.t_kf_s, ref.t_kf_s)
    assert b.anchor == ref.anchor
    sol = sm.session.isam.calculateBestEstimate()
    for k in range(ref.n_keyframes):
        g_ref, g_on = ref.keyframe_factors(k), b.keyframe_factors(k)
        assert g_ref.size() == g_on.size()
        for i in range(g_ref.size()):
            e_ref = g_ref.at(i).error(sol)
            tol = sigmas * np.sqrt(2.0 * e_ref) + 1e-6
            assert abs(g_on.at(i).error(sol) - e_ref) <= tol, (k, i)


@pytest.mark.parametrize("gravity_correction", [False, True])
def test_remade_builder_equals_the_one_grown_keyframe_by_keyframe(run, gravity_correction):
    """The builder re-made after a heading rotation (``_make_builder``: every interval in one
    vectorised call) equals one extended an interval at a time, as it grew live."""
    go = GraphOptions(gravity_correction=gravity_correction)
    sm = online.smoother_for(run, graph_options=go)
    online.run_stream(run, sm)
    al = sm.alignment
    rng = np.random.default_rng(1)
    records = list(sm.grid.records)
    positions = [rng.normal(0, 10.0, 3) for _ in records]
    whole = sm._make_builder(al, go, positions)
    n_pre = whole.anchor + 1
    sm.grid.records = records[:n_pre]
    try:
        grown = sm._make_builder(al, go, positions)
    finally:
        sm.grid.records = records
    for j in range(n_pre, len(records)):
        idx, t, count = records[j]
        grown.extend(idx, t, grown.hold(*sm.buffers.raw(records[j - 1][0], idx)), count, positions[j - 1])
    assert whole.n_keyframes == grown.n_keyframes == len(records)
    assert whole.counts == grown.counts and whole.pulses == grown.pulses
    np.testing.assert_allclose(np.array(whole.R_chain0), np.array(grown.R_chain0), rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.array(whole.initial.R_nb), np.array(grown.initial.R_nb), rtol=0, atol=1e-13)
    for a, b in zip(whole.pre, grown.pre):
        assert a.dt_s == pytest.approx(b.dt_s, abs=1e-14)
        for name in ("A", "B", "c", "c_H_ba", "lever_term", "dR_end"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-13, err_msg=name)
    for a, b in zip(whole.pims, grown.pims):
        for x, y in ((a.deltaPij(), b.deltaPij()), (a.deltaVij(), b.deltaVij()),
                     (a.deltaRij().matrix(), b.deltaRij().matrix()), (a.biasHatVector(), b.biasHatVector())):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-13)
        np.testing.assert_allclose(a.preintMeasCov(), b.preintMeasCov(), rtol=1e-12, atol=0)


# --- the measurement-by-measurement API ----------------------------------------------------------
def test_smoother_fed_by_hand(run):
    """Nothing before the first still period ends; then one live estimate per keyframe;
    an exit fix that arrives late (after its keyframe) still enters, at that keyframe."""
    frame = alignment.run_frame(run)
    windows = alignment.stationary_windows(run)
    sm = OnlineSmoother(run.config, frame, windows)
    imu, od = run.imu, run.odometer
    j = 0
    seen = []
    sm.add_gnss(run.fix("entry"), t_s=0.0)
    for i in range(len(imu.t_s)):
        while j < len(od.t_s) and od.t_s[j] <= imu.t_s[i]:
            live = sm.add_odometer(od.t_s[j], od.count[j])
            seen += [live] if live else []
            j += 1
        live = sm.add_imu(imu.t_s[i], imu.omega_b_rad_per_s[i], imu.f_b_m_per_s2[i])
        seen += [live] if live else []
        if imu.t_s[i] < windows[0][1] - 0.5:
            assert sm.current() is None
    sm.add_gnss(run.fix("exit"), t_s=float(imu.t_s[-1]))  # late: after the last keyframe
    sm.finish()
    assert seen[0].t_s == pytest.approx(windows[0][1])
    assert np.all(np.diff([x.keyframe for x in seen]) == 1)
    assert sm.current().gnss == ("entry", "exit")
    est = sm.final_estimate()
    k_exit = sm.fixes.priors[-1].keyframe
    assert sm.builder.t_kf_s[k_exit] == pytest.approx(0.5 * sum(windows[-1]), abs=0.51)
    p_exit = frame.geodetic_to_enu(run.fix("exit").lat_deg, run.fix("exit").lon_deg, run.fix("exit").h_m)
    pose = sm.session.isam.calculateEstimatePose3(X(k_exit))
    p_est = pose.translation() + pose.rotation().matrix() @ np.asarray(run.config.gnss.lever_arm_b_m)
    assert np.linalg.norm(p_est - p_exit) < 0.05
    assert est.t_s[-1] == pytest.approx(imu.t_s[-1])


def test_progress_line_names_chainage_sigma_latency_and_slip():
    from graphmap.online import LiveEstimate, format_progress

    live = LiveEstimate(t_s=99.0, keyframe=99, chainage_m=17.25, p_n_m=np.array([10.0, 12.0, -0.3]),
                        sigma_p_n_m=np.array([0.3, 0.4, 0.05]), v_n_m_per_s=np.zeros(3), update_time_s=0.0123,
                        robust_weight=0.0, robust_weight_min=0.0, relinearized=5, gnss=("entry",))
    line = format_progress(live)
    for part in ("chainage    17.25 m", "sigma h   0.50", "update   12.3 ms", "[entry]", "SLIP?"):
        assert part in line


def test_replay_of_a_run_directory_writes_online_csv(run, tmp_path):
    """What `graphmap online RUN_DIR --out OUT_DIR` will do: load the directory, replay it."""
    from graphmap.io import load_run, write_run

    d = write_run(run, tmp_path / "run")
    lines = []
    est = online.replay(load_run(d), tmp_path / "out", progress=lambda x: lines.append(online.format_progress(x)))
    text = (tmp_path / "out" / "online.csv").read_text()
    assert text.splitlines()[0] == ",".join(online.ONLINE_CSV_COLUMNS)
    assert len(text.splitlines()) == len(lines) + 1
    assert est.method == "fg-isam2" and est.runtime_s > 0


def test_calibration_chain_factors_are_the_batch_ones_on_c(run):
    """With OnlineOptions.calibration_chain the odometer factors of increment i sit on C(i)
    (tied C(i) = C(i+1)); each equals fg-batch's factor on the single C when C = C(i), and
    the chain links hold (C(i) all equal to well below C's resolution). (Marginalisation off:
    every C(i) stays in iSAM2.)"""
    import gtsam

    sm = online.smoother_for(run, OnlineOptions(marginalize_frozen=False))
    for ev in events(run, sm.stationary_s):
        if ev.t_s > 110.0:  # mid-pull, past the slip
            break
        if isinstance(ev, ImuEvent):
            sm.add_imu(ev.t_s, ev.omega_b_rad_per_s, ev.f_b_m_per_s2)
        elif isinstance(ev, OdometerEvent):
            sm.add_odometer(ev.t_s, ev.count)
        else:
            sm.add_gnss(ev.fix, ev.t_s)
    b = sm.builder
    assert b.calibration_chain
    est = sm.session.isam.calculateBestEstimate()
    cal0 = est.atVector(gtsam.symbol("c", 0))
    n_odo = n_link = 0
    for f in sm.session.live_factors():
        bf = b.batch_factor(f)
        c_keys = [k for k in f.keys() if gtsam.Symbol(k).chr() == ord("c")]
        if bf is None:
            assert isinstance(f, gtsam.BetweenFactorVector) and len(c_keys) == 2
            n_link += 1
            continue
        if bf is f or not c_keys:
            continue
        (ck,) = c_keys
        assert gtsam.Symbol(ck).index() > 0
        vals = gtsam.Values(est)
        vals.update(gtsam.symbol("c", 0), est.atVector(ck))
        assert bf.error(vals) == pytest.approx(f.error(est), rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(est.atVector(ck), cal0, rtol=0, atol=1e-7)
        n_odo += 1
    K = b.n_keyframes
    assert n_link == K - 1 and n_odo == 2 * (K - 2)


def test_frozen_keyframes_are_marginalised_and_kept_for_the_rebuild(run):
    """OnlineOptions.marginalize_frozen: mid-pull, the keyframes behind the relinearisation
    window are out of iSAM2 (it holds a bounded stretch), their factors and estimates are
    kept in Python (no factor lost), and the final estimate is the same as without it."""
    sm = online.smoother_for(run)
    ref = online.smoother_for(run, OnlineOptions(marginalize_frozen=False))
    for ev in events(run, sm.stationary_s):
        if ev.t_s > 110.0:
            break
        for s in (sm, ref):
            if isinstance(ev, ImuEvent):
                s.add_imu(ev.t_s, ev.omega_b_rad_per_s, ev.f_b_m_per_s2)
            elif isinstance(ev, OdometerEvent):
                s.add_odometer(ev.t_s, ev.count)
            else:
                s.add_gnss(ev.fix, ev.t_s)
    K = sm.builder.n_keyframes
    assert sm.session.marg_on and sm.session.n_marg >= K - 15
    assert sm.session.isam.getLinearizationPoint().size() < 5 * 16
    assert not sm.session.isam.valueExists(X(0)) and sm.session.marg_values.exists(X(0))
    assert len(sm.session.live_factors()) == len(ref.session.live_factors())
    # the newest keyframe's live estimate agrees with the full iSAM2's
    dp = np.linalg.norm(sm.current().p_n_m - ref.current().p_n_m)
    assert dp < 0.05
