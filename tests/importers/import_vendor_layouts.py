"""Test helpers: write a graphmap Run out in the three vendor log layouts the
importers support, in their exact shape and printed precision, so the tests can
import them back and compare with the originals."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graphmap.rundata import Run
from graphmap.units import G_TO_M_PER_S2, RAD_TO_DEG

# printed precision of each layout, as an absolute bound on the rounding error (SI)
WHITESPACE_DECIMALS = 6  # m/s^2 and deg/s
WHITESPACE_ACCEL_TOL = 0.5e-6
WHITESPACE_GYRO_TOL = 0.5e-6 / RAD_TO_DEG
XSENS_DECIMALS = 6  # m/s^2 and rad/s, as MT Manager exports
XSENS_TOL = 0.5e-6
GX3_DECIMALS = 8  # g and rad/s, as MIP Monitor writes
GX3_ACCEL_TOL = 0.5e-8 * G_TO_M_PER_S2
GX3_GYRO_TOL = 0.5e-8

XSENS_PREAMBLE = """// General information:
//  MT Manager version: 2022.2.0
//  XDA version: 2022.2.0 build 7381 rev 124627 built on 2023-07-19
// Device information:
//  DeviceId: 0080005B
//  ProductCode: MTi-630-8A1G6
//  Firmware Version: 1.12.0
//  Hardware Version: 3.0.0
// Device settings:
//  Filter Profile: General(50.0)
//  Option Flags: Orientation Smoother Disabled, Position/Velocity Smoother Disabled, AHS Disabled, ICC Disabled
// Coordinate system: ENU
"""
GX3_PREAMBLE = """MIP Monitor - ASCII CSV export
Device,3DM-GX3-45,Serial,6225.01234
Rates (Hz),IMU 100,GPS 4
DATA_START
"""
GX3_COLUMNS = ("GPS TFlags,GPS Week,GPS TOW,IMU Timestamp [x800E],IMU Sync Flags [x800F],"
               "IMU Sync Seconds [x800F],IMU Sync Nanoseconds [x800F],"
               "X Accel [x8004],Y Accel [x8004],Z Accel [x8004],"
               "X Gyro [x8005],Y Gyro [x8005],Z Gyro [x8005],X Mag [x8006],Y Mag [x8006],Z Mag [x8006]")


def _shared_clock(run: Run) -> None:
    assert np.array_equal(run.imu.t_s, run.odometer.t_s), "a one-log layout needs IMU and odometer on one clock"


def write_whitespace_200hz(run: Run, path: Path, count_offset: int = 0) -> None:
    """odometer-count accZ(down) accY(right) accX(backward) gyroZ(down) gyroX(backward) gyroY(right);
    m/s^2 and deg/s; a 16-bit counter (written modulo 65536)."""
    _shared_clock(run)
    f, w = run.imu.f_b_m_per_s2, run.imu.omega_b_rad_per_s * RAD_TO_DEG
    c = (run.odometer.count + count_offset) % 65536
    d = WHITESPACE_DECIMALS
    with open(path, "w", encoding="ascii") as fh:
        for k in range(len(c)):
            fh.write(f"{c[k]:d} {f[k, 2]:.{d}f} {f[k, 1]:.{d}f} {-f[k, 0]:.{d}f} "
                     f"{w[k, 2]:.{d}f} {-w[k, 0]:.{d}f} {w[k, 1]:.{d}f}\n")


def write_xsens(run: Run, path: Path, tick0: int, with_odometer: bool = False, count_offset: int = 0) -> None:
    """MT Manager CSV export: x forward, y left, z up; SampleTimeFine in 10 kHz ticks wrapping at 2**32.
    ``with_odometer`` appends an ``Odometer`` column (a 16-bit counter) as a logging PC would."""
    ticks = (np.round(run.imu.t_s * 1e4).astype(np.int64) + tick0) % 2**32
    f = run.imu.f_b_m_per_s2 * np.array([1.0, -1.0, -1.0])
    w = run.imu.omega_b_rad_per_s * np.array([1.0, -1.0, -1.0])
    d = XSENS_DECIMALS
    header = "PacketCounter,SampleTimeFine,Acc_X,Acc_Y,Acc_Z,Gyr_X,Gyr_Y,Gyr_Z"
    if with_odometer:
        _shared_clock(run)
        header += ",Odometer"
        c = (run.odometer.count + count_offset) % 65536
    with open(path, "w", encoding="ascii", newline="\r\n") as fh:
        fh.write(XSENS_PREAMBLE + header + "\n")
        for k in range(len(ticks)):
            fh.write(f"{(51400 + k) % 65536},{ticks[k]},{f[k, 0]:.{d}f},{f[k, 1]:.{d}f},{f[k, 2]:.{d}f},"
                     f"{w[k, 0]:.{d}f},{w[k, 1]:.{d}f},{w[k, 2]:.{d}f}"
                     + (f",{c[k]}" if with_odometer else "") + "\n")


def write_gx3(run: Run, path: Path, tow0: float, with_odometer: bool = False) -> None:
    """MIP Monitor CSV of a 3DM-GX3-45: accel in g, gyro in rad/s, FRD sensor axes, GPS TOW time.
    ``with_odometer`` appends an ``Odometer`` column (a 32-bit counter)."""
    t = run.imu.t_s
    f = run.imu.f_b_m_per_s2 / G_TO_M_PER_S2
    w = run.imu.omega_b_rad_per_s
    d = GX3_DECIMALS
    header = GX3_COLUMNS + (",Odometer" if with_odometer else "")
    if with_odometer:
        _shared_clock(run)
    with open(path, "w", encoding="ascii", newline="\r\n") as fh:
        fh.write(GX3_PREAMBLE + header + "\n")
        for k in range(len(t)):
            tow = tow0 + t[k]
            stamp = int(round(tow * 62500)) % 2**32
            fh.write(f"7,1970,{tow:.6f},{stamp},7,{int(tow)},{int(round((tow % 1) * 1e9))},"
                     f"{f[k, 0]:.{d}f},{f[k, 1]:.{d}f},{f[k, 2]:.{d}f},"
                     f"{w[k, 0]:.{d}f},{w[k, 1]:.{d}f},{w[k, 2]:.{d}f},,,"
                     + (f",{run.odometer.count[k]}" if with_odometer else "") + "\n")
