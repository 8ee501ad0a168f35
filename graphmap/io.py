"""Run directories on disk: loading, validation and atomic writing.

A run directory (one survey pass) holds these files; column names are the
constants below, units are SI except where noted.

=========================== ======== ==========================================
file                        required columns / contents
=========================== ======== ==========================================
``run.yaml``                yes      metadata, see ``configs/run_example.yaml``
``imu.csv``                 yes      ``IMU_COLUMNS``: t [s], wx wy wz [rad/s],
                                     fx fy fz [m/s^2], in the sensor axes that
                                     run.yaml ``imu.axes`` declares
``odometer.csv``            yes      ``ODOMETER_COLUMNS``: t [s], count
                                     (cumulative pulses, integer); optional
                                     ``count2`` (a second wheel)
``gnss.csv``                yes (*)  ``GNSS_COLUMNS``: name, lat lon [deg],
                                     h [m, ellipsoidal], sigma_e sigma_n
                                     sigma_u [m]; optional columns ``t`` [s]
                                     and ``chainage`` [m] (cells may be empty)
``markers.csv``             no       ``MARKER_COLUMNS``: t [s], chainage [m]
``truth.csv``               no       ``TRUTH_COLUMNS``: chainage [m], lat lon
                                     [deg], h [m]
``truth_trajectory.csv``    no       ``TRUTH_TRAJECTORY_COLUMNS``: t, lat, lon,
                                     h, vn ve vd [m/s], roll pitch heading
                                     [deg] (radians in memory)
``sim_truth.yaml``          no       simulator truth (``SIM_TRUTH_KEYS``)
``surface.csv``             no       ``SURFACE_COLUMNS``: ground points lat lon
                                     [deg], h [m, ellipsoidal]; optional
                                     ``sigma_u`` [m] (depth of cover,
                                     ``graphmap.asbuilt``)
=========================== ======== ==========================================

(*) Fixes may instead come from RTKLIB ``.pos`` files of the still occupations,
named in run.yaml ``gnss.pos_files: {entry: entry.pos, exit: exit.pos}`` (paths
relative to the run directory); they are averaged on load as ``graphmap import
rtklib-pos`` does, and gnss.csv then holds only the other fixes, or is absent.
``write_run`` writes every fix into gnss.csv (and no ``pos_files``).

Loading (``load_run``) rotates the IMU vectors into the FRD body frame with
``R_body_from_sensor``. Every problem is a ``graphmap.errors.InputError``
naming the file and the 1-based line (CSV: header = line 1, first data row =
line 2; YAML: the line of the offending key), e.g. ``imu.csv:5: column 'wx':
non-numeric value 'abc'``.

Decisions
---------
* CSV columns that the table does not define are **rejected** (line 1): a typo
  such as ``sigma_E`` must not silently drop a column. Column order is free.
* Blank lines inside a CSV are errors (they keep the line numbering honest).
* ``write_run`` writes ``imu.csv`` **in the sensor axes of run.yaml** (the
  body-frame arrays rotated back by ``R_body_from_sensor.T``) and writes
  run.yaml's ``imu.axes`` unchanged, so ``load_run(write_run(run))`` gives back
  both the configuration and the body-frame arrays (bit-exact for FRD and FLU).
* Floats are written with the shortest repr that round-trips (exact).
* Plain YAML scalars such as ``1e-3`` (a string to YAML 1.1) are accepted as
  numbers; quoted strings are not.
* Noise densities and bias instabilities may be zero (negative is an error);
  ``metres_per_pulse``, ``bias_correlation_time_s``, ``pipe_section_m`` and
  GNSS sigmas must be positive.

Writing is atomic: ``write_run`` and ``atomic_directory`` build everything in a
temporary sibling directory and rename it into place only when complete;
``atomic_write_text`` does the same for one file.
"""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
import os
import re
import shutil
import tempfile
import time
import warnings
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import pandas as pd
import yaml

from graphmap import units
from graphmap.config import (
    DEFAULT_CURVATURE_SPAN_M,
    DEFAULT_STATION_INTERVAL_M,
    DEFAULT_TICK_INTERVAL_M,
    RUN_FORMAT,
    GnssConfig,
    ImuModel,
    OdometerModel,
    OutputConfig,
    PipeConfig,
    PosFile,
    RunConfig,
    SiteConfig,
)
from graphmap.errors import InputError
from graphmap.geodesy import check_projected_crs
from graphmap.rundata import (
    GnssFix,
    GroundSurface,
    ImuData,
    Markers,
    OdometerData,
    Run,
    SimulationTruth,
    TruthCentreline,
    TruthTrajectory,
)
from graphmap.yamlnodes import NodeReader, compose, line_of, show

log = logging.getLogger(__name__)
_PROGRESS_ROWS = 500_000  # write_run logs each file of a run with at least this many IMU rows (~1.4 h at 100 Hz)

# --- file names ----------------------------------------------------------------
RUN_YAML = "run.yaml"
IMU_CSV = "imu.csv"
ODOMETER_CSV = "odometer.csv"
GNSS_CSV = "gnss.csv"
MARKERS_CSV = "markers.csv"
TRUTH_CSV = "truth.csv"
TRUTH_TRAJECTORY_CSV = "truth_trajectory.csv"
SIM_TRUTH_YAML = "sim_truth.yaml"
SURFACE_CSV = "surface.csv"

# --- columns per table -----------------------------------------------------------
IMU_COLUMNS = ("t", "wx", "wy", "wz", "fx", "fy", "fz")
IMU_GYRO_COLUMNS = ("wx", "wy", "wz")
IMU_ACCEL_COLUMNS = ("fx", "fy", "fz")
ODOMETER_COLUMNS = ("t", "count")
ODOMETER_OPTIONAL_COLUMNS = ("count2",)
GNSS_COLUMNS = ("name", "lat", "lon", "h", "sigma_e", "sigma_n", "sigma_u")
GNSS_OPTIONAL_COLUMNS = ("t", "chainage")
GNSS_REQUIRED_NAMES = ("entry", "exit")
MARKER_COLUMNS = ("t", "chainage")
TRUTH_COLUMNS = ("chainage", "lat", "lon", "h")
TRUTH_TRAJECTORY_COLUMNS = ("t", "lat", "lon", "h", "vn", "ve", "vd", "roll", "pitch", "heading")
SURFACE_COLUMNS = ("lat", "lon", "h")
SURFACE_OPTIONAL_COLUMNS = ("sigma_u",)

# --- run.yaml defaults (the one place; configs/run_example.yaml documents them) ---
DEFAULT_IMU_AXES = "FRD"
# Microstrain 3DM-GX3-45 (thesis Chapter 6)
DEFAULT_GYRO_NOISE_DEG_PER_S_RTHZ = 0.03
DEFAULT_GYRO_BIAS_INSTABILITY_DEG_PER_H = 18.0
DEFAULT_ACCEL_NOISE_M_PER_S2_RTHZ = 0.0008
DEFAULT_ACCEL_BIAS_INSTABILITY_M_PER_S2 = 0.0004
DEFAULT_BIAS_CORRELATION_TIME_S = 100.0
DEFAULT_ODOMETER_VELOCITY_NOISE_M_PER_S = 0.021
DEFAULT_ODOMETER_SCALE_ERROR = 0.0
DEFAULT_ODOMETER_LEVER_ARM_B_M = (0.0, 0.0, 0.0)
DEFAULT_GNSS_LEVER_ARM_B_M = (0.0, 0.0, 0.0)
DEFAULT_OUTPUT_CRS: str | None = None
DEFAULT_SITE: SiteConfig | None = None  # local ENU origin = the entry fix
DEFAULT_STATIONARY_S = None  # detected from the IMU
DEFAULT_PIPE_SECTION_M = None

