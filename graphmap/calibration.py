"""The pass's odometer calibration against the one run.yaml states: is it stale?

An estimator with a prior on the odometer scale error k (measured = (1 + k) true)
reports run.yaml's value (the prior's mean), the prior's sigma in force, and its own
estimate with its posterior sigma (``graphmap.results.OdometerCalibration``). When the
estimate lies more than ``STALE_SIGMAS`` posterior sigmas from the stated value, this
pass has measured a different calibration: the stated one is stale, and the run.yaml
lines that state what the pass measured are offered for the next pass with the same
wheel. Needs no truth; the report and metrics.json (``calibration_vs_run_yaml``) show it.
"""

from __future__ import annotations

from dataclasses import dataclass

from graphmap.results import OdometerCalibration

STALE_SIGMAS = 3.0
"""The stated k is stale when the estimate is farther than this many posterior sigmas."""


@dataclass(frozen=True)
class StatedCalibrationCheck:
    """k estimated on this pass against run.yaml's ``odometer.scale_error``."""

    stated: float  # run.yaml odometer.scale_error
    stated_sigma: float  # the prior sigma in force (run.yaml's odometer.scale_error_sigma or the default)
    estimate: float
    sigma: float  # posterior 1-sigma of the estimate
    difference_sigmas: float  # (estimate - stated) / sigma
    stale: bool  # |difference_sigmas| > STALE_SIGMAS
    run_yaml_lines: str  # the odometer lines to paste into run.yaml (what this pass measured)

    def summary(self) -> str:
        word = "STALE" if self.stale else "consistent"
        return (f"odometer calibration {word}: run.yaml k {self.stated * 100:+.2f} %, this pass "
                f"{self.estimate * 100:+.2f} % +- {self.sigma * 100:.2f} % ({self.difference_sigmas:+.1f} sigma)")


def stated_calibration_check(cal: OdometerCalibration | None) -> StatedCalibrationCheck | None:
    """None when the method has no prior on k or no posterior sigma of it."""
    if (cal is None or cal.stated_scale_error is None or cal.stated_scale_error_sigma is None
            or cal.scale_error_sigma is None or not cal.scale_error_sigma > 0):
        return None
    d = (cal.scale_error - cal.stated_scale_error) / cal.scale_error_sigma
    lines = ("odometer:\n"
             f"  scale_error: {cal.scale_error:.5f}        # measured on this pass\n"
             f"  scale_error_sigma: {cal.scale_error_sigma:.5f}  # its 1-sigma")
    return StatedCalibrationCheck(stated=cal.stated_scale_error, stated_sigma=cal.stated_scale_error_sigma,
                                  estimate=cal.scale_error, sigma=cal.scale_error_sigma, difference_sigmas=d,
                                  stale=bool(abs(d) > STALE_SIGMAS), run_yaml_lines=lines)
