"""The iSAM2 session of the online smoother (``IsamSession``).

Contract: owns the ``gtsam.ISAM2`` object and its linearisation point ``theta`` (held
for the session's life: a CustomFactor callback gets it by reference only while this
Python wrapper exists, GTSAM_NOTES.md), every factor given to it (at its iSAM2 index),
the frozen keys (keyframes behind ``OnlineOptions.relinearize_window_s``), and the
keyframes marginalised out of iSAM2 (``OnlineOptions.marginalize_frozen``: their factors
and their estimate at marginalisation, kept for the rebuilds). Reads the current
``StreamingBuilder`` (``self.builder``, set by the smoother) for the keyframe times and
keys. Calls gtsam only. Returns the number of variables relinearised (``update``,
``iterate``), estimates of keyframe ranges (``estimates``), marginal covariances
(``marginal``), and the factors live in the problem (``live_factors``). It does not
know where factors come from (keyframes, fixes, pipe factors) or what is recorded.
"""

from __future__ import annotations

import heapq
import logging

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, Q, V, X

from graphmap.graph.keys import value_of
from graphmap.online.options import OnlineOptions

log = logging.getLogger(__name__)

_KF_LETTERS = frozenset(ord(c) for c in "xvbqct")


def merge(base: gtsam.Values, extra: gtsam.Values) -> gtsam.Values:
    """``base`` with the keys of ``extra`` it lacks."""
    out = gtsam.Values(base)
    missing = gtsam.Values()
    for key in extra.keys():
        if not out.exists(key):
            missing.insert(key, value_of(extra, key))
    out.insert(missing)
    return out


def oldest_keyframe(f) -> int:
    """The oldest keyframe index among a factor's variables (chained C(i), T(i) count as keyframe i)."""
    idx = [gtsam.Symbol(k).index() for k in f.keys() if gtsam.Symbol(k).chr() in _KF_LETTERS]
    return min(idx) if idx else 1 << 60


