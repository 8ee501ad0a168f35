"""graphmap: the 3-D centreline of a buried pipe from one pass of a probe carrying
a MEMS IMU and a wheel odometer, with GNSS at the pipe's entry and exit, by
factor-graph smoothing (GTSAM), compared against the EKF family of the
reference thesis.

Conventions (the contract every module keeps)
---------------------------------------------
Frames
    ``e`` ECEF (WGS84). ``n`` local level **East-North-Up**, a tangent plane fixed
    to the Earth at the run's origin (the entry fix unless run.yaml gives a site);
    it suits ``gtsam.PreintegrationCombinedParams.MakeSharedU``. ``b`` the IMU
    body, **Forward-Right-Down** (x along the pipe). ``o`` the odometer frame:
    body rotated by the mount misalignment, ``R_bo = Rz(mount_heading) Ry(mount_pitch)``.
Names
    Quantities carry their frame: ``R_nb`` (``v_n = R_nb @ v_b``), ``p_n_m``,
    ``v_n_m_per_s``, ``omega_b_rad_per_s``, ``f_b_m_per_s2``, ``lever_b_m``.
    Jacobians are ``<of>_H_<wrt>`` as in GTSAM.
Units
    SI and radians inside; config keys carry units in their names and are
    converted once, on load (``graphmap.units``).
Odometer
    Cumulative pulse counts; ``measured distance = (1 + k) * true distance``.
GTSAM tangent orders
    ``Pose3``: [rotation, translation], right (body-frame) perturbation;
    ``NavState``-like deltas: [rot, pos, vel]; ``imuBias.ConstantBias``:
    [accelerometer, gyro].
Tables
    Run-directory files and their columns are described in ``graphmap.io``;
    in memory a run is a ``graphmap.rundata.Run`` (frozen dataclasses).
Layering (imports point one way)
    units, errors, config, rundata, geodesy, io -> sim -> alignment ->
    factors, ekf -> graph, solvers -> evaluate -> plots, report -> pipeline -> cli
"""

__version__ = "0.1.0"
