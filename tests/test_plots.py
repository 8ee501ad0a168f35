"""graphmap.plots helpers that are not drawing: line thinning keeps what the eye needs."""

import numpy as np

from graphmap.plots import MAX_PLOT_POINTS, thin


def test_thin_keeps_ends_and_extremes_in_order():
    rng = np.random.default_rng(3)
    n = 16001
    y1 = np.cumsum(rng.standard_normal(n))
    y2 = rng.standard_normal(n)
    y2[12345] = 40.0  # a one-sample spike must survive
    idx = thin(n, y1, y2)
    assert len(idx) <= MAX_PLOT_POINTS + 2
    assert np.all(np.diff(idx) > 0)
    assert idx[0] == 0 and idx[-1] == n - 1
    for y in (y1, y2):
        assert np.argmax(y) in idx and np.argmin(y) in idx
    assert thin(1000, y1[:1000]) == slice(None)  # short lines are drawn as they are
