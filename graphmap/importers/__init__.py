"""Importers: real survey logs into graphmap run directories.

The three entry points below are what ``graphmap import ...`` calls; scripts can
call them too. Each either completes or leaves the run directory as it was:
files are written with ``graphmap.io.atomic_directory`` / ``atomic_write_text``.
Every malformed input is a ``graphmap.errors.InputError`` naming file and line.

``import_log(input, spec, out_dir)``
    A delimited text log (IMU + odometer on one clock) + an import spec
    (``graphmap.importers.spec``, ``configs/import_spec_example.yaml``) ->
    ``run.yaml`` (a skeleton: sensor noise and lever arms from the spec's ``run``
    section or the documented defaults), ``imu.csv`` (FRD, SI), ``odometer.csv``,
    and ``import.yaml`` (provenance, and the log clock's GNSS tie when the spec
    gives one). gnss.csv is added afterwards by:
``import_rtklib_pos(pos, name, out_dir, t_s=None)`` / ``import_nmea(path, name, out_dir, t_s=None)``
    A still GNSS occupation -> one robustly averaged row (``occupation``) added to
    or replaced in ``out_dir/gnss.csv``. The row's ``t`` is ``t_s`` when given;
    else, when the log's spec tied its clock to GNSS time, the middle of the
    occupation on the log clock; else empty, which ties ``entry``/``exit`` to the
    first/last still period.
"""

from __future__ import annotations

import csv
import dataclasses
import io as _stdio
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from graphmap import io as runio
from graphmap.config import RUN_FORMAT, GnssConfig, ImuModel, OdometerModel, OutputConfig, RunConfig
from graphmap.errors import InputError
from graphmap.importers.columns import LogData, read_log
from graphmap.importers.nmea import NOMINAL_SD_ENU_M, read_nmea
from graphmap.importers.occupation import OccupationReport, average_occupation
from graphmap.importers.rtklib import read_pos
from graphmap.importers.spec import ImportSpec, load_import_spec
from graphmap.importers.timescales import gpst_seconds_to_utc
from graphmap.rundata import GnssFix
from graphmap.units import DEG_PER_H_TO_RAD_PER_S, DEG_TO_RAD

__all__ = ["ImportReport", "OccupationReport", "import_log", "import_rtklib_pos", "import_nmea",
           "load_import_spec", "read_log", "read_pos", "read_nmea", "PROVENANCE_YAML"]

log = logging.getLogger(__name__)

PROVENANCE_YAML = "import.yaml"
PROVENANCE_FORMAT = "graphmap-import-provenance/1"


@dataclass(frozen=True)
class ImportReport:
    """What ``import_log`` wrote and what it found in the log."""

    input_path: Path
    spec_path: Path
    out_dir: Path
    files: tuple[str, ...]  # file names written into out_dir
    n_samples: int
    t_first_s: float
    t_last_s: float
    median_rate_hz: float
    time_wraps: int  # times the time column wrapped (and was unwrapped)
    counter_wraps: tuple[int, ...]  # per odometer counter
    gaps: int  # intervals longer than 1.5x the median
    distance_m: float | None  # (last - first count) x metres_per_pulse, first counter
    log_zero_gpst_s: float | None  # GNSS tie of the log clock, from the spec
    warnings: tuple[str, ...]

    def summary(self) -> str:
        """A few human-readable lines for the command line (warnings: ``self.warnings``, also logged)."""
        lines = [f"imported {self.input_path} -> {self.out_dir} ({', '.join(self.files)})",
                 f"  {self.n_samples} samples, t {self.t_first_s:.3f} .. {self.t_last_s:.3f} s, "
                 f"{self.median_rate_hz:.2f} Hz median; time wraps {self.time_wraps}, "
                 f"counter wraps {list(self.counter_wraps)}, gaps {self.gaps}"]
        if self.distance_m is not None:
            lines.append(f"  odometer distance {self.distance_m:.3f} m (nominal metres per pulse)")
        lines.append("  GNSS tie: " + ("none (entry/exit = first/last still period)" if self.log_zero_gpst_s is None
                                       else f"log t = 0 at GPS time {self.log_zero_gpst_s:.3f} s"))
        lines.append("  next: graphmap import rtklib-pos|nmea FILE --name entry|exit --out " + str(self.out_dir))
        return "\n".join(lines)


