"""The forward-backward EKF's track is smooth (issue 17): no step at the update epochs,
the RTS smoother option runs with its matrices at the update epochs only."""


import numpy as np
import pytest

from graphmap import ekf
from graphmap.ekf.options import EkfOptions
from graphmap.evaluate import centreline, metrics, truth_trajectory_enu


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


@pytest.fixture(scope="module")
def fb(run):
    return ekf.estimate(run, "ekf-tc-robust-fb")


def test_two_filter_has_no_step_at_update_epochs(run, fb):
    step, typical = _height_steps_at_updates(run, fb)
    assert step < 1e-3, (step, typical)  # measured 0.2 mm (8.9 mm without the interval corrections)


def _still_chainage_m(run, est):
    """Centreline chainage gained between points where the truth moves < 1 mm."""
    cl = centreline(est)
    tt, pt = truth_trajectory_enu(run, est.frame)
    truth = np.column_stack([np.interp(cl.t_s, tt, pt[:, j]) for j in range(3)])
    still = np.linalg.norm(np.diff(truth, axis=0), axis=1) < 1e-3
    return float(np.diff(cl.chainage_m)[still].sum())


def test_two_filter_centreline_has_the_pipe_length(run, fb):
    """Issue 17: within 0.3 % of the 30 m pipe. Measured +0.05 %; +1.83 % when the fused
    correction was interpolated linearly between the update epochs over passes whose own
    corrections were spread by a cubic (the two shapes' difference stayed in the track)."""
    length = centreline(fb).length_m
    pipe = metrics(fb, run).pipe_length_m
    assert abs(length - pipe) < 0.003 * pipe, (length, pipe)


def test_two_filter_stands_still_where_the_probe_does(run, fb):
    """The cause of the +1.8 %: in the exit window the forward pass's exit fix (1.7 m)
    left a 0.14 m swing in the fused track, 0.48 m of path while the probe stood still.
    Measured 0 mm of centreline chainage there (0.46 m before)."""
    assert _still_chainage_m(run, fb) < 0.01


def test_filter_corrections_are_spread_over_their_interval(run):
    """The causal variants with interval_corrections (default): an odometer update's
    correction is spread over its interval instead of stepping the track at the epoch
    (without: its error steps 43 mm at the median epoch on ekf-tc, and the centreline is
    +24 % long against +17 % with; the rest is the unknown odometer scale error and the
    exit fix's correction, which a causal filter cannot spread)."""
    for options, bound in ((EkfOptions(), 1e-3), (EkfOptions(interval_corrections=False), 1e-2)):
        est = ekf.estimate(run, "ekf-tc", options)
        tt, pt = truth_trajectory_enu(run, est.frame)
        e = est.p_n_m - np.column_stack([np.interp(est.t_s, tt, pt[:, j]) for j in range(3)])
        de = np.linalg.norm(np.diff(e, axis=0), axis=1)
        t = est.t_s[1:]
        at_epoch = (t > 35) & (t < 125) & (np.abs(t - np.round(t)) < 1e-6)
        if bound < 1e-2:
            assert np.median(de[at_epoch]) < bound, np.median(de[at_epoch])
        else:
            assert np.median(de[at_epoch]) > bound, np.median(de[at_epoch])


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
