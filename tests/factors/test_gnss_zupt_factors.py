"""GNSS lever-arm prior and still-period factors."""

import gtsam
import numpy as np
import pytest

from graphmap.factors._so3 import exp_so3
from graphmap.factors.gnss import gnss_error_and_jacobians, gnss_factor
from graphmap.factors.zero_velocity import (
    no_motion_error,
    no_motion_factor,
    zero_velocity_error_and_jacobians,
    zero_velocity_factor,
)


@pytest.mark.parametrize("seed", range(5))
def test_gnss_jacobian_matches_numerical(seed):
    rng = np.random.default_rng(seed)
    R = exp_so3(rng.standard_normal(3))
    p = rng.standard_normal(3)
    lever = np.array([-0.272, 0.014, -0.043]) + 0.1 * rng.standard_normal(3)
    meas = rng.standard_normal(3)
    _, H = gnss_error_and_jacobians(R, p, lever, meas)
    eps = 1e-6
    cols = []
    for i in range(3):
        d = eps * np.eye(3)[i]
        cols.append((gnss_error_and_jacobians(R @ exp_so3(d), p, lever, meas)[0]
                     - gnss_error_and_jacobians(R @ exp_so3(-d), p, lever, meas)[0]) / (2 * eps))
    for i in range(3):
        d = eps * np.eye(3)[i]
        cols.append((gnss_error_and_jacobians(R, p + R @ d, lever, meas)[0]
                     - gnss_error_and_jacobians(R, p - R @ d, lever, meas)[0]) / (2 * eps))
    np.testing.assert_allclose(H, np.column_stack(cols), atol=1e-8)


def test_gnss_factor_error_and_zero_lever_equals_gps_factor():
    R = exp_so3(np.array([0.1, -0.2, 1.3]))
    p = np.array([1.0, 2.0, -0.5])
    lever = np.array([0.2, -0.1, 0.05])
    meas = np.array([1.1, 2.0, -0.4])
    values = gtsam.Values()
    values.insert(0, gtsam.Pose3(gtsam.Rot3(R), p))
    sig = np.array([0.01, 0.02, 0.03])
    f = gnss_factor(0, meas, lever, sig)
    e = p + R @ lever - meas
    assert f.error(values) == pytest.approx(0.5 * np.sum((e / sig) ** 2))
    f0 = gnss_factor(0, meas, np.zeros(3), sig)
    assert isinstance(f0, gtsam.GPSFactor)
    assert f0.error(values) == pytest.approx(0.5 * np.sum(((p - meas) / sig) ** 2))
    A, b = f.linearize(values).jacobian()
    _, H = gnss_error_and_jacobians(R, p, lever, meas)
    np.testing.assert_allclose(A, H / sig[:, None], atol=1e-12)


def test_still_factors():
    v = np.array([0.01, -0.02, 0.0])
    e, H = zero_velocity_error_and_jacobians(v)
    np.testing.assert_array_equal(e, v)
    np.testing.assert_array_equal(H, np.eye(3))
    values = gtsam.Values()
    values.insert(5, v)
    assert zero_velocity_factor(5, 0.01).error(values) == pytest.approx(0.5 * np.sum((v / 0.01) ** 2))
    T_i = gtsam.Pose3(gtsam.Rot3(exp_so3(np.array([0.0, 0.0, 0.5]))), np.array([1.0, 0.0, 0.0]))
    T_j = T_i.compose(gtsam.Pose3(gtsam.Rot3(exp_so3(np.array([1e-4, 0.0, 0.0]))), np.array([0.0, 2e-3, 0.0])))
    e6 = no_motion_error(T_i, T_j)
    np.testing.assert_allclose(e6[:3], [1e-4, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(e6[3:], [0.0, 2e-3, 0.0], atol=1e-6)  # Log's V^-1 mixes at 1e-4 x 2e-3
    values.insert(1, T_i)
    values.insert(2, T_j)
    f = no_motion_factor(1, 2, 1e-4, 1e-3)
    assert f.error(values) == pytest.approx(0.5 * (1.0 + 4.0), rel=1e-6)