# Named sensor axes: R_body_from_sensor (v_body = R @ v_sensor), body = FRD
NAMED_AXES = {
    "FRD": np.eye(3),
    "FLU": np.diag([1.0, -1.0, -1.0]),
}
ROTATION_TOLERANCE = 1e-6  # |R^T R - I| and |det R - 1| allowed for a matrix in imu.axes

RUN_TOP_KEYS = ("format", "name", "imu", "odometer", "gnss", "output", "site", "stationary_s",
                "pipe_section_m", "straight_sections", "pipe")
PIPE_KEYS = ("outer_diameter_m", "min_bend_radius_m", "max_bending_strain", "min_cover_m", "curvature_span_m",
             "tick_interval_m")
RUN_REQUIRED_TOP_KEYS = ("format", "name", "imu", "odometer")
IMU_KEYS = ("axes", "gyro_noise_deg_per_s_rthz", "gyro_bias_instability_deg_per_h",
            "accel_noise_m_per_s2_rthz", "accel_bias_instability_m_per_s2", "bias_correlation_time_s")
ODOMETER_KEYS = ("metres_per_pulse", "velocity_noise_m_per_s", "scale_error", "scale_error_sigma", "lever_arm_b_m")
ODOMETER_REQUIRED_KEYS = ("metres_per_pulse",)
GNSS_KEYS = ("lever_arm_b_m", "pos_files")
OUTPUT_KEYS = ("crs", "station_interval_m")
SITE_KEYS = ("origin_lat_deg", "origin_lon_deg", "origin_h_m")

SIM_TRUTH_KEYS = ("odometer_scale_error", "mount_pitch_deg", "mount_heading_deg",
                  "gyro_bias_turn_on_deg_per_h", "accel_bias_turn_on_m_per_s2", "slips_s",
                  "stationary_s")


# =================================================================================
# YAML with line numbers
# =================================================================================
def _compose(text: str, path: str | Path) -> yaml.Node | None:
    return compose(text, path, lambda exc: f"invalid YAML: {getattr(exc, 'problem', None) or exc}")


# =================================================================================
# run.yaml
# =================================================================================
def parse_run_config(text: str, path: str | Path = RUN_YAML) -> RunConfig:
    """Parse the text of a run.yaml into a RunConfig (SI units, radians)."""
    y = NodeReader(path)
    root = _compose(text, path)
    if root is None:
        raise InputError(path, 1, "empty file; expected the run.yaml keys (format, name, imu, odometer)")
    top = y.mapping(root, "run.yaml", RUN_TOP_KEYS, RUN_REQUIRED_TOP_KEYS)

    fmt_node = top["format"][1]
    fmt = y.string(fmt_node, "format")
    if fmt != RUN_FORMAT:
        raise y.error(fmt_node, f"format must be {RUN_FORMAT!r}, got {fmt!r}")
    name = y.string(top["name"][1], "name")

    imu = _parse_imu(y, top["imu"][1], top["imu"][0])
    odometer = _parse_odometer(y, top["odometer"][1], top["odometer"][0])

    gnss_lever = np.array(DEFAULT_GNSS_LEVER_ARM_B_M, float)
    pos_files: tuple[PosFile, ...] = ()
    if "gnss" in top and not y.is_null(top["gnss"][1]):
        g = y.mapping(top["gnss"][1], "gnss", GNSS_KEYS, owner=top["gnss"][0])
        if "lever_arm_b_m" in g:
            gnss_lever = y.vector3(g["lever_arm_b_m"][1], "gnss.lever_arm_b_m")
        if "pos_files" in g and not y.is_null(g["pos_files"][1]):
            pos_files = _parse_pos_files(y, g["pos_files"], path)

    crs = DEFAULT_OUTPUT_CRS
    station_interval = DEFAULT_STATION_INTERVAL_M
    if "output" in top and not y.is_null(top["output"][1]):
        o = y.mapping(top["output"][1], "output", OUTPUT_KEYS, owner=top["output"][0])
        if "crs" in o and not y.is_null(o["crs"][1]):
            crs_node = o["crs"][1]
            v = y.value(crs_node) if isinstance(crs_node, yaml.ScalarNode) else None
            if isinstance(v, int) and not isinstance(v, bool):
                v = f"EPSG:{v}"
            if not isinstance(v, str) or not v.strip():
                raise y.error(crs_node, "output.crs must be a CRS string such as 'EPSG:32651'")
            try:
                check_projected_crs(v)
            except ValueError as exc:
                raise y.error(crs_node, f"output.crs: {exc}") from None
            crs = v
        if "station_interval_m" in o and not y.is_null(o["station_interval_m"][1]):
            station_interval = y.number(o["station_interval_m"][1], "output.station_interval_m", positive=True)

    site = DEFAULT_SITE
    if "site" in top and not y.is_null(top["site"][1]):
        s = y.mapping(top["site"][1], "site", SITE_KEYS, SITE_KEYS, owner=top["site"][0])
        site = SiteConfig(
            origin_lat_deg=y.number(s["origin_lat_deg"][1], "site.origin_lat_deg", minimum=-90, maximum=90),
            origin_lon_deg=y.number(s["origin_lon_deg"][1], "site.origin_lon_deg", minimum=-180, maximum=180),
            origin_h_m=y.number(s["origin_h_m"][1], "site.origin_h_m"),
        )

    stationary = DEFAULT_STATIONARY_S
    if "stationary_s" in top and not y.is_null(top["stationary_s"][1]):
        stationary = y.windows(top["stationary_s"][1], "stationary_s")

    pipe_section = DEFAULT_PIPE_SECTION_M
    if "pipe_section_m" in top and not y.is_null(top["pipe_section_m"][1]):
        pipe_section = y.number(top["pipe_section_m"][1], "pipe_section_m", positive=True)

    straight = None
    if "straight_sections" in top and not y.is_null(top["straight_sections"][1]):
        straight = y.value(top["straight_sections"][1])
        if not isinstance(straight, bool):
            raise y.error(top["straight_sections"][1], "straight_sections must be true or false "
                          f"(is the pipe laid as straight lengths joined by bends?), got {show(top['straight_sections'][1])}")

    pipe = PipeConfig()
    if "pipe" in top and not y.is_null(top["pipe"][1]):
        pipe = _parse_pipe(y, top["pipe"][1], top["pipe"][0])

    return RunConfig(format=fmt, name=name, imu=imu, odometer=odometer,
                     gnss=GnssConfig(lever_arm_b_m=gnss_lever, pos_files=pos_files), output=OutputConfig(crs=crs, station_interval_m=station_interval),
                     site=site, stationary_s=stationary, pipe_section_m=pipe_section,
                     straight_sections=straight, pipe=pipe)


def _parse_pipe(y: NodeReader, node: yaml.Node, owner: yaml.Node) -> PipeConfig:
    """run.yaml ``pipe``: the product and its limits (every key optional, null = not given)."""
    p = y.mapping(node, "pipe", PIPE_KEYS, owner=owner)

    def num(key: str, default, **kw):
        if key not in p or y.is_null(p[key][1]):
            return default
        return y.number(p[key][1], f"pipe.{key}", **kw)

    return PipeConfig(
        outer_diameter_m=num("outer_diameter_m", None, positive=True),
        min_bend_radius_m=num("min_bend_radius_m", None, positive=True),
        max_bending_strain=num("max_bending_strain", None, positive=True, maximum=1.0),
        min_cover_m=num("min_cover_m", None, minimum=0.0),
        curvature_span_m=num("curvature_span_m", DEFAULT_CURVATURE_SPAN_M, positive=True),
        tick_interval_m=num("tick_interval_m", DEFAULT_TICK_INTERVAL_M, positive=True))


