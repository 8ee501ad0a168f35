"""Plausibility of a loaded run, before any solve.

``graphmap.io`` checks the *form* of a run directory (every cell a finite number,
times strictly increasing, counts integer and never decreasing, known columns and
keys). This module checks that the numbers are *physically plausible* for one
survey pass: a MEMS IMU of 10-1000+ Hz and a wheel odometer on a probe pulled
through a pipe (or a car: the real test logs), GNSS fixes at both ends.
``graphmap.io.load_run`` calls ``check_run`` last; an error stops the load, the
warnings are logged (logger ``graphmap.plausibility``) and kept on the run
(``Run.findings``, a tuple of ``Finding``) so later stages can show them.

Every finding names the file, the 1-based line where there is one (CSV: header =
line 1, data row i = line i + 2; run.yaml: the line of the key) and says what was
found and what was expected. Errors are ``graphmap.errors.InputError`` (exit 2).

The checks, in order; E = error, W = warning, R = repaired (and a warning)
--------------------------------------------------------------------------------
imu.csv times
  * E  non-finite value (NaN/inf; the reader already rejects them in files).
  * E  time units: the median interval must be 0.0002-0.1 s (a 10-5000 Hz IMU).
       Outside, the message guesses the unit (a median of 10 is milliseconds,
       10 000 microseconds, 1e7 nanoseconds). A millisecond log read as seconds
       would make 1000x as many keyframes (one a second): the solver's runaway.
  * E  clock jump: one step longer than ``clock_jump_s`` (60 s), in imu.csv or
       odometer.csv. Across it the estimator would make a keyframe a second.
  * E  gap while moving: an IMU interval longer than ``gap_s`` (0.5 s, or 5
       median intervals if longer) while the probe moves (the odometer counts
       >= 2 pulses across it, or the IMU is not still on both sides): inertial
       navigation cannot bridge missing motion.
  * W  the same gap while still (nothing happens there; a keyframe-free hold).
  * W  irregular rate: more than 1 % of the intervals outside 0.5-1.5x the median.
  (Repeated and backward times are errors of the reader, ``graphmap.io``.)

imu.csv values (checked per column, in the file's sensor axes)
  * E  gyro and accelerometer columns swapped: the median |wx..wz| near g
       (0.5-1.5 g) and the median |fx..fz| below 0.5 g.
  * E  accelerometer units: the median |f| must be within 0.7-1.3 g (a probe or
       a car is never in free fall; g or mg units give 1 or 9807).
  * R  an isolated spike: at most ``spike_max_samples`` (3) consecutive samples of
       one column beyond the physical limit (|w| > ``gyro_limit_rad_per_s`` = 10
       rad/s, 573 deg/s: more than a pulled probe or a car turns, and a MEMS
       gyro's +-2000 deg/s range at most; |f| > ``accel_limit_m_per_s2`` = 16 g, the
       largest MEMS range) AND more than ``spike_sigma`` (10) robust sigmas
       (1.4826 MAD of the 50 neighbours) away from its neighbours' median. Such a
       value is not a measurement (a transmission or logger fault: 1e9, 50 rad/s);
       one bad sample in 16 000 ruins the whole solve, and a linear interpolation
       between the neighbours is what a 100 Hz sensor would have read to well
       below its noise. Each repair is a warning naming the line, the column, the
       value replaced and the value put in. Shocks within the limits (joint jolts)
       are never touched.
  * E  values beyond the limit that are not isolated spikes (a longer run, or
       smooth): a unit mistake (deg/s as rad/s) or a broken sensor; also more
       than ``max_repairs`` (20) spikes in one file.
  * W  saturation: the extreme value of a column repeated in >= 10 samples and
       far (> 6 robust sigmas) from the column's median: the sensor's range was
       exceeded there and the estimate misses motion.

Spans and run.yaml (only for runs of >= ``min_duration_s`` = 10 s of IMU; a
shorter file is not a survey pass, those checks are skipped with a warning)
  * E  the odometer does not cover the IMU's span (starts late or ends early by
       more than ``span_tolerance_s`` = 1 s) while the probe moves there: the
       estimator would read the missing part as zero distance (a slip);
  * W  the same, where the IMU is still throughout the uncovered part.
  * E  a GNSS fix with a ``t`` outside the IMU's span (+- 1 s).
  * E  a ``stationary_s`` window (run.yaml) outside the IMU's span (+- 1 s).
  * E  metres_per_pulse: the median odometer speed over the moving seconds above
       ``speed_max_m_per_s`` (30 m/s; a pulled probe moves at 0.05-5 m/s, the
       real car logs at up to 15 m/s): millimetres typed as metres?
  * E  the odometer distance (counts x metres_per_pulse / (1 + scale_error)) below
       ``chord_error_ratio`` (0.5) x the straight entry-exit distance: a path
       cannot be shorter than its chord; half of it cannot be slip.
  * W  the same below ``chord_warn_ratio`` (0.9; slips shorten the count), or above
       ``chord_loop_ratio`` (3; odd for a pipe, normal for a looping car drive).
  Both distance checks skip runs whose entry and exit are less than 5 m apart.

A truncated last line of imu.csv (fewer fields) is an error of the reader, on
that line ("column 'fz': value is empty or NaN"): it is not dropped, because a
file cut short means the logger stopped mid-write and the user should know.
An odometer counter reset (count drops) is the reader's error too, on the line.

The thresholds are the fields of ``PlausibilityOptions`` (defaults = the module
constants below); ``check_run(run, options)`` takes other values.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from graphmap.errors import InputError
from graphmap.rundata import ImuData, Run

log = logging.getLogger(__name__)

G = 9.80665
RAD_TO_DEG = 180.0 / math.pi

IMU_MIN_INTERVAL_S = 0.0002  # 5000 Hz
IMU_MAX_INTERVAL_S = 0.1  # 10 Hz
CLOCK_JUMP_S = 60.0
GAP_S = 0.5
GAP_INTERVALS = 5.0
GAP_MOVING_PULSES = 2
IRREGULAR_FRACTION = 0.01
GYRO_LIMIT_RAD_PER_S = 10.0
ACCEL_LIMIT_M_PER_S2 = 16.0 * G
SPIKE_MAX_SAMPLES = 3
SPIKE_SIGMA = 10.0
SPIKE_CONTEXT_SAMPLES = 25  # each side
MAX_REPAIRS = 20
SATURATION_MIN_SAMPLES = 10
SATURATION_SIGMA = 6.0
MIN_DURATION_S = 10.0
SPAN_TOLERANCE_S = 1.0
SPEED_MAX_M_PER_S = 30.0
CHORD_MIN_M = 5.0
CHORD_ERROR_RATIO = 0.5
CHORD_WARN_RATIO = 0.9
CHORD_LOOP_RATIO = 3.0

GYRO_COLUMNS = ("wx", "wy", "wz")
ACCEL_COLUMNS = ("fx", "fy", "fz")


@dataclass(frozen=True)
class PlausibilityOptions:
    """The thresholds (see the module docstring for why each is what it is)."""

    imu_min_interval_s: float = IMU_MIN_INTERVAL_S
    imu_max_interval_s: float = IMU_MAX_INTERVAL_S
    clock_jump_s: float = CLOCK_JUMP_S
    gap_s: float = GAP_S
    gap_intervals: float = GAP_INTERVALS
    irregular_fraction: float = IRREGULAR_FRACTION
    gyro_limit_rad_per_s: float = GYRO_LIMIT_RAD_PER_S
    accel_limit_m_per_s2: float = ACCEL_LIMIT_M_PER_S2
    spike_max_samples: int = SPIKE_MAX_SAMPLES
    spike_sigma: float = SPIKE_SIGMA
    max_repairs: int = MAX_REPAIRS
    saturation_min_samples: int = SATURATION_MIN_SAMPLES
    min_duration_s: float = MIN_DURATION_S
    span_tolerance_s: float = SPAN_TOLERANCE_S
    speed_max_m_per_s: float = SPEED_MAX_M_PER_S
    chord_error_ratio: float = CHORD_ERROR_RATIO
    chord_warn_ratio: float = CHORD_WARN_RATIO
    chord_loop_ratio: float = CHORD_LOOP_RATIO


@dataclass(frozen=True)
class Finding:
    """One warning about the input (errors are raised as InputError instead)."""

    severity: str  # "warning"
    path: str
    line: int | None
    message: str
    check: str = ""  # short name of the check, e.g. "imu-spike-repaired"

    def __str__(self) -> str:
        where = self.path if self.line is None else f"{self.path}:{self.line}"
        return f"{where}: {self.message}"


@dataclass(frozen=True)
class Repair:
    """One IMU value replaced (in the file's sensor axes and units)."""

    path: str
    line: int
    column: str
    old: float
    new: float


@dataclass(frozen=True)
class PlausibilityReport:
    findings: tuple[Finding, ...] = ()
    repairs: tuple[Repair, ...] = ()

    @property
    def warnings(self) -> tuple[Finding, ...]:
        return tuple(f for f in self.findings if f.severity == "warning")


def _fmt(v: float) -> str:
    """A number for a message: plain, 4 significant digits, no numpy repr."""
    v = float(v)
    if v != 0 and (abs(v) >= 1e6 or abs(v) < 1e-3):
        return f"{v:.3g}"
    return f"{v:.4g}"


def _line(i: int) -> int:
    """1-based CSV line of data row i (0-based)."""
    return int(i) + 2


class _Checker:
    def __init__(self, run: Run, options: PlausibilityOptions):
        self.run = run
        self.o = options
        d = run.directory
        self.imu_path = str(d / "imu.csv") if d is not None else "imu.csv"
        self.odo_path = str(d / "odometer.csv") if d is not None else "odometer.csv"
        self.gnss_path = str(d / "gnss.csv") if d is not None else "gnss.csv"
        self.yaml_path = str(d / "run.yaml") if d is not None else "run.yaml"
        self.findings: list[Finding] = []
        self.repairs: list[Repair] = []
        self._still: np.ndarray | None = None
        self._yaml_root = None
        self._yaml_loaded = False

    # --- bookkeeping -------------------------------------------------------------
    def warn(self, path: str, line: int | None, message: str, check: str) -> None:
        f = Finding("warning", path, line, message, check)
        log.warning("%s", f)
        self.findings.append(f)

    def yaml_line(self, *keys: str) -> int | None:
        """Line of a run.yaml key (nested keys), when the file can be read."""
        if not self._yaml_loaded:
            self._yaml_loaded = True
            try:
                import yaml

                self._yaml_root = yaml.compose(Path(self.yaml_path).read_text(encoding="utf-8"),
                                               Loader=yaml.SafeLoader)
            except Exception:  # noqa: BLE001 - a line number is a nicety; the file was parsed already
                self._yaml_root = None
        node = self._yaml_root
        line = None
        for k in keys:
            if node is None or not hasattr(node, "value") or not isinstance(node.value, list):
                return line
            nxt = None
            for item in node.value:
                if isinstance(item, tuple) and getattr(item[0], "value", None) == k:
                    line = item[0].start_mark.line + 1
                    nxt = item[1]
                    break
            if nxt is None:
                return None
            node = nxt
        return line

    def yaml_item_line(self, key: str, index: int) -> int | None:
        line = self.yaml_line(key)
        node = None
        if self._yaml_root is not None:
            for k, v in self._yaml_root.value:
                if getattr(k, "value", None) == key:
                    node = v
        if node is not None and isinstance(getattr(node, "value", None), list) and index < len(node.value):
            return node.value[index].start_mark.line + 1
        return line

    # --- stillness ------------------------------------------------------------------
    def still(self) -> np.ndarray:
        """Per IMU sample: inside a still window detected from the IMU alone."""
        if self._still is None:
            from graphmap.alignment import detect_stationary

            m = self.run.config.imu
            t = self.run.imu.t_s
            mask = np.zeros(t.size, bool)
            for a, b in detect_stationary(self.run.imu, m.gyro_noise_rad_per_s_rthz, m.accel_noise_m_per_s2_rthz):
                mask |= (t >= a) & (t <= b)
            self._still = mask
        return self._still

    def still_between(self, t0: float, t1: float) -> bool:
        t = self.run.imu.t_s
        sel = (t >= t0) & (t <= t1)
        return bool(sel.any()) and bool(self.still()[sel].all())

    # --- IMU times --------------------------------------------------------------------
    def imu_times(self) -> float:
        t = self.run.imu.t_s
        p = self.imu_path
        dt = np.diff(t)
        med = float(np.median(dt))
        lo, hi = self.o.imu_min_interval_s, self.o.imu_max_interval_s
        if not lo <= med <= hi:
            expected = f"expected {_fmt(lo)}-{_fmt(hi)} s for a {_fmt(1 / hi)}-{_fmt(1 / lo)} Hz IMU"
            guess = None
            for unit, scale in (("milliseconds", 1e3), ("microseconds", 1e6), ("nanoseconds", 1e9)):
                if 0.001 <= med / scale <= 0.1:  # a 10-1000 Hz IMU in that unit
                    guess = unit
                    break
            if guess:
                raise InputError(p, None, f"column 't': IMU times look like {guess} (median interval {_fmt(med)}; "
                                          f"{expected}); give t in seconds")
            raise InputError(p, None, f"column 't': median interval {_fmt(med)} s is implausible for an IMU "
                                      f"({expected}); is t in seconds?")
        self.dt_med = med
        jumps = np.flatnonzero(dt > self.o.clock_jump_s)
        if jumps.size:
            i = int(jumps[0]) + 1
            raise InputError(p, _line(i), f"column 't': time jumps by {_fmt(dt[i - 1])} s ({_fmt(t[i - 1])} -> "
                                          f"{_fmt(t[i])}) where samples come every {_fmt(med)} s; a clock jump? "
                                          f"(steps over {_fmt(self.o.clock_jump_s)} s are not accepted)")

    def imu_gaps(self) -> None:
        t = self.run.imu.t_s
        p = self.imu_path
        dt = np.diff(t)
        med = self.dt_med
        limit = max(self.o.gap_s, self.o.gap_intervals * med)
        gaps = np.flatnonzero(dt > limit)
        still_gaps = []
        for k in gaps:
            t0, t1 = float(t[k]), float(t[k + 1])
            if self._moving_across(t0, t1, k):
                more = len(gaps) - 1
                raise InputError(p, _line(k + 1), f"IMU gap of {_fmt(t1 - t0)} s ({_fmt(t0)} -> {_fmt(t1)} s, "
                                                  f"{int(round((t1 - t0) / med)) - 1} samples missing) while the "
                                                  f"probe moves; expected samples every {_fmt(med)} s, gaps of at most "
                                                  f"{_fmt(limit)} s" + (f" ({more} other gap(s))" if more else ""))
            still_gaps.append(k)
        for k in still_gaps[:5]:
            self.warn(p, _line(k + 1), f"IMU gap of {_fmt(t[k + 1] - t[k])} s ({_fmt(t[k])} -> {_fmt(t[k + 1])} s) "
                                       f"while the probe is still; expected samples every {_fmt(med)} s",
                      "imu-gap-still")
        irregular = (np.abs(dt - med) > 0.5 * med) & (dt <= limit)
        n_irr = int(irregular.sum())
        if n_irr > self.o.irregular_fraction * dt.size:
            i = int(np.flatnonzero(irregular)[0]) + 1
            self.warn(p, _line(i), f"irregular IMU rate: {n_irr} of {dt.size} intervals "
                                   f"({100 * n_irr / dt.size:.1f} %) differ from the median {_fmt(med)} s by more than "
                                   f"half of it (first on this line); expected at most "
                                   f"{100 * self.o.irregular_fraction:g} %", "imu-irregular")

    def _moving_across(self, t0: float, t1: float, k: int) -> bool:
        odo = self.run.odometer
        if odo.t_s[0] <= t0 and odo.t_s[-1] >= t1:
            c = np.interp([t0, t1], odo.t_s, odo.count.astype(float))
            if c[1] - c[0] >= GAP_MOVING_PULSES:
                return True
        t = self.run.imu.t_s
        before = self.still_between(max(t0 - 1.0, t[0]), t0)
        after = self.still_between(t1, min(t1 + 1.0, t[-1]))
        return not (before and after)

    def odometer_times(self) -> None:
        t = self.run.odometer.t_s
        dt = np.diff(t)
        jumps = np.flatnonzero(dt > self.o.clock_jump_s)
        if jumps.size:
            i = int(jumps[0]) + 1
            raise InputError(self.odo_path, _line(i),
                             f"column 't': time jumps by {_fmt(dt[i - 1])} s ({_fmt(t[i - 1])} -> {_fmt(t[i])}); "
                             f"a clock jump? (steps over {_fmt(self.o.clock_jump_s)} s are not accepted; "
                             f"rows every {_fmt(float(np.median(dt)))} s elsewhere)")

    # --- IMU values ----------------------------------------------------------------------
    def imu_values(self) -> ImuData:
        imu = self.run.imu
        R = np.asarray(self.run.config.imu.R_body_from_sensor, float)
        identity = np.array_equal(R, np.eye(3))
        # the file's sensor axes (v_body = R v_sensor): the column names and values the user sees
        w = imu.omega_b_rad_per_s if identity else imu.omega_b_rad_per_s @ R
        f = imu.f_b_m_per_s2 if identity else imu.f_b_m_per_s2 @ R
        for name, a, cols in (("gyro", w, GYRO_COLUMNS), ("accel", f, ACCEL_COLUMNS)):
            bad = ~np.isfinite(a)
            if bad.any():
                i, j = np.argwhere(bad)[0]
                raise InputError(self.imu_path, _line(i), f"column {cols[j]!r}: value is not finite ({a[i, j]!r})")
        self._swapped_or_units(w, f)
        w_new = self._spikes(w, GYRO_COLUMNS, self.o.gyro_limit_rad_per_s, "rad/s")
        f_new = self._spikes(f, ACCEL_COLUMNS, self.o.accel_limit_m_per_s2, "m/s^2")
        self._saturation(w_new, GYRO_COLUMNS, "rad/s")
        self._saturation(f_new, ACCEL_COLUMNS, "m/s^2")
        if w_new is w and f_new is f:
            return imu
        if not identity:
            w_new, f_new = w_new @ R.T, f_new @ R.T
        return replace(imu, omega_b_rad_per_s=np.ascontiguousarray(w_new), f_b_m_per_s2=np.ascontiguousarray(f_new))

    def _swapped_or_units(self, w: np.ndarray, f: np.ndarray) -> None:
        mw = float(np.median(np.linalg.norm(w, axis=1)))
        mf = float(np.median(np.linalg.norm(f, axis=1)))
        if 0.5 * G <= mw <= 1.5 * G and mf < 0.5 * G:
            raise InputError(self.imu_path, 1, f"wx..wz look like specific force (median |.| {_fmt(mw)}) and "
                                               f"fx..fz like angular rate (median |.| {_fmt(mf)}): columns swapped? "
                                               f"(expected |f| near {G:.2f} m/s^2 and |w| well below 1 rad/s)")
        if not 0.7 * G <= mf <= 1.3 * G:
            hint = ""
            if 0.7 <= mf <= 1.3:
                hint = ": in g? give m/s^2"
            elif 0.7 * G * 1e3 <= mf <= 1.3 * G * 1e3:
                hint = ": in mg? give m/s^2"
            raise InputError(self.imu_path, None, f"fx..fz: median |f| is {_fmt(mf)}; expected about {G:.2f} "
                                                  f"m/s^2 (gravity; the probe is never in free fall){hint}")

    def _spikes(self, a: np.ndarray, cols: tuple[str, ...], limit: float, unit: str) -> np.ndarray:
        bad = np.abs(a) > limit
        if not bad.any():
            return a
        n = a.shape[0]
        out = a.copy()
        o = self.o

        def deg(x: float) -> str:
            return f" ({_fmt(x * RAD_TO_DEG)} deg/s)" if unit == "rad/s" else ""

        for j in range(3):
            idx = np.flatnonzero(bad[:, j])
            if idx.size == 0:
                continue
            # runs of consecutive bad samples
            splits = np.flatnonzero(np.diff(idx) > 1) + 1
            runs = np.split(idx, splits)
            good = ~bad[:, j]
            for r in runs:
                i0, i1 = int(r[0]), int(r[-1])
                v = a[i0, j]
                what = f"{cols[j]} = {_fmt(v)} {unit}{deg(v)}"
                lim = f"{_fmt(limit)} {unit}{deg(limit)}"
                why = (f"beyond the {lim} limit" + (" (more than a pulled probe or a vehicle turns, and beyond a "
                                                    "MEMS gyro's +-2000 deg/s range)" if unit == "rad/s"
                                                    else " (16 g, the largest range of a MEMS accelerometer)"))
                if len(r) > o.spike_max_samples:
                    hint = ""
                    if unit == "rad/s" and np.max(np.abs(a[r, j])) / RAD_TO_DEG <= limit:
                        hint = "; gyro in deg/s? give rad/s"
                    raise InputError(self.imu_path, _line(i0),
                                     f"{what} in {len(r)} consecutive samples (lines {_line(i0)}-{_line(i1)}), "
                                     f"{why}: not an isolated spike (at most {o.spike_max_samples} samples are "
                                     f"repaired){hint}")
                lo, hi = max(i0 - SPIKE_CONTEXT_SAMPLES, 0), min(i1 + SPIKE_CONTEXT_SAMPLES + 1, n)
                ctx = a[lo:hi, j][good[lo:hi]]
                if ctx.size < 4:
                    raise InputError(self.imu_path, _line(i0), f"{what} {why}, with too few plausible neighbours "
                                                               "to repair it")
                med = float(np.median(ctx))
                sigma = max(1.4826 * float(np.median(np.abs(ctx - med))), 1e-6)
                if np.min(np.abs(a[r, j] - med)) <= o.spike_sigma * sigma:
                    raise InputError(self.imu_path, _line(i0),
                                     f"{what} {why}, and its neighbours are as large (median {_fmt(med)}): not an "
                                     "isolated spike; wrong units or a broken sensor?")
                gi = np.flatnonzero(good)
                new = np.interp(r, gi, a[gi, j])
                out[r, j] = new
                for i, nv in zip(r, new):
                    self.repairs.append(Repair(self.imu_path, _line(i), cols[j], float(a[i, j]), float(nv)))
                    if len(self.repairs) > o.max_repairs:
                        raise InputError(self.imu_path, _line(i),
                                         f"more than {o.max_repairs} IMU values beyond the physical limits "
                                         f"(this one: {cols[j]} = {_fmt(a[i, j])} {unit}); isolated spikes are "
                                         "repaired, this many mean a broken log or wrong units")
                    self.warn(self.imu_path, _line(i),
                              f"{cols[j]} = {_fmt(a[i, j])} {unit}{deg(a[i, j])} is an isolated spike {why} "
                              f"(neighbours: "
                              f"median {_fmt(med)}, robust sigma {_fmt(sigma)}); replaced by {_fmt(nv)}, "
                              "interpolated from its neighbours", "imu-spike-repaired")
        return out

    def _saturation(self, a: np.ndarray, cols: tuple[str, ...], unit: str) -> None:
        for j in range(3):
            x = a[:, j]
            med = float(np.median(x))
            sigma = max(1.4826 * float(np.median(np.abs(x - med))), 1e-9)
            for v in (float(x.max()), float(x.min())):
                if abs(v - med) <= SATURATION_SIGMA * sigma:
                    continue
                hits = np.flatnonzero(x == v)
                if hits.size >= self.o.saturation_min_samples:
                    self.warn(self.imu_path, _line(hits[0]),
                              f"{cols[j]} pinned at {_fmt(v)} {unit} in {hits.size} samples (first on this line): "
                              "the sensor saturated? expected its extreme to be reached once or twice; the estimate "
                              "misses the motion beyond its range there", "imu-saturation")

    # --- spans and run.yaml ----------------------------------------------------------------
    def spans(self) -> None:
        o = self.o
        run = self.run
        t = run.imu.t_s
        a, b = float(t[0]), float(t[-1])
        tol = o.span_tolerance_s
        odo = run.odometer
        c, d = float(odo.t_s[0]), float(odo.t_s[-1])
        span = f"the IMU's span {_fmt(a)}-{_fmt(b)} s (imu.csv)"
        if c - a > tol:
            msg = (f"odometer data start at t = {_fmt(c)} s, {_fmt(c - a)} s after the IMU's ({_fmt(a)} s); expected "
                   f"the odometer to cover {span} within {_fmt(tol)} s")
            if not self.still_between(a, c):
                raise InputError(self.odo_path, 2, msg + ": the probe moves before the odometer starts")
            self.warn(self.odo_path, 2, msg + " (the probe is still there)", "odometer-span")
        if b - d > tol:
            msg = (f"odometer data end at t = {_fmt(d)} s, {_fmt(b - d)} s before the IMU's ({_fmt(b)} s); expected "
                   f"the odometer to cover {span} within {_fmt(tol)} s")
            last = _line(odo.t_s.size - 1)
            if not self.still_between(d, b):
                raise InputError(self.odo_path, last, msg + ": the probe moves after the odometer ends")
            self.warn(self.odo_path, last, msg + " (the probe is still there)", "odometer-span")
        csv_lines = self._gnss_csv_lines()
        for fix in run.gnss:
            if fix.t_s is not None and not a - tol <= fix.t_s <= b + tol:
                path, line = (self.gnss_path, csv_lines.get(fix.name))
                if line is None:
                    path = self.yaml_path
                    line = self.yaml_line("gnss", "pos_files", fix.name) or self.yaml_line("gnss", "pos_files")
                raise InputError(path, line, f"GNSS fix {fix.name!r}: t = {_fmt(fix.t_s)} s is outside {span}; "
                                             "expected an occupation during the run (same clock, seconds)")
        for k, (w0, w1) in enumerate(run.config.stationary_s or ()):
            if w0 < a - tol or w1 > b + tol:
                raise InputError(self.yaml_path, self.yaml_item_line("stationary_s", k),
                                 f"stationary_s[{k}] = [{_fmt(w0)}, {_fmt(w1)}] s reaches outside {span}; expected "
                                 f"still windows within the data (to {_fmt(tol)} s)")

    def _gnss_csv_lines(self) -> dict[str, int]:
        """name -> line in gnss.csv (read again: GnssFix keeps no line)."""
        p = Path(self.gnss_path)
        if self.run.directory is None or not p.is_file():
            return {}
        import csv

        out: dict[str, int] = {}
        try:
            with open(p, newline="", encoding="utf-8-sig") as fh:
                rows = list(csv.reader(fh))
            col = [c.strip() for c in rows[0]].index("name")
            for i, row in enumerate(rows[1:]):
                out.setdefault(row[col].strip(), i + 2)
        except (OSError, ValueError, IndexError, UnicodeDecodeError, csv.Error):
            return {}
        return out

    def odometer_scale(self) -> None:
        o = self.o
        run = self.run
        odo = run.odometer
        cfg = run.config.odometer
        mpp, k = cfg.metres_per_pulse, cfg.scale_error
        line = self.yaml_line("odometer", "metres_per_pulse")
        # speed over whole seconds
        grid = np.arange(odo.t_s[0], odo.t_s[-1] + 1e-9, 1.0)
        if grid.size >= 3:
            pulses = np.diff(np.interp(grid, odo.t_s, odo.count.astype(float)))
            moving = pulses >= 1.0
            if moving.sum() >= 3:
                speed = float(np.median(pulses[moving])) * mpp / (1.0 + k)
                if speed > o.speed_max_m_per_s:
                    raise InputError(self.yaml_path, line,
                                     f"odometer.metres_per_pulse {_fmt(mpp)} gives a median speed of {_fmt(speed)} "
                                     f"m/s while moving (odometer.csv); a pulled probe moves at 0.05-5 m/s, a car "
                                     f"at up to 15 m/s (accepted: up to {_fmt(o.speed_max_m_per_s)} m/s): metres "
                                     "given in mm?")
        names = {f.name for f in run.gnss}
        if not {"entry", "exit"} <= names:
            return
        from graphmap.geodesy import LocalFrame

        e, x = run.fix("entry"), run.fix("exit")
        frame = LocalFrame(e.lat_deg, e.lon_deg, e.h_m)
        chord = float(np.linalg.norm(frame.geodetic_to_enu(x.lat_deg, x.lon_deg, x.h_m)))
        if chord < CHORD_MIN_M:
            return
        pulses_total = float(odo.count[-1] - odo.count[0])
        dist = pulses_total * mpp / (1.0 + k)
        what = (f"odometer distance {_fmt(dist)} m ({pulses_total:.0f} pulses x metres_per_pulse {_fmt(mpp)}"
                + (f" / (1 + scale_error {_fmt(k)})" if k else "") + ")")
        chord_s = f"the straight entry-exit distance {_fmt(chord)} m (gnss.csv)"
        ratio = dist / chord
        if ratio < o.chord_error_ratio:
            raise InputError(self.yaml_path, line, f"{what} is shorter than {_fmt(o.chord_error_ratio)} x {chord_s}; "
                                                   "a path cannot be shorter than its chord: wrong metres_per_pulse, "
                                                   "a wrong fix, or an odometer that did not count?")
        if ratio < o.chord_warn_ratio:
            self.warn(self.yaml_path, line, f"{what} is shorter than {chord_s} (ratio {ratio:.2f}; expected >= "
                                            f"{_fmt(o.chord_warn_ratio)}): long wheel slips, a low metres_per_pulse "
                                            "or a wrong fix?", "odometer-chord")
        elif ratio > o.chord_loop_ratio:
            self.warn(self.yaml_path, line, f"{what} is {ratio:.1f} x {chord_s}; unusual for a pipe (fine for a "
                                            "looping drive): check metres_per_pulse", "odometer-chord")


def check_run(run: Run, options: PlausibilityOptions | None = None) -> tuple[Run, PlausibilityReport]:
    """Check ``run`` (see the module docstring). Returns the run (a new one when IMU
    spikes were repaired; ``findings`` set) and the report; raises InputError on an
    error."""
    c = _Checker(run, options or PlausibilityOptions())
    c.imu_times()
    c.odometer_times()
    imu = c.imu_values()
    if imu is not run.imu:
        run = replace(run, imu=imu)
        c.run = run
    c.imu_gaps()
    duration = float(run.imu.t_s[-1] - run.imu.t_s[0])
    if duration >= c.o.min_duration_s:
        c.spans()
        c.odometer_scale()
    else:
        c.warn(c.imu_path, None, f"the IMU spans only {_fmt(duration)} s; the checks of the odometer, GNSS and "
                                 f"stationary_s against it need at least {_fmt(c.o.min_duration_s)} s and were "
                                 "skipped (a survey pass has still periods at both ends)", "short-run")
    report = PlausibilityReport(tuple(c.findings), tuple(c.repairs))
    return replace(run, findings=report.findings), report
