"""Evaluation at pipe scale (issue 20): the cross-track search is exact and linear in the
number of points (it compared every truth point with every segment block: 5 GB at 10 km)."""

import tracemalloc

import numpy as np

from graphmap.evaluate import nearest_on_polyline


def _pipe(length_m: float, seed: int = 0):
    """A truth centreline every 0.1 m and an estimate drifting off it by up to metres."""
    rng = np.random.default_rng(seed)
    s = np.arange(0.0, length_m, 0.1)
    truth = np.column_stack([s, 20.0 * np.sin(s / 50.0), 0.5 * np.sin(s / 30.0)])
    walk = np.cumsum(rng.normal(size=(len(s), 2)), axis=0) * 0.01
    est = truth + np.column_stack([walk, 0.01 * rng.normal(size=len(s))])
    return truth, est


def test_nearest_on_polyline_along_a_pipe_equals_brute_force():
    truth, est = _pipe(300.0)
    pts = truth[::10]
    a, ab = est[:-1], np.diff(est, axis=0)
    u = np.clip(np.einsum("ksi,si->ks", pts[:, None, :] - a, ab) / np.einsum("si,si->s", ab, ab), 0.0, 1.0)
    d_brute = np.min(np.linalg.norm(a + u[..., None] * ab - pts[:, None, :], axis=2), axis=1)
    d = np.linalg.norm(nearest_on_polyline(pts, est) - pts, axis=1)
    np.testing.assert_allclose(d, d_brute, atol=1e-12)


def test_nearest_on_polyline_memory_does_not_grow_with_the_pipe():
    def peak(length_m):
        truth, est = _pipe(length_m)
        tracemalloc.start()
        nearest_on_polyline(truth, est)
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return top - truth.nbytes  # the result itself is one copy of the points
    small, large = peak(500.0), peak(4000.0)
    assert large < 2.0 * small, (small, large)  # 8x the points within 2x the working memory