# --- the log ----------------------------------------------------------------------
def _run_config(spec: ImportSpec, name: str) -> RunConfig:
    r = spec.run
    return RunConfig(
        format=RUN_FORMAT, name=name,
        imu=ImuModel(R_body_from_sensor=np.eye(3),
                     gyro_noise_rad_per_s_rthz=r.gyro_noise_deg_per_s_rthz * DEG_TO_RAD,
                     gyro_bias_instability_rad_per_s=r.gyro_bias_instability_deg_per_h * DEG_PER_H_TO_RAD_PER_S,
                     accel_noise_m_per_s2_rthz=r.accel_noise_m_per_s2_rthz,
                     accel_bias_instability_m_per_s2=r.accel_bias_instability_m_per_s2,
                     bias_correlation_time_s=r.bias_correlation_time_s, axes_label="FRD"),
        odometer=OdometerModel(metres_per_pulse=spec.odometer.metres_per_pulse,
                               velocity_noise_m_per_s=r.velocity_noise_m_per_s, scale_error=r.scale_error,
                               lever_arm_b_m=np.array(r.odometer_lever_arm_b_m)),
        gnss=GnssConfig(lever_arm_b_m=np.array(r.gnss_lever_arm_b_m)),
        output=OutputConfig(crs=r.crs), stationary_s=r.stationary_s)


def _csv_text(columns: dict[str, np.ndarray]) -> str:
    buf = _stdio.StringIO()
    pd.DataFrame(columns).to_csv(buf, index=False, lineterminator="\n")
    return buf.getvalue()


def import_log(input_path: str | Path, spec_path: str | Path, out_dir: str | Path,
               overwrite: bool = False, *, guard=None) -> ImportReport:
    """Convert a delimited text log into a run directory (see the module docstring).

    ``out_dir`` must not exist unless ``overwrite`` (then it is replaced as a whole,
    including any gnss.csv: import the log first, the GNSS occupations after).
    ``guard``: a ``graphmap.outdir.OutputGuard`` (the command line's rule), checked
    before the log is read and again before an existing directory is replaced."""
    from graphmap.outdir import output_directory

    input_path, spec_path, out_dir = Path(input_path), Path(spec_path), Path(out_dir)
    if guard is not None:
        guard.check(out_dir)
    spec = load_import_spec(spec_path)
    data: LogData = read_log(input_path, spec)
    if guard is None and out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir} already exists; choose another output directory or overwrite")
    name = spec.name or input_path.stem
    cfg = _run_config(spec, name)
    run_yaml = ("# run.yaml skeleton written by `graphmap import log`\n"
                f"# from {input_path.name} with the spec {spec_path.name}.\n"
                "# CHECK the sensor noise, lever arms and stationary windows below: an importer\n"
                "# cannot read them from the log (spec section 'run', else the thesis' defaults).\n"
                "# gnss.csv is added by `graphmap import rtklib-pos` / `graphmap import nmea`.\n"
                + runio.run_config_to_yaml(cfg))
    runio.parse_run_config(run_yaml, out_dir / runio.RUN_YAML)  # what we write must load
    imu = data.imu
    imu_cols = {"t": imu.t_s}
    imu_cols.update({k: imu.omega_b_rad_per_s[:, i] for i, k in enumerate(runio.IMU_GYRO_COLUMNS)})
    imu_cols.update({k: imu.f_b_m_per_s2[:, i] for i, k in enumerate(runio.IMU_ACCEL_COLUMNS)})
    files = {runio.RUN_YAML: run_yaml, runio.IMU_CSV: _csv_text(imu_cols)}
    distance = None
    if data.odometer is not None:
        odo = {"t": data.odometer.t_s, "count": data.odometer.count}
        if data.odometer.count2 is not None:
            odo["count2"] = data.odometer.count2
        files[runio.ODOMETER_CSV] = _csv_text(odo)
        distance = float(data.odometer.count[-1] - data.odometer.count[0]) * spec.odometer.metres_per_pulse
    provenance = {
        "format": PROVENANCE_FORMAT,
        "input": str(input_path.resolve()),
        "spec": str(spec_path.resolve()),
        "samples": data.n_samples,
        "t_first_s": float(imu.t_s[0]),
        "t_last_s": float(imu.t_s[-1]),
        "log_zero_gpst_s": spec.time.log_zero_gpst_s,
    }
    files[PROVENANCE_YAML] = ("# written by `graphmap import log`: where this run came from; "
                              "log_zero_gpst_s ties the log clock to GPS time\n"
                              + yaml.safe_dump(provenance, sort_keys=False))
    with output_directory(out_dir, "import log", guard) as tmp:
        for fname, text in files.items():
            (tmp / fname).write_text(text, encoding="utf-8", newline="")
    for w in data.warnings:
        log.warning("%s: %s", input_path, w)
    return ImportReport(
        input_path=input_path, spec_path=spec_path, out_dir=out_dir, files=tuple(files),
        n_samples=data.n_samples, t_first_s=float(imu.t_s[0]), t_last_s=float(imu.t_s[-1]),
        median_rate_hz=data.median_rate_hz, time_wraps=data.time_wraps, counter_wraps=data.counter_wraps,
        gaps=data.gaps, distance_m=distance, log_zero_gpst_s=spec.time.log_zero_gpst_s,
        warnings=data.warnings)


