"""The pass calibrates its own odometer (issue 12): k is recovered whatever run.yaml
states, the prior is run.yaml's (weak by default, as tight as run.yaml says when it
states a sigma), the start value comes from the pass, and a stale calibration is
flagged with the lines to paste."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from graphmap import graph
from graphmap.calibration import STALE_SIGMAS, stated_calibration_check
from graphmap.graph.initial import initial_scale_error
from graphmap.graph.options import DEFAULT_SCALE_ERROR_SIGMA, GraphOptions
from graphmap.results import OdometerCalibration
from graphmap.sim import load_sim_config, simulate

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "thesis_w_pipe.yaml"


def _stated(run, k, sigma=None):
    od = dataclasses.replace(run.config.odometer, scale_error=float(k), scale_error_sigma=sigma)
    return dataclasses.replace(run, config=dataclasses.replace(run.config, odometer=od))


@pytest.fixture(scope="module")
def run():
    return simulate(dataclasses.replace(load_sim_config(CONFIG), return_pass=False), seed=2).forward


def test_prior_sigma_in_force():
    o = GraphOptions()
    assert o.scale_error_prior_sigma(None) == DEFAULT_SCALE_ERROR_SIGMA
    assert o.scale_error_prior_sigma(0.002) == 0.002  # run.yaml's stated sigma
    assert GraphOptions(scale_error_sigma=0.01).scale_error_prior_sigma(0.002) == 0.01  # the option wins


def test_initial_scale_error_from_the_chord_with_a_slip():
    """A straight 30 m track, 1 m per interval, the odometer reading 4 % long and frozen
    for 3 intervals (a slip): the start value is the true k (the slip is filled), not
    run.yaml's 0, and is kept within 3 sigma of the stated value."""
    n = 30
    R = np.tile(np.eye(3), (n + 1, 1, 1))
    mean_x = np.tile([1.0, 0.0, 0.0], (n, 1))
    d = np.full(n, 1.04)
    d[10:13] = 0.0  # slip
    still = np.zeros(n + 1, bool)
    p0, p1 = np.zeros(3), np.array([30.0, 0.0, 0.0])
    k = initial_scale_error(R, mean_x, d, 0.0, 0.05, still, p0, p1, 0, n)
    assert k == pytest.approx(0.04, abs=1e-9)
    assert initial_scale_error(R, mean_x, d, 0.0, 0.002, still, p0, p1, 0, n) == pytest.approx(0.006)
    assert initial_scale_error(R, mean_x, d, 0.0, 0.05, still, p0, None, 0, n) == 0.0  # no exit fix
    short = np.array([5.0, 0.0, 0.0])  # a chord below MIN_CHORD_M: run.yaml's value
    assert initial_scale_error(R[:6], mean_x[:5], d[:5], 0.01, 0.05, still[:6], p0, short, 0, 5) == 0.01


@pytest.mark.parametrize("offset", [-0.04, 0.04])
def test_k_recovered_whatever_run_yaml_states(run, offset):
    """run.yaml 4 % off the truth, default options: k within 3 sigma of the truth, the
    track as good as with run.yaml exact (measured: the same to 1 mm), the prior
    reported as run.yaml's value and the default sigma, and the calibration flagged
    stale."""
    k_true = run.sim_truth.odometer_scale_error
    exact = graph.estimate(_stated(run, k_true))
    stale = graph.estimate(_stated(run, k_true - offset))
    c = stale.calibration
    assert abs(c.scale_error - k_true) < 3 * c.scale_error_sigma
    assert c.scale_error_sigma < 0.005  # the pass, not the 5 % prior, decides
    assert c.stated_scale_error == pytest.approx(k_true - offset)
    assert c.stated_scale_error_sigma == DEFAULT_SCALE_ERROR_SIGMA
    assert np.max(np.linalg.norm(stale.p_n_m - exact.p_n_m, axis=1)) < 0.01
    chk = stated_calibration_check(c)
    assert chk.stale and abs(chk.difference_sigmas) > STALE_SIGMAS
    assert f"scale_error: {c.scale_error:.5f}" in chk.run_yaml_lines


def test_a_tight_stated_calibration_is_respected(run):
    """run.yaml stating k with sigma 1e-4 (known): the estimate stays there."""
    k_true = run.sim_truth.odometer_scale_error
    est = graph.estimate(_stated(run, k_true - 0.01, 1e-4), GraphOptions(marginals=False))
    assert est.calibration.scale_error == pytest.approx(k_true - 0.01, abs=3e-4)


def test_stated_check_consistent_and_absent():
    cal = OdometerCalibration(0.011, 0.0, 0.0, 0.001, None, None, stated_scale_error=0.013,
                              stated_scale_error_sigma=0.05)
    chk = stated_calibration_check(cal)
    assert not chk.stale and chk.difference_sigmas == pytest.approx(-2.0)
    assert stated_calibration_check(dataclasses.replace(cal, stated_scale_error=None)) is None
    assert stated_calibration_check(dataclasses.replace(cal, scale_error_sigma=None)) is None
