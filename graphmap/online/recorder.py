"""Live estimates of the stream (``LiveEstimate``, ``LiveRecorder``).

Contract: owns the history of live estimates (one per keyframe update), the live
chainage and the smoother's accumulated runtime. Reads the ``IsamSession`` (estimates
and marginals of the newest keyframes) and the ``StreamingBuilder`` (keyframe times,
odometer increments); calls ``graphmap.factors.odometer`` and
``graphmap.graph.builder.kernel_weight`` for the robust weights, as fg-batch weighs
its increments. Returns the ``LiveEstimate`` it records. It changes nothing in iSAM2.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, Q, V, X

from graphmap.factors import odometer as odo
from graphmap.graph.builder import kernel_weight
from graphmap.graph.options import GraphOptions


@dataclass(frozen=True)
class LiveEstimate:
    """The estimate of the newest keyframe right after its iSAM2 update."""

    t_s: float  # keyframe time
    keyframe: int
    chainage_m: float  # path length of the live estimates from the first keyframe
    p_n_m: np.ndarray  # (3,) IMU position, ENU
    sigma_p_n_m: np.ndarray  # (3,) marginal 1-sigma (e, n, u)
    v_n_m_per_s: np.ndarray  # (3,)
    update_time_s: float  # wall time of this keyframe: preprocessing, iSAM2 update(s), estimate, sigma
    robust_weight: float  # odometer weight of the newest increment (1 full .. 0 rejected), nan at the start
    robust_weight_min: float  # lowest weight over the last OnlineOptions.weight_window_s
    relinearized: int  # variables iSAM2 relinearised in this update
    gnss: tuple[str, ...]  # names of the GNSS fixes in the graph so far


class LiveRecorder:
    """The live estimates, chainage and runtime of one smoother."""

    def __init__(self, weight_window_s: float):
        self.weight_window_s = weight_window_s
        self.live: list[LiveEstimate] = []
        self.chainage = 0.0
        self.runtime_s = 0.0

    def record(self, session, builder, graph_options: GraphOptions, k: int, t0: float, relin: int,
               gnss: tuple[str, ...]) -> LiveEstimate:
        """The live estimate of keyframe ``k`` after an update that started at ``t0``
        (perf_counter); appended to the history."""
        est = session.estimates(self.weight_window_start(builder, k) if k > 0 else 0, k)
        pose = est.atPose3(X(k))
        R = pose.rotation().matrix()
        p = np.asarray(pose.translation(), float)
        cov = session.marginal(X(k))
        sigma = (np.sqrt(np.maximum(np.diag(R @ cov[3:, 3:] @ R.T), 0.0)) if cov is not None
                 else np.full(3, np.nan))
        v = np.asarray(est.atVector(V(k)), float)
        if k > 0 and self.live and self.live[-1].keyframe == k - 1:
            p_prev = np.asarray(est.atPose3(X(k - 1)).translation(), float)
            self.chainage += float(np.linalg.norm(p - p_prev))
        w_new, w_min = self.weights(builder, graph_options, k, est)
        dt = time.perf_counter() - t0
        self.runtime_s += dt
        live = LiveEstimate(t_s=float(builder.t_kf_list[k]), keyframe=k, chainage_m=self.chainage, p_n_m=p,
                            sigma_p_n_m=sigma, v_n_m_per_s=v, update_time_s=dt, robust_weight=w_new,
                            robust_weight_min=w_min, relinearized=int(relin), gnss=tuple(gnss))
        self.live.append(live)
        return live

    def weights(self, builder, go: GraphOptions, k: int, est: gtsam.Values) -> tuple[float, float]:
        """Robust weights of the odometer increments ending in the last weight window, at
        ``est`` (holding that window): (newest, lowest)."""
        b = builder
        if k < 1:
            return float("nan"), float("nan")
        t_kf = b.t_kf_list
        q_state = b.final_stage().quantisation == "state"
        ws = []
        i = k - 1
        q_next = est.atVector(Q(k))[0] if q_state else 0.0
        while i >= 0 and t_kf[k] - t_kf[i + 1] <= self.weight_window_s:
            pose = est.atPose3(X(i))
            z = float(b.distance_m[i])
            q_i = 0.0
            if q_state:
                q_i = est.atVector(Q(i))[0]
                z += q_next - q_i
            e, *_ = odo.distance_error_and_jacobians(pose.rotation().matrix(), est.atVector(V(i)),
                                                     est.atConstantBias(B(i)).accelerometer(),
                                                     est.atVector(b.cal_key(i)), b.pre[i], b.g_n, z)
            r = e[0] / b.distance_sigma_m[b.final_stage().quantisation][i]
            ws.append(float(kernel_weight(go.odometer_kernel, go.odometer_kernel_threshold, np.array([r]))[0]))
            q_next = q_i
            i -= 1
        return ws[0], min(ws)

    def weight_window_start(self, builder, k: int) -> int:
        """The first keyframe of the odometer increments ``weights`` looks at."""
        t_kf = builder.t_kf_list
        i = k - 1
        while i > 0 and t_kf[k] - t_kf[i] <= self.weight_window_s:
            i -= 1
        return max(i, 0)
