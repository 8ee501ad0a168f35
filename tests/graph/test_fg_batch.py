"""The batch smoother on simulated runs: a noiseless run is recovered, a slip is
rejected by the robust kernel, and the options reject unknown keys."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from graphmap import graph
from graphmap.errors import InputError
from graphmap.evaluate import truth_trajectory_enu
from graphmap.graph.options import GraphOptions
from graphmap.sim import load_sim_config, simulate

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "thesis_w_pipe.yaml"


def _errors(run, est):
    t, p = truth_trajectory_enu(run, est.frame)
    truth = np.column_stack([np.interp(est.t_s, t, p[:, i]) for i in range(3)])
    return est.p_n_m - truth


@pytest.fixture(scope="module")
def cfg():
    return dataclasses.replace(load_sim_config(CONFIG), return_pass=False)


def test_noiseless_run_is_recovered(cfg):
    """ideal=True: no sensor errors, only pulse quantisation. With the IMU trusted as
    noiseless (noise scales 0.01) the track is recovered to ~1 cm horizontally (the GNSS
    fixes' declared 1 cm sigma leaves the heading free at that level) and to ~1 mm in
    height (measured: 17 mm / 1.4 mm; the quantisation prior limits it, see below)."""
    run = simulate(cfg, seed=1, ideal=True).forward
    est = graph.estimate(run, GraphOptions(imu_noise_scale=0.01, bias_random_walk_scale=0.01))
    e = _errors(run, est)
    assert np.max(np.abs(e[:, 2])) < 0.003
    assert np.max(np.hypot(e[:, 0], e[:, 1])) < 0.02
    assert abs(est.calibration.scale_error - run.sim_truth.odometer_scale_error) < 0.002
    assert np.all(est.robust_weights.weight > 0.5)  # nothing to reject
    # output: IMU rate, passes through the keyframes, sigma everywhere
    assert len(est.t_s) == len(run.imu.t_s)
    assert np.all(np.isfinite(est.sigma_p_n_m)) and np.all(est.sigma_p_n_m > 0)


def test_noiseless_run_to_a_millimetre_without_the_quantisation_prior(cfg):
    """What limits the noiseless run above is the pulse quantisation: its Gaussian
    prior (sigma mpp / sqrt(12) = 12 mm per keyframe) pulls the uncounted fractions
    towards half a pulse. Made uninformative, the rest of the model (IMU, wheel
    preintegration, non-holonomic, GNSS, still factors) recovers the track to below a
    millimetre (measured 0.46 mm / 0.03 mm)."""
    run = simulate(cfg, seed=1, ideal=True).forward
    est = graph.estimate(run, GraphOptions(imu_noise_scale=0.01, bias_random_walk_scale=0.01,
                                           quantisation_prior_sigma_scale=1000.0, marginals=False))
    e = _errors(run, est)
    assert np.max(np.hypot(e[:, 0], e[:, 1])) < 0.002
    assert np.max(np.abs(e[:, 2])) < 0.0005


def test_slip_is_down_weighted(cfg):
    run = simulate(cfg, seed=2).forward
    est = graph.estimate(run)
    w = est.robust_weights
    in_slip = (w.t_s > 96.0) & (w.t_s < 102.0)
    assert in_slip.sum() == 6
    assert np.all(w.weight[in_slip] < 0.1)
    assert np.mean(w.weight[~in_slip] > 0.5) > 0.95
    e = _errors(run, est)
    assert np.max(np.hypot(e[:, 0], e[:, 1])) < 0.15  # measured 0.07 m on this seed
    assert np.max(np.abs(e[:, 2])) < 0.08
    assert abs(est.calibration.scale_error - run.sim_truth.odometer_scale_error) < 0.005


def test_no_sound_increment_is_rejected_without_a_slip(cfg):
    """Seed 10 without the slip: the quantisation guess used to carry over increments at
    2.5-4.7 sigma of the white stage (Tukey weight < 0.5 but not rejected); the final
    stage then started them ~20 sigma off and kept them rejected (3 on this seed)."""
    clean = dataclasses.replace(cfg, odometer=dataclasses.replace(cfg.odometer, slips_s=()))
    run = simulate(clean, seed=10).forward
    est = graph.estimate(run, GraphOptions(marginals=False))
    assert np.all(est.robust_weights.weight > 0.5)


def test_options_from_dict():
    o = GraphOptions.from_dict({"keyframe_interval_s": 2, "odometer_kernel": "huber"}, "x.yaml")
    assert o.keyframe_interval_s == 2.0 and o.odometer_kernel == "huber"
    with pytest.raises(InputError, match="unknown factor-graph option"):
        GraphOptions.from_dict({"keyframe_interval": 1.0}, "x.yaml")
    with pytest.raises(InputError, match="x.yaml"):
        GraphOptions.from_dict({"odometer_kernel": "cauchy"}, "x.yaml")
    with pytest.raises(InputError):
        GraphOptions.from_dict({"marginals": "yes"}, "x.yaml")
