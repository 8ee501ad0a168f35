"""The graph's variable keys and reading a variable whatever its type.

Per keyframe k: ``X(k)`` Pose3, ``V(k)`` velocity, ``B(k)`` imuBias.ConstantBias (the
total bias), ``Q(k)`` quantisation state; once per run: ``C(0)`` the odometer
calibration [k, mount pitch, mount heading] and ``T(offset)`` the IMU's turn-on bias (a
ConstantBias; ``graphmap.factors.bias``). ``offset`` is the builder's key offset (two
passes in one graph each have their own turn-on bias; they share C).
"""

from __future__ import annotations

import gtsam
from gtsam.symbol_shorthand import C, T

CAL_KEY = C(0)
_BIAS_LETTERS = frozenset((ord("b"), ord("t")))


def turn_on_key(key_offset: int = 0) -> int:
    """The turn-on bias of the pass whose keyframe keys are offset by ``key_offset``."""
    return T(key_offset)


def value_of(values: gtsam.Values, key: int):
    """The variable ``key`` of ``values`` as its own type (Pose3, ConstantBias or vector)."""
    c = gtsam.Symbol(key).chr()
    if c == ord("x"):
        return values.atPose3(key)
    if c in _BIAS_LETTERS:
        return values.atConstantBias(key)
    return values.atVector(key)
