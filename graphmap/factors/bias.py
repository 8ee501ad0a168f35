"""The IMU bias as a turn-on constant plus a first-order Gauss-Markov in-run part.

A MEMS IMU's bias is, per power-up, a constant c (the turn-on bias, drawn anew at each
start: the datasheet's "bias repeatability") plus a slowly wandering in-run part m(t),
modelled as first-order Gauss-Markov of stationary sigma s (the datasheet's "bias
instability") and correlation time tau:

    b(t) = c + m(t),    dm/dt = -m / tau + w,   E[w w] = 2 s^2 / tau.

Discretised over an interval dt (exactly, no small-dt approximation):

    m_j = phi m_i + w_ij,   phi = exp(-dt / tau),   Var(w_ij) = s^2 (1 - phi^2),

so, for the total bias b_k = c + m_k that the IMU factors see,

    b_j - phi b_i - (1 - phi) c = w_ij                         (``step_factor``)
    b_0 - c ~ N(0, s^2)   (m is stationary)                    (``start_factor``)

Both are linear in the biases, so they are gtsam ``JacobianFactor``s wrapped in a
``LinearContainerFactor`` (exact for ``imuBias.ConstantBias``, a vector space; C++, no
Python callback). Their tangent order is gtsam's: [accelerometer, gyro].

Why not gtsam's random walk (``CombinedImuFactor``): a random walk of the Gauss-Markov's
short-term density s sqrt(2 / tau) lets the bias drift without bound, by s sqrt(2 T / tau)
after T seconds - 5.4 s over a 1463 s pass at tau = 100 s, where the Gauss-Markov stays
within s of c. On passes many tau long that freedom is tilt and heading the estimator
need not allow, and it inflates its sigma (issues 12 and 21).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np


@dataclass(frozen=True)
class GaussMarkovBias:
    """Stationary sigmas of the in-run part, [accelerometer m/s^2 x3, gyro rad/s x3], and
    its correlation time."""

    sigma_b: np.ndarray  # (6,) [accel, gyro], gtsam's ConstantBias order
    tau_s: float

    @staticmethod
    def from_instability(accel_m_per_s2: float, gyro_rad_per_s: float, tau_s: float,
                         floor_accel: float = 1e-7, floor_gyro: float = 1e-9) -> "GaussMarkovBias":
        """From run.yaml's in-run instabilities (floored: a zero sigma would be a constraint)."""
        s = np.array([max(accel_m_per_s2, floor_accel)] * 3 + [max(gyro_rad_per_s, floor_gyro)] * 3)
        return GaussMarkovBias(s, float(tau_s))

    def step(self, dt_s: float) -> tuple[float, np.ndarray]:
        """(phi, sigma of w) over an interval of ``dt_s`` seconds."""
        phi = float(np.exp(-max(dt_s, 0.0) / self.tau_s))
        return phi, self.sigma_b * np.sqrt(max(1.0 - phi * phi, 1e-12))


def _zero_point(*keys: int) -> gtsam.Values:
    vals = gtsam.Values()
    for k in keys:
        vals.insert(k, gtsam.imuBias.ConstantBias())
    return vals


def step_factor(bias_i_key: int, bias_j_key: int, turn_on_key: int, model: GaussMarkovBias,
                dt_s: float) -> gtsam.LinearContainerFactor:
    """b_j - phi b_i - (1 - phi) c = w, w ~ N(0, s^2 (1 - phi^2)) (module docstring)."""
    phi, sigma = model.step(dt_s)
    eye = np.eye(6)
    jf = gtsam.JacobianFactor(bias_i_key, -phi * eye, bias_j_key, eye, turn_on_key, -(1.0 - phi) * eye,
                              np.zeros(6), gtsam.noiseModel.Diagonal.Sigmas(sigma))
    return gtsam.LinearContainerFactor(jf, _zero_point(bias_i_key, bias_j_key, turn_on_key))


def start_factor(bias_0_key: int, turn_on_key: int, model: GaussMarkovBias) -> gtsam.LinearContainerFactor:
    """b_0 - c ~ N(0, s^2): the in-run part starts in its stationary distribution."""
    eye = np.eye(6)
    jf = gtsam.JacobianFactor(bias_0_key, eye, turn_on_key, -eye, np.zeros(6),
                              gtsam.noiseModel.Diagonal.Sigmas(model.sigma_b))
    return gtsam.LinearContainerFactor(jf, _zero_point(bias_0_key, turn_on_key))