def _parse_axes(y: NodeReader, node: yaml.Node) -> tuple[np.ndarray, str]:
    if isinstance(node, yaml.ScalarNode):
        label = y.value(node)
        if isinstance(label, str) and label in NAMED_AXES:
            return NAMED_AXES[label].copy(), label
        raise y.error(node, f"imu.axes must be one of {', '.join(NAMED_AXES)} or a 3x3 rotation "
                            f"matrix R_body_from_sensor, got {node.value!r}")
    rows = y.sequence(node, "imu.axes", 3)
    R = np.array([[y.number(v, f"imu.axes[{i}][{j}]") for j, v in
                   enumerate(y.sequence(r, f"imu.axes[{i}]", 3))] for i, r in enumerate(rows)])
    if (np.abs(R.T @ R - np.eye(3)).max() > ROTATION_TOLERANCE
            or abs(np.linalg.det(R) - 1.0) > ROTATION_TOLERANCE):
        raise y.error(node, "imu.axes matrix must be a proper rotation (orthonormal, determinant +1)")
    return R, "matrix"


def _parse_imu(y: NodeReader, node: yaml.Node, owner: yaml.Node) -> ImuModel:
    m = y.mapping(node, "imu", IMU_KEYS, owner=owner)

    def num(key: str, default: float, **kw) -> float:
        return y.number(m[key][1], f"imu.{key}", **kw) if key in m else float(default)

    R, label = (_parse_axes(y, m["axes"][1]) if "axes" in m
                else (NAMED_AXES[DEFAULT_IMU_AXES].copy(), DEFAULT_IMU_AXES))
    return ImuModel(
        R_body_from_sensor=R,
        gyro_noise_rad_per_s_rthz=num("gyro_noise_deg_per_s_rthz", DEFAULT_GYRO_NOISE_DEG_PER_S_RTHZ,
                                      minimum=0.0) * units.DEG_PER_S_RTHZ_TO_RAD_PER_S_RTHZ,
        gyro_bias_instability_rad_per_s=num("gyro_bias_instability_deg_per_h",
                                            DEFAULT_GYRO_BIAS_INSTABILITY_DEG_PER_H,
                                            minimum=0.0) * units.DEG_PER_H_TO_RAD_PER_S,
        accel_noise_m_per_s2_rthz=num("accel_noise_m_per_s2_rthz", DEFAULT_ACCEL_NOISE_M_PER_S2_RTHZ,
                                      minimum=0.0),
        accel_bias_instability_m_per_s2=num("accel_bias_instability_m_per_s2",
                                            DEFAULT_ACCEL_BIAS_INSTABILITY_M_PER_S2, minimum=0.0),
        bias_correlation_time_s=num("bias_correlation_time_s", DEFAULT_BIAS_CORRELATION_TIME_S,
                                    positive=True),
        axes_label=label,
    )


def _parse_odometer(y: NodeReader, node: yaml.Node, owner: yaml.Node) -> OdometerModel:
    m = y.mapping(node, "odometer", ODOMETER_KEYS, ODOMETER_REQUIRED_KEYS, owner=owner)
    noise = (y.number(m["velocity_noise_m_per_s"][1], "odometer.velocity_noise_m_per_s", minimum=0.0)
             if "velocity_noise_m_per_s" in m else DEFAULT_ODOMETER_VELOCITY_NOISE_M_PER_S)
    k = DEFAULT_ODOMETER_SCALE_ERROR
    if "scale_error" in m:
        k = y.number(m["scale_error"][1], "odometer.scale_error")
        if not k > -1.0:
            raise y.error(m["scale_error"][1], f"odometer.scale_error must be > -1, got {k:g}")
    k_sigma = (y.number(m["scale_error_sigma"][1], "odometer.scale_error_sigma", positive=True)
               if "scale_error_sigma" in m else None)
    lever = (y.vector3(m["lever_arm_b_m"][1], "odometer.lever_arm_b_m") if "lever_arm_b_m" in m
             else np.array(DEFAULT_ODOMETER_LEVER_ARM_B_M, float))
    return OdometerModel(
        metres_per_pulse=y.number(m["metres_per_pulse"][1], "odometer.metres_per_pulse", positive=True),
        velocity_noise_m_per_s=float(noise),
        scale_error=float(k),
        lever_arm_b_m=lever,
        scale_error_sigma=None if k_sigma is None else float(k_sigma),
    )


def _parse_pos_files(y: NodeReader, item: tuple[yaml.Node, yaml.Node], path) -> tuple[PosFile, ...]:
    """run.yaml gnss.pos_files: {fix name: path of an RTKLIB .pos file} (relative to the
    run directory; the file must exist)."""
    key_node, node = item
    if not isinstance(node, yaml.MappingNode):
        raise y.error(key_node, "gnss.pos_files must map fix names (entry, exit, ...) to .pos file paths")
    out = []
    seen = set()
    for k, v in node.value:
        name = y.string(k, "gnss.pos_files key")
        if name in seen:
            raise y.error(k, f"gnss.pos_files: duplicate fix {name!r}")
        seen.add(name)
        rel = y.string(v, f"gnss.pos_files.{name}")
        target = Path(rel) if Path(rel).is_absolute() else Path(path).parent / rel
        if not target.is_file():
            raise y.error(v, f"gnss.pos_files.{name}: {target} "
                             f"{'does not exist' if not target.exists() else 'is not a regular file'}")
        out.append(PosFile(name, rel, line_of(k)))
    return tuple(out)


def load_run_config(path: str | Path) -> RunConfig:
    """Read and parse a run.yaml file."""
    path = Path(path)
    return parse_run_config(_read_text(path), path)


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise InputError(path, None, "file is missing" if not path.exists() else "not a regular file")
    try:
        return path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot read: {exc}") from None


