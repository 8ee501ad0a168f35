"""The measurement streams of one pass, as they arrive (``StreamBuffers``).

Contract: owns the raw IMU samples (time, FRD angular rate, specific force) and the
cumulative odometer counts, in arrival order. Calls nothing else in graphmap but the
``ImuData``/``OdometerData`` containers. Returns slices of the samples
(``raw``), the odometer count at an instant as the batch looks it up (``count_at``),
the IMU interval and the whole streams as run data (``imu_data``, ``odometer_data``).
It does not decide keyframes or touch the graph.
"""

from __future__ import annotations

import numpy as np

from graphmap.rundata import ImuData, OdometerData

EPS_T = 1e-9  # s: an instant "at or before" another


class StreamBuffers:
    """IMU samples and odometer counts received so far."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.omega: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.od_t: list[float] = []
        self.od_count: list[int] = []
        self._od_cursor = 0

    def __len__(self) -> int:
        return len(self.t)

    def append_imu(self, t_s: float, omega_b_rad_per_s, f_b_m_per_s2) -> None:
        """One IMU sample; raises ValueError if it is not after the previous one."""
        if self.t and t_s <= self.t[-1]:
            raise ValueError(f"IMU sample at {t_s} s is not after the previous one ({self.t[-1]} s)")
        self.t.append(float(t_s))
        self.omega.append(np.asarray(omega_b_rad_per_s, float))
        self.f.append(np.asarray(f_b_m_per_s2, float))

    def append_odometer(self, t_s: float, count: int) -> None:
        self.od_t.append(float(t_s))
        self.od_count.append(int(count))

    def imu_dt(self) -> float:
        """The IMU sampling interval (median over the first 1000 intervals)."""
        return float(np.median(np.diff(self.t[: min(len(self.t), 1001)])))

    def count_at(self, t: float) -> int:
        """The last count at or before t (the first one if none is): as the batch's lookup,
        walking forward from the previous call's (times only grow)."""
        if not self.od_count:
            return 0
        i = self._od_cursor
        while i + 1 < len(self.od_t) and self.od_t[i + 1] <= t + EPS_T:
            i += 1
        self._od_cursor = i
        return self.od_count[i]

    def raw(self, i0: int, i1: int):
        """Samples i0..i1 (inclusive): (t, omega, f) arrays."""
        return np.asarray(self.t[i0:i1 + 1]), np.asarray(self.omega[i0:i1 + 1]), np.asarray(self.f[i0:i1 + 1])

    def imu_data(self) -> ImuData:
        return ImuData(np.asarray(self.t), np.asarray(self.omega), np.asarray(self.f))

    def odometer_data(self) -> OdometerData:
        return OdometerData(np.asarray(self.od_t), np.asarray(self.od_count, np.int64))
