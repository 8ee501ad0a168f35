"""Factor-graph measurement models, one module per measurement type.

Each module holds pure functions ``*_error_and_jacobians(...)`` (numpy in,
error and analytic Jacobians ``<of>_H_<wrt>`` out) and a constructor that wraps
them in a ``gtsam.CustomFactor`` (or returns a built-in gtsam factor where one
fits). No solver code here.

Modules
-------
``odometer``       wheel distance-increment factor and non-holonomic factor,
                   from the IMU-preintegrated wheel displacement (``WheelPreintegration``).
``gnss``           position prior on the GNSS point with the lever arm.
``zero_velocity``  zero-velocity and no-motion factors for still periods.
"""
