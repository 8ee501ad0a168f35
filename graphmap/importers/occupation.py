"""Robust averaging of a still GNSS occupation (a pipe end) into one gnss.csv row.

Rules (README.md ("Importing real survey logs") explains them to users)
------------------------------------------------
* Only fixed epochs are used. With none, float epochs are used instead, with a
  warning, and the final sigmas are multiplied by ``FLOAT_SIGMA_INFLATION`` (3):
  a float solution's formal sd says nothing about its unresolved-ambiguity bias,
  which over a short still occupation does not show in the scatter either.
  Single, DGPS, SBAS, PPP and invalid epochs are never used. No fixed and no
  float epoch: InputError.
* Outliers: in local ENU about the median, an epoch is rejected when any axis is
  more than ``OUTLIER_K`` (3.5) robust sigmas from the median; the robust sigma is
  1.4826 x MAD per axis, floored at ``MAD_FLOOR_M`` (5 mm) so that quantised or
  nearly identical epochs do not turn millimetre differences into outliers.
* Position: the mean of the kept epochs.
* Sigma per axis (E, N, U): ``sqrt(scatter**2 + reported**2)``, where
  ``scatter`` is the sample standard deviation of the kept epochs (0 for one
  epoch) and ``reported`` the median of their reported sd (RTKLIB sde/sdn/sdu;
  NMEA: GST when present, else the nominal RTK sd). The scatter is deliberately
  NOT divided by sqrt(n): epochs seconds apart are strongly correlated
  (multipath, the same ambiguities), so averaging them does not beat down the
  error the way independent samples would. Then the float inflation, then a
  floor of ``MIN_SIGMA_M`` (1 mm) so the prior is never infinitely tight.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graphmap.errors import InputError
from graphmap.geodesy import LocalFrame
from graphmap.rundata import GnssFix

FIX, FLOAT, SINGLE, OTHER = "fix", "float", "single", "other"
FLOAT_SIGMA_INFLATION = 3.0
OUTLIER_K = 3.5
MAD_TO_SIGMA = 1.4826
MAD_FLOOR_M = 0.005
MIN_SIGMA_M = 0.001


@dataclass(frozen=True)
class Epoch:
    """One GNSS solution epoch, as read from a .pos or NMEA file."""

    line: int  # where it is in its file
    lat_deg: float
    lon_deg: float
    h_m: float  # ellipsoidal
    quality: str  # FIX, FLOAT, SINGLE or OTHER
    sd_enu_m: np.ndarray | None  # (3,) reported 1-sigma east, north, up; None when not given
    t_gpst_s: float | None  # GPS time, seconds since 1980-01-06, when the date is known
    tod_utc_s: float | None = None  # UTC time of day, when only that is known (NMEA GGA)


@dataclass(frozen=True)
class OccupationReport:
    """How an occupation was averaged: the row written and the evidence for it."""

    name: str
    source: Path
    fix: GnssFix
    n_epochs: int
    n_fix: int
    n_float: int
    n_single: int
    n_other: int
    fix_percent: float  # fixed epochs / all epochs x 100
    used_quality: str  # FIX, or FLOAT as a fallback
    n_used: int  # epochs kept after outlier rejection
    n_rejected: int  # outliers among the epochs of the used quality
    scatter_enu_m: np.ndarray  # (3,) sample std of the kept epochs
    reported_sd_enu_m: np.ndarray  # (3,) median reported sd of the kept epochs
    sigma_inflation: float
    t_mid_gpst_s: float | None  # middle of the kept epochs, GPS time, when known
    tod_mid_utc_s: float | None  # middle of the kept epochs, UTC time of day (NMEA without a date)
    t_tie: str  # how fix.t_s was set: "none (first/last still period)", "given", "spec gnss_tie"
    warnings: tuple[str, ...]

    def summary(self) -> str:
        """A few human-readable lines for the command line (warnings: ``self.warnings``, also logged)."""
        f, s = self.fix, np.asarray(self.fix.sigma_enu_m) * 1e3
        t = "" if f.t_s is None else f" t={f.t_s:.3f} s"
        lines = [f"{self.name}: lat {f.lat_deg:.9f} lon {f.lon_deg:.9f} h {f.h_m:.4f} m{t} "
                 f"(sigma e/n/u {s[0]:.1f}/{s[1]:.1f}/{s[2]:.1f} mm) from {self.source}",
                 f"  {self.n_epochs} epochs: {self.n_fix} fix ({self.fix_percent:.1f} %), {self.n_float} float, "
                 f"{self.n_single} single, {self.n_other} other; used {self.n_used} {self.used_quality}, "
                 f"rejected {self.n_rejected}; time tie: {self.t_tie}"]
        return "\n".join(lines)


def average_occupation(epochs: list[Epoch], name: str, source: Path,
                       nominal_sd_enu_m: np.ndarray | None = None) -> OccupationReport:
    """Average a still occupation. ``nominal_sd_enu_m`` stands in for epochs without a
    reported sd. The returned fix has ``t_s=None``; callers tie it to the log clock."""
    if not epochs:
        raise InputError(source, None, "no solution epochs in the file")
    counts = {q: sum(1 for e in epochs if e.quality == q) for q in (FIX, FLOAT, SINGLE, OTHER)}
    warnings: list[str] = []
    if counts[FIX]:
        used_q, inflation = FIX, 1.0
    elif counts[FLOAT]:
        used_q, inflation = FLOAT, FLOAT_SIGMA_INFLATION
        warnings.append(f"no fixed epochs: using {counts[FLOAT]} float epochs, sigma x{inflation:g}")
    else:
        raise InputError(source, None, f"no usable epochs: {len(epochs)} epochs, none fixed or float "
                         f"({counts[SINGLE]} single, {counts[OTHER]} other); an RTK/PPK fixed or "
                         "float solution of the occupation is needed")
    cand = [e for e in epochs if e.quality == used_q]
    lat = np.array([e.lat_deg for e in cand])
    lon = np.array([e.lon_deg for e in cand])
    h = np.array([e.h_m for e in cand])
    frame = LocalFrame(float(np.median(lat)), float(np.median(lon)), float(np.median(h)))
    enu = np.atleast_2d(frame.geodetic_to_enu(lat, lon, h))
    med = np.median(enu, axis=0)
    robust = np.maximum(MAD_TO_SIGMA * np.median(np.abs(enu - med), axis=0), MAD_FLOOR_M)
    keep = np.all(np.abs(enu - med) <= OUTLIER_K * robust, axis=1)
    kept = enu[keep]
    n_rej = int(np.count_nonzero(~keep))
    if n_rej:
        lines = ", ".join(str(e.line) for e, k in zip(cand, keep) if not k)
        warnings.append(f"{n_rej} outlier epoch(s) rejected (lines {lines[:200]})")
    mean = kept.mean(axis=0)
    scatter = kept.std(axis=0, ddof=1) if len(kept) > 1 else np.zeros(3)
    sds = [e.sd_enu_m if e.sd_enu_m is not None else nominal_sd_enu_m
           for e, k in zip(cand, keep) if k]
    if any(s is None for s in sds):
        raise InputError(source, None, "epochs carry no reported sd and no nominal sd was given")
    reported = np.median(np.abs(np.array(sds, dtype=float)), axis=0)
    sigma = np.maximum(np.sqrt(scatter**2 + reported**2) * inflation, MIN_SIGMA_M)
    lat_m, lon_m, h_m = frame.enu_to_geodetic(mean)
    times = [e.t_gpst_s for e, k in zip(cand, keep) if k]
    t_mid = None if any(t is None for t in times) else 0.5 * (min(times) + max(times))
    tods = [e.tod_utc_s for e, k in zip(cand, keep) if k]
    tod_mid = None if any(t is None for t in tods) else 0.5 * (min(tods) + max(tods))
    if not (np.isfinite([lat_m, lon_m, h_m]).all() and np.isfinite(sigma).all()):
        raise InputError(source, None, "the averaged position is not finite; the epochs' coordinates are "
                         "not positions on the Earth")
    fix = GnssFix(name=name, lat_deg=float(lat_m), lon_deg=float(lon_m), h_m=float(h_m),
                  sigma_enu_m=sigma, t_s=None)
    return OccupationReport(
        name=name, source=source, fix=fix, n_epochs=len(epochs), n_fix=counts[FIX],
        n_float=counts[FLOAT], n_single=counts[SINGLE], n_other=counts[OTHER],
        fix_percent=100.0 * counts[FIX] / len(epochs), used_quality=used_q, n_used=int(len(kept)),
        n_rejected=n_rej, scatter_enu_m=scatter, reported_sd_enu_m=reported, sigma_inflation=inflation,
        t_mid_gpst_s=t_mid, tod_mid_utc_s=tod_mid, t_tie="none (first/last still period)", warnings=tuple(warnings))
