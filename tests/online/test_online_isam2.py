"""fg-isam2 on the simulated reference pipe (seed 1: slip 96-102 s, still 0-30 s and
130-160 s): the final estimate is fg-batch's, the slip does not drag the live
estimate, the exit fix snaps it, online.csv is written, and a run whose heading is
unknown (the probe still at the start) does not break iSAM2."""

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from graphmap import graph, online
from graphmap.evaluate import centreline, truth_trajectory_enu
from graphmap.online import ONLINE_CSV_COLUMNS, OnlineOptions
from graphmap.sim import load_sim_config, simulate

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "thesis_w_pipe.yaml"
SLIP = (96.0, 102.0)
EXIT_FIX_T = 145.0  # middle of the last still window: the stream releases the exit fix then


@pytest.fixture(scope="module")
def run():
    return simulate(dataclasses.replace(load_sim_config(CONFIG), return_pass=False), seed=1).forward


@pytest.fixture(scope="module")
def batch(run):
    return graph.estimate(run)


@pytest.fixture(scope="module")
def replayed(run, tmp_path_factory):
    out = tmp_path_factory.mktemp("online")
    lives = []
    est = online.replay(run, out, progress=lives.append)
    return est, lives, out


@pytest.fixture(scope="module")
def calibrated_run():
    """Seed 1 with run.yaml stating the true k as a fresh calibration (sigma 0.2 %). With the
    simulator's default, stale calibration (2 %, 1 sigma) and the weak 5 % prior, nothing
    but the prior and the IMU's weak hold on the speed observes k before the exit fix, so
    the live along-track error grows with the distance (seed 1, k exact but sigma 5 %:
    0.87 m at the slip against 0.15 m with sigma 0.2 %)."""
    cfg = dataclasses.replace(load_sim_config(CONFIG), return_pass=False)
    cfg = dataclasses.replace(cfg, odometer=dataclasses.replace(cfg.odometer, scale_error_offset=0.0))
    run = simulate(cfg, seed=1).forward
    od = dataclasses.replace(run.config.odometer, scale_error_sigma=0.002)
    return dataclasses.replace(run, config=dataclasses.replace(run.config, odometer=od))


def _truth_at(run, frame, t):
    tt, p = truth_trajectory_enu(run, frame)
    return np.column_stack([np.interp(t, tt, p[:, i]) for i in range(3)])


def test_final_estimate_matches_batch_at_every_epoch_and_chainage(replayed, batch):
    est, _, _ = replayed
    assert est.method == "fg-isam2"
    np.testing.assert_array_equal(est.t_s, batch.t_s)
    d = np.linalg.norm(est.p_n_m - batch.p_n_m, axis=1)
    assert d.max() <= 0.01, f"max {d.max():.4f} m"
    c_on, c_b = centreline(est), centreline(batch)
    ch = np.linspace(0.0, min(c_on.chainage_m[-1], c_b.chainage_m[-1]), 300)
    for i in range(3):
        a = np.interp(ch, c_on.chainage_m, c_on.p_n_m[:, i])
        b = np.interp(ch, c_b.chainage_m, c_b.p_n_m[:, i])
        assert np.max(np.abs(a - b)) <= 0.01
    assert abs(est.calibration.scale_error - batch.calibration.scale_error) < 1e-4
    np.testing.assert_allclose(est.sigma_p_n_m, batch.sigma_p_n_m, atol=1e-3)
    np.testing.assert_array_equal(est.robust_weights.weight < 0.5, batch.robust_weights.weight < 0.5)


def test_stale_calibration_is_not_taken_for_slip_live(run, replayed):
    """run.yaml's k 4.2 % off the truth (seed 1): live, only the slip's increments are
    down-weighted (Tukey does not lock in the calibration error as slip), and they are."""
    _, lives, _ = replayed
    in_slip = np.array([SLIP[0] < x.t_s <= SLIP[1] + 1.0 for x in lives])
    weight = np.array([x.robust_weight for x in lives])
    assert abs(run.sim_truth.odometer_scale_error - run.config.odometer.scale_error) > 0.03
    assert np.all(weight[in_slip][:-1] < 0.5)
    assert np.all(weight[~in_slip] > 0.5)