# --- writing YAML ------------------------------------------------------------------
def _yfloat(x: float) -> str:
    """Shortest exact repr of a float, spelled so that YAML 1.1 reads it as a float."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"cannot write non-finite value {x!r}")
    s = repr(x)
    if "e" in s and "." not in s.split("e")[0]:
        mant, exp = s.split("e")
        s = f"{mant}.0e{exp}"
    return s


def _yunit(x_si: float, si_per_unit: float) -> str:
    """``x_si`` written in a unit (``x_si / si_per_unit``) as the shortest decimal that
    the reader's ``value * si_per_unit`` turns back into exactly ``x_si``: 0.03 deg/s/rtHz,
    not the 0.029999999999999995 that dividing by the factor gives."""
    x_si = float(x_si)
    v = x_si / si_per_unit
    for digits in range(1, 18):
        s = f"{v:.{digits}g}"
        if float(s) * si_per_unit == x_si:
            return _yfloat(float(s))
    return _yfloat(v)


def _yvec(v) -> str:
    return "[" + ", ".join(_yfloat(x) for x in np.asarray(v, float).ravel()) + "]"


def _ywindows(w) -> str:
    return "[" + ", ".join(f"[{_yfloat(a)}, {_yfloat(b)}]" for a, b in w) + "]"


def _ystr(s: str) -> str:
    return json.dumps(str(s))  # a JSON string is a valid YAML double-quoted scalar


def run_config_to_yaml(cfg: RunConfig) -> str:
    """run.yaml text for a RunConfig, in the user-facing units of the key names."""
    imu, odo = cfg.imu, cfg.odometer
    R = np.asarray(imu.R_body_from_sensor, float)
    if imu.axes_label in NAMED_AXES and np.array_equal(R, NAMED_AXES[imu.axes_label]):
        axes = imu.axes_label
    else:
        axes = "[" + ", ".join(_yvec(row) for row in R) + "]"
    lines = [
        f"format: {cfg.format}",
        f"name: {_ystr(cfg.name)}",
        "imu:",
        f"  axes: {axes}  # imu.csv axes; R_body_from_sensor (body = FRD)",
        f"  gyro_noise_deg_per_s_rthz: "
        f"{_yunit(imu.gyro_noise_rad_per_s_rthz, units.DEG_PER_S_RTHZ_TO_RAD_PER_S_RTHZ)}",
        f"  gyro_bias_instability_deg_per_h: "
        f"{_yunit(imu.gyro_bias_instability_rad_per_s, units.DEG_PER_H_TO_RAD_PER_S)}",
        f"  accel_noise_m_per_s2_rthz: {_yfloat(imu.accel_noise_m_per_s2_rthz)}",
        f"  accel_bias_instability_m_per_s2: {_yfloat(imu.accel_bias_instability_m_per_s2)}",
        f"  bias_correlation_time_s: {_yfloat(imu.bias_correlation_time_s)}",
        "odometer:",
        f"  metres_per_pulse: {_yfloat(odo.metres_per_pulse)}",
        f"  velocity_noise_m_per_s: {_yfloat(odo.velocity_noise_m_per_s)}",
        f"  scale_error: {_yfloat(odo.scale_error)}  # measured = (1 + k) * true",
        *([] if odo.scale_error_sigma is None else
          [f"  scale_error_sigma: {_yfloat(odo.scale_error_sigma)}  # 1-sigma of that calibration"]),
        f"  lever_arm_b_m: {_yvec(odo.lever_arm_b_m)}  # IMU -> wheel contact, body FRD",
        "gnss:",
        f"  lever_arm_b_m: {_yvec(cfg.gnss.lever_arm_b_m)}  # IMU -> point gnss.csv positions",
        "output:",
        f"  crs: {'null' if cfg.output.crs is None else _ystr(cfg.output.crs)}",
        *([] if cfg.output.station_interval_m == DEFAULT_STATION_INTERVAL_M else
          [f"  station_interval_m: {_yfloat(cfg.output.station_interval_m)}  # GIS stations layer spacing"]),
    ]
    if cfg.site is not None:
        lines += ["site:",
                  f"  origin_lat_deg: {_yfloat(cfg.site.origin_lat_deg)}",
                  f"  origin_lon_deg: {_yfloat(cfg.site.origin_lon_deg)}",
                  f"  origin_h_m: {_yfloat(cfg.site.origin_h_m)}"]
    if cfg.stationary_s is not None:
        lines.append(f"stationary_s: {_ywindows(cfg.stationary_s)}")
    if cfg.pipe_section_m is not None:
        lines.append(f"pipe_section_m: {_yfloat(cfg.pipe_section_m)}")
    if cfg.straight_sections is not None:
        lines.append(f"straight_sections: {'true' if cfg.straight_sections else 'false'}")
    if cfg.pipe != PipeConfig():
        lines.append("pipe:")
        for key in PIPE_KEYS:
            v = getattr(cfg.pipe, key)
            if v is not None:
                lines.append(f"  {key}: {_yfloat(v)}")
    return "\n".join(lines) + "\n"


# =================================================================================
# sim_truth.yaml
# =================================================================================
def parse_sim_truth(text: str, path: str | Path = SIM_TRUTH_YAML) -> SimulationTruth:
    """Parse sim_truth.yaml (angles in degrees, gyro biases in deg/h) into SI units."""
    y = NodeReader(path)
    root = _compose(text, path)
    if root is None:
        raise InputError(path, 1, "empty file")
    m = y.mapping(root, "sim_truth.yaml", SIM_TRUTH_KEYS, SIM_TRUTH_KEYS)
    k = y.number(m["odometer_scale_error"][1], "odometer_scale_error")
    return SimulationTruth(
        odometer_scale_error=k,
        mount_pitch_rad=y.number(m["mount_pitch_deg"][1], "mount_pitch_deg") * units.DEG_TO_RAD,
        mount_heading_rad=y.number(m["mount_heading_deg"][1], "mount_heading_deg") * units.DEG_TO_RAD,
        gyro_bias_turn_on_rad_per_s=y.vector3(m["gyro_bias_turn_on_deg_per_h"][1],
                                              "gyro_bias_turn_on_deg_per_h") * units.DEG_PER_H_TO_RAD_PER_S,
        accel_bias_turn_on_m_per_s2=y.vector3(m["accel_bias_turn_on_m_per_s2"][1],
                                              "accel_bias_turn_on_m_per_s2"),
        slips_s=y.windows(m["slips_s"][1], "slips_s"),
        stationary_s=y.windows(m["stationary_s"][1], "stationary_s"),
    )


def sim_truth_to_yaml(truth: SimulationTruth) -> str:
    """sim_truth.yaml text (degrees and deg/h in the file, unit-suffixed keys)."""
    return "\n".join([
        "# What only the simulator knows: the true sensor errors of this run.",
        f"odometer_scale_error: {_yfloat(truth.odometer_scale_error)}  # total k, measured = (1 + k) * true",
        f"mount_pitch_deg: {_yunit(truth.mount_pitch_rad, units.DEG_TO_RAD)}",
        f"mount_heading_deg: {_yunit(truth.mount_heading_rad, units.DEG_TO_RAD)}",
        f"gyro_bias_turn_on_deg_per_h: "
        f"{_yvec(np.asarray(truth.gyro_bias_turn_on_rad_per_s, float) / units.DEG_PER_H_TO_RAD_PER_S)}",
        f"accel_bias_turn_on_m_per_s2: {_yvec(truth.accel_bias_turn_on_m_per_s2)}",
        f"slips_s: {_ywindows(truth.slips_s)}  # odometer frozen while moving",
        f"stationary_s: {_ywindows(truth.stationary_s)}",
    ]) + "\n"


# =================================================================================
# CSV reading
# =================================================================================
def _read_header(path: Path) -> list[str]:
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            first = fh.readline()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot read: {exc}") from None
    if not first.strip():
        raise InputError(path, 1, "empty header line; expected the column names")
    try:
        return [c.strip() for c in next(csv.reader([first]))]
    except csv.Error as exc:
        raise InputError(path, 1, f"cannot parse the header: {exc}") from None


def _check_header(path: Path, names: list[str], required: Sequence[str], optional: Sequence[str]) -> None:
    seen = set()
    for c in names:
        if c in seen:
            raise InputError(path, 1, f"duplicate column {c!r}")
        seen.add(c)
    missing = [c for c in required if c not in seen]
    if missing:
        raise InputError(path, 1, f"missing column(s) {', '.join(map(repr, missing))} "
                                  f"(header must contain {', '.join(required)})")
    unknown = [c for c in names if c not in required and c not in optional]
    if unknown:
        allowed = ", ".join(tuple(required) + tuple(optional))
        raise InputError(path, 1, f"unknown column(s) {', '.join(map(repr, unknown))} (allowed: {allowed})")


def _first_line_with_extra_fields(path: Path, n_fields: int) -> int | None:
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            for i, row in enumerate(csv.reader(fh), start=1):
                if len(row) > n_fields:
                    return i
    except (OSError, UnicodeDecodeError, csv.Error):
        pass
    return None


def _read_numeric_csv(path: Path, required: Sequence[str], optional: Sequence[str] = (),
                      min_rows: int = 1, may_be_empty: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """Read a CSV of numbers; every cell must be a finite number, except that the columns
    ``may_be_empty`` may hold empty cells (read as NaN). Returns float64 columns."""
    if not path.is_file():
        raise InputError(path, None, "file is missing" if not path.exists() else "not a regular file")
    names = _read_header(path)
    _check_header(path, names, required, optional)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", pd.errors.ParserWarning)
            df = pd.read_csv(path, header=0, names=names, index_col=False, skip_blank_lines=False,
                             skipinitialspace=True, encoding="utf-8-sig")
    except pd.errors.ParserWarning:
        line = _first_line_with_extra_fields(path, len(names))
        raise InputError(path, line, f"row has more fields than the header's {len(names)}") from None
    except pd.errors.ParserError as exc:
        m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(exc))
        if m:
            raise InputError(path, int(m.group(2)),
                             f"expected {m.group(1)} fields, saw {m.group(3)}") from None
        raise InputError(path, None, f"cannot parse CSV: {exc}") from None
    except (UnicodeDecodeError, OSError, ValueError) as exc:
        raise InputError(path, None, f"cannot parse CSV: {exc}") from None
    if len(df) < min_rows:
        raise InputError(path, 2, f"needs at least {min_rows} data row(s), found {len(df)}")
    out: dict[str, np.ndarray] = {}
    for c in names:
        col = df[c]
        if col.dtype.kind in "iuf":
            values = col.to_numpy(dtype=float)
        else:
            coerced = pd.to_numeric(col, errors="coerce")
            bad = np.flatnonzero(coerced.isna().to_numpy() & col.notna().to_numpy())
            if bad.size:
                i = int(bad[0])
                raise InputError(path, i + 2, f"column {c!r}: non-numeric value {str(col.iloc[i])!r}")
            values = coerced.to_numpy(dtype=float)
        finite = np.isfinite(values) | (np.isnan(values) & (c in may_be_empty))
        if not finite.all():
            i = int(np.flatnonzero(~finite)[0])
            if df.iloc[i].isna().all():
                raise InputError(path, i + 2, "empty line (blank lines are not allowed)")
            what = "empty or NaN" if np.isnan(values[i]) else f"not finite ({float(values[i])!r})"
            raise InputError(path, i + 2, f"column {c!r}: value is {what}")
        out[c] = values
    return out


def _require_strictly_increasing(path: Path, values: np.ndarray, column: str) -> None:
    bad = np.flatnonzero(np.diff(values) <= 0)
    if bad.size:
        i = int(bad[0]) + 1  # index of the offending row
        word = "repeats" if values[i] == values[i - 1] else "goes backwards"
        raise InputError(path, i + 2, f"column {column!r} must be strictly increasing: "
                                      f"{float(values[i])!r} {word} after {float(values[i - 1])!r}")


def _require_range(path: Path, values: np.ndarray, column: str, lo: float, hi: float) -> None:
    bad = np.flatnonzero((values < lo) | (values > hi))
    if bad.size:
        i = int(bad[0])
        raise InputError(path, i + 2, f"column {column!r}: {float(values[i])!r} is outside [{lo}, {hi}]")


def _require_counts(path: Path, values: np.ndarray, column: str) -> np.ndarray:
    bad = np.flatnonzero(values != np.round(values))
    if bad.size:
        i = int(bad[0])
        raise InputError(path, i + 2, f"column {column!r}: pulse count {float(values[i])!r} is not an integer")
    if np.abs(values).max(initial=0.0) > 2.0**53:
        i = int(np.flatnonzero(np.abs(values) > 2.0**53)[0])
        raise InputError(path, i + 2, f"column {column!r}: pulse count {float(values[i])!r} is too large")
    back = np.flatnonzero(np.diff(values) < 0)
    if back.size:
        i = int(back[0]) + 1
        raise InputError(path, i + 2, f"column {column!r}: cumulative count goes backwards "
                                      f"({values[i - 1]:.0f} -> {values[i]:.0f})")
    return values.astype(np.int64)


def read_imu(path: str | Path, R_body_from_sensor: np.ndarray = NAMED_AXES["FRD"]) -> ImuData:
    """imu.csv -> ImuData in the FRD body frame (v_b = R_body_from_sensor @ v_sensor)."""
    path = Path(path)
    c = _read_numeric_csv(path, IMU_COLUMNS, min_rows=2)
    _require_strictly_increasing(path, c["t"], "t")
    R = np.asarray(R_body_from_sensor, float)
    omega_s = np.column_stack([c[k] for k in IMU_GYRO_COLUMNS])
    f_s = np.column_stack([c[k] for k in IMU_ACCEL_COLUMNS])
    if np.array_equal(R, np.eye(3)):
        omega_b, f_b = omega_s, f_s
    else:
        omega_b, f_b = omega_s @ R.T, f_s @ R.T
    return ImuData(t_s=c["t"], omega_b_rad_per_s=np.ascontiguousarray(omega_b),
                   f_b_m_per_s2=np.ascontiguousarray(f_b))


def read_odometer(path: str | Path) -> OdometerData:
    path = Path(path)
    c = _read_numeric_csv(path, ODOMETER_COLUMNS, ODOMETER_OPTIONAL_COLUMNS, min_rows=2)
    _require_strictly_increasing(path, c["t"], "t")
    count = _require_counts(path, c["count"], "count")
    count2 = _require_counts(path, c["count2"], "count2") if "count2" in c else None
    return OdometerData(t_s=c["t"], count=count, count2=count2)


def cell_number(path: str | Path, line: int, column: str, text: str) -> float:
    """One CSV cell as a finite float, or an InputError naming the file, line and column."""
    try:
        v = float(text)
    except ValueError:
        raise InputError(path, line, f"column {column!r}: non-numeric value {text.strip()!r}") from None
    if not math.isfinite(v):
        raise InputError(path, line, f"column {column!r}: value is {'empty or NaN' if v != v else 'not finite'}")
    return v


def read_gnss(path: str | Path, require_ends: bool = True) -> tuple[GnssFix, ...]:
    """gnss.csv -> fixes, in file order. Names must be unique and (``require_ends``)
    include entry and exit."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file is missing" if not path.exists() else "not a regular file")
    names = _read_header(path)
    _check_header(path, names, GNSS_COLUMNS, GNSS_OPTIONAL_COLUMNS)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))[1:]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(path, None, f"cannot parse CSV: {exc}") from None
    fixes: list[GnssFix] = []
    first_line: dict[str, int] = {}
    for i, row in enumerate(rows):
        line = i + 2
        if len(row) != len(names):
            raise InputError(path, line, f"expected {len(names)} fields, saw {len(row)}")
        cell = {k: v.strip() for k, v in zip(names, row)}
        name = cell["name"]
        if not name:
            raise InputError(path, line, "column 'name' is empty")
        if name in first_line:
            raise InputError(path, line, f"duplicate name {name!r} (first on line {first_line[name]})")
        first_line[name] = line

        def num(key: str, optional: bool = False) -> float | None:
            s = cell[key]
            if optional and s == "":
                return None
            return cell_number(path, line, key, s)

        lat, lon, h = num("lat"), num("lon"), num("h")
        if not -90.0 <= lat <= 90.0:
            raise InputError(path, line, f"column 'lat': {lat!r} is outside [-90, 90]")
        if not -180.0 <= lon <= 180.0:
            raise InputError(path, line, f"column 'lon': {lon!r} is outside [-180, 180]")
        sig = []
        for key in ("sigma_e", "sigma_n", "sigma_u"):
            v = num(key)
            if not v > 0:
                raise InputError(path, line, f"column {key!r}: sigma must be positive, got {v!r}")
            sig.append(v)
        t = num("t", optional=True) if "t" in cell else None
        chainage = num("chainage", optional=True) if "chainage" in cell else None
        fixes.append(GnssFix(name=name, lat_deg=lat, lon_deg=lon, h_m=h, sigma_enu_m=np.array(sig),
                             t_s=t, chainage_m=chainage))
    for required in GNSS_REQUIRED_NAMES if require_ends else ():
        if required not in first_line:
            raise InputError(path, None, f"needs a row named {required!r} "
                                         f"(required: {', '.join(GNSS_REQUIRED_NAMES)})")
    return tuple(fixes)


