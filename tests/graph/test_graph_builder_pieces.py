"""Builder pieces: keyframe spacing, IMU sample hold, kernel weights, attitude chain."""

import numpy as np

from graphmap.factors._so3 import exp_so3
from graphmap.graph.builder import hold_samples, kernel_weight, keyframe_indices, stillness
from graphmap.graph.initial import chain_attitudes


def test_keyframe_indices():
    t = np.arange(1001) * 0.01
    idx = keyframe_indices(t, 1.0)
    assert idx[0] == 0 and idx[-1] == 1000 and np.all(np.diff(idx) == 100)
    idx = keyframe_indices(np.arange(1031) * 0.01, 1.0)  # a 0.3 s remainder is merged
    assert idx[-1] == 1030 and np.diff(idx)[-1] == 130


def test_hold_instant_is_second_order():
    """A constant rotation rate and constant body specific force: held values equal them,
    except f turned by half a sub-step."""
    t = np.arange(5) * 0.01
    om = np.tile([0.0, 0.0, 0.5], (5, 1))
    f = np.tile([1.0, 0.0, 0.0], (5, 1))
    om_h, f_h = hold_samples(t, om, f, "instant", np.zeros(3))
    np.testing.assert_allclose(om_h, om)
    np.testing.assert_allclose(f_h[0], exp_so3(np.array([0, 0, 0.5 * 0.5 * 0.01])) @ f[0])


def test_kernel_weights():
    r = np.array([0.0, 1.0, 5.0])
    np.testing.assert_allclose(kernel_weight("tukey", 4.685, r), [1.0, (1 - (1 / 4.685) ** 2) ** 2, 0.0])
    np.testing.assert_allclose(kernel_weight("huber", 1.345, r), [1.0, 1.0, 1.345 / 5.0])
    np.testing.assert_allclose(kernel_weight("none", 1.0, r), 1.0)


def test_stillness_and_chain():
    s = stillness(np.arange(10.0), [(0.0, 3.0), (7.0, 9.0)], 0.5)
    np.testing.assert_array_equal(s, [-1, 0, 0, -1, -1, -1, -1, -1, 1, -1])
    dR = np.array([exp_so3(np.array([0.0, 0.0, 0.1]))] * 4)
    R = chain_attitudes(np.eye(3), 2, dR)
    np.testing.assert_allclose(R[4], exp_so3(np.array([0, 0, 0.2])), atol=1e-12)
    np.testing.assert_allclose(R[0], exp_so3(np.array([0, 0, -0.2])), atol=1e-12)