def test_slip_is_rejected_live_and_does_not_drag_the_estimate(calibrated_run, tmp_path):
    run = calibrated_run
    lives = []
    est = online.replay(run, tmp_path, progress=lives.append)
    by_t = {round(x.t_s, 3): x for x in lives}
    inside = [by_t[t] for t in np.arange(SLIP[0] + 1, SLIP[1] + 1)]  # increments ending in (96, 102]
    assert all(x.robust_weight < 0.5 for x in inside)
    after = [by_t[t] for t in np.arange(SLIP[1] + 2, SLIP[1] + 9)]
    assert all(x.robust_weight > 0.9 for x in after)
    # a slip that dragged the estimate would leave it behind along the track (1.8 m were not
    # counted); before the exit fix the live heading is known to degrees only, so the
    # cross-track error grows with the distance travelled whatever the slip: test along-track
    def along(t):
        p0, p1 = _truth_at(run, est.frame, [t - 0.5, t + 0.5])
        u = (p1 - p0) / np.linalg.norm(p1 - p0)
        return float(u @ (by_t[t].p_n_m - _truth_at(run, est.frame, [t])[0]))
    before = along(SLIP[0])
    # within the slip's own duration after its end the live along-track error is back to where it was
    later = max(abs(along(t) - before) for t in np.arange(SLIP[1], SLIP[1] + (SLIP[1] - SLIP[0]) + 1))
    assert later < 0.15, f"along-track error {before:.3f} m, moved by up to {later:.3f} m"


def test_exit_fix_snaps_the_live_estimate(run, replayed):
    est, lives, _ = replayed
    pre = [x for x in lives if x.t_s < EXIT_FIX_T]
    post = [x for x in lives if x.t_s >= EXIT_FIX_T]
    assert all(x.gnss == ("entry",) for x in pre) and all(x.gnss == ("entry", "exit") for x in post)
    assert np.hypot(*pre[-1].sigma_p_n_m[:2]) > 0.5  # before: the heading is known to degrees only
    for x in post:
        e = np.linalg.norm(x.p_n_m - _truth_at(run, est.frame, [x.t_s])[0])
        assert e < 0.05 and np.all(x.sigma_p_n_m < 0.05)


