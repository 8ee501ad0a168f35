"""The forward-backward EKF's track is smooth (issue 17): no step at the update epochs,
the RTS smoother option runs with its matrices at the update epochs only."""

import dataclasses

import numpy as np
import pytest

from graphmap import ekf
from graphmap.ekf.options import EkfOptions
from graphmap.evaluate import truth_trajectory_enu
from graphmap.sim import load_sim_config, simulate


@pytest.fixture(scope="module")
def run():
    cfg = load_sim_config("configs/thesis_w_pipe.yaml")
    cfg = dataclasses.replace(cfg, odometer=dataclasses.replace(cfg.odometer, slips_s=()))
    return simulate(cfg, seed=1).forward


def _height_steps_at_updates(run, est):
    """Largest change of the height error across a whole-second update epoch, minus the
    largest change across the neighbouring samples (a step shows up only at the epochs)."""
    tt, pt = truth_trajectory_enu(run, est.frame)
    e = est.p_n_m[:, 2] - np.interp(est.t_s, tt, pt[:, 2])
    de = np.abs(np.diff(e))
    t = est.t_s[1:]
    moving = (t > 35) & (t < 125)
    at_epoch = moving & (np.abs(t - np.round(t)) < 1e-6)
    return de[at_epoch].max(), np.median(de[moving & ~at_epoch])


def test_two_filter_has_no_step_at_update_epochs(run):
    step, typical = _height_steps_at_updates(run, ekf.estimate(run, "ekf-tc-robust-fb"))
    assert step < 1e-3, (step, typical)  # measured 0.6 mm (8.9 mm without the interval corrections)


def test_without_interval_corrections_the_sawtooth_is_back(run):
    """The test that would have caught it: the filter's output holds each correction
    back to the epoch, and both passes step at the same epochs."""
    est = ekf.estimate(run, "ekf-tc-robust-fb", EkfOptions(interval_corrections=False))
    step, typical = _height_steps_at_updates(run, est)
    assert step > 5e-3 and step > 10 * typical


def test_rts_smoother_runs_and_is_continuous(run):
    est = ekf.estimate(run, "ekf-tc-robust-fb", EkfOptions(smoother="rts"))
    step, typical = _height_steps_at_updates(run, est)
    assert step < 1e-3, (step, typical)
    assert any("Rauch-Tung-Striebel" in n for n in est.notes)
    assert est.calibration is not None and np.isfinite(est.calibration.scale_error)


def test_smoother_option_from_dict():
    assert EkfOptions.from_dict({"smoother": "rts"}).smoother == "rts"
    from graphmap.errors import InputError
    with pytest.raises(InputError):
        EkfOptions.from_dict({"smoother": "kalman"})
