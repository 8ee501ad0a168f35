"""Two passes in one graph (graphmap.graph.twoway): association by chainage and
proximity, and the fused centreline on the simulated W pipe."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from graphmap import graph
from graphmap.evaluate import truth_trajectory_enu
from graphmap.graph.options import GraphOptions
from graphmap.graph.pipefactors import PassTrack
from graphmap.graph.twoway import KEY_OFFSET_B, associate, estimate_two_way
from graphmap.sim import load_sim_config, simulate

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "thesis_w_pipe.yaml"


def _track(p_kf):
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p_kf, axis=0), axis=1))])
    R = np.broadcast_to(np.eye(3), (len(p_kf), 3, 3))
    return PassTrack(np.arange(len(p_kf), dtype=float), p_kf, R, s, np.arange(len(p_kf), dtype=float), p_kf, R, s,
                     np.array([1.0, 0.0, 0.0]))


def _line(n, step, offset_y=0.0, reverse=False):
    x = np.arange(n) * step
    p = np.column_stack([x, np.full(n, offset_y), np.zeros(n)])
    return p[::-1].copy() if reverse else p


@pytest.mark.parametrize("offset, expect_used", [(0.02, True), (0.5, False)])
def test_association_by_chainage_and_gate(offset, expect_used):
    a = _track(_line(31, 0.3))  # 9 m along x
    b = _track(_line(29, 9.0 / 28, offset_y=offset, reverse=True))  # back along it, 2 cm or 0.5 m aside
    La, Lb = a.s_kf_m[-1], b.s_kf_m[-1]
    g, used, gated = associate(b, lambda k: 10_000 + k, a, lambda k: k, lambda s: La - s * La / Lb,
                               GraphOptions())
    if expect_used:
        assert used >= 26 and gated == 0 and g.size() == used
    else:
        assert used == 0 and gated >= 26 and g.size() == 0


def test_association_skips_the_other_tracks_bends():
    # A turns by 30 deg at x = 4.5 m: B's keyframes there are not put on its chords
    n = 31
    x = np.arange(n) * 0.3
    y = np.where(x > 4.5, (x - 4.5) * np.tan(np.radians(30.0)), 0.0)
    pa = np.column_stack([x, y, np.zeros(n)])
    a = _track(pa)
    b = _track(pa[::-1] + np.array([0.0, 0.003, 0.0]))
    g, used, gated = associate(b, lambda k: 10_000 + k, a, lambda k: k, lambda s: a.s_kf_m[-1] - s,
                               GraphOptions())
    assert 1 <= gated <= 4
    assert used == len(pa) - 2 - gated  # the ends have no bracketing chord beyond them


def test_two_way_fuses_both_passes_into_one_centreline():
    cfg = load_sim_config(CONFIG)
    sim = simulate(cfg, seed=2)
    a, b = (dataclasses.replace(r, config=dataclasses.replace(r.config, pipe_section_m=6.0))
            for r in (sim.forward, sim.backward))
    o = GraphOptions(straight_sections=False, joints=False)
    single = graph.estimate(a, o)
    est = estimate_two_way(a, b, o)
    assert est.method == "fg-batch-two-way"
    np.testing.assert_array_equal(est.t_s, single.t_s)  # pass A's time base: one centreline
    notes = "\n".join(est.notes)
    assert "two-way association 2:" in notes
    n_ab = int(notes.split("association 2: ")[1].split(" A keyframes")[0])
    assert n_ab > 60
    # more information: smaller sigmas, and errors that stay consistent with them
    sig1 = np.median(np.hypot(single.sigma_p_n_m[:, 0], single.sigma_p_n_m[:, 1]))
    sig2 = np.median(np.hypot(est.sigma_p_n_m[:, 0], est.sigma_p_n_m[:, 1]))
    assert sig2 < 0.85 * sig1
    t, p = truth_trajectory_enu(a, est.frame)
    e = est.p_n_m - np.column_stack([np.interp(est.t_s, t, p[:, i]) for i in range(3)])
    z = np.sqrt(np.mean((e / est.sigma_p_n_m) ** 2))
    assert 0.5 < z < 1.5
    e1 = single.p_n_m - np.column_stack([np.interp(single.t_s, t, p[:, i]) for i in range(3)])
    # measured on this seed: max horizontal 0.059 -> 0.038 m, vertical 0.050 -> 0.030 m; sigma_h 0.036 -> 0.027 m
    assert np.max(np.hypot(e[:, 0], e[:, 1])) < np.max(np.hypot(e1[:, 0], e1[:, 1]))
    assert np.max(np.abs(e[:, 2])) < np.max(np.abs(e1[:, 2]))
    assert KEY_OFFSET_B > 10 * len(b.imu.t_s) / 100  # pass B's keys cannot collide with A's