def test_online_csv_one_row_per_update(replayed):
    _, lives, out = replayed
    with open(out / "online.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == ONLINE_CSV_COLUMNS
    assert len(rows) - 1 == len(lives)
    last = dict(zip(rows[0], rows[-1]))
    assert last["gnss"] == "entry+exit"
    assert float(last["t"]) == pytest.approx(lives[-1].t_s)
    assert all(float(r[rows[0].index("update_ms")]) > 0 for r in rows[1:])
    chain = [float(r[rows[0].index("chainage")]) for r in rows[1:]]
    assert chain == sorted(chain) and chain[-1] > 25.0


def test_unknown_heading_with_a_still_start_does_not_break_isam2(run, batch):
    """heading = "given", 90 deg away from the true ~60 deg; the probe still for 30 s.
    iSAM2 must run through (Cholesky's IndeterminantLinearSystem is caught; QR is the
    default); the exit fix rotates the plan onto the fixes; the final estimate is then
    within 10 cm of fg-batch (measured 6.5 cm: the live phase ran with the Earth rate
    resolved 90 deg off and some odometer increments stay rejected)."""
    true_heading = np.degrees(run.truth_trajectory.rph_rad[3000, 2])
    opts = OnlineOptions(heading="given", initial_heading_deg=float(true_heading - 90.0))
    sm = online.smoother_for(run, opts)
    est = online.run_stream(run, sm)
    assert any("relinearisation" in n for n in est.remarks)
    assert abs(np.degrees(sm._reanchored)) > 60.0  # the snap rotated the plan
    d = np.linalg.norm(est.p_n_m - batch.p_n_m, axis=1)
    assert d.max() < 0.10, f"max {d.max():.3f} m"
    e = est.p_n_m - _truth_at(run, est.frame, est.t_s)
    assert np.max(np.hypot(e[:, 0], e[:, 1])) < 0.25


class _FailsOnce:
    """An ISAM2 whose next update with new factors raises what gtsam raises for an
    indeterminate system (Cholesky), then behaves."""

    def __init__(self, real):
        self.real, self.raised = real, False

    def update(self, *args):
        if not self.raised and args and args[0].size() > 0:
            self.raised = True
            raise RuntimeError("\nIndeterminate linear system detected while working near variable\n7 (x60).\n")
        return self.real.update(*args)

    def __getattr__(self, name):
        return getattr(self.real, name)


def test_indeterminate_cholesky_update_is_retried_on_qr(run):
    """A Cholesky iSAM2 that fails mid-pull is rebuilt from its linearisation point on QR
    and the stream goes on; the final estimate is still fg-batch's. run.yaml here states
    its calibration's sigma (0.5 %): with the weak 5 % default, k is unobserved while the
    probe stands still and Cholesky already fails at the first update (then the same
    fallback runs there; the default factorisation is QR)."""
    od = dataclasses.replace(run.config.odometer, scale_error_sigma=0.005)
    run = dataclasses.replace(run, config=dataclasses.replace(run.config, odometer=od))
    batch = graph.estimate(run)
    sm = online.smoother_for(run, OnlineOptions(factorization="CHOLESKY"))
    proxies = []

    def inject(live):
        if live.keyframe == 60 and not proxies:
            proxies.append(_FailsOnce(sm.session.isam))
            sm.session.isam = proxies[0]

    est = online.run_stream(run, sm, progress=inject)
    assert proxies and proxies[0].raised
    assert sm.session.factorization == "QR"
    assert [x.keyframe for x in sm.history] == sorted({x.keyframe for x in sm.history})
    d = np.linalg.norm(est.p_n_m - batch.p_n_m, axis=1)
    assert d.max() <= 0.01, f"max {d.max():.4f} m"


def test_final_estimate_matches_batch_with_control_points_passed_while_moving():
    """Seed 2 with control points every 7 m (fixes with the time the probe passed them):
    online they are tied to their instant from the keyframe before, as fg-batch ties
    them, and the pipe factors enter in fg-batch's stages (Huber, then Tukey). Measured
    before both: 76 mm from fg-batch (nearest-keyframe fixes; 56 mm on this seed without
    control points, from the unstaged Tukey pipe factors)."""
    cfg = dataclasses.replace(load_sim_config(CONFIG), return_pass=False, control_points_every_m=7.0)
    run = simulate(cfg, seed=2).forward
    assert sum(f.t_s is not None for f in run.gnss) == 3
    est, batch = online.estimate(run), graph.estimate(run)
    np.testing.assert_array_equal(est.t_s, batch.t_s)
    d = np.linalg.norm(est.p_n_m - batch.p_n_m, axis=1)
    assert d.max() <= 0.01, f"max {d.max():.4f} m"


def test_gauss_markov_bias_model_final_matches_batch(run, tmp_path):
    """With fg.bias_model gauss-markov the online graph chains the turn-on bias T(i) =
    T(i+1) (as it chains C) and maps it back to fg-batch's single T for the final: the
    final estimate is fg-batch's with the same model, to 1 cm at every epoch."""
    go = graph.GraphOptions(bias_model="gauss-markov")
    batch_gm = graph.estimate(run, go)
    est = online.replay(run, tmp_path, graph_options=go)
    d = np.linalg.norm(est.p_n_m - batch_gm.p_n_m, axis=1)
    assert d.max() <= 0.01, f"max {d.max():.4f} m"
    assert abs(est.calibration.scale_error - batch_gm.calibration.scale_error) < 1e-4
    np.testing.assert_allclose(est.sigma_p_n_m, batch_gm.sigma_p_n_m, atol=1e-3)
