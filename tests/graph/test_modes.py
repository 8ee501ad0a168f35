"""Heading-drift modes of a pass fixed at its two ends (graphmap.graph.modes): the other
tracks that meet both fixes when the heading turns by a + b t, on tracks whose modes
are known in closed form."""

from __future__ import annotations

from types import SimpleNamespace

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, V, X

from graphmap.graph import modes
from graphmap.graph.keys import turn_on_key

TURN_ON = turn_on_key(0)

SPEED_M_PER_S = 0.5


def arc_track(turn_rad: float, duration_s: float, dt_s: float = 1.0):
    """Keyframe positions and times of a constant-speed arc turning by ``turn_rad``: its
    steps are v dt e^(i psi(t_mid)), psi = turn t / T (exactly what find_modes sums)."""
    t = np.arange(0.0, duration_s + 1e-9, dt_s)
    psi_mid = turn_rad * 0.5 * (t[1:] + t[:-1]) / duration_s
    steps = SPEED_M_PER_S * dt_s * np.column_stack([np.cos(psi_mid), np.sin(psi_mid), np.zeros(len(psi_mid))])
    p = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
    return p, t, psi_mid


def test_an_arc_has_one_other_mode_its_mirror_image():
    """An arc turning by theta over T keeps its chord when turned by a = theta, b = -2 theta / T:
    the same arc bowed the other way. |chord(b)| = L |sinc((theta + b T) / 2)| has no other
    root within the search range for theta = 20 deg."""
    theta, T = np.radians(20.0), 2000.0
    p, t, _ = arc_track(theta, T)
    found = modes.find_modes(p, t, 0, len(t) - 1)
    assert len(found) == 1
    b, a = found[0]
    assert b == pytest.approx(-2.0 * theta / T, rel=1e-6)
    assert a == pytest.approx(theta, abs=1e-6)


def test_a_straight_track_has_no_other_mode():
    """Any turn of a straight track shortens its chord: the fixes pin it."""
    p, t, _ = arc_track(0.0, 500.0)
    assert modes.find_modes(p, t, 0, len(t) - 1) == []


def test_modes_beyond_the_search_range_are_not_returned():
    theta, T = np.radians(20.0), 2000.0
    p, t, _ = arc_track(theta, T)
    b_mirror = 2.0 * theta / T
    assert modes.find_modes(p, t, 0, len(t) - 1, max_bias_error_rad_per_s=0.5 * b_mirror) == []
    assert len(modes.find_modes(p, t, 0, len(t) - 1, max_bias_error_rad_per_s=1.5 * b_mirror)) == 1


def _solution(p, t, psi_mid, gyro_bias_b):
    K = len(t)
    psi = np.concatenate([[psi_mid[0]], psi_mid])  # attitude heading per keyframe (ENU yaw)
    vals = gtsam.Values()
    for k in range(K):
        R = gtsam.Rot3.Rz(float(psi[k])).compose(gtsam.Rot3.Rx(0.3))  # rolled 17 deg: body z not up
        vals.insert(X(k), gtsam.Pose3(R, p[k]))
        vals.insert(V(k), SPEED_M_PER_S * np.array([np.cos(psi[k]), np.sin(psi[k]), 0.0]))
        vals.insert(B(k), gtsam.imuBias.ConstantBias(np.array([0.01, 0.0, 0.0]), gyro_bias_b))
    return vals, psi


def test_turned_values_meet_the_fixes_keep_step_lengths_and_move_the_gyro_bias():
    theta, T = np.radians(20.0), 1000.0
    p, t, psi_mid = arc_track(theta, T)
    bias = np.array([1e-4, -2e-4, 3e-4])
    sol, psi = _solution(p, t, psi_mid, bias)
    (b, a), = modes.find_modes(p, t, 0, len(t) - 1)
    builder = SimpleNamespace(n_keyframes=len(t), t_kf_s=t, turn_on_key=TURN_ON)
    sol.insert(TURN_ON, gtsam.imuBias.ConstantBias(np.array([0.01, 0.0, 0.0]), bias))
    out, shift = modes.turned_values(builder, sol, (X, V, B), b, a, 0)
    q = np.array([out.atPose3(X(k)).translation() for k in range(len(t))])
    np.testing.assert_allclose(q[-1], p[-1], atol=1e-6)  # the exit fix is met again
    np.testing.assert_allclose(np.linalg.norm(np.diff(q, axis=0), axis=1),
                               np.linalg.norm(np.diff(p, axis=0), axis=1), atol=1e-12)
    # the mirrored arc: the chord's lateral offset changes sign, by about the arc's sagitta twice
    sagitta = SPEED_M_PER_S * T / theta * (1 - np.cos(theta / 2))
    assert shift == pytest.approx(2 * sagitta, rel=0.02)
    for k in (0, len(t) // 2, len(t) - 1):
        dpsi = a + b * (t[k] - t[0])
        R_new = out.atPose3(X(k)).rotation()
        R_expected = gtsam.Rot3.Rz(dpsi).compose(sol.atPose3(X(k)).rotation())
        np.testing.assert_allclose(R_new.matrix(), R_expected.matrix(), atol=1e-12)
        np.testing.assert_allclose(out.atVector(V(k)), gtsam.Rot3.Rz(dpsi).matrix() @ sol.atVector(V(k)),
                                   atol=1e-12)
        # the gyros now see the track turning b faster about the vertical: bias - R^T e_up b
        expected_bias = bias - R_new.matrix().T @ np.array([0.0, 0.0, 1.0]) * b
        np.testing.assert_allclose(out.atConstantBias(B(k)).gyroscope(), expected_bias, atol=1e-15)
        np.testing.assert_allclose(out.atConstantBias(B(k)).accelerometer(), [0.01, 0.0, 0.0])
    # the turn-on bias (Gauss-Markov model) moves by the keyframes' mean change
    mean_change = np.mean([out.atConstantBias(B(k)).gyroscope() - bias for k in range(len(t))], axis=0)
    np.testing.assert_allclose(out.atConstantBias(TURN_ON).gyroscope(), bias + mean_change, atol=1e-15)
    np.testing.assert_allclose(out.atConstantBias(TURN_ON).accelerometer(), [0.01, 0.0, 0.0])


def test_mode_check_weights_the_rival_by_its_likelihood():
    kept = np.zeros((3, 3))
    rival = np.array([[0.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    mode = modes.HeadingMode(-40.0, 10.0, 4.0, 101.0)
    close = modes.ModeCheck(100.0, (mode,), -1, 1.0, kept_p_n_m=kept, rival_p_n_m=rival)
    assert close.ambiguous and "AMBIGUOUS" in close.note
    w = 1.0 / (1.0 + np.exp(1.0))
    assert close.rival_weight == pytest.approx(w)
    cov = close.covariance_n_m2()
    assert cov[1, 1, 1] == pytest.approx(w * 16.0) and cov[0].max() == 0.0 and cov[1, 0, 0] == 0.0
    far = modes.ModeCheck(100.0, (modes.HeadingMode(-40.0, 10.0, 4.0, 112.0),), -1, 12.0,
                          kept_p_n_m=kept, rival_p_n_m=rival)
    assert not far.ambiguous and far.rival_weight < 1e-5 and "AMBIGUOUS" not in far.note
    equal = modes.ModeCheck(100.0, (mode,), 0, 0.0, kept_p_n_m=kept, rival_p_n_m=rival)
    assert equal.rival_weight == pytest.approx(0.5) and "kept mode 1" in equal.note
    none = modes.ModeCheck(100.0, (), -1, None)
    assert not none.ambiguous and none.covariance_n_m2() is None and "none besides" in none.note
