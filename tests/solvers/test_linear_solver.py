"""The LM driver's linear solve: partial elimination with the global keys last
(linear cost on a chain), QR where Cholesky fails, and the chronological ordering."""

import gtsam
import numpy as np

from graphmap.graph.ordering import chronological_ordering
from graphmap.solvers.lm import LinearSolver, global_keys

G = 10 ** 7


def _chain(n, rng):
    g = gtsam.GaussianFactorGraph()
    m6 = gtsam.noiseModel.Unit.Create(6)
    for k in range(n):
        g.push_back(gtsam.JacobianFactor(k, np.eye(6), rng.normal(size=6), m6))
        if k:
            g.push_back(gtsam.JacobianFactor(k - 1, rng.normal(size=(6, 6)), k, rng.normal(size=(6, 6)), G,
                                             rng.normal(size=(6, 3)), rng.normal(size=6), m6))
    g.push_back(gtsam.JacobianFactor(G, np.eye(3), np.zeros(3), gtsam.noiseModel.Unit.Create(3)))
    return g


def _order(n, with_global=True):
    o = gtsam.Ordering()
    for k in range(n):
        o.push_back(k)
    if with_global:
        o.push_back(G)
    return o


def test_partial_elimination_equals_full_solve():
    g = _chain(300, np.random.default_rng(0))
    assert global_keys(g, list(range(300)) + [G]) == [G]
    full = g.optimize(_order(300))
    part = LinearSolver(_order(300), [G]).solve(g)
    for k in (0, 150, 299, G):
        np.testing.assert_allclose(part.at(k), full.at(k), atol=1e-10)


def test_partial_elimination_is_linear_in_length():
    """No fill-in: with the global key eliminated last, every conditional of the chain keeps
    the same few parents (the next variable and the global key) however long the chain, so
    the Bayes net's size and the work per variable are constant (counted, not timed)."""
    rng = np.random.default_rng(1)
    shapes = []
    for n in (1000, 8000):
        bn = LinearSolver(_order(n), [G]).bayes_net(_chain(n, rng))
        assert bn.size() == n + 1
        keys = [len(bn.at(i).keys()) for i in range(bn.size())]
        entries = sum(bn.at(i).R().size + bn.at(i).S().size for i in range(bn.size()))
        shapes.append((max(keys), entries / n))
    assert shapes[0][0] == shapes[1][0] == 3  # k, k+1 and G: no separator grows
    assert abs(shapes[1][1] - shapes[0][1]) < 1.0  # entries per variable: the same (a dense tail would grow)


def test_qr_fallback_when_cholesky_fails():
    # a variable with a zero-information direction: Cholesky is indeterminate, QR gives the
    # minimum-norm-free least-squares answer in the determined directions
    g = gtsam.GaussianFactorGraph()
    g.push_back(gtsam.JacobianFactor(0, np.array([[1.0, 0.0], [0.0, 1e-9]]), np.array([1.0, 0.0]),
                                     gtsam.noiseModel.Unit.Create(2)))
    o = gtsam.Ordering()
    o.push_back(0)
    s = LinearSolver(o, [])
    d = s.solve(g)
    assert abs(d.at(0)[0] - 1.0) < 1e-9


def test_chronological_ordering():
    from gtsam.symbol_shorthand import C, V, X
    v = gtsam.Values()
    for k in range(3):
        v.insert(X(k), gtsam.Pose3())
        v.insert(V(k), np.zeros(3))
    v.insert(C(0), np.zeros(3))
    o = chronological_ordering((X, V), 3, v, [C(0)])
    assert [int(o.at(i)) for i in range(o.size())] == [X(0), V(0), X(1), V(1), X(2), V(2), C(0)]