def _gnss_fixes(d: Path, config: RunConfig) -> tuple[GnssFix, ...]:
    """gnss.csv's fixes and those averaged from run.yaml's gnss.pos_files (then gnss.csv
    may be absent); every name once, entry and exit among them."""
    pos = config.gnss.pos_files
    csv_path = d / GNSS_CSV
    fixes = read_gnss(csv_path, require_ends=not pos) if (csv_path.exists() or not pos) else ()
    if not pos:
        return fixes
    # the .pos reader and the occupation averaging live with the importers (which also
    # write run directories); imported here, when a run.yaml asks for them
    from graphmap.importers.occupation import average_occupation
    from graphmap.importers.rtklib import read_pos

    names = {f.name for f in fixes}
    for pf in pos:
        if pf.name in names:
            raise InputError(d / RUN_YAML, pf.line, f"gnss.pos_files: fix {pf.name!r} is also a row of {GNSS_CSV}")
        target = Path(pf.path) if Path(pf.path).is_absolute() else d / pf.path
        fixes = fixes + (average_occupation(read_pos(target), pf.name, target).fix,)
    have = {f.name for f in fixes}
    for required in GNSS_REQUIRED_NAMES:
        if required not in have:
            raise InputError(d / RUN_YAML, None, f"no {required!r} fix: neither a row of {GNSS_CSV} nor in "
                                                 "gnss.pos_files")
    return fixes


