"""Unit conversions, as named constants. Multiply a value in the unit on the
left of ``_TO_`` to get it in the unit on the right (always SI inside graphmap)."""

import math

DEG_TO_RAD = math.pi / 180.0
RAD_TO_DEG = 180.0 / math.pi
DEG_PER_H_TO_RAD_PER_S = DEG_TO_RAD / 3600.0
DEG_PER_S_RTHZ_TO_RAD_PER_S_RTHZ = DEG_TO_RAD
DEG_PER_S_TO_RAD_PER_S = DEG_TO_RAD
G_TO_M_PER_S2 = 9.80665  # standard gravity, for sensors that report in g
MG_TO_M_PER_S2 = 9.80665e-3
