"""Every factor of the batch graph, evaluated at the true states of a noiseless
simulated run (``simulate(..., ideal=True)``), is exact to well under a millimetre:
the model (wheel preintegration without gyro-bias sensitivity and Coriolis, the
normal-gravity correction, the second-order sample hold, the IMU-point non-holonomic
constraint in the odometer frame) neglects nothing at the centimetre level.

The true states come from ``truth_trajectory`` (attitude relative to the local NED at
each point, converted with ``LocalFrame.R_n_local_at``); the quantisation states are
the true uncounted fraction of a pulse at each keyframe, from the wheel speed along
the odometer axis integrated over the true track."""

import dataclasses
from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, Q, V, X

from graphmap import graph
from graphmap.factors import odometer as odo
from graphmap.geodesy import R_bo_from_mount, ned_to_enu
from graphmap.graph.builder import CAL_KEY
from graphmap.graph.densify import _log_so3
from graphmap.graph.options import GraphOptions
from graphmap.sim import load_sim_config, simulate
from graphmap.sim.kinematics import R_nb_from_rph

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "thesis_w_pipe.yaml"


def true_keyframe_values(run, builder):
    frame = builder.frame
    tt = run.truth_trajectory
    p = frame.geodetic_to_enu(tt.lat_deg, tt.lon_deg, tt.h_m)
    R_n_local = frame.R_n_local_at(p)
    R = R_n_local @ R_nb_from_rph(tt.rph_rad[:, 0], tt.rph_rad[:, 1], tt.rph_rad[:, 2])
    v = np.einsum("nij,nj->ni", R_n_local, ned_to_enu(tt.v_ned_m_per_s))
    st = run.sim_truth
    cal = np.array([st.odometer_scale_error, st.mount_pitch_rad, st.mount_heading_rad])
    # wheel distance along x_o: (v_b + omega_nb_b x lever) . x_o, midpoint rule
    t = tt.t_s
    omega = _log_so3(np.swapaxes(R[:-1], 1, 2) @ R[1:]) / np.diff(t)[:, None]
    v_b = np.einsum("nji,nj->ni", R, v)
    u = 0.5 * (v_b[1:] + v_b[:-1]) + np.cross(omega, run.config.odometer.lever_arm_b_m)
    d = (1.0 + cal[0]) * np.concatenate([[0.0], np.cumsum((u @ R_bo_from_mount(cal[1], cal[2])[:, 0]) * np.diff(t))])
    idx = builder.kf_index
    od = run.odometer
    i_od = np.clip(np.searchsorted(od.t_s, builder.t_kf_s + 1e-9, side="right") - 1, 0, len(od.t_s) - 1)
    q = d[idx] - od.count[i_od] * builder.mpp
    vals = gtsam.Values()
    for k in range(builder.n_keyframes):
        vals.insert(X(k), gtsam.Pose3(gtsam.Rot3(R[idx[k]]), p[idx[k]]))
        vals.insert(V(k), v[idx[k]])
        vals.insert(B(k), gtsam.imuBias.ConstantBias(np.zeros(3), np.zeros(3)))
        vals.insert(Q(k), np.array([q[k]]))
    vals.insert(CAL_KEY, cal)
    if builder.options.bias_model == "gauss-markov":
        vals.insert(builder.turn_on_key, gtsam.imuBias.ConstantBias(np.zeros(3), np.zeros(3)))
    return vals, q


@pytest.fixture(scope="module")
def ideal_run():
    cfg = dataclasses.replace(load_sim_config(CONFIG), return_pass=False)
    return simulate(cfg, seed=1, ideal=True).forward


@pytest.mark.parametrize("bias_model", ["random-walk", "gauss-markov"])
def test_every_factor_is_exact_at_the_true_states(ideal_run, bias_model):
    b = graph.make_builder(ideal_run, GraphOptions(bias_model=bias_model))
    vals, q = true_keyframe_values(ideal_run, b)
    assert np.all(q > -1e-4) and np.all(q < b.mpp + 1e-4)  # a true uncounted fraction of a pulse
    worst = {}
    for i in range(b.n_keyframes):
        g = b.keyframe_factors(i)
        for j in range(g.size()):
            f = g.at(j)
            if isinstance(f, gtsam.PriorFactorVector) and gtsam.Symbol(f.keys()[0]).chr() in (ord("q"), ord("c")):
                continue  # priors: q uniform in [0, mpp), calibration about run.yaml's
            if isinstance(f, (gtsam.PriorFactorPose3, gtsam.PriorFactorConstantBias)):
                continue  # priors about the coarse alignment (a few mrad off)
            if isinstance(f, gtsam.LinearContainerFactor):  # the bias process: b = -(whitened error)
                e = np.abs(np.asarray(f.linearize(vals).jacobian()[1]))
            else:
                e = np.abs(np.asarray(f.unwhitenedError(vals)))
            name = type(f).__name__ if not isinstance(f, gtsam.CustomFactor) else f"custom{len(e)}"
            worst[name] = np.maximum(worst.get(name, 0.0), e[:9])
    # the IMU factor [rot, pos, vel] per 1 s interval (measured 1.5e-5 rad, 5e-5 m, 7e-5 m/s)
    imu = worst["ImuFactor" if bias_model == "gauss-markov" else "CombinedImuFactor"]
    assert np.max(imu[:3]) < 5e-5 and np.max(imu[3:6]) < 2e-4 and np.max(imu[6:9]) < 2e-4
    assert worst["custom1"][0] < 2e-4  # distance increment [m] (measured 6e-5)
    assert np.max(worst["custom2"]) < 1e-4  # IMU point across the odometer axes [m] (measured 2.4e-5)
    assert np.max(worst["custom3"]) < 1e-6  # GNSS point with lever arm [m]
    assert np.max(worst["BetweenFactorPose3"]) < 1e-9 and np.max(worst["PriorFactorVector"]) < 1e-9
    if bias_model == "gauss-markov":  # the bias process: zero biases, zero turn-on
        assert np.max(worst["LinearContainerFactor"]) < 1e-12


def test_wheel_point_form_is_wrong_in_the_bends(ideal_run):
    """The thesis' wheel-contact form constrains omega x lever to zero: ~0.1 m off per
    second in the joints (why the IMU point is the default)."""
    b = graph.make_builder(ideal_run, GraphOptions())
    vals, _ = true_keyframe_values(ideal_run, b)
    cal = vals.atVector(CAL_KEY)
    e = [odo.nonholonomic_error_and_jacobians(vals.atPose3(X(i)).rotation().matrix(), vals.atVector(V(i)),
                                              np.zeros(3), cal, b.pre[i], b.g_n, at_wheel=True)[0]
         for i in range(b.n_keyframes - 1)]
    assert np.max(np.abs(e)) > 0.05