def read_markers(path: str | Path) -> Markers:
    path = Path(path)
    c = _read_numeric_csv(path, MARKER_COLUMNS)
    _require_strictly_increasing(path, c["t"], "t")
    return Markers(t_s=c["t"], chainage_m=c["chainage"])


def read_truth(path: str | Path) -> TruthCentreline:
    path = Path(path)
    c = _read_numeric_csv(path, TRUTH_COLUMNS)
    _require_strictly_increasing(path, c["chainage"], "chainage")
    _require_range(path, c["lat"], "lat", -90.0, 90.0)
    _require_range(path, c["lon"], "lon", -180.0, 180.0)
    return TruthCentreline(chainage_m=c["chainage"], lat_deg=c["lat"], lon_deg=c["lon"], h_m=c["h"])


def read_truth_trajectory(path: str | Path) -> TruthTrajectory:
    path = Path(path)
    # a real log's RTK truth may have no attitude or velocity (shared/real: empty columns)
    c = _read_numeric_csv(path, TRUTH_TRAJECTORY_COLUMNS,
                          may_be_empty=("vn", "ve", "vd", "roll", "pitch", "heading"))
    _require_strictly_increasing(path, c["t"], "t")
    _require_range(path, c["lat"], "lat", -90.0, 90.0)
    _require_range(path, c["lon"], "lon", -180.0, 180.0)
    return TruthTrajectory(
        t_s=c["t"], lat_deg=c["lat"], lon_deg=c["lon"], h_m=c["h"],
        v_ned_m_per_s=np.column_stack([c["vn"], c["ve"], c["vd"]]),
        rph_rad=np.column_stack([c["roll"], c["pitch"], c["heading"]]) * units.DEG_TO_RAD,
    )


def read_surface(path: str | Path) -> GroundSurface:
    """surface.csv: ground points ``lat, lon, h[, sigma_u]`` (h ellipsoidal, as gnss.csv;
    sigma_u > 0 when given). At least two points."""
    path = Path(path)
    c = _read_numeric_csv(path, SURFACE_COLUMNS, SURFACE_OPTIONAL_COLUMNS, min_rows=2)
    _require_range(path, c["lat"], "lat", -90.0, 90.0)
    _require_range(path, c["lon"], "lon", -180.0, 180.0)
    sig = c.get("sigma_u")
    if sig is not None and not np.all(sig > 0):
        i = int(np.flatnonzero(~(sig > 0))[0])
        raise InputError(path, i + 2, f"column 'sigma_u': sigma must be positive, got {float(sig[i])!r}")
    return GroundSurface(lat_deg=c["lat"], lon_deg=c["lon"], h_m=c["h"], sigma_u_m=sig)


def _write_surface(run: Run, d: Path) -> None:
    sf = run.surface
    cols = {"lat": sf.lat_deg, "lon": sf.lon_deg, "h": sf.h_m}
    if sf.sigma_u_m is not None:
        cols["sigma_u"] = sf.sigma_u_m
    _write_csv(d / SURFACE_CSV, cols)


def load_run(directory: str | Path) -> Run:
    """Load and validate a run directory (see the module docstring)."""
    d = Path(directory)
    if not d.is_dir():
        raise InputError(d, None, "run directory does not exist" if not d.exists() else "not a directory")
    config = load_run_config(d / RUN_YAML)
    imu = read_imu(d / IMU_CSV, config.imu.R_body_from_sensor)
    odometer = read_odometer(d / ODOMETER_CSV)
    gnss = _gnss_fixes(d, config)
    markers = read_markers(d / MARKERS_CSV) if (d / MARKERS_CSV).exists() else None
    truth = read_truth(d / TRUTH_CSV) if (d / TRUTH_CSV).exists() else None
    traj = (read_truth_trajectory(d / TRUTH_TRAJECTORY_CSV)
            if (d / TRUTH_TRAJECTORY_CSV).exists() else None)
    sim_truth = (parse_sim_truth(_read_text(d / SIM_TRUTH_YAML), d / SIM_TRUTH_YAML)
                 if (d / SIM_TRUTH_YAML).exists() else None)
    surface = read_surface(d / SURFACE_CSV) if (d / SURFACE_CSV).exists() else None
    run = Run(config=config, imu=imu, odometer=odometer, gnss=gnss, markers=markers, truth=truth,
              truth_trajectory=traj, sim_truth=sim_truth, directory=d, surface=surface)
    # physical plausibility (errors raise; warnings and IMU spike repairs land on run.findings)
    from graphmap.plausibility import check_run
    return check_run(run)[0]


# =================================================================================
# Writing
# =================================================================================
CSV_CHUNK_ROWS = 50_000  # rows formatted and written at a time (bounds the memory of the text)


# --- numbers as text, vectorised -------------------------------------------------------
# The cells of every run directory so far are pandas' (Python's) float repr: the shortest
# decimal that reads back to the same double. ``repr`` costs ~1 us a value, most of writing a
# 10 km run (30 million values). ``_format_cells`` finds the same digits for a whole column
# with numpy: in units of 10**k, where one ulp of x is 1 to 10 units, the doubles rounding to
# x are the interval [lo, hi] around y = x / 10**k; a multiple of 10 inside it is the only
# one and the shortest digits; otherwise they are the integer nearest y (repr's rule: the
# shortest, then the nearest). y, lo and hi are computed in x87 extended precision (64-bit
# significand, error < 0.015 units); a value whose decision lies within _MARGIN units of a
# boundary or a tie, or outside 1e-30..1e60 (or zero, inf, NaN), is left to repr (~5 %).
# The text is then laid out per group of equal (exponent, digit count, sign) in a byte
# matrix. Checked against repr on millions of values (tests/test_io.py).
_LD = np.longdouble
_FAST_FLOATS = np.finfo(_LD).nmant >= 63  # else (long double = double) every float goes to repr
_P10_LD = np.cumprod(np.concatenate([[_LD(1)], np.full(27, _LD(10))])).astype(_LD)  # exact to 10**27
_P10_I = 10 ** np.arange(19, dtype=np.int64)
_LOG10_2 = 0.30102999566398120
_MARGIN = 0.02  # units of the last digit
_INT64_MIN = np.iinfo(np.int64).min


def _times_pow10(v: np.ndarray, k: np.ndarray) -> np.ndarray:
    """v * 10**k in long double, integer k with |k| <= 54 (one or two exact powers)."""
    for part in (np.clip(k, -27, 27), k - np.clip(k, -27, 27)):
        p = _P10_LD[np.abs(part)]
        v = np.where(part >= 0, v * p, v / p)
    return v


