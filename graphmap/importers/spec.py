"""The import spec: how a vendor's delimited text log maps onto graphmap's IMU and
odometer tables. Parsed from YAML (``configs/import_spec_example.yaml`` explains
every key; ``README.md ("Importing real survey logs")`` is the user guide) into frozen dataclasses, with
every error naming the spec file and line.

Conventions fixed here
----------------------
* Columns are referred to by **1-based** position (as in a spreadsheet or awk),
  or by name when the file has a header row.
* Each IMU column says which way its sensor axis **points** in the probe:
  ``forward, backward, right, left, down, up``. The reading is the component
  along that direction, so a column that points backward is negated into the
  FRD body's x. The three columns of a sensor must cover x, y and z once each.
* Units say both the scale and whether a column holds rates or per-sample
  increments: gyro ``rad/s, deg/s, deg/h`` (rates) or ``rad, deg`` (angle
  increments); accelerometer ``m/s^2, g, mg`` (specific force) or ``m/s``
  (velocity increments).
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from graphmap.errors import InputError
from graphmap.importers.timescales import gpst_seconds_from_datetime, utc_to_gpst_seconds
from graphmap.units import (DEG_PER_H_TO_RAD_PER_S, DEG_TO_RAD, G_TO_M_PER_S2,
                            MG_TO_M_PER_S2)
from graphmap.yamlnodes import MapReader, compose, line_of, scalar_value

SPEC_FORMAT = "graphmap-import/1"

# unit name -> (factor to SI, is an increment per sample)
GYRO_UNITS: dict[str, tuple[float, bool]] = {
    "rad/s": (1.0, False),
    "deg/s": (DEG_TO_RAD, False),
    "deg/h": (DEG_PER_H_TO_RAD_PER_S, False),
    "rad": (1.0, True),
    "deg": (DEG_TO_RAD, True),
}
ACCEL_UNITS: dict[str, tuple[float, bool]] = {
    "m/s^2": (1.0, False),
    "m/s2": (1.0, False),
    "m/s²": (1.0, False),
    "g": (G_TO_M_PER_S2, False),
    "mg": (MG_TO_M_PER_S2, False),
    "m/s": (1.0, True),
}
# direction name -> (FRD axis index, sign)
DIRECTIONS: dict[str, tuple[int, float]] = {
    "forward": (0, 1.0), "backward": (0, -1.0),
    "right": (1, 1.0), "left": (1, -1.0),
    "down": (2, 1.0), "up": (2, -1.0),
}
DELIMITERS = {"whitespace": None, ",": ",", "comma": ",", "\t": "\t", "tab": "\t",
              ";": ";", "semicolon": ";", "|": "|"}


@dataclass(frozen=True)
class ColumnRef:
    """A column of the log: by 1-based position or by header name."""

    position: int | None  # 1-based, when given by number
    name: str | None  # when given by header name
    spec_line: int  # where the spec names it, for error messages

    def label(self) -> str:
        return f"column {self.position}" if self.name is None else f"column {self.name!r}"


@dataclass(frozen=True)
class FileLayout:
    delimiter: str | None  # None: runs of whitespace
    skip_lines: int  # lines skipped unconditionally at the top (preamble)
    comment: str | None  # lines starting with this (after the skipped ones) are skipped
    header: bool  # the first non-comment line is a row of column names
    columns: int | None  # fields every data line must have (default: the header's count)


@dataclass(frozen=True)
class TimeSpec:
    column: ColumnRef | None  # None: fixed rate
    scale_s: float  # seconds per unit of the time column
    wrap: int | None  # the raw time column wraps modulo this (e.g. 2**32 ticks)
    origin: str  # "first": t = 0 at the first sample; "raw": t = raw * scale_s
    rate_hz: float | None  # when there is no time column
    start_s: float  # t of the first sample when there is no time column
    log_zero_gpst_s: float | None  # GPS time (s since 1980-01-06) at log t = 0, when known


@dataclass(frozen=True)
class TripletSpec:
    """Three IMU columns of one sensor (gyro or accelerometer)."""

    unit: str
    to_si: float
    increment: bool  # per-sample increments (rad, m/s) instead of rates
    columns: tuple[ColumnRef, ColumnRef, ColumnRef]  # sensor axes, in the spec's order
    R_body_from_sensor: np.ndarray  # (3, 3) signed permutation: v_b = R @ readings


@dataclass(frozen=True)
class CounterSpec:
    column: ColumnRef
    bits: int | None  # counter width; None: never wraps
    signed: bool  # raw values are two's-complement signed (range -2**(bits-1) ..)
    max_step_pulses: int | None  # largest plausible increment between rows


@dataclass(frozen=True)
class OdometerSpec:
    metres_per_pulse: float
    counters: tuple[CounterSpec, ...]  # one or two wheels; empty: the log has no odometer


@dataclass(frozen=True)
class RunSettings:
    """run.yaml values an importer cannot know from the log (defaults: thesis Ch. 6)."""

    gyro_noise_deg_per_s_rthz: float = 0.03
    gyro_bias_instability_deg_per_h: float = 18.0
    accel_noise_m_per_s2_rthz: float = 0.0008
    accel_bias_instability_m_per_s2: float = 0.0004
    bias_correlation_time_s: float = 100.0
    velocity_noise_m_per_s: float = 0.021
    scale_error: float = 0.0
    odometer_lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gnss_lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    crs: str | None = None
    stationary_s: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class ImportSpec:
    path: Path
    name: str | None  # run name (default: the input file's stem)
    file: FileLayout
    time: TimeSpec
    gyro: TripletSpec
    accel: TripletSpec
    odometer: OdometerSpec
    run: RunSettings

    def column_refs(self) -> list[ColumnRef]:
        refs = list(self.gyro.columns) + list(self.accel.columns)
        if self.time.column is not None:
            refs.append(self.time.column)
        refs.extend(c.column for c in self.odometer.counters)
        return refs


# --- parsing --------------------------------------------------------------------
def load_import_spec(path: str | Path) -> ImportSpec:
    """Parse an import spec YAML file; InputError (file, line, problem) on anything wrong."""
    path = Path(path)
    root = MapReader(path, _compose_spec(path), "spec")
    fmt = root.str("format", SPEC_FORMAT)
    if fmt != SPEC_FORMAT:
        raise root.error("format", f"expected {SPEC_FORMAT!r}, got {fmt!r}")
    name = root.str("name", None)
    layout = _parse_file(root.map("file"))
    time = _parse_time(root.map("time"), layout)
    imu = root.map("imu")
    gyro = _parse_triplet(imu.map("gyro"), GYRO_UNITS, layout)
    accel = _parse_triplet(imu.map("accel"), ACCEL_UNITS, layout)
    imu.done()
    odometer = _parse_odometer(root.map("odometer"), layout)
    run_map = root.map("run", required=False)
    run = RunSettings() if run_map is None else _parse_run(run_map)
    root.done()
    spec = ImportSpec(path=path, name=name, file=layout, time=time, gyro=gyro, accel=accel,
                      odometer=odometer, run=run)
    _check_distinct_columns(spec)
    return spec


def _compose_spec(path: Path) -> yaml.Node:
    """The root node of the spec file at ``path`` (a mapping), or InputError."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except UnicodeDecodeError as exc:
        raise InputError(path, None, f"not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise InputError(path, None, f"cannot read: {exc.strerror}") from None
    node = compose(text, path, lambda exc: f"YAML syntax error: {exc.problem}"
                   if isinstance(exc, yaml.MarkedYAMLError) else f"YAML error: {exc}")
    if node is None:
        raise InputError(path, None, "empty file")
    if not isinstance(node, yaml.MappingNode):
        raise InputError(path, line_of(node), "the document must be a mapping of keys to values")
    return node


def _parse_file(m: MapReader) -> FileLayout:
    delim_node = m.node_of("delimiter")
    if delim_node is None:
        raise InputError(m.path, m.line, f"{m.where}: missing key 'delimiter' "
                         f"(one of: {', '.join(repr(k) for k in DELIMITERS)})")
    delim = scalar_value(m.path, delim_node)
    if not isinstance(delim, str) or delim not in DELIMITERS:
        raise InputError(m.path, line_of(delim_node), f"{m.where}.delimiter: {delim!r} is not one of "
                         f"{', '.join(repr(k) for k in DELIMITERS)}")
    skip = m.int("skip_lines", 0, minimum=0)
    comment = m.str("comment", None)
    if comment is not None and comment.strip() == "":
        raise m.error("comment", "must not be empty or blank")
    header = m.bool("header", False)
    columns = m.int("columns", None, minimum=1)
    if not header and columns is None:
        raise InputError(m.path, m.line, f"{m.where}: a file without a header row needs 'columns' "
                         "(the number of fields on every data line)")
    m.done()
    return FileLayout(DELIMITERS[delim], skip, comment, header, columns)


def _parse_column(path: Path, node: yaml.Node, where: str, layout: FileLayout) -> ColumnRef:
    value = scalar_value(path, node)
    line = line_of(node)
    if isinstance(value, bool):
        raise InputError(path, line, f"{where}: a column is a 1-based number or a header name, got {value!r}")
    if isinstance(value, int):
        if value < 1:
            raise InputError(path, line, f"{where}: columns are numbered from 1, got {value}")
        if layout.columns is not None and value > layout.columns:
            raise InputError(path, line, f"{where}: column {value} is beyond the {layout.columns} columns "
                             "of the file")
        return ColumnRef(value, None, line)
    if isinstance(value, str) and value.strip():
        if not layout.header:
            raise InputError(path, line, f"{where}: column {value!r} is named, but the file has no header "
                             "row (file.header: false); give its 1-based number")
        return ColumnRef(None, value.strip(), line)
    raise InputError(path, line, f"{where}: a column is a 1-based number or a header name, got {value!r}")


def _parse_time(m: MapReader, layout: FileLayout) -> TimeSpec:
    col_node = m.node_of("column")
    column = None if col_node is None else _parse_column(m.path, col_node, f"{m.where}.column", layout)
    rate = m.float("rate_hz", None, positive=True)
    if (column is None) == (rate is None):
        raise InputError(m.path, m.line, f"{m.where}: give exactly one of 'column' (a time column) "
                         "or 'rate_hz' (a fixed sample rate)")
    scale = m.float("scale_s", 1.0, positive=True)
    wrap = m.int("wrap", None, minimum=2)
    origin = m.str("origin", "first", choices=("first", "raw"))
    start = m.float("start_s", 0.0)
    if column is None:
        for key in ("scale_s", "wrap", "origin"):
            if m.has(key):
                raise m.error(key, "only applies to a time column, not to rate_hz")
    elif m.has("start_s"):
        raise m.error("start_s", "only applies to rate_hz, not to a time column")
    log_zero = None
    tie = m.map("gnss_tie", required=False)
    if tie is not None:
        log_zero = _parse_gnss_tie(tie)
    m.done()
    return TimeSpec(column, scale, wrap, origin, rate, start, log_zero)


def _parse_gnss_tie(m: MapReader) -> float:
    text = m.str("log_zero")
    scale = m.str("scale", "GPST", choices=("GPST", "UTC"))
    m.done()
    when = None
    for fmt in ("%Y/%m/%d %H:%M:%S.%f", "%Y/%m/%d %H:%M:%S", "%Y-%m-%d %H:%M:%S.%f", "%Y-%m-%d %H:%M:%S",
                "%Y-%m-%dT%H:%M:%S.%f", "%Y-%m-%dT%H:%M:%S"):
        try:
            when = _dt.datetime.strptime(text.strip(), fmt)
            break
        except ValueError:
            continue
    if when is None:
        raise m.error("log_zero", f"{text!r} is not a date and time like '2026/03/14 02:13:05.250'")
    if when.year < 1980:
        raise m.error("log_zero", "GNSS time starts in 1980")
    if scale == "GPST":
        return gpst_seconds_from_datetime(when)
    return utc_to_gpst_seconds(when)


def _parse_triplet(m: MapReader, units: dict[str, tuple[float, bool]], layout: FileLayout) -> TripletSpec:
    unit = m.str("unit", choices=tuple(units))
    to_si, increment = units[unit]
    nodes = m.seq("axes")
    if len(nodes) != 3:
        raise InputError(m.path, m.key_line("axes"), f"{m.where}.axes: expected 3 entries "
                         f"(one per sensor axis), got {len(nodes)}")
    cols, D = [], np.zeros((3, 3))
    seen: dict[int, int] = {}
    for i, node in enumerate(nodes):
        a = MapReader(m.path, node, f"{m.where}.axes[{i + 1}]")
        col_node = a.node_of("column")
        if col_node is None:
            raise InputError(m.path, a.line, f"{a.where}: missing key 'column'")
        cols.append(_parse_column(m.path, col_node, f"{a.where}.column", layout))
        points = a.str("points", choices=tuple(DIRECTIONS))
        axis, sign = DIRECTIONS[points]
        if axis in seen:
            raise a.error("points", f"{points!r} is along the same probe axis as entry {seen[axis]}; "
                          "the three columns must point along x (forward/backward), y (right/left) "
                          "and z (down/up) once each")
        seen[axis] = i + 1
        D[i, axis] = sign  # reading_i = D[i] . v_b
        a.done()
    m.done()
    return TripletSpec(unit, to_si, increment, tuple(cols), D.T.copy())


def _parse_odometer(m: MapReader, layout: FileLayout) -> OdometerSpec:
    mpp = m.float("metres_per_pulse", positive=True)
    nodes = m.seq("counters")
    if len(nodes) > 2:
        raise InputError(m.path, m.key_line("counters"), f"{m.where}.counters: at most 2 counters "
                         f"(wheels), got {len(nodes)}")
    counters = []
    for i, node in enumerate(nodes):
        c = MapReader(m.path, node, f"{m.where}.counters[{i + 1}]")
        col_node = c.node_of("column")
        if col_node is None:
            raise InputError(m.path, c.line, f"{c.where}: missing key 'column'")
        col = _parse_column(m.path, col_node, f"{c.where}.column", layout)
        bits = c.int("bits", None, minimum=2)
        if bits is not None and bits > 62:
            raise c.error("bits", "at most 62")
        signed = c.bool("signed", False)
        if signed and bits is None:
            raise c.error("signed", "a signed counter needs 'bits' (its width)")
        max_step = c.int("max_step_pulses", None, minimum=1)
        if bits is not None and max_step is not None and max_step >= 2 ** bits // 2:
            raise c.error("max_step_pulses", f"must be below half the counter range ({2 ** bits // 2}), "
                          "or a wrap could not be told from a step back")
        c.done()
        counters.append(CounterSpec(col, bits, signed, max_step))
    m.done()
    return OdometerSpec(mpp, tuple(counters))


def _vec3(m: MapReader, key: str, default: tuple[float, float, float]) -> tuple[float, float, float]:
    node = m.node_of(key)
    if node is None:
        return default
    if not isinstance(node, yaml.SequenceNode) or len(node.value) != 3:
        raise InputError(m.path, line_of(node), f"{m.where}.{key}: expected a list of 3 numbers")
    out = []
    for item in node.value:
        v = scalar_value(m.path, item)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise InputError(m.path, line_of(item), f"{m.where}.{key}: {v!r} is not a finite number")
        out.append(float(v))
    return tuple(out)


def _parse_run(m: MapReader) -> RunSettings:
    d = RunSettings()
    kw: dict = {}
    imu = m.map("imu", required=False)
    if imu is not None:
        for key in ("gyro_noise_deg_per_s_rthz", "gyro_bias_instability_deg_per_h",
                    "accel_noise_m_per_s2_rthz", "accel_bias_instability_m_per_s2",
                    "bias_correlation_time_s"):
            kw[key] = imu.float(key, getattr(d, key), positive=True)
        imu.done()
    odo = m.map("odometer", required=False)
    if odo is not None:
        kw["velocity_noise_m_per_s"] = odo.float("velocity_noise_m_per_s", d.velocity_noise_m_per_s,
                                                 positive=True)
        kw["scale_error"] = odo.float("scale_error", d.scale_error)
        kw["odometer_lever_arm_b_m"] = _vec3(odo, "lever_arm_b_m", d.odometer_lever_arm_b_m)
        odo.done()
    gnss = m.map("gnss", required=False)
    if gnss is not None:
        kw["gnss_lever_arm_b_m"] = _vec3(gnss, "lever_arm_b_m", d.gnss_lever_arm_b_m)
        gnss.done()
    out = m.map("output", required=False)
    if out is not None:
        kw["crs"] = out.str("crs", None)
        out.done()
    st = m.seq("stationary_s", required=False)
    if st is not None:
        windows = []
        for item in st:
            if not isinstance(item, yaml.SequenceNode) or len(item.value) != 2:
                raise InputError(m.path, line_of(item), f"{m.where}.stationary_s: each window is [start, end]")
            a, b = (scalar_value(m.path, v) for v in item.value)
            if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in (a, b)) or not a < b:
                raise InputError(m.path, line_of(item), f"{m.where}.stationary_s: [{a!r}, {b!r}] is not "
                                 "[start, end] seconds with start < end")
            windows.append((float(a), float(b)))
        kw["stationary_s"] = tuple(windows)
    m.done()
    return RunSettings(**{**d.__dict__, **kw})


def _check_distinct_columns(spec: ImportSpec) -> None:
    seen: dict[tuple, ColumnRef] = {}
    for ref in spec.column_refs():
        key = ("pos", ref.position) if ref.name is None else ("name", ref.name)
        if key in seen:
            raise InputError(spec.path, ref.spec_line, f"{ref.label()} is already used "
                             f"(line {seen[key].spec_line}); each quantity needs its own column")
        seen[key] = ref
