"""Pipe-geometry factors: a point on a straight line, and an arc length.

Point on a line (straight sections; two-way association)
--------------------------------------------------------
Three IMU positions ``p_a, p_c`` (the line's ends) and ``p_b`` (the point); the
residual is the offset of ``p_b`` from the line through ``p_a`` and ``p_c``, in a
fixed basis ``E`` (3x2, orthonormal, perpendicular to the nominal direction of the
line, chosen when the factor is made)::

    w = p_c - p_a,  L = |w|,  u = w / L,  P = I - u u^T,  d = p_b - p_a
    e = E^T P d                                             (2,)

    e_H_d = E^T P
    e_H_w = -E^T (u d^T + (u^T d) I) P / L
    e_H_pa = -e_H_d - e_H_w,   e_H_pb = e_H_d,   e_H_pc = e_H_w

``P d`` is perpendicular to ``u``, and ``u`` stays within a few degrees of the
nominal direction, so the two rows carry the whole offset (to second order).
In a straight section every keyframe between the section's first and last is
such a point (a collinearity constraint over the section's full length); in the
two-way graph a keyframe of one pass is a point on the chord between the two
keyframes of the other pass that bracket it.

Axis along the line (straight sections)
---------------------------------------
The probe's axis of travel, the odometer axis ``a_b(cal) = R_bo(mount_pitch,
mount_heading) e_x`` (body frame), resolved in ``n`` at keyframe k, is the
direction of the section's line::

    e = E^T (R_k a_b - u)                                   (2,)
    e_H_rot_k = -E^T R_k [a_b]x        e_H_cal = E^T R_k [0, da/dpitch, da/dheading]
    e_H_pa = E^T P / L,  e_H_pc = -E^T P / L                 (u = (p_c - p_a) / L)

    a_b = [cos h cos p, sin h cos p, -sin p]
    da/dp = [-cos h sin p, -sin h sin p, -cos p],  da/dh = [-sin h cos p, cos h cos p, 0]

Roll about the axis leaves ``R a_b`` unchanged: the factor sees the heading and
pitch of the axis only. It ties the track (positions) to the attitude (gyro)
along every straight, which the non-holonomic factor does only loosely (0.01 m/s
sideways is 2 deg at 0.3 m/s), so the bends' gyro-measured angles fix the
sections' relative directions; with the roll changing between sections it also
observes the mount angles.

Arc length (joints as chainage checkpoints)
-------------------------------------------
Positions ``p_0 .. p_n`` of consecutive keyframes; the residual is the length of
the polyline through them less a known length ``s``::

    e = sum_i |p_{i+1} - p_i| - s                           (1,)
    e_H_p_i = u_{i-1}^T - u_i^T     (u_i = unit(p_{i+1} - p_i); missing terms are 0)

At 0.3 m between keyframes a chord is shorter than the arc by L theta^2 / 24
(< 0.1 mm in a 30 deg / 0.6 m bend), so the polyline is the arc.

Keys are Pose3 (``X``); positions enter through the translation, whose tangent
(right perturbation ``p -> p + R dt``) gives ``p_H_pose = [0, R]``.
"""

from __future__ import annotations

import gtsam
import numpy as np

_MIN_LENGTH_M = 1e-9


