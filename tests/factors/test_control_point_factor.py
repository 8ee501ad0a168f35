"""Control-point factor (a fix between keyframes): Jacobians and the IMU increments."""

import gtsam
import numpy as np
import pytest

from graphmap.factors._so3 import exp_so3
from graphmap.factors.control_point import (
    control_point_error_and_jacobians,
    control_point_factor,
    imu_delta,
    imu_delta_between,
)


def test_delta_of_constant_motion_is_closed_form():
    # constant specific force along x, no rotation: dp = a tau^2 / 2
    dt = np.full(37, 0.01)
    d = imu_delta(np.zeros((37, 3)), np.tile([0.4, 0.0, 0.0], (37, 1)), dt)
    assert d.tau_s == pytest.approx(0.37)
    np.testing.assert_allclose(d.dp, [0.5 * 0.4 * 0.37 ** 2, 0, 0], atol=1e-12)
    np.testing.assert_allclose(d.dR, np.eye(3), atol=1e-15)
    # constant rate about z: dR = Rz(w tau)
    d = imu_delta(np.tile([0.0, 0.0, 0.5], (10, 1)), np.zeros((10, 3)), np.full(10, 0.02))
    np.testing.assert_allclose(d.dR, exp_so3(np.array([0.0, 0.0, 0.1])), atol=1e-12)


def test_delta_between_takes_a_partial_last_sample():
    t = np.arange(0, 2.0, 0.01)
    om = np.zeros((len(t), 3))
    f = np.tile([1.0, 0.0, 0.0], (len(t), 1))
    d = imu_delta_between(t, om, f, np.zeros(3), np.zeros(3), 100, 1.345)
    assert d.tau_s == pytest.approx(0.345)
    np.testing.assert_allclose(d.dp[0], 0.5 * 0.345 ** 2, atol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_control_point_jacobians(seed):
    rng = np.random.default_rng(seed)
    R = exp_so3(rng.standard_normal(3))
    p, v = rng.standard_normal(3), rng.standard_normal(3)
    d = imu_delta(0.3 * rng.standard_normal((40, 3)), rng.standard_normal((40, 3)), np.full(40, 0.01))
    g = np.array([0.0, 0.0, -9.79])
    lever = np.array([-0.272, 0.014, 0.043])
    meas = rng.standard_normal(3)
    e, H_pose, H_vel = control_point_error_and_jacobians(R, p, v, d, g, lever, meas)
    f = control_point_factor(1, 2, d, g, lever, meas, gtsam.noiseModel.Isotropic.Sigma(3, 0.01))
    vals = gtsam.Values()
    vals.insert(1, gtsam.Pose3(gtsam.Rot3(R), p))
    vals.insert(2, v)
    np.testing.assert_allclose(f.unwhitenedError(vals), e, atol=1e-14)
    eps = 1e-6
    cols = []
    for i in range(6):
        dx = np.zeros(6)
        dx[i] = eps
        vp, vm = gtsam.Values(vals), gtsam.Values(vals)
        vp.update(1, vals.atPose3(1).retract(dx))
        vm.update(1, vals.atPose3(1).retract(-dx))
        cols.append((f.unwhitenedError(vp) - f.unwhitenedError(vm)) / (2 * eps))
    np.testing.assert_allclose(H_pose, np.column_stack(cols), atol=1e-7)
    cols = []
    for i in range(3):
        vp, vm = gtsam.Values(vals), gtsam.Values(vals)
        vp.update(2, v + eps * np.eye(3)[i])
        vm.update(2, v - eps * np.eye(3)[i])
        cols.append((f.unwhitenedError(vp) - f.unwhitenedError(vm)) / (2 * eps))
    np.testing.assert_allclose(H_vel, np.column_stack(cols), atol=1e-7)
    A, _ = f.linearize(vals).jacobian()
    np.testing.assert_allclose(A * 0.01, np.hstack([H_pose, H_vel]), atol=1e-12)
