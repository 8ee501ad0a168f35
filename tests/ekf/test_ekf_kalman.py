"""Kalman primitives, IGG weights, options."""

import numpy as np
import pytest

from graphmap.ekf.kalman import igg_weight, predict_covariance, update
from graphmap.ekf.options import EkfOptions
from graphmap.errors import InputError


def test_igg_weight_in_its_three_regimes():
    k0, k1 = 3.5, 8.0
    np.testing.assert_array_equal(igg_weight([0.0, -1.0, 3.5, -3.5], k0, k1), 1.0)
    v = 5.0
    np.testing.assert_allclose(igg_weight(v, k0, k1), k0 / v * ((k1 - v) / (k1 - k0)) ** 2)
    np.testing.assert_allclose(igg_weight(-v, k0, k1, exponent=1.0), k0 / v * (k1 - v) / (k1 - k0))
    np.testing.assert_array_equal(igg_weight([8.01, -20.0, 1e9], k0, k1), 0.0)
    # continuous at k0 and k1, decreasing in between
    w = igg_weight(np.linspace(k0, k1, 50), k0, k1)
    assert w[0] == pytest.approx(1.0) and w[-1] == pytest.approx(0.0)
    assert np.all(np.diff(w) < 0)


def test_update_matches_the_textbook_gain_and_joseph_form():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(5, 5))
    P = A @ A.T + np.eye(5)
    H = rng.normal(size=(2, 5))
    R = np.array([0.3, 0.7])
    r = np.array([0.4, -0.2])
    u = update(P, H, r, R)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + np.diag(R))
    np.testing.assert_allclose(u.dx, K @ r, atol=1e-12)
    np.testing.assert_allclose(u.P, (np.eye(5) - K @ H) @ P, atol=1e-12)
    np.testing.assert_allclose(u.standardised_residual, r / np.sqrt(np.diag(H @ P @ H.T) + R))


def test_robust_weights_inflate_and_drop_components():
    P = np.diag([1.0, 1.0])
    H = np.eye(2)
    r = np.array([1.0, 1.0])
    R = np.array([1.0, 1.0])
    half = update(P, H, r, R, weight=np.array([0.5, 1.0]))
    np.testing.assert_allclose(half.dx, [1.0 / 3.0, 0.5])  # variance 1 / 0.5 = 2
    dropped = update(P, H, r, R, weight=np.array([0.0, 1.0]))
    np.testing.assert_allclose(dropped.dx, [0.0, 0.5])
    np.testing.assert_allclose(dropped.P, np.diag([1.0, 0.5]))
    none = update(P, H, r, R, weight=np.zeros(2))
    np.testing.assert_array_equal(none.dx, 0.0)


def test_predict_covariance():
    phi = np.array([[1.0, 1.0], [0.0, 1.0]])
    P = predict_covariance(np.eye(2), phi, np.diag([0.0, 0.1]))
    np.testing.assert_allclose(P, [[2.0, 1.0], [1.0, 1.1]])


def test_options_defaults_are_the_thesis_tuning_and_keys_carry_units():
    o = EkfOptions()
    assert o.update_interval_s == 1.0 and o.igg_k0 == 3.5 and o.igg_k1 == 8.0
    assert o.initial_level_sigma_rad == pytest.approx(np.radians(0.5))
    assert o.gyro_bias_sigma_rad_per_s == pytest.approx(np.radians(18.0) / 3600.0)
    assert o.mount_sigma_rad == pytest.approx(np.radians(1.0))
    o2 = EkfOptions.from_dict({"initial_heading_sigma_deg": 10, "gyro_bias_sigma_deg_per_h": 36,
                               "update_interval_s": 0.5}, "x.yaml")
    assert o2.initial_heading_sigma_rad == pytest.approx(np.radians(10.0))
    assert o2.gyro_bias_sigma_rad_per_s == pytest.approx(np.radians(36.0) / 3600.0)
    assert o2.update_interval_s == 0.5
    with pytest.raises(InputError, match="x.yaml.*unknown EKF option.*initial_heading_sigma_rad"):
        EkfOptions.from_dict({"initial_heading_sigma_rad": 0.1}, "x.yaml")
    with pytest.raises(InputError, match="igg_k1"):
        EkfOptions.from_dict({"igg_k1": 2.0}, "x.yaml")
    with pytest.raises(InputError, match="must be a number"):
        EkfOptions.from_dict({"igg_k0": "3"}, "x.yaml")


def test_options_boolean_and_integer_keys():
    o = EkfOptions.from_dict({"nhc_at_wheel": True, "igg_reacquire_after": 5, "frozen_count_is_slip": False,
                              "initial_heading_sigma_deg": None}, "x.yaml")
    assert o.nhc_at_wheel and o.igg_reacquire_after == 5 and not o.frozen_count_is_slip
    assert o.initial_heading_sigma_rad is None
    with pytest.raises(InputError, match="true or false"):
        EkfOptions.from_dict({"nhc_at_wheel": 1}, "x.yaml")
    with pytest.raises(InputError, match="integer"):
        EkfOptions.from_dict({"igg_reacquire_after": 2.5}, "x.yaml")
    with pytest.raises(InputError, match="igg_reacquire_after"):
        EkfOptions.from_dict({"igg_reacquire_after": 0}, "x.yaml")


def test_scale_error_sigma_option_run_yaml_and_default():
    """The tightly coupled variants' initial sigma of k: the option, else run.yaml's
    odometer.scale_error_sigma, else the factor graph's weakly informative default."""
    from graphmap.ekf.options import DEFAULT_SCALE_ERROR_SIGMA
    from graphmap.graph.options import DEFAULT_SCALE_ERROR_SIGMA as GRAPH_DEFAULT
    assert DEFAULT_SCALE_ERROR_SIGMA == GRAPH_DEFAULT == 0.05
    o = EkfOptions()
    assert o.scale_error_sigma is None and o.odometer_quantisation_state
    assert o.scale_error_prior_sigma(None) == 0.05 and o.scale_error_prior_sigma(0.004) == 0.004
    o2 = EkfOptions.from_dict({"scale_error_sigma": 0.02, "odometer_quantisation_state": False}, "x.yaml")
    assert o2.scale_error_prior_sigma(0.004) == 0.02 and not o2.odometer_quantisation_state
    assert EkfOptions.from_dict({"scale_error_sigma": None}).scale_error_sigma is None
    with pytest.raises(InputError, match="scale_error_sigma"):
        EkfOptions.from_dict({"scale_error_sigma": 0.0}, "x.yaml")