def perpendicular_basis(direction_n: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal columns perpendicular to ``direction_n`` (any non-zero vector);
    the first column is horizontal unless the direction is vertical."""
    u = np.asarray(direction_n, float)
    u = u / np.linalg.norm(u)
    up = np.array([0.0, 0.0, 1.0])
    a = np.cross(up, u)
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(np.array([1.0, 0.0, 0.0]), u)
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    return np.column_stack([a, b])


def point_on_line_error_and_jacobians(p_a_n_m: np.ndarray, p_c_n_m: np.ndarray, p_b_n_m: np.ndarray,
                                      basis_n: np.ndarray):
    """e (2,) and its Jacobians (2x3 each) with respect to p_a, p_c, p_b (see module doc)."""
    w = p_c_n_m - p_a_n_m
    L = max(float(np.linalg.norm(w)), _MIN_LENGTH_M)
    u = w / L
    P = np.eye(3) - np.outer(u, u)
    d = p_b_n_m - p_a_n_m
    Et = basis_n.T
    e = Et @ (P @ d)
    e_H_d = Et @ P
    e_H_w = -Et @ (np.outer(u, d) + float(u @ d) * np.eye(3)) @ P / L
    return e, -e_H_d - e_H_w, e_H_w, e_H_d


def point_on_line_error(p_a_n_m, p_c_n_m, p_b_n_m, basis_n) -> np.ndarray:
    w = p_c_n_m - p_a_n_m
    u = w / max(float(np.linalg.norm(w)), _MIN_LENGTH_M)
    d = p_b_n_m - p_a_n_m
    return basis_n.T @ (d - u * float(u @ d))


def _pose_H(R: np.ndarray, p_H: np.ndarray) -> np.ndarray:
    """Chain a Jacobian w.r.t. a position onto the Pose3 tangent [rot, trans]."""
    return np.hstack([np.zeros((p_H.shape[0], 3)), p_H @ R])


def point_on_line_factor(key_a: int, key_c: int, key_b: int, basis_n: np.ndarray,
                         noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """CustomFactor: the IMU position of pose ``key_b`` lies on the line through those of
    ``key_a`` and ``key_c`` (2 rows, in ``basis_n``; noise of dimension 2, usually robust)."""
    keys = [key_a, key_c, key_b]
    E = np.asarray(basis_n, float)
    if E.shape != (3, 2):
        raise ValueError("basis_n must be 3x2")

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H):
        xa, xc, xb = (values.atPose3(k) for k in keys)
        if H is None:
            return point_on_line_error(xa.translation(), xc.translation(), xb.translation(), E)
        e, H_a, H_c, H_b = point_on_line_error_and_jacobians(xa.translation(), xc.translation(),
                                                             xb.translation(), E)
        H[0] = _pose_H(xa.rotation().matrix(), H_a)
        H[1] = _pose_H(xc.rotation().matrix(), H_c)
        H[2] = _pose_H(xb.rotation().matrix(), H_b)
        return e

    return gtsam.CustomFactor(noise, keys, error)


def odometer_axis_b(cal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a_b = R_bo e_x for cal = [k, mount_pitch, mount_heading], and a_b_H_cal (3x3)."""
    p, h = float(cal[1]), float(cal[2])
    cp, sp, ch, sh = np.cos(p), np.sin(p), np.cos(h), np.sin(h)
    a = np.array([ch * cp, sh * cp, -sp])
    H = np.column_stack([np.zeros(3), [-ch * sp, -sh * sp, -cp], [-sh * cp, ch * cp, 0.0]])
    return a, H


def axis_on_line_error_and_jacobians(p_a_n_m: np.ndarray, p_c_n_m: np.ndarray, R_k: np.ndarray,
                                     cal: np.ndarray, basis_n: np.ndarray):
    """e (2,) and its Jacobians: w.r.t. p_a, p_c (2x3), the rotation of pose k (2x3), cal (2x3)."""
    w = p_c_n_m - p_a_n_m
    L = max(float(np.linalg.norm(w)), _MIN_LENGTH_M)
    u = w / L
    a, a_H_cal = odometer_axis_b(cal)
    Et = basis_n.T
    e = Et @ (R_k @ a - u)
    e_H_w = -Et @ (np.eye(3) - np.outer(u, u)) / L
    ax = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return e, -e_H_w, e_H_w, -Et @ R_k @ ax, Et @ R_k @ a_H_cal


def axis_on_line_factor(key_a: int, key_c: int, key_k: int, cal_key: int, basis_n: np.ndarray,
                        noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """CustomFactor: at pose ``key_k`` the odometer axis (mount angles from ``cal_key``,
    Vector3 [k, mount_pitch, mount_heading]) points along the line from pose ``key_a``'s
    position to ``key_c``'s (2 rows in ``basis_n``). ``key_k`` may be ``key_a`` or ``key_c``."""
    E = np.asarray(basis_n, float)
    keys = list(dict.fromkeys([key_a, key_c, key_k, cal_key]))

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H):
        xa, xc, xk = values.atPose3(key_a), values.atPose3(key_c), values.atPose3(key_k)
        cal = values.atVector(cal_key)
        Rk = xk.rotation().matrix()
        e, H_pa, H_pc, H_rk, H_cal = axis_on_line_error_and_jacobians(xa.translation(), xc.translation(), Rk,
                                                                      cal, E)
        if H is not None:
            J = {k: np.zeros((2, 6)) for k in (key_a, key_c, key_k)}
            J[key_a][:, 3:] += H_pa @ xa.rotation().matrix()
            J[key_c][:, 3:] += H_pc @ xc.rotation().matrix()
            J[key_k][:, :3] += H_rk
            for i, k in enumerate(keys[:-1]):
                H[i] = J[k]
            H[len(keys) - 1] = H_cal
        return e

    return gtsam.CustomFactor(noise, keys, error)


def arc_length_error_and_jacobians(p_n_m: np.ndarray, length_m: float):
    """e (1,) and e_H_p (n+1, 1, 3) for the polyline through the rows of ``p_n_m``."""
    p = np.asarray(p_n_m, float)
    seg = np.diff(p, axis=0)
    lengths = np.maximum(np.linalg.norm(seg, axis=1), _MIN_LENGTH_M)
    u = seg / lengths[:, None]
    H = np.zeros((len(p), 1, 3))
    H[:-1, 0] -= u
    H[1:, 0] += u
    return np.array([float(np.sum(lengths)) - length_m]), H


def arc_length_factor(keys: list[int], length_m: float, noise: gtsam.noiseModel.Base) -> gtsam.CustomFactor:
    """CustomFactor: the polyline through the IMU positions of poses ``keys`` (in order)
    is ``length_m`` long (1 row)."""
    keys = list(keys)
    if len(keys) < 2:
        raise ValueError("an arc needs at least two poses")

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H):
        poses = [values.atPose3(k) for k in keys]
        p = np.array([x.translation() for x in poses])
        if H is None:
            return np.array([float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) - length_m])
        e, J = arc_length_error_and_jacobians(p, length_m)
        for i, x in enumerate(poses):
            H[i] = _pose_H(x.rotation().matrix(), J[i])
        return e

    return gtsam.CustomFactor(noise, keys, error)
