"""GNSS fixes of the stream (``FixBook``) and the heading snap's geometry.

Contract: owns the fixes received (name -> target time, ENU position, sigma), which
are pending and which are in the graph (as ``GnssPrior`` s, fg-batch's record), the IMU
increments of fixes tied to an instant between keyframes, and whether the heading
snap has happened. Reads the ``StreamingBuilder`` (keyframe times, still windows, held
samples) and the ``StreamBuffers``; calls ``graphmap.alignment.occupation_time_s``
(when an untimed entry/exit fix was occupied), the builder's ``gnss_prior`` (the
keyframe fg-batch ties a fix to: fg-batch's own code) and
``graphmap.factors.gnss`` / ``control_point`` for the factors. Returns the factors of
the fixes that are due (``attach_due``, added to a graph the caller gives to iSAM2),
whether the heading is observable (``heading_fixed``), the heading misclosure of an
estimate, and an estimate rotated about the vertical (``rotate_estimate``). It does not
update iSAM2.
"""

from __future__ import annotations

import logging

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from graphmap.alignment import occupation_time_s
from graphmap.factors import control_point as cp_factors
from graphmap.factors import gnss as gnss_factors
from graphmap.graph.builder import GnssPrior
from graphmap.graph.keys import value_of
from graphmap.online.buffers import EPS_T, StreamBuffers
from graphmap.rundata import GnssFix

log = logging.getLogger(__name__)

