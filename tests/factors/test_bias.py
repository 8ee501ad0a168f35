"""The Gauss-Markov bias process (graphmap.factors.bias) against closed forms."""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, T

from graphmap.factors import bias as bf

MODEL = bf.GaussMarkovBias.from_instability(4e-4, 8.7e-5, 100.0)


def _bias(a, g):
    return gtsam.imuBias.ConstantBias(np.full(3, a), np.full(3, g))


def test_step_is_the_exact_discretisation():
    phi, sigma = MODEL.step(50.0)
    assert phi == np.exp(-0.5)
    np.testing.assert_allclose(sigma, MODEL.sigma_b * np.sqrt(1.0 - np.exp(-1.0)), rtol=1e-15)
    # short intervals: the random walk of density s sqrt(2 / tau)
    _, sigma = MODEL.step(1e-3)
    np.testing.assert_allclose(sigma, MODEL.sigma_b * np.sqrt(2.0 / 100.0 * 1e-3), rtol=1e-5)


def test_step_factor_error_is_the_whitened_innovation():
    f = bf.step_factor(B(0), B(1), T(0), MODEL, 10.0)
    phi, sigma = MODEL.step(10.0)
    v = gtsam.Values()
    v.insert(B(0), _bias(1e-3, 2e-4))
    v.insert(B(1), _bias(2e-3, -1e-4))
    v.insert(T(0), _bias(5e-4, 1e-4))
    w = (np.r_[np.full(3, 2e-3), np.full(3, -1e-4)] - phi * np.r_[np.full(3, 1e-3), np.full(3, 2e-4)]
         - (1 - phi) * np.r_[np.full(3, 5e-4), np.full(3, 1e-4)])
    np.testing.assert_allclose(f.error(v), 0.5 * np.sum((w / sigma) ** 2), rtol=1e-12)
    # a bias that sits at the turn-on value costs nothing
    v.update(B(0), _bias(5e-4, 1e-4))
    v.update(B(1), _bias(5e-4, 1e-4))
    assert f.error(v) < 1e-20


def test_chain_marginal_is_the_stationary_gauss_markov():
    """A chain of steps with the start factor and a fixed turn-on: the marginal of b_k is
    N(c, s^2) at every k, and b_i, b_j correlate as exp(-|t_j - t_i| / tau)."""
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    c = _bias(0.0, 0.0)
    g.add(gtsam.PriorFactorConstantBias(T(0), c, gtsam.noiseModel.Isotropic.Sigma(6, 1e-9)))
    v.insert(T(0), c)
    g.add(bf.start_factor(B(0), T(0), MODEL))
    v.insert(B(0), c)
    dt = [3.0, 7.0, 20.0, 70.0]
    for k, d in enumerate(dt):
        g.add(bf.step_factor(B(k), B(k + 1), T(0), MODEL, d))
        v.insert(B(k + 1), c)
    marg = gtsam.Marginals(g, v)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    for k in range(len(t)):
        np.testing.assert_allclose(np.diag(marg.marginalCovariance(B(k))), MODEL.sigma_b ** 2, rtol=1e-6)
    keys = gtsam.KeyVector([B(0), B(len(dt))])
    joint = marg.jointMarginalCovariance(keys).fullMatrix()
    rho = joint[2, 8] / np.sqrt(joint[2, 2] * joint[8, 8])  # accelerometer z of b_0 and of b_4
    np.testing.assert_allclose(rho, np.exp(-t[-1] / MODEL.tau_s), rtol=1e-6)
