"""The column-map log reader: a delimited text log + an ImportSpec -> IMU and odometer
arrays in graphmap's FRD body frame and SI units (``graphmap.rundata.ImuData`` /
``OdometerData``). Pure reading: no files are written here.

Rules (documented in README.md ("Importing real survey logs"))
----------------------------------------
* Lines are split on ``\\n`` (a trailing ``\\r`` is dropped); blank lines and, after
  the skipped preamble, lines starting with the spec's ``comment`` are ignored.
* Every data line must have exactly the expected number of fields; every field the
  spec uses must be a plain decimal number (``nan``, ``inf``, ``1_0`` are rejected).
* Time must increase strictly. A wrapping time column (``time.wrap``) is unwrapped:
  the step between rows is ``(raw_k - raw_{k-1}) mod wrap`` and must be in
  ``(0, wrap / 2)``; anything else is time going backwards (or standing still).
* Odometer counters are cumulative pulse counts. An N-bit counter is unwrapped the
  same way: the step ``(raw_k - raw_{k-1}) mod 2**N`` must be at most
  ``max_step_pulses`` (default ``2**(N-1) - 1``): a larger step is a count going
  backwards or a garbled value, and is an error naming the line. A counter without
  ``bits`` must simply never decrease.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphmap.errors import InputError
from graphmap.importers.spec import ColumnRef, CounterSpec, ImportSpec, TripletSpec
from graphmap.rundata import ImuData, OdometerData

NUMBER_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?", re.ASCII)
INTEGER_RE = re.compile(r"[+-]?[0-9]+(?:\.0*)?", re.ASCII)


def parse_number(path: Path, line_no: int, text: str, what: str) -> float:
    """A finite decimal number from one field of a text line, or InputError naming it."""
    if not NUMBER_RE.fullmatch(text):
        raise InputError(path, line_no, f"{what}: {text[:40]!r} is not a number")
    v = float(text)
    if not np.isfinite(v):
        raise InputError(path, line_no, f"{what}: {text[:40]!r} is too large")
    return v


@dataclass(frozen=True)
class LogData:
    """What a log held, converted: arrays plus facts for the import report."""

    imu: ImuData
    odometer: OdometerData | None
    n_samples: int
    first_data_line: int
    last_data_line: int
    median_rate_hz: float
    time_wraps: int
    counter_wraps: tuple[int, ...]
    gaps: int  # sample intervals longer than 1.5x the median (dropped samples)
    warnings: tuple[str, ...]


def read_text_lines(path: Path) -> list[str]:
    """The file's lines (split on \\n, trailing \\r removed); InputError on non-UTF-8 bytes."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except IsADirectoryError:
        raise InputError(path, None, "is a directory, not a file") from None
    except OSError as exc:
        raise InputError(path, None, f"cannot read: {exc.strerror}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputError(path, line, f"not UTF-8 text (byte 0x{data[exc.start]:02x})") from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return [ln[:-1] if ln.endswith("\r") else ln for ln in lines]


def split_fields(line: str, delimiter: str | None) -> list[str]:
    if delimiter is None:
        return line.split()
    return [f.strip() for f in line.split(delimiter)]


def _number(path: Path, line_no: int, text: str, what: str) -> float:
    if not NUMBER_RE.fullmatch(text):
        shown = text if len(text) <= 40 else text[:37] + "..."
        raise InputError(path, line_no, f"{what}: {shown!r} is not a number")
    value = float(text)
    if not np.isfinite(value):
        raise InputError(path, line_no, f"{what}: {text[:40]!r} is too large")
    return value


def _integer(path: Path, line_no: int, text: str, what: str) -> int:
    if not INTEGER_RE.fullmatch(text):
        shown = text if len(text) <= 40 else text[:37] + "..."
        raise InputError(path, line_no, f"{what}: {shown!r} is not a whole number of pulses")
    value = int(text.split(".")[0])
    if abs(value) >= 2**62:
        raise InputError(path, line_no, f"{what}: {text[:40]!r} is too large for a pulse count")
    return value


def read_log(path: str | Path, spec: ImportSpec) -> LogData:
    """Read a delimited text log according to ``spec``; InputError on anything malformed."""
    path = Path(path)
    lines = read_text_lines(path)
    layout = spec.file
    if len(lines) < layout.skip_lines:
        raise InputError(path, None, f"has {len(lines)} lines, but the spec ({spec.path}) skips the first "
                         f"{layout.skip_lines}")
    i = layout.skip_lines

    def is_ignored(text: str) -> bool:
        return text.strip() == "" or (layout.comment is not None and text.lstrip().startswith(layout.comment))

    header: list[str] | None = None
    header_line = None
    if layout.header:
        while i < len(lines) and is_ignored(lines[i]):
            i += 1
        if i >= len(lines):
            raise InputError(path, None, "no header row (the spec says file.header: true)")
        header = [h.strip().strip('"') for h in split_fields(lines[i], layout.delimiter)]
        header_line = i + 1
        i += 1
    n_fields = layout.columns if layout.columns is not None else len(header)
    if header is not None and layout.columns is not None and len(header) != layout.columns:
        raise InputError(path, header_line, f"header has {len(header)} columns, the spec "
                         f"({spec.path}) says file.columns: {layout.columns}")

    def index_of(ref: ColumnRef) -> int:
        if ref.name is not None:
            if ref.name not in header:
                shown = ", ".join(header[:20]) + (", ..." if len(header) > 20 else "")
                raise InputError(spec.path, ref.spec_line, f"column {ref.name!r} is not in the header of "
                                 f"{path} (line {header_line}): {shown}")
            return header.index(ref.name)
        if ref.position > n_fields:
            raise InputError(spec.path, ref.spec_line, f"column {ref.position} is beyond the {n_fields} "
                             f"columns of {path}")
        return ref.position - 1

    def label(ref: ColumnRef, idx: int) -> str:
        name = f" ({header[idx]})" if header is not None else ""
        return f"column {idx + 1}{name}"

    float_cols: list[tuple[int, str]] = []  # (index, label) for gyro, accel, time
    for ref in spec.gyro.columns + spec.accel.columns:
        idx = index_of(ref)
        float_cols.append((idx, label(ref, idx)))
    time_idx = None
    if spec.time.column is not None:
        time_idx = index_of(spec.time.column)
        float_cols.append((time_idx, label(spec.time.column, time_idx) + " [time]"))
    counter_cols: list[tuple[int, str]] = []
    for c in spec.odometer.counters:
        idx = index_of(c.column)
        counter_cols.append((idx, label(c.column, idx) + " [odometer]"))

    values: list[list[float]] = []
    counts: list[list[int]] = []
    line_nos: list[int] = []
    delimiter = layout.delimiter
    for j in range(i, len(lines)):
        text = lines[j]
        if is_ignored(text):
            continue
        line_no = j + 1
        fields = split_fields(text, delimiter)
        if len(fields) != n_fields:
            raise InputError(path, line_no, f"expected {n_fields} fields, found {len(fields)}")
        values.append([_number(path, line_no, fields[idx], lab) for idx, lab in float_cols])
        counts.append([_integer(path, line_no, fields[idx], lab) for idx, lab in counter_cols])
        line_nos.append(line_no)
    if len(line_nos) < 2:
        raise InputError(path, None, f"has {len(line_nos)} data lines; at least 2 are needed")

    v = np.array(values, dtype=float)
    ln = np.array(line_nos)
    warnings: list[str] = []
    t_s, time_wraps = _time(path, spec, v[:, 6] if time_idx is not None else None, ln)
    dt = np.diff(t_s)
    median_dt = float(np.median(dt))
    gaps = int(np.count_nonzero(dt > 1.5 * median_dt))
    if gaps:
        warnings.append(f"{gaps} sample intervals are longer than 1.5x the median "
                        f"({median_dt * 1e3:.3f} ms): samples were dropped")
    if not np.isfinite(t_s).all() or not median_dt > 0:
        raise InputError(path, None, "time values are too large to convert to seconds")
    omega = _triplet(v[:, 0:3], spec.gyro, dt, median_dt)
    f_b = _triplet(v[:, 3:6], spec.accel, dt, median_dt)
    for arr, what in ((omega, "gyro"), (f_b, "accelerometer")):
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if bad.size:
            raise InputError(path, int(ln[bad[0]]), f"{what} value too large to convert to SI units")
    imu = ImuData(t_s=t_s, omega_b_rad_per_s=omega, f_b_m_per_s2=f_b)

    odometer = None
    wraps: list[int] = []
    if spec.odometer.counters:
        raw = np.array(counts, dtype=np.int64)
        unwrapped = []
        for k, c in enumerate(spec.odometer.counters):
            cnt, w = _unwrap_counter(path, raw[:, k], c, ln, counter_cols[k][1])
            unwrapped.append(cnt)
            wraps.append(w)
        odometer = OdometerData(t_s=t_s.copy(), count=unwrapped[0],
                                count2=unwrapped[1] if len(unwrapped) > 1 else None)
    else:
        warnings.append("the spec lists no odometer counters: no odometer.csv was written")
    return LogData(imu=imu, odometer=odometer, n_samples=len(t_s), first_data_line=int(ln[0]),
                   last_data_line=int(ln[-1]), median_rate_hz=1.0 / median_dt, time_wraps=time_wraps,
                   counter_wraps=tuple(wraps), gaps=gaps, warnings=tuple(warnings))


def _time(path: Path, spec: ImportSpec, raw: np.ndarray | None, ln: np.ndarray) -> tuple[np.ndarray, int]:
    ts = spec.time
    if raw is None:
        return ts.start_s + np.arange(len(ln)) / ts.rate_hz, 0
    d = np.diff(raw)
    wraps = 0
    if ts.wrap is not None:
        bad = np.flatnonzero((raw < 0) | (raw >= ts.wrap))
        if bad.size:
            k = bad[0]
            raise InputError(path, int(ln[k]), f"time {raw[k]:.17g} is outside 0 .. {ts.wrap} "
                             "(time.wrap)")
        step = np.mod(d, ts.wrap)
        bad = np.flatnonzero((step <= 0) | (step >= ts.wrap / 2))
        wraps = int(np.count_nonzero(d < 0))
    else:
        step = d
        bad = np.flatnonzero(step <= 0)
    if bad.size:
        k = bad[0]
        verb = "goes backwards" if (step[k] >= ts.wrap / 2 if ts.wrap else d[k] < 0) else "does not advance"
        raise InputError(path, int(ln[k + 1]), f"time {verb}: {raw[k + 1]:.17g} after {raw[k]:.17g} "
                         f"(line {int(ln[k])})")
    unwrapped = raw[0] + np.concatenate([[0.0], np.cumsum(step)])
    origin = unwrapped[0] if ts.origin == "first" else 0.0
    return (unwrapped - origin) * ts.scale_s, wraps


def _triplet(r: np.ndarray, t: TripletSpec, dt: np.ndarray, median_dt: float) -> np.ndarray:
    si = r * t.to_si
    if t.increment:
        si = si / np.concatenate([[median_dt], dt])[:, None]
    return si @ t.R_body_from_sensor.T


def _unwrap_counter(path: Path, raw: np.ndarray, c: CounterSpec, ln: np.ndarray,
                    what: str) -> tuple[np.ndarray, int]:
    d = np.diff(raw)
    if c.bits is None:
        bad = np.flatnonzero(d < 0)
        if bad.size:
            k = bad[0]
            raise InputError(path, int(ln[k + 1]), f"{what}: count decreases from {raw[k]} to {raw[k + 1]} "
                             "(a cumulative count never does; set 'bits' if the counter wraps)")
        if c.max_step_pulses is not None:
            bad = np.flatnonzero(d > c.max_step_pulses)
            if bad.size:
                k = bad[0]
                raise InputError(path, int(ln[k + 1]), f"{what}: count jumps by {d[k]} pulses "
                                 f"(from {raw[k]} to {raw[k + 1]}), more than max_step_pulses "
                                 f"{c.max_step_pulses}")
        return raw.astype(np.int64), 0
    modulus = 1 << c.bits
    lo, hi = (-(modulus // 2), modulus // 2) if c.signed else (0, modulus)
    bad = np.flatnonzero((raw < lo) | (raw >= hi))
    if bad.size:
        k = bad[0]
        kind = "signed" if c.signed else "unsigned"
        raise InputError(path, int(ln[k]), f"{what}: {raw[k]} does not fit a {c.bits}-bit {kind} counter "
                         f"({lo} .. {hi - 1})")
    step = np.mod(d, modulus)
    limit = c.max_step_pulses if c.max_step_pulses is not None else modulus // 2 - 1
    bad = np.flatnonzero(step > limit)
    if bad.size:
        k = bad[0]
        raise InputError(path, int(ln[k + 1]), f"{what}: count goes from {raw[k]} to {raw[k + 1]}, a step of "
                         f"{step[k]} pulses modulo 2**{c.bits}; more than its wrap allows (at most "
                         f"{limit} between rows): a count going backwards or a garbled value")
    wraps = int(np.count_nonzero(d < 0))
    return (raw[0] + np.concatenate([[0], np.cumsum(step)])).astype(np.int64), wraps
