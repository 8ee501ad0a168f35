"""What fg-batch and fg-isam2 both read off a solved pass: keyframe states, the odometer
calibration, the odometer robust weights (and their count on the last solver stage), the
quantisation states of the final stage.

Contract: pure functions of a builder (``GraphBuilder`` or the online
``StreamingBuilder``) and a solution ``gtsam.Values``; they call the builder's own
residuals and ``graphmap.graph.builder.kernel_weight`` and nothing else, and return
arrays or ``graphmap.results`` records. Used by ``graphmap.graph.solve_pass`` /
``trajectory_from_solution`` and ``graphmap.online`` (the heading snap, the final
estimate), so both methods map a solution to their output the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import gtsam
import numpy as np

from graphmap.graph.builder import CAL_KEY, OdometerStage, kernel_weight
from graphmap.graph.initial import InitialGuess
from graphmap.graph.pipefactors import keys_of
from graphmap.results import OdometerCalibration, RobustWeights, SolverStage, downweighted_text


# keyframe states of a solution (attitude, position, velocity, biases, calibration C): the
# record the initial guess is given in
KeyframeStates = InitialGuess


def keyframe_states(builder, sol: gtsam.Values, cal_key: int = CAL_KEY) -> KeyframeStates:
    Xk, Vk, Bk = keys_of(builder)
    K = builder.n_keyframes
    biases = [sol.atConstantBias(Bk(k)) for k in range(K)]
    return KeyframeStates(
        R_nb=np.array([sol.atPose3(Xk(k)).rotation().matrix() for k in range(K)]),
        p_n_m=np.array([sol.atPose3(Xk(k)).translation() for k in range(K)]),
        v_n_m_per_s=np.array([sol.atVector(Vk(k)) for k in range(K)]),
        accel_bias_b_m_per_s2=np.array([b.accelerometer() for b in biases]),
        gyro_bias_b_rad_per_s=np.array([b.gyroscope() for b in biases]),
        calibration=sol.atVector(cal_key))


def odometer_calibration(builder, cal: np.ndarray, cal_sigma=(None, None, None)) -> OdometerCalibration:
    """The calibration state C (and its 1-sigma, if computed) as the output record, with the
    stated scale error the builder's prior used."""
    return OdometerCalibration(float(cal[0]), float(cal[1]), float(cal[2]), *cal_sigma,
                               stated_scale_error=float(builder.calibration_prior[0]),
                               stated_scale_error_sigma=float(builder.calibration_prior_sigma[0]))


@dataclass(frozen=True)
class OdometerWeights:
    residuals: np.ndarray  # whitened distance residual per increment
    weights: RobustWeights  # robust weight per increment, at the middle of its interval
    rejected: int  # increments weighted below 0.5

    @property
    def note(self) -> str | None:
        """"n odometer increment(s) down-weighted below 0.5 (slip?)", or None."""
        return downweighted_text(self.rejected) if self.rejected else None


def odometer_weights(builder, sol: gtsam.Values, kernel: str, threshold: float) -> OdometerWeights:
    """The final stage's odometer residuals at ``sol`` and their robust weights."""
    r = builder.distance_residuals(sol)
    w = kernel_weight(kernel, threshold, r)
    t_mid = 0.5 * (builder.t_kf_s[:-1] + builder.t_kf_s[1:])
    return OdometerWeights(r, RobustWeights(t_mid, w), int(np.sum(w < 0.5)))


def with_downweighted(stages, ow: OdometerWeights) -> tuple[SolverStage, ...]:
    """``stages`` with the last one's count of down-weighted odometer increments (at the
    final solution, which is the last stage's)."""
    stages = tuple(stages)
    if not stages or not ow.rejected:
        return stages
    return stages[:-1] + (replace(stages[-1], downweighted=ow.rejected),)


def insert_quantisation_states(builder, values: gtsam.Values, stage: OdometerStage) -> None:
    """Add to ``values`` the per-keyframe pulse fractions (Q) of a final stage with
    quantisation states: those that fit every increment ``stage`` accepts at ``values``
    (``GraphBuilder.quantisation_guess``)."""
    q = builder.quantisation_guess(values, stage)
    Qk = builder.keys()[3]
    for k in range(builder.n_keyframes):
        values.insert(Qk(k), np.array([q[k]]))