# --- GNSS occupations --------------------------------------------------------------
def _read_provenance(out_dir: Path) -> dict | None:
    p = out_dir / PROVENANCE_YAML
    if not p.is_file():
        return None
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError, OSError) as exc:
        raise InputError(p, None, f"cannot read: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != PROVENANCE_FORMAT:
        raise InputError(p, None, f"not a {PROVENANCE_FORMAT} file")
    return doc


def _tie(report: OccupationReport, out_dir: Path, t_s: float | None) -> OccupationReport:
    warnings = list(report.warnings)
    if t_s is not None:
        t, how = float(t_s), "given"
    else:
        prov = _read_provenance(out_dir)
        zero = None if prov is None else prov.get("log_zero_gpst_s")
        t, how = None, "none (first/last still period)"
        if zero is not None:
            if report.t_mid_gpst_s is not None:
                t = report.t_mid_gpst_s - float(zero)
            elif report.tod_mid_utc_s is not None:  # NMEA without a date: by time of day
                utc0 = gpst_seconds_to_utc(float(zero))
                tod0 = utc0.hour * 3600 + utc0.minute * 60 + utc0.second + utc0.microsecond * 1e-6
                t = (report.tod_mid_utc_s - tod0 + 43200.0) % 86400.0 - 43200.0
            if t is not None:
                how = "spec gnss_tie"
                lo, hi = float(prov["t_first_s"]), float(prov["t_last_s"])
                if not lo <= t <= hi:
                    warnings.append(f"the occupation's middle, t = {t:.3f} s on the log clock, is outside "
                                    f"the log ({lo:.3f} .. {hi:.3f} s)")
    if t is None and report.name not in runio.GNSS_REQUIRED_NAMES:
        warnings.append(f"{report.name!r} has no t: only entry/exit are tied to the still periods")
    fix = dataclasses.replace(report.fix, t_s=t)
    return dataclasses.replace(report, fix=fix, t_tie=how, warnings=tuple(warnings))


def _fmt(x: float | None) -> str:
    return "" if x is None else repr(float(x))


def upsert_gnss_row(out_dir: str | Path, fix: GnssFix) -> Path:
    """Add ``fix`` to ``out_dir/gnss.csv`` or replace the row of the same name; create the
    file if absent. Other rows are kept as they are. Atomic."""
    path = Path(out_dir) / runio.GNSS_CSV
    allowed = tuple(runio.GNSS_COLUMNS) + tuple(runio.GNSS_OPTIONAL_COLUMNS)
    rows: list[dict[str, str]] = []
    if path.exists():
        try:
            with open(path, newline="", encoding="utf-8-sig") as fh:
                table = list(csv.reader(fh))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise InputError(path, None, f"cannot read: {exc}") from None
        if not table:
            raise InputError(path, 1, "empty file; expected the gnss.csv header")
        header = [c.strip() for c in table[0]]
        bad = [c for c in header if c not in allowed]
        missing = [c for c in runio.GNSS_COLUMNS if c not in header]
        if bad or missing or len(set(header)) != len(header):
            raise InputError(path, 1, f"not a gnss.csv header (columns {', '.join(allowed)})")
        for i, row in enumerate(table[1:]):
            if len(row) != len(header):
                raise InputError(path, i + 2, f"expected {len(header)} fields, saw {len(row)}")
            rows.append({k: v.strip() for k, v in zip(header, row)})
    s = np.asarray(fix.sigma_enu_m, float)
    new = {"name": fix.name, "lat": _fmt(fix.lat_deg), "lon": _fmt(fix.lon_deg), "h": _fmt(fix.h_m),
           "sigma_e": _fmt(s[0]), "sigma_n": _fmt(s[1]), "sigma_u": _fmt(s[2]),
           "t": _fmt(fix.t_s), "chainage": _fmt(fix.chainage_m)}
    names = [r.get("name") for r in rows]
    if fix.name in names:
        rows[names.index(fix.name)] = new
    else:
        rows.append(new)
    columns = list(runio.GNSS_COLUMNS) + [c for c in runio.GNSS_OPTIONAL_COLUMNS
                                          if any(r.get(c, "") != "" for r in rows)]
    buf = _stdio.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([r.get(c, "") for c in columns])
    from graphmap.outdir import record_written

    written = runio.atomic_write_text(path, buf.getvalue())
    record_written(out_dir, runio.GNSS_CSV)  # graphmap's file now: `import log --overwrite` may replace it
    return written


def _import_occupation(report: OccupationReport, out_dir: Path, t_s: float | None) -> OccupationReport:
    report = _tie(report, out_dir, t_s)
    upsert_gnss_row(out_dir, report.fix)
    for w in report.warnings:
        log.warning("%s: %s", report.source, w)
    return report


def _check_name(name: str) -> None:
    if not name or name != name.strip() or any(c in name for c in ",\"\n\r"):
        raise InputError(None, None, f"GNSS point name {name!r} must be non-empty, without commas, "
                         "quotes or surrounding spaces")


def import_rtklib_pos(pos_path: str | Path, name: str, out_dir: str | Path,
                      t_s: float | None = None) -> OccupationReport:
    """Average the still occupation in an RTKLIB .pos file into the row ``name`` of
    ``out_dir/gnss.csv`` (see ``graphmap.importers.occupation`` for the rules)."""
    _check_name(name)
    pos_path = Path(pos_path)
    report = average_occupation(read_pos(pos_path), name, pos_path)
    return _import_occupation(report, Path(out_dir), t_s)


def import_nmea(path: str | Path, name: str, out_dir: str | Path,
                t_s: float | None = None) -> OccupationReport:
    """Average the still occupation in an NMEA log (GGA, with GST sd when present) into
    the row ``name`` of ``out_dir/gnss.csv``."""
    _check_name(name)
    path = Path(path)
    report = average_occupation(read_nmea(path), name, path, nominal_sd_enu_m=NOMINAL_SD_ENU_M)
    return _import_occupation(report, Path(out_dir), t_s)
