"""graph.joint: the covariance of keyframe positions relative to each other (windows,
forward/backward messages, change of variables) against a dense inverse on a small
graph, and against the closed form where the absolute-frame difference cancels."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from graphmap.graph import joint as J

X = gtsam.symbol_shorthand.X
V = gtsam.symbol_shorthand.V
C = gtsam.symbol_shorthand.C


def _unit(m):
    return gtsam.noiseModel.Unit.Create(m)


def _small_linear_graph(K=13, seed=4):
    """A random linear graph shaped like a pass: pose-pose and pose-velocity-pose factors,
    a global key in some, a weak prior at the start and a factor reaching 8 keyframes
    (longer than a window of 2 x band = 6: the context must widen)."""
    rng = np.random.default_rng(seed)
    lin = gtsam.GaussianFactorGraph()
    values = gtsam.Values()
    for k in range(K):
        values.insert(X(k), gtsam.Pose3(gtsam.Rot3.Ypr(*rng.uniform(-np.pi, np.pi, 3)), rng.standard_normal(3)))
    lin.add(X(0), np.eye(6), np.zeros(6), _unit(6))  # a prior at the start
    for k in range(K - 1):
        A = rng.standard_normal((6, 6))
        lin.add(X(k), 50 * A, X(k + 1), -50 * A + rng.standard_normal((6, 6)), rng.standard_normal(6), _unit(6))
        lin.add(X(k), rng.standard_normal((3, 6)), V(k), 10 * rng.standard_normal((3, 3)),
                X(k + 1), rng.standard_normal((3, 6)), rng.standard_normal(3), _unit(3))
        if k % 3 == 0:
            lin.add(V(k), rng.standard_normal((2, 3)), C(0), rng.standard_normal((2, 2)), np.zeros(2), _unit(2))
    lin.add(X(1), rng.standard_normal((2, 6)), X(9), rng.standard_normal((2, 6)), np.zeros(2), _unit(2))
    lin.add(C(0), np.eye(2), np.zeros(2), _unit(2))
    return lin, values


def _dense_position_cov(lin, values, pose_keys):
    """Cov(p_i, p_j) in n from the dense inverse of the whole information matrix."""
    keys = sorted({int(k) for i in range(lin.size()) for k in lin.at(i).keys()})
    order = gtsam.Ordering()
    for k in keys:
        order.push_back(k)
    H = lin.hessian(order)[0]
    dims = {k: {"x": 6, "v": 3, "c": 2}[chr(gtsam.Symbol(k).chr())] for k in keys}
    off = dict(zip(keys, np.concatenate([[0], np.cumsum([dims[k] for k in keys])])[:-1]))
    S = np.linalg.inv(H)
    R = [values.atPose3(k).rotation().matrix() for k in pose_keys]
    t = [slice(off[k] + 3, off[k] + 6) for k in pose_keys]
    n = len(pose_keys)
    return lambda i, j: R[i] @ S[t[i], t[j]] @ R[j].T if i < n and j < n else None


def test_relative_covariance_equals_dense_inverse():
    K, band = 13, 3
    lin, values = _small_linear_graph(K)
    keys = [X(k) for k in range(K)]
    jc = J.relative_position_covariance(lin, values, keys, np.arange(K, dtype=float), band)
    assert jc.band == band and jc.start[0] == 0 and jc.start[-1] + jc.length[-1] == K
    cov = _dense_position_cov(lin, values, keys)
    checked = 0
    for ref in range(K):
        for i in range(ref, min(ref + band + 1, K)):
            for j in range(ref, min(ref + band + 1, K)):
                want = cov(i, j) - cov(i, ref) - cov(ref, j) + cov(ref, ref)
                got = jc.relative_cov(i, j, ref)
                np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-12 * np.abs(cov(ref, ref)).max())
                checked += 1
    assert checked > 100
    assert jc.elimination == "cholesky"
    with pytest.raises(KeyError):  # keyframes 0 and 2 x band are in no window together
        jc.relative_cov(0, 2 * band, 0)
    # any zero-sum combination of keyframes within band: its variance from the dense inverse
    rng = np.random.default_rng(1)
    kf = np.array([[k, k + 1, k + 2, k + 3, k + 1, k + 2] for k in range(K - 3)])
    g = rng.standard_normal((len(kf), 6, 3))
    g[:, -1] -= g.sum(axis=1)  # weights sum to zero: a shift of all keyframes does not change it
    var = jc.combination_variance(kf, g)
    for m in range(len(kf)):
        want = sum(g[m, a] @ cov(kf[m, a], kf[m, b]) @ g[m, b] for a in range(6) for b in range(6))
        assert var[m] == pytest.approx(want, rel=1e-7)
    assert np.isnan(jc.combination_variance(np.array([[0, 2 * band]]), np.ones((1, 2, 3)))[0])


def _tight_chain(K=30, sigma_abs_m=1e4, sigma_step_m=1e-4, sigma_rot_rad=1e-7, step_m=0.3):
    g = gtsam.NonlinearFactorGraph()
    v = gtsam.Values()
    g.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(
        np.array([1e-3, 1e-3, 1e-3, sigma_abs_m, sigma_abs_m, sigma_abs_m]))))
    step = gtsam.Pose3(gtsam.Rot3(), np.array([step_m, 0.0, 0.0]))
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_rot_rad] * 3 + [sigma_step_m] * 3))
    for k in range(K):
        v.insert(X(k), gtsam.Pose3(gtsam.Rot3(), np.array([k * step_m, 0.0, 0.0])))
        if k:
            g.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), step, noise))
    return g, v


def test_positive_where_the_absolute_frame_difference_cancels():
    # positions known to 10 km absolutely, to 0.1 mm per step relatively: the along-track
    # second difference p_{k-1} - 2 p_k + p_{k+1} = q_{k+1} - q_k of independent steps has
    # variance 2 sigma_step^2 exactly (rotation errors move the steps sideways only)
    K, s_step = 30, 1e-4
    graph, values = _tight_chain(K, sigma_step_m=s_step)
    keys = [X(k) for k in range(K)]
    jc = J.joint_position_covariance(graph, values, keys, np.arange(K, dtype=float), span_m=0.6)
    kf = np.array([[k - 1, k, k + 1] for k in range(1, K - 1)])
    ex = np.array([1.0, 0.0, 0.0])
    g = np.broadcast_to(np.stack([ex, -2 * ex, ex]), (len(kf), 3, 3))
    var = jc.combination_variance(kf, g)
    assert np.all(var > 0)
    np.testing.assert_allclose(var, 2 * s_step ** 2, rtol=1e-6)
    assert jc.elimination == "qr"  # Cholesky's window information does not resolve the 10 km here
    # the same from absolute covariances (metres^2 = 1e8) differenced, as graph/joint did
    # before: gtsam's Cholesky fails outright (as on the 1 km pipe's seed 1), or 1e-16
    # relative rounding alone is of the size of the answer (2e-8 m^2)
    try:
        m = gtsam.Marginals(graph, values)
        kv = gtsam.KeyVector()
        for k in (X(9), X(10), X(11)):
            kv.append(k)
        jm = m.jointMarginalCovariance(kv)
        w = (1.0, -2.0, 1.0)
        absolute = sum(w[a] * w[b] * jm.at(kv[a], kv[b])[3, 3] for a in range(3) for b in range(3))
        cancelled = abs(absolute - 2 * s_step ** 2) > 0.1 * 2 * s_step ** 2
    except RuntimeError:
        cancelled = True
    assert cancelled  # the setting is one where the absolute-frame difference fails


def test_cholesky_and_qr_agree_on_a_moderate_chain():
    # 10 m absolute, 1 mm per step: both eliminations resolve it and agree
    K = 30
    graph, values = _tight_chain(K, sigma_abs_m=10.0, sigma_step_m=1e-3, sigma_rot_rad=1e-4)
    keys = [X(k) for k in range(K)]
    lin = graph.linearize(values)
    a = J.relative_position_covariance(lin, values, keys, np.arange(K, dtype=float), 4)
    b = J._relative(lin, values, keys, np.arange(K, dtype=float), 4, qr=True)
    assert (a.elimination, b.elimination) == ("cholesky", "qr")
    np.testing.assert_allclose(a.sqrt_cov_m @ np.swapaxes(a.sqrt_cov_m, 1, 2),
                               b.sqrt_cov_m @ np.swapaxes(b.sqrt_cov_m, 1, 2), rtol=1e-6, atol=1e-14)