class IsamSession:
    """One iSAM2 problem over the stream's factors (see the module docstring)."""

    def __init__(self, options: OnlineOptions):
        self.options = options
        self.builder = None  # the smoother's StreamingBuilder
        self.isam: gtsam.ISAM2 | None = None
        self.theta = None
        self.factors: list = []  # the factors in iSAM2, at their iSAM2 index (None: removed)
        self.index: dict[int, int] = {}  # id(factor) -> iSAM2 index
        self.factorization = options.factorization
        self.update_count = 0
        self.frozen = gtsam.KeyList()  # keys held at their linearisation point (old keyframes)
        self.n_frozen = 0
        # marginalised keyframes: 0..n_marg-1 are out of iSAM2
        self.marg_on = options.marginalize_frozen and options.chronological_ordering and options.calibration_chain
        self.n_marg = 0
        self.marg_factors: list = []
        self.marg_values = gtsam.Values()
        self.marg_heap: list = []  # (oldest keyframe of a factor in iSAM2, iSAM2 index)

    # --- creating, rebuilding ---------------------------------------------------------------
    def new_isam(self, factorization: str) -> gtsam.ISAM2:
        """A fresh ISAM2 (thresholds per symbol letter from OnlineOptions) as ``self.isam``."""
        o = self.options
        p = gtsam.ISAM2Params()
        th = gtsam.ISAM2ThresholdMap()
        th.insert(("x", np.array([o.relinearize_rot_rad] * 3 + [o.relinearize_pos_m] * 3)))
        th.insert(("v", np.full(3, o.relinearize_vel_m_per_s)))
        th.insert(("b", np.full(6, o.relinearize_bias)))
        th.insert(("t", np.full(6, o.relinearize_bias)))  # the turn-on bias (graphmap.graph.keys)
        th.insert(("c", np.full(3, o.relinearize_calibration)))
        th.insert(("q", np.full(1, o.relinearize_pulse_fraction_m)))
        p.setRelinearizeThreshold(th)
        p.relinearizeSkip = o.relinearize_skip
        p.setFactorization(factorization)
        p.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(o.wildfire_threshold))
        self.factorization = factorization
        self.isam = gtsam.ISAM2(p)
        # the linearisation point is a member of the ISAM2 object: holding its Python wrapper from
        # the start makes the CustomFactor callbacks of the first update (a rebuild's batch
        # elimination) receive it by reference too, not a copy of every variable per callback
        self.theta = self.isam.getLinearizationPoint()
        return self.isam

    def rebuild(self, factors: list, values: gtsam.Values, factorization: str | None = None) -> None:
        """A new iSAM2 over ``factors`` from ``values`` (one batch update); marginalisation off."""
        self.new_isam(factorization or self.factorization)
        self.factors, self.index = [], {}
        # every factor is back in iSAM2, ordered by COLAMD (old keyframes no longer leaves)
        self.marg_on, self.n_marg = False, 0
        self.marg_factors, self.marg_values, self.marg_heap = [], gtsam.Values(), []
        g = gtsam.NonlinearFactorGraph()
        for f in factors:
            g.add(f)
        res = self.isam.update(g, values, self.update_params(values))
        self.update_count += 1
        for i, j in enumerate(res.getNewFactorsIndices()):
            self._store(factors[i], int(j))
        self._after_update()

    def unmarginalise(self) -> None:
        """iSAM2 rebuilt over every factor (the marginalised keyframes' ones too) at the
        current estimate merged with the marginalised keyframes' (one batch update)."""
        if not self.n_marg:
            return
        est = merge(self.isam.calculateEstimate(), self.marg_values)
        self.rebuild(self.live_factors(), est)

    def live_factors(self) -> list:
        """Every factor of the problem: the marginalised keyframes' and those in iSAM2."""
        return self.marg_factors + [f for f in self.factors if f is not None]

    def _store(self, f, j: int) -> None:
        while len(self.factors) <= j:
            self.factors.append(None)
        self.factors[j] = f
        self.index[id(f)] = j
        if self.marg_on:
            heapq.heappush(self.marg_heap, (oldest_keyframe(f), j))

    def _after_update(self) -> None:
        if self.theta is None:
            self.theta = self.isam.getLinearizationPoint()  # keep alive: callbacks see it by reference

    # --- updates ----------------------------------------------------------------------------
    def iterate(self, n: int) -> int:
        """``n`` updates without new factors (relinearisation); variables relinearised."""
        relin = 0
        for _ in range(n):
            relin += self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(),
                                      self.update_params(full=not self.marg_on)).getVariablesRelinearized()
            self.update_count += 1
        return relin

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
               remove: list[gtsam.NonlinearFactor] = (), freeze: bool = True) -> int:
        """One iSAM2 update (new factors, new values, factors to remove); returns the number
        of variables relinearised. If iSAM2 finds the system indeterminate (Cholesky on a
        nearly unobservable heading), it is rebuilt from its linearisation point with QR
        factorisation and the update repeated - once (returns -1); a second failure is raised.

        ``freeze``: hold the keyframes older than OnlineOptions.relinearize_window_s at their
        linearisation point (noRelinKeys). Until the exit fix the plan's heading drifts
        with every update by a few mrad, which crosses the rotation threshold at every
        keyframe at once and relinearises the whole pass (measured on 1 km: 200-350 ms
        updates, growing); the factors are heading-invariant (relative IMU rotations,
        body-frame odometer), so the old linearisation stays valid and the delta carries
        the change."""
        new = [graph.at(i) for i in range(graph.size())]
        idx = [self.index[id(f)] for f in remove]
        try:
            if freeze:
                self._age_out()
                if self.marg_on and self._touches_marginalised(new):
                    self.unmarginalise()  # e.g. a late GNSS fix on an old keyframe
                self._marginalise()
            up = self.update_params(values, full=not freeze)
            if idx:
                up.removeFactorIndices = idx
            frozen = self._frozen_keys() if self.marg_on else self.frozen
            if freeze and frozen.size():
                up.noRelinKeys = frozen
            res = self.isam.update(graph, values, up)
        except RuntimeError as exc:
            if self.factorization == "QR":
                raise
            log.warning("iSAM2 update failed (%s); rebuilding it with QR factorisation",
                        str(exc).strip().splitlines()[0])
            theta = gtsam.Values(self.theta) if self.theta is not None else gtsam.Values()
            theta = merge(theta, values)  # a failed update may have inserted some of them
            theta = merge(theta, self.marg_values)
            self.rebuild([f for f in self.live_factors() if id(f) not in {id(r) for r in remove}] + new, theta,
                         "QR")
            return -1
        self.update_count += 1
        for f in remove:
            self.factors[self.index.pop(id(f))] = None
        for i, j in zip(range(len(new)), res.getNewFactorsIndices()):
            self._store(new[i], int(j))
        self._after_update()
        return res.getVariablesRelinearized()

    def update_params(self, values: gtsam.Values | None = None, full: bool = True) -> gtsam.ISAM2UpdateParams:
        """ISAM2UpdateParams giving iSAM2 the elimination order of a keyframe's update
        (OnlineOptions.chronological_ordering): keyframes in time order, C and T last.

        gtsam hands the groups to CCOLAMD, which needs each group number below the number of
        variables it orders - the re-eliminated ones, not known in advance. So the groups count
        from a keyframe j0 two before the oldest that may relinearise
        (OnlineOptions.relinearize_window_s), whose variables, and every later one's, are
        marked for re-elimination (extraReelimKeys): k keyframes from j0 give at least 3 k
        variables to order and at most k + 1 groups; older keyframes are in group 0.
        ``full`` (an update that relinearises everything: a GNSS fix, a rebuild): gtsam's
        own ordering (COLAMD; measured: the chronological groups over a whole 30 m pass made
        a rebuild 2.6 s instead of 0.1 s)."""
        up = gtsam.ISAM2UpdateParams()
        if full or not self.options.chronological_ordering or self.builder is None:
            return up
        K = self.builder.n_keyframes
        # marginalising: every keyframe still in iSAM2 (a bounded window) is re-eliminated in time
        # order, so the oldest are always leaves (marginalizeLeaves needs the keys it removes
        # eliminated before those it keeps in each clique)
        j0 = self.n_marg if self.marg_on else max(0, min(self.n_frozen - 2, K - 2))
        theta = self.theta
        new = values if values is not None else gtsam.Values()
        groups = gtsam.KeyGroupMap()
        marked = gtsam.KeyList()
        for j in range(j0, K):
            for key in (X(j), V(j), B(j), Q(j)) + self.builder.chain_keys(j):
                old = theta is not None and theta.exists(key)
                if old or new.exists(key):
                    groups.insert2(key, j - j0)
                    if old:
                        marked.push_back(key)
        # the run's single variables last: C (without the chain) and the turn-on bias T
        for key in self.builder.single_keys():
            if (theta is not None and theta.exists(key)) or new.exists(key):
                groups.insert2(key, K - j0)
                if theta is not None and theta.exists(key):
                    marked.push_back(key)
        up.constrainedKeys = groups
        if marked.size():
            up.extraReelimKeys = marked
        return up

    # --- frozen and marginalised keyframes ----------------------------------------------------
    def _age_out(self) -> None:
        """Append to the frozen keys the keyframes that left the relinearisation window."""
        b = self.builder
        t = b.t_kf_list
        limit = t[-1] - self.options.relinearize_window_s
        q = b.final_stage().quantisation == "state"
        while self.n_frozen < len(t) and t[self.n_frozen] < limit:
            j = self.n_frozen
            for key in (X(j), V(j), B(j)) + ((Q(j),) if q else ()) + b.chain_keys(j):
                self.frozen.push_back(key)
            self.n_frozen += 1

    def _kf_keys(self, j: int) -> tuple:
        q = self.builder.final_stage().quantisation == "state"
        return (X(j), V(j), B(j)) + ((Q(j),) if q else ()) + self.builder.chain_keys(j)

    def _frozen_keys(self) -> gtsam.KeyList:
        """The frozen keys still in iSAM2 (marginalised ones are gone)."""
        out = gtsam.KeyList()
        for j in range(self.n_marg, self.n_frozen):
            for key in self._kf_keys(j):
                out.push_back(key)
        return out

    def _touches_marginalised(self, factors: list) -> bool:
        if not self.n_marg:
            return False
        return any(oldest_keyframe(f) < self.n_marg for f in factors)

    def _marginalise(self) -> None:
        """Marginalise out of iSAM2 the frozen keyframes but the newest frozen one,
        keeping their factors and estimate in Python."""
        if not self.marg_on:
            return
        m = self.n_frozen - 1
        if m <= self.n_marg:
            return
        keys = [key for j in range(self.n_marg, m) for key in self._kf_keys(j)]
        keys = [key for key in keys if self.theta.exists(key)]
        if not keys:  # the first update: nothing in iSAM2 yet
            return
        est = self.isam.calculateEstimate(keys)
        kl = gtsam.KeyList()
        for key in keys:
            kl.push_back(key)
        try:
            self.isam.marginalizeLeaves(kl)
        except RuntimeError as exc:  # not leaves (a tree not in time order): stop marginalising
            log.warning("marginalising keyframes %d..%d failed (%s): marginalisation off",
                        self.n_marg, m - 1, str(exc).strip().splitlines()[0] if str(exc).strip() else exc)
            self.marg_on = False
            return
        if self.isam.valueExists(keys[0]) or self.isam.valueExists(keys[-1]):
            raise RuntimeError("ISAM2.marginalizeLeaves left marginalised keys in the tree")
        self.marg_values.insert(est)
        h = self.marg_heap
        while h and h[0][0] < m:
            _, i = heapq.heappop(h)
            f = self.factors[i]
            if f is not None:
                self.marg_factors.append(f)
                self.factors[i] = None
                self.index.pop(id(f), None)
        self.n_marg = m

    # --- reading the estimate ------------------------------------------------------------------
    def estimates(self, first: int, last: int) -> gtsam.Values:
        """iSAM2's current estimate of keyframes first..last and C, in one call: gtsam's
        ISAM2.calculateEstimate(keys) costs per key, while calculateEstimatePose3(key) and its
        siblings cost in proportion to all variables (measured: 41 us per call at 8000
        variables, 2 us at 500)."""
        b = self.builder
        q = b.final_stage().quantisation == "state"
        keys = list(b.single_keys())
        for j in range(max(first, 0), last + 1):
            keys.extend((X(j), V(j), B(j)) + ((Q(j),) if q else ()) + b.chain_keys(j))
        return self.isam.calculateEstimate(keys)

    def marginal(self, key: int) -> np.ndarray | None:
        """iSAM2's marginal covariance of ``key``; None if the (Cholesky) factorisation finds
        it indeterminate."""
        try:
            return self.isam.marginalCovariance(key)
        except RuntimeError:
            log.warning("marginal covariance of %s is indeterminate", gtsam.DefaultKeyFormatter(key))
            return None
