"""Joint posterior of neighbouring keyframe positions, for bend radius and strain.

Curvature over a span is a difference of neighbouring positions; their errors are
strongly correlated (the IMU ties them together), so the independent per-point
sigmas overstate its noise many times. This module returns, from the final graph,
``Cov(p_i, p_j)`` for every pair of keyframes at most ``band`` apart
(``graphmap.results.JointPositionCovariance``), with ``band`` chosen so that the
curvature span (``run.yaml pipe.curvature_span_m``) plus a keyframe either side fits.

Cost: one linearisation of the graph (after ``prepare``, so that no CustomFactor
callback copies the Values: GTSAM_NOTES), one elimination (``gtsam.Marginals``), and a
``jointMarginalCovariance`` of 2 x band keyframes every band keyframes (each pair at
most band apart lies in one window): linear in the number of keyframes.
Pose3 marginals are in the body frame (tangent [rot, trans], right perturbation):
the translation blocks are rotated into ``n`` with ``R_i Sigma_ij R_j^T``.
"""

from __future__ import annotations

import logging
from typing import Callable

import gtsam
import numpy as np

from graphmap.results import JointPositionCovariance

log = logging.getLogger(__name__)

MAX_BAND = 120  # keyframes; a longer still period inside a span leaves that span without sigma
SPAN_MARGIN = 1.25  # the band covers this many curvature spans (chainage of the keyframe track)


def band_for_span(p_kf_n_m: np.ndarray, span_m: float, max_band: int = MAX_BAND) -> int:
    """Keyframes needed so that every window of ``SPAN_MARGIN x span_m`` of the track's arc
    length, plus the keyframe either side, lies within ``band`` keyframes (at most
    ``max_band``)."""
    p = np.asarray(p_kf_n_m, float)
    if len(p) < 2:
        return 0
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    # a chainage is bracketed by the keyframes either side of it: inside a still period only
    # the last still keyframe can be a lower bracket, so the others do not widen the band
    # (the 30 s still start made it 47 instead of ~15 on the reference run)
    lower = np.flatnonzero(np.diff(s) > 0.01)  # moving: > 1 cm per keyframe (still jitter is < 4 mm)
    if not len(lower):
        return 1
    j = np.searchsorted(s, s[lower] + SPAN_MARGIN * span_m, side="right")  # first keyframe beyond the window
    end = int(np.searchsorted(s, s[-1] - 0.01, side="left"))  # the first keyframe at the end's chainage
    need = int(np.max(np.minimum(j, end) - lower)) + 2
    return int(min(max(need, 1), max_band, len(p) - 1))


def joint_position_covariance(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, pose_keys, t_kf_s,
                              span_m: float, prepare: Callable[[gtsam.Values], None] | None = None,
                              max_band: int = MAX_BAND) -> JointPositionCovariance:
    """Banded joint covariance of the positions of ``pose_keys`` (in time order) at the
    solution ``values`` of ``graph`` (robust factors at their final weights)."""
    K = len(pose_keys)
    R = np.array([values.atPose3(k).rotation().matrix() for k in pose_keys])
    p = np.array([values.atPose3(k).translation() for k in pose_keys])
    band = band_for_span(p, span_m, max_band)
    cov = np.zeros((K, band + 1, 3, 3))
    if prepare is not None:
        prepare(values)
    marginals = gtsam.Marginals(graph.linearize(values), values)
    step = max(band, 1)
    for start in range(0, K, step):
        idx = list(range(start, min(start + 2 * step, K)))
        kv = gtsam.KeyVector()
        for i in idx:
            kv.append(int(pose_keys[i]))
        jm = marginals.jointMarginalCovariance(kv)
        for a, i in enumerate(idx):
            for j in idx[a:]:
                d = j - i
                if d > band:
                    break
                block = jm.at(int(pose_keys[i]), int(pose_keys[j]))[3:, 3:]
                cov[i, d] = R[i] @ block @ R[j].T
    return JointPositionCovariance(t_s=np.asarray(t_kf_s, float), p_n_m=p, cov_m2=cov)


def keyframe_joint(graph, values, pose_keys, builder, prepare, notes: list[str]) -> JointPositionCovariance | None:
    """The hook of ``graphmap.graph.trajectory_from_solution``: the joint covariance over
    the run's ``pipe.curvature_span_m``, or None (with a note) when it fails."""
    try:
        return joint_position_covariance(graph, values, pose_keys, builder.t_kf_s,
                                         builder.run.config.pipe.curvature_span_m,
                                         prepare=prepare or builder.prepare)
    except RuntimeError as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        notes.append(f"joint position covariance failed ({msg}): bend radius without sigma")
        return None
