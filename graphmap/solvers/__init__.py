"""Nonlinear solvers driven from Python (see /work/shared/GTSAM_NOTES.md: gtsam's own
optimizers make every CustomFactor callback copy the whole Values)."""

from graphmap.solvers.lm import LMResult, LMSettings, optimize
from graphmap.solvers.marginals import PositionMarginals, position_marginals

__all__ = ["LMResult", "LMSettings", "optimize", "PositionMarginals", "position_marginals"]