MIN_CHORD_M = 2.0  # GNSS points closer than this (horizontally) do not fix the heading


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class FixBook:
    """The GNSS fixes of one smoother."""

    def __init__(self, frame, stationary_s, lever_arm_b_m, buffers: StreamBuffers):
        self.frame = frame
        self.stationary_s = stationary_s
        self.lever = lever_arm_b_m
        self.buffers = buffers
        self.fixes: dict[str, tuple[float, np.ndarray, np.ndarray]] = {}  # name -> (t_target, p, sigma)
        self.pending: list[str] = []
        self.objects: dict[str, GnssFix] = {}
        self.in_graph: list[str] = []
        self.priors: list[GnssPrior] = []
        self.deltas: dict = {}  # name -> ImuDelta of a fix tied to an instant between keyframes
        self.snapped = False

    def receive(self, fix: GnssFix) -> bool:
        """Keep a fix as pending; False (not used) if it has neither a time nor is entry/exit."""
        if fix.t_s is None and fix.name not in ("entry", "exit"):
            log.warning("GNSS fix %r has neither a time nor is it entry/exit: not used", fix.name)
            return False
        p = self.frame.geodetic_to_enu(fix.lat_deg, fix.lon_deg, fix.h_m)
        if fix.t_s is not None:
            t_target = float(fix.t_s)
        elif fix.name == "exit" and len(self.stationary_s) < 2:
            t_target = float("inf")  # the last still window, where the exit was occupied, is still to come
        else:
            t_target = occupation_time_s(fix.name, self.stationary_s)
        self.objects[fix.name] = fix
        self.fixes[fix.name] = (t_target, np.asarray(p, float), np.asarray(fix.sigma_enu_m, float))
        self.pending.append(fix.name)
        return True

    def entry_position(self) -> np.ndarray | None:
        entry = self.fixes.get("entry")
        return entry[1] if entry else None

    def attach_due(self, graph: gtsam.NonlinearFactorGraph, b) -> bool:
        """Add to ``graph`` the GNSS priors whose keyframe has arrived (the newest one, or
        one already passed for a late fix). True if any was added."""
        if b is None or not self.pending:
            return False
        t_kf = b.t_kf_s
        half = 0.5 * b.step * b.imu_dt_s
        added = False
        for name in list(self.pending):
            t_target, p, sigma = self.fixes[name]
            if t_kf[-1] + half < t_target - EPS_T:
                continue  # its keyframe is still to come
            prior = b.gnss_prior(name, self.objects[name].t_s, p, sigma)  # the keyframe fg-batch ties it to
            if prior.t_s is not None:
                # passed while moving: tied to the instant from the keyframe before it, as
                # fg-batch does (graphmap.factors.control_point), once the IMU has reached it
                if t_kf[-1] < t_target - EPS_T:
                    continue
                self.deltas[name] = self._imu_delta(b, prior.keyframe, t_target)
            k = prior.keyframe
            graph.add(self.prior_factor(prior, b))
            self.priors.append(prior)
            self.pending.remove(name)
            self.in_graph.append(name)
            log.info("GNSS fix %r enters at keyframe %d (t = %.1f s)", name, k, t_kf[k])
            added = True
        return added

    def _imu_delta(self, b, k: int, t_s: float):
        """IMU increments from keyframe k to the instant t_s, over the samples held as the
        batch holds them (``graphmap.factors.control_point.imu_delta_between``)."""
        buf = self.buffers
        i0 = int(b.kf_index[k])
        i1 = min(int(np.searchsorted(buf.t, t_s, side="right")), len(buf.t) - 1)  # the sample after t_s
        t, om, f = b.hold(*buf.raw(i0, i1))
        om, f = np.vstack([om, om[-1:]]), np.vstack([f, f[-1:]])  # the last row repeats, as in hold_samples
        return cp_factors.imu_delta_between(t, om, f, b.gyro_bias_hat, b.accel_bias_hat, 0, t_s)

    def prior_factor(self, prior: GnssPrior, b):
        """The factor of a GNSS prior: at its keyframe, or (a fix with a time between
        keyframes) at its instant from the keyframe before it."""
        if prior.t_s is None:
            return gnss_factors.gnss_factor(X(prior.keyframe), prior.p_n_m, self.lever, prior.sigma_enu_m)
        return cp_factors.control_point_factor(X(prior.keyframe), V(prior.keyframe), self.deltas[prior.name],
                                               b.g_n, self.lever, prior.p_n_m,
                                               gtsam.noiseModel.Diagonal.Sigmas(prior.sigma_enu_m))

    def heading_fixed(self) -> bool:
        """True once two GNSS points a few metres apart are in the graph and the live
        heading prior has not been swapped for fg-batch's yet."""
        if self.snapped or len(self.priors) < 2:
            return False
        ps = np.array([g.p_n_m for g in self.priors])
        return float(np.max(np.linalg.norm(ps[:, :2] - ps[0, :2], axis=1))) > MIN_CHORD_M

    def heading_misclosure(self, est: gtsam.Values) -> float:
        """Rotation about the vertical [rad, counter-clockwise] that takes the live chord
        between the first and the last GNSS point onto the fixes' own chord."""
        lever = np.asarray(self.lever, float)
        g0, g1 = self.priors[0], self.priors[-1]

        def point(g):
            pose = est.atPose3(X(g.keyframe))
            return np.asarray(pose.translation(), float) + pose.rotation().matrix() @ lever

        c_est = point(g1) - point(g0)
        c_fix = g1.p_n_m - g0.p_n_m
        a = np.arctan2(c_fix[1], c_fix[0]) - np.arctan2(c_est[1], c_est[0])
        return float((a + np.pi) % (2 * np.pi) - np.pi)

    def rotate_estimate(self, est: gtsam.Values, b, dpsi: float) -> tuple[gtsam.Values, list[np.ndarray]]:
        """``est``'s keyframes (and calibration) rotated by ``dpsi`` about the vertical through
        the first fix's keyframe: (values, keyframe positions)."""
        Rz = rot_z(dpsi)
        pivot = np.asarray(est.atPose3(X(self.priors[0].keyframe)).translation(), float)
        K = b.n_keyframes
        rotated = gtsam.Values()
        positions = []
        for j in range(K):
            pose = est.atPose3(X(j))
            p = pivot + Rz @ (np.asarray(pose.translation(), float) - pivot)
            rotated.insert(X(j), gtsam.Pose3(gtsam.Rot3(Rz @ pose.rotation().matrix()), p))
            rotated.insert(V(j), Rz @ np.asarray(est.atVector(V(j)), float))
            rotated.insert(B(j), est.atConstantBias(B(j)))
            positions.append(p)
        for key in b.single_keys() + tuple(k for j in range(K) for k in b.chain_keys(j)):
            rotated.insert(key, value_of(est, key))
        return rotated, positions
