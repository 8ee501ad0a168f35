"""The keyframe grid of the stream and the graph builder over it (``KeyframeGrid``).

Contract: owns the keyframe records - (IMU sample index, time, odometer count) per
keyframe, on the batch's grid (every ``GraphOptions.keyframe_interval_s`` of IMU
samples) - and the index of the next keyframe. Reads ``StreamBuffers``; makes
``StreamingBuilder`` s (``graphmap.online.builder``: the batch's factors, keyframe by
keyframe) over every keyframe so far from the raw samples (``make_builder``), and the
held sample block of one interval (``block``). Calls no solver. ``align_from_still``:
the alignment known before the pull starts.
"""

from __future__ import annotations

import numpy as np

from graphmap.alignment import LEVEL_SIGMA_FLOOR_RAD, Alignment, level
from graphmap.config import RunConfig
from graphmap.geodesy import LocalFrame, R_nb_from_euler
from graphmap.graph.options import GraphOptions
from graphmap.online.buffers import EPS_T, StreamBuffers
from graphmap.online.builder import StreamingBuilder
from graphmap.rundata import ImuData


def align_from_still(imu: ImuData, window: tuple[float, float], config: RunConfig, frame: LocalFrame,
                     heading_rad: float, heading_sigma_rad: float) -> Alignment:
    """Levelling and gyro bias from the first still window (as graphmap.alignment's coarse
    alignment) with a given heading: what is known before the pull starts."""
    roll, pitch, w_mean, f_mean = level(imu, window)
    R0 = R_nb_from_euler(roll, pitch, heading_rad)
    bias = w_mean - R0.T @ np.asarray(frame.earth_rate_n_rad_per_s, float)
    g = float(np.linalg.norm(f_mean))
    n_still = max(int(np.sum((imu.t_s >= window[0]) & (imu.t_s <= window[1]))), 1)
    rate = 1.0 / float(np.median(np.diff(imu.t_s)))
    m = config.imu
    level_sigma = float(np.hypot(m.accel_bias_instability_m_per_s2 / g,
                                 m.accel_noise_m_per_s2_rthz * np.sqrt(rate / n_still) / g))
    return Alignment(float(window[1]), R0, bias, max(level_sigma, LEVEL_SIGMA_FLOOR_RAD), heading_sigma_rad)


class KeyframeGrid:
    """Keyframe records of the stream; builders over them."""

    def __init__(self, config: RunConfig, frame: LocalFrame, stationary_s, buffers: StreamBuffers,
                 keyframe_interval_s: float, calibration_chain: bool):
        self.config = config
        self.frame = frame
        self.stationary_s = stationary_s
        self.buffers = buffers
        self.keyframe_interval_s = keyframe_interval_s
        self.calibration_chain = calibration_chain
        self.records: list[tuple[int, float, int]] = []  # (IMU index, time, count) per keyframe
        self.step: int | None = None  # IMU samples per keyframe
        self.next_index = 0  # IMU sample index of the next keyframe

    def due(self, t_now: float) -> int | None:
        """The IMU index of the next keyframe if its time is before ``t_now``, else None."""
        buf = self.buffers
        if len(buf) < 2:
            return None
        if self.step is None:
            self.step = max(1, int(round(self.keyframe_interval_s / buf.imu_dt())))
        idx = self.next_index
        if idx >= len(buf) or not (t_now > buf.t[idx] + EPS_T):
            return None
        return idx

    def take(self, idx: int) -> tuple[float, int]:
        """Record the keyframe at IMU sample ``idx``: (its time, the odometer count then)."""
        t_kf = self.buffers.t[idx]
        count = self.buffers.count_at(t_kf)
        self.next_index = idx + self.step
        self.records.append((idx, t_kf, count))
        return t_kf, count

    def make_builder(self, al: Alignment, graph_options: GraphOptions, p_n_m=None,
                     entry_p_n_m: np.ndarray | None = None) -> tuple[StreamingBuilder, np.ndarray]:
        """A StreamingBuilder over every keyframe so far, from the raw samples, and the
        anchor position (the entry fix's, else 0). ``p_n_m``: per keyframe, the position the
        gravity correction uses (default: the entry for the prelude; later keyframes then
        need it)."""
        buf = self.buffers
        b = StreamingBuilder(self.config, graph_options, self.frame, al, self.stationary_s, buf.imu_dt(), buf.t[0])
        b.calibration_chain = self.calibration_chain
        t_kf = np.array([r[1] for r in self.records])
        n_pre = int(np.argmin(np.abs(t_kf - al.t_s))) + 1
        prelude = self.records[:n_pre]
        # every interval's block from one holding of the samples (per sample, as b.hold of each block)
        i_first, i_last = self.records[0][0], self.records[-1][0]
        t_all, om_all, f_all = b.hold(*buf.raw(i_first, i_last))

        def block(i0: int, i1: int):
            a, c = i0 - i_first, i1 - i_first
            return t_all[a:c + 1], om_all[a:c], f_all[a:c]

        blocks = [block(a[0], c[0]) for a, c in zip(prelude[:-1], prelude[1:])]
        lever = np.asarray(self.config.gnss.lever_arm_b_m, float)
        entry = entry_p_n_m
        p_start = entry - np.asarray(al.R_nb, float) @ lever if entry is not None else np.zeros(3)
        b.start(prelude, blocks, p_start if p_n_m is None else p_n_m[0])
        p0 = entry - b.initial.R_nb[0] @ lever if entry is not None else np.zeros(3)
        b.set_anchor_position(p0)
        later = range(n_pre, len(self.records))
        if len(later):
            b.extend_many([self.records[j] for j in later],
                          [block(self.records[j - 1][0], self.records[j][0]) for j in later],
                          [p_n_m[j - 1] for j in later])
        return b, p0

    def block(self, builder: StreamingBuilder, i0: int, i1: int):
        """The samples of one interval, held as ``builder`` holds them."""
        return builder.hold(*self.buffers.raw(i0, i1))