def _shortest_digits(x: np.ndarray):
    """(ok, D, decpt, n) for float64 x: repr(x)'s digits as the n-digit integer D, |x| =
    0.D x 10**decpt; ok False where the fast path cannot decide (repr decides)."""
    ax = np.abs(x)
    ok = np.isfinite(x) & (ax >= 1e-30) & (ax < 1e60)
    m, e = np.frexp(np.where(ok, ax, 1.0))
    M = (m * 2.0 ** 53).astype(np.int64)  # x = M 2**E exactly
    E = e.astype(np.int64) - 53
    k = np.floor(E * _LOG10_2).astype(np.int64)
    w = _times_pow10(np.ldexp(np.ones(len(x), _LD), E), -k)  # one ulp in units of 10**k
    Mld = M.astype(_LD)
    lo = (Mld - np.where(M == 2 ** 52, _LD(0.25), _LD(0.5))) * w  # below a power of two the ulp halves
    hi = (Mld + _LD(0.5)) * w
    y = Mld * w
    f1 = np.ceil(lo / 10) * 10
    has1 = f1 <= hi
    sure1 = (np.abs(f1 - lo) > _MARGIN) & (np.abs(f1 - hi) > _MARGIN) & (np.abs(f1 - 10 - lo) > _MARGIN)
    D0 = np.rint(y)
    sure0 = (np.abs(np.abs(y - D0) - 0.5) > _MARGIN) & (D0 - lo > _MARGIN) & (hi - D0 > _MARGIN)
    ok &= sure1 & (has1 | sure0) & (w >= 1.0) & (w < 10.0)
    D = np.where(ok, np.where(has1, f1, D0), 1).astype(np.int64)
    tz = np.zeros(len(x), np.int64)
    z = D % 10 == 0
    while z.any():  # strip the trailing zeros
        D = np.where(z, D // 10, D)
        tz += z
        z = (D % 10 == 0) & (D > 0)
    n = np.searchsorted(_P10_I, D, side="right")
    return ok, D, n + k + tz, n


def _digit_matrix(D: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(N, max n) ASCII digits of D; column j the digit of 10**j."""
    width = int(n.max()) if len(n) else 1
    out = np.empty((len(D), width), np.uint8)
    for j in range(width):
        q = D // 10
        out[:, j] = D - q * 10
        D = q
    out += ord("0")
    return out


def _cell_layout(is_int: bool, neg: int, decpt: int, n: int) -> tuple[bytes, list[int]]:
    """The text of a cell with ``n`` digits at ``decpt`` (as Python's repr writes it: positional
    for 1e-4 <= |x| < 1e16, else d.ddde+XX) as a template and the positions of its digits."""
    sign = b"-" if neg else b""
    s = len(sign)
    if is_int:
        return sign + b"0" * n, list(range(s, s + n))
    if decpt <= -4 or decpt > 16:
        ex = decpt - 1
        tail = (b"e-" if ex < 0 else b"e+") + b"%02d" % abs(ex)
        if n == 1:
            return sign + b"0" + tail, [s]
        return sign + b"0." + b"0" * (n - 1) + tail, [s] + list(range(s + 2, s + n + 1))
    if decpt <= 0:
        head = sign + b"0." + b"0" * (-decpt)
        return head + b"0" * n, list(range(len(head), len(head) + n))
    if decpt < n:
        return (sign + b"0" * decpt + b"." + b"0" * (n - decpt),
                list(range(s, s + decpt)) + list(range(s + decpt + 1, s + n + 1)))
    return sign + b"0" * decpt + b".0", list(range(s, s + n))


def _format_cells(values: np.ndarray) -> np.ndarray:
    """(N, width) uint8: row i the cell text of values[i], NUL-padded: float64 as repr (NaN
    an empty cell), integers in decimal."""
    N = len(values)
    is_int = values.dtype.kind in "iu"
    if is_int:
        safe = values.dtype.kind == "i" or N == 0 or int(values.max()) < 2 ** 63
        v = values.astype(np.int64) if safe else np.zeros(N, np.int64)
        ok = (v != _INT64_MIN) & safe
        neg = v < 0
        D = np.abs(np.where(ok, v, 0))
        n = np.maximum(np.searchsorted(_P10_I, D, side="right"), 1)
        decpt = n
    else:
        neg = np.signbit(values)
        if _FAST_FLOATS:
            ok, D, decpt, n = _shortest_digits(values)
        else:
            ok = np.zeros(N, bool)
    blocks = []
    if ok.any():
        idx = np.flatnonzero(ok)
        dig = _digit_matrix(D[idx], n[idx])
        key = (decpt[idx] + 400) * 64 + n[idx] * 2 + neg[idx]
        order = np.argsort(key, kind="stable")
        ks = key[order]
        cuts = np.flatnonzero(np.diff(ks)) + 1
        for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(ks)]])):
            rows, kk = order[a:b], int(ks[a])
            g_n = (kk >> 1) & 31
            tmpl, pos = _cell_layout(is_int, kk & 1, (kk >> 6) - 400, g_n)
            block = np.empty((b - a, len(tmpl)), np.uint8)
            block[:] = np.frombuffer(tmpl, np.uint8)
            block[:, pos] = dig[rows, g_n - 1::-1]
            blocks.append((idx[rows], block))
    slow = np.flatnonzero(~ok)
    texts = np.array([b"" if x != x else repr(x).encode() for x in values[slow].tolist()], dtype=bytes)
    slow_w = texts.dtype.itemsize if len(texts) else 0
    out = np.zeros((N, max([blk.shape[1] for _, blk in blocks] + [slow_w, 1])), np.uint8)
    for rows, block in blocks:
        out[rows, :block.shape[1]] = block
    if len(texts) and slow_w:
        out[slow, :slow_w] = texts.view(np.uint8).reshape(len(texts), slow_w)
    return out


def _csv_rows(arrays: list[np.ndarray]) -> bytes:
    """The lines of equal-length columns: cells joined by ',', each line ending '\n'."""
    parts = []
    for j, a in enumerate(arrays):
        parts.append(_format_cells(a))
        parts.append(np.full((len(a), 1), ord("\n") if j == len(arrays) - 1 else ord(","), np.uint8))
    m = np.concatenate(parts, axis=1).ravel()
    return m[m != 0].tobytes()


def _write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Write a numeric table, byte for byte as ``pd.DataFrame(columns).to_csv(path,
    index=False, lineterminator="\n")`` did, in linear time and bounded memory: CSV_CHUNK_ROWS
    rows at a time, each column formatted by ``_format_cells`` (pandas' csv writer took
    ~2.6 us a cell, repr ~1 us; this ~0.6 us)."""
    names = list(columns)
    arrays = [np.asarray(v) for v in columns.values()]
    n = len(arrays[0]) if arrays else 0
    simple = (len(names) >= 2 and all(a.ndim == 1 and len(a) == n for a in arrays)
              and all(a.dtype == np.float64 or a.dtype.kind in "iu" for a in arrays)
              and all(re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", c) for c in names))
    if not simple:  # a table run directories never hold: pandas' own writer
        pd.DataFrame(columns).to_csv(path, index=False, lineterminator="\n")
        return
    with open(path, "wb") as fh:
        fh.write((",".join(names) + "\n").encode())
        for a in range(0, n, CSV_CHUNK_ROWS):
            fh.write(_csv_rows([x[a:a + CSV_CHUNK_ROWS] for x in arrays]))


def _write_run_yaml(run: Run, d: Path) -> None:
    (d / RUN_YAML).write_text(run_config_to_yaml(run.config), encoding="utf-8")


def _write_imu(run: Run, d: Path) -> None:
    R = np.asarray(run.config.imu.R_body_from_sensor, float)
    omega = np.asarray(run.imu.omega_b_rad_per_s, float)
    f = np.asarray(run.imu.f_b_m_per_s2, float)
    if not np.array_equal(R, np.eye(3)):  # back to the sensor axes that run.yaml declares
        omega, f = omega @ R, f @ R
    cols = {"t": np.asarray(run.imu.t_s, float)}
    cols.update({k: omega[:, i] for i, k in enumerate(IMU_GYRO_COLUMNS)})
    cols.update({k: f[:, i] for i, k in enumerate(IMU_ACCEL_COLUMNS)})
    _write_csv(d / IMU_CSV, cols)


def _write_odometer(run: Run, d: Path) -> None:
    cols = {"t": np.asarray(run.odometer.t_s, float), "count": np.asarray(run.odometer.count, np.int64)}
    if run.odometer.count2 is not None:
        cols["count2"] = np.asarray(run.odometer.count2, np.int64)
    _write_csv(d / ODOMETER_CSV, cols)


def _write_gnss(run: Run, d: Path) -> None:
    header = list(GNSS_COLUMNS)
    with_t = any(f.t_s is not None for f in run.gnss)
    with_chainage = any(f.chainage_m is not None for f in run.gnss)
    header += (["t"] if with_t else []) + (["chainage"] if with_chainage else [])
    with open(d / GNSS_CSV, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        for f in run.gnss:
            s = np.asarray(f.sigma_enu_m, float)
            row = [f.name, repr(float(f.lat_deg)), repr(float(f.lon_deg)), repr(float(f.h_m)),
                   repr(float(s[0])), repr(float(s[1])), repr(float(s[2]))]
            if with_t:
                row.append("" if f.t_s is None else repr(float(f.t_s)))
            if with_chainage:
                row.append("" if f.chainage_m is None else repr(float(f.chainage_m)))
            w.writerow(row)


def _write_markers(run: Run, d: Path) -> None:
    _write_csv(d / MARKERS_CSV, {"t": run.markers.t_s, "chainage": run.markers.chainage_m})


def _write_truth(run: Run, d: Path) -> None:
    t = run.truth
    _write_csv(d / TRUTH_CSV, {"chainage": t.chainage_m, "lat": t.lat_deg, "lon": t.lon_deg, "h": t.h_m})


def _write_truth_trajectory(run: Run, d: Path) -> None:
    tr = run.truth_trajectory
    v = np.asarray(tr.v_ned_m_per_s, float)
    rph = np.asarray(tr.rph_rad, float) / units.DEG_TO_RAD
    _write_csv(d / TRUTH_TRAJECTORY_CSV, {
        "t": tr.t_s, "lat": tr.lat_deg, "lon": tr.lon_deg, "h": tr.h_m,
        "vn": v[:, 0], "ve": v[:, 1], "vd": v[:, 2],
        "roll": rph[:, 0], "pitch": rph[:, 1], "heading": rph[:, 2]})


def _write_sim_truth(run: Run, d: Path) -> None:
    (d / SIM_TRUTH_YAML).write_text(sim_truth_to_yaml(run.sim_truth), encoding="utf-8")


def write_run(run: Run, directory: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``run`` as a run directory, atomically. Returns the directory's path.

    An existing ``directory`` is a FileExistsError unless ``overwrite``; then it is
    replaced as a whole (never merged). ``imu.csv`` is written in the sensor axes
    of ``run.config.imu`` (see the module docstring)."""
    target = Path(directory)
    started = time.perf_counter()

    def step(name: str, write) -> None:
        write(run, tmp)
        if len(run.imu.t_s) >= _PROGRESS_ROWS:  # a long pass: say how far the writing got
            log.info("%s: wrote %s (%.1f s)", run.config.name, name, time.perf_counter() - started)

    with atomic_directory(target, overwrite=overwrite) as tmp:
        step(RUN_YAML, _write_run_yaml)
        step(IMU_CSV, _write_imu)
        step(ODOMETER_CSV, _write_odometer)
        step(GNSS_CSV, _write_gnss)
        if run.markers is not None:
            step(MARKERS_CSV, _write_markers)
        if run.truth is not None:
            step(TRUTH_CSV, _write_truth)
        if run.truth_trajectory is not None:
            step(TRUTH_TRAJECTORY_CSV, _write_truth_trajectory)
        if run.sim_truth is not None:
            step(SIM_TRUTH_YAML, _write_sim_truth)
        if run.surface is not None:
            step(SURFACE_CSV, _write_surface)
    return target


# --- atomic helpers -------------------------------------------------------------------
def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` via a temporary file in the same directory and a rename:
    readers see the old file or the new one, never a partial one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding=encoding, newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def _refuse_existing(path: Path) -> None:
    raise FileExistsError(f"{path} already exists; remove it, or overwrite it (overwrite=True, --overwrite on the command line) "
                          f"or choose another directory")


# Staging directories of the atomic_directory blocks now open. A write into one of them
# (``write_method_outputs(tmp, ...)`` inside ``with atomic_directory(out) as tmp``) is
# already atomic: it goes straight in, without a second staging directory of its own.
_STAGING: set[Path] = set()


def _inside_staging(path: Path) -> bool:
    return any(path == s or s in path.parents for s in _STAGING)


def _refuse_unsafe(path: Path) -> None:
    """A directory that cannot be renamed aside without harm: the current directory,
    one of its ancestors, or a filesystem root (the command line refuses more, see
    graphmap.outdir)."""
    cwd = Path(os.getcwd())
    if path.parent == path or path == cwd or path in cwd.parents:
        raise FileExistsError(f"{path}: refusing to replace the current directory, one holding it, "
                              "or a filesystem root; choose a new directory")


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP back during the block (they are delivered when it
    ends), so that the renames putting a finished directory in place are not torn apart."""
    import signal

    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    held = {getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n)}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def atomic_directory(path: str | Path, overwrite: bool = True,
                     before_replace=None) -> Iterator[Path]:
    """Yield a fresh temporary directory beside ``path`` (``.NAME.tmp-XXXX``); when the
    with-block ends without an exception, rename it to ``path`` (replacing an existing
    directory if ``overwrite``, else FileExistsError). On an exception (including the
    KeyboardInterrupt or ``graphmap.cli.Interrupted`` of a signal) the temporary
    directory is removed and ``path`` is left as it was.

    ``before_replace(path)``, if given, is called just before the rename (after the
    block): it may raise to keep ``path`` as it is (the command line re-checks its
    output rule there, ``graphmap.outdir``). The renames run with SIGINT/SIGTERM/SIGHUP
    held back. The current directory, its ancestors and filesystem roots are never
    replaced. A ``path`` inside the temporary directory of an enclosing
    ``atomic_directory`` (absent, or an empty directory) is written in place: the
    enclosing block makes it atomic."""
    path = Path(os.path.abspath(path))
    _refuse_unsafe(path)
    if _inside_staging(path) and (not os.path.lexists(path) or (path.is_dir() and not any(path.iterdir()))):
        created = not os.path.lexists(path)
        path.mkdir(parents=True, exist_ok=True)
        try:
            yield path
        except BaseException:
            if created:
                shutil.rmtree(path, ignore_errors=True)
            else:  # the enclosing staging directory, emptied again
                for p in path.iterdir():
                    shutil.rmtree(p, ignore_errors=True) if p.is_dir() and not p.is_symlink() else p.unlink()
            raise
        return
    if os.path.lexists(path) and not overwrite:
        _refuse_existing(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        tmp.chmod(0o755)  # mkdtemp makes it private; the result is an ordinary directory
        _STAGING.add(tmp)
        try:
            yield tmp
        finally:
            _STAGING.discard(tmp)
        with _signals_held():
            if before_replace is not None:
                before_replace(path)
            if os.path.lexists(path):
                if not overwrite:
                    _refuse_existing(path)
                if not path.is_dir() or path.is_symlink():
                    raise FileExistsError(f"{path} exists and is not a directory; not replacing it")
                old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
                os.rename(path, old / "d")  # move aside (same filesystem, atomic)
                try:
                    os.rename(tmp, path)
                except BaseException:
                    os.rename(old / "d", path)  # put the old one back
                    shutil.rmtree(old, ignore_errors=True)
                    raise
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
