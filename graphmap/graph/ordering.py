"""Elimination orderings for a pass's graph.

A pass is a chain in time: each keyframe's variables are linked to the next ones
(IMU, odometer) and, through the pipe factors, to the ends of the straight section
or joint span they lie in. Eliminating the keyframes in time order keeps every
separator to a few keyframes plus the global calibration, and costs nothing to
compute; COLAMD found no better ordering on these graphs and, with the calibration
in every odometer factor, took time quadratic in the length (1.2 s at 3 km, 16 x
that of 1 km). The global keys go last and are eliminated apart
(``graphmap.solvers.lm.LinearSolver``).
"""

from __future__ import annotations

import gtsam


def chronological_ordering(key_functions, n_keyframes: int, values: gtsam.Values,
                           last_keys=()) -> gtsam.Ordering:
    """Keyframe by keyframe (each keyframe's keys from ``key_functions``, e.g. (X, V, B, Q),
    those present in ``values``), then every other key of ``values``, ``last_keys`` last."""
    present = set(int(k) for k in values.keys())
    last = [int(k) for k in last_keys if int(k) in present]
    ordering = gtsam.Ordering()
    placed = set(last)
    for k in range(n_keyframes):
        for f in key_functions:
            key = int(f(k))
            if key in present and key not in placed:
                ordering.push_back(key)
                placed.add(key)
    for key in sorted(present - placed):
        ordering.push_back(key)
    for key in last:
        ordering.push_back(key)
    return ordering


def pass_ordering(builder, values: gtsam.Values, cal_key: int) -> gtsam.Ordering:
    """``chronological_ordering`` of a builder's keyframes (X, V, B, Q), the run's single
    variables last: the turn-on bias (if present) and the calibration."""
    return chronological_ordering(builder.keys(), builder.n_keyframes, values, [builder.turn_on_key, cal_key])
