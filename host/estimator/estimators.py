"""The estimator strategies behind one online interface, batched over a leading axis.

    est = make_estimator("bearing-filter", beacons, sigma_rad, batch=B)
    est.observe(t, i, theta)        # one bearing (B,) rad from beacon i, measured at t seconds
    est.lost(i)                     # beacon i lost sight of the robot: its last bearing is void
    e = est.estimate(t)             # Estimate: x (B,4), P (B,4,4), pair (B,2), S (B,), valid (B,)
    est.predict_bearings(t)         # (B, N) rad: where each beacon should look (the HINT)

Strategies (names are the interface):
  mins-fixed / mins-variable   min-S pair fix → constant-velocity KF, R = R_c or J Σθ Jᵀ
  avg-fixed / avg-variable     mean of all non-singular pair fixes → KF, R = R_c or J Σθ Jᵀ
  ekf-angle                    EKF on the raw bearings, wrapped innovations, from a pair fix
  ml-static                    ML fix from all fresh bearings (Gauss–Newton), no filter
  bearing-filter               EKF (iterated if asked) on bearings, each at its own timestamp,
                               coordinated-turn motion, Mahalanobis gating, restart after a run
                               of rejections; started from the ML fix with its covariance
Pair and ML methods combine the latest bearing of every beacon (fresher than `max_age`); a batch
of bearings with one timestamp is one epoch, fused when a later time arrives or at estimate().
The mins-* methods first refer older bearings to the epoch's time along the track (`align`).
estimate(t) settles the pending epoch, then only predicts; its answer is cached until the next
observation. Everything runs on the batch axis; at B = 1 the cost is the number of numpy calls,
so tiny-array forms are chosen to keep that small (no einsum / stack / broadcast_to, selects
skipped when every element is in). The daemon's batch of one runs instead the same strategies
in Python floats (host.estimator.single, chosen by make_estimator unless scalar=False), held to
this path's estimates to 1e-9 by tests.
Nothing non-finite leaves an estimator: S is −1 where undefined, invalid states are zero.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from host.estimator import kalman
from host.estimator.calibration import calibrate_rc, pair_average_fix
from host.estimator.geometry import (
    S_MAX,
    pair_geometry,
    sensitivity,
    validate_beacons,
)
from host.estimator.masks import every, some
from host.estimator.mlfix import SEARCHES, min_s_fix, ml_fix

__all__ = ["METHODS", "Estimate", "EstimateFloats", "Estimator", "EstimatorOptions",
           "make_estimator"]

Array = NDArray[np.float64]

METHODS = (
    "mins-fixed",
    "mins-variable",
    "avg-fixed",
    "avg-variable",
    "ekf-angle",
    "ml-static",
    "bearing-filter",
    "mins-fixed-int",
)

#: Position / velocity variance reported for an element that has no estimate (bounded, not inf).
P_INVALID = 1e6
_PERP = np.array([-1.0, 1.0])  # [dy, dx] → [−dy, dx]


@dataclass
class EstimatorOptions:
    """Tuning shared by the strategies (defaults are what the study uses).

    motion: "cv" (constant velocity) or "ct" (coordinated turn: the velocity also turns at a
        slowly varying rate ω; ω = 0 is CV). None = "ct" for bearing-filter, "cv" otherwise;
        only ekf-angle and bearing-filter accept "ct" (the paper's methods are CV).
    q: white-acceleration density (grid units² / s³); None = 0.02 for CV, 0.005 for CT.
    q_turn: random-walk density of the turn rate ω in the CT model (rad² / s³).
    turn_std0: prior std of ω at start (rad / s).
    v0_std: prior std of the robot's speed per axis at start (grid units / s).
    max_age: bearings older than this (s) no longer join a fix.
    norm: pair sensitivity, "inf" (the seed's S) or "frobenius".
    r_fixed: R_c for *-fixed, (2, 2) or (B, 2, 2); None = `calibrate_rc` with the options below.
    calib_locations / calib_k / calib_seed: where, how many and which seed for that calibration.
    iterations: Gauss–Newton iterations of the bearing-filter's update (1 = plain EKF).
    gate: Mahalanobis distance² above which the bearing-filter rejects a bearing.
    reinit_after: the bearing-filter restarts from a fresh fix when its rejected bearings
        outnumber the accepted ones by more than this (a leaky count: a reject adds 1, an
        accepted bearing takes 1 away), e.g. after the robot was moved by hand.
    init_var_max: a bearing filter starts from fewer than N bearings only when the fix's
        position variance (trace, grid units²) is below this, or after init_wait seconds.
    lost_var: an element whose position variance (trace) grows past this while coasting
        without bearings is dropped (valid False) and restarts from the next fix; this keeps
        every magnitude bounded however long the robot stays unseen.
    align: pair methods turn each bearing from its measurement time to the epoch's time along
        the track's predicted motion before triangulating, so a fix does not mix positions the
        robot held at different times (asynchronous beacons: a bearing can be a poll period
        old, 0.5 u/s × 20 ms = 0.01 u), and the update models the fix's dependence on the
        velocity. False: bearings as measured (the paper's). None = True for mins-*, False for
        avg-* (their mean keeps near-singular pairs, whose fixes the velocity-referred
        linearisation follows badly: avg-fixed got 10-45% worse in the asynchronous study).
        Synchronous epochs are the same either way.
    search: how pair methods find their pair(s) (host.estimator.pairsearch): "full" forms all
        N(N−1)/2 pairs; "bounded" the range-bounded min-S search from the track's predicted
        position (and, for avg-*, the pairs among the nearest K_AVG beacons with bearings);
        "auto" (default) is full up to FULL_SEARCH_MAX beacons, bounded above.
    scalar: at batch 1, run the strategy in Python floats (host.estimator.single: the same
        estimates, to rounding, at a fraction of numpy's per-call cost); False: the numpy path.
    """

    motion: str | None = None
    q: float | None = None
    q_turn: float = 0.01
    turn_std0: float = 0.5
    v0_std: float = 1.0
    max_age: float = 1.0
    norm: str = "inf"
    r_fixed: ArrayLike | None = None
    calib_locations: ArrayLike | None = None
    calib_k: int = 50
    calib_seed: int = 0
    iterations: int = 1
    gate: float = 16.0
    reinit_after: int = 12
    init_var_max: float = 0.25
    init_wait: float = 1.0
    lost_var: float = 1e4
    align: bool | None = None
    search: str = "auto"
    scalar: bool = True


class EstimateFloats(NamedTuple):
    """Element 0 of an Estimate in Python numbers: what a batch-1 reader (the daemon, per
    bearing) takes, without a numpy call. x [x, y, vx, vy]; P 4 rows of 4; fresh lists."""

    valid: bool
    x: list[float]
    P: list[list[float]]  # noqa: N815 - the filter's name for it
    pair: tuple[int, int]
    S: float  # noqa: N815 - the estimate's name for it


@dataclass
class Estimate:
    """One estimate per batch element at time t.

    x (B, 4) [x, y, vx, vy]; P (B, 4, 4); pair (B, 2) int, −1 if not a pair method; S (B,)
    sensitivity of the fix used (−1 where undefined); valid (B,) bool.
    """

    t: float
    x: Array
    P: Array
    pair: NDArray[np.int64]
    S: Array
    valid: NDArray[np.bool_]

    def floats(self) -> EstimateFloats:
        """Element 0 as Python numbers (the batch-1 float path's Estimate has them already)."""
        i, j = self.pair[0].tolist()
        return EstimateFloats(bool(self.valid[0]), self.x[0, :4].tolist(),
                              self.P[0, :4, :4].tolist(), (i, j), float(self.S[0]))


class Estimator(ABC):
    """Common state: beacons, per-element σ, latest bearings; a CV state at a shared time."""

    method = "base"
    #: Epoch strategies (pair methods, ml-static): with ``hold`` a bearing of a later time does
    #: not fuse the pending epoch; the next estimate() does, at the newest bearing's time, with
    #: every bearing since in it (the older ones aligned along the track where the method
    #: aligns). The daemon's ``estimator.epochs = "cycle"``: one epoch per POLL. Bearing
    #: filters update on every bearing either way.
    hold = False

    def __init__(self, beacons: Array, sigma: Array, batch: int, opts: EstimatorOptions) -> None:
        self.beacons = beacons
        self.n = beacons.shape[0]
        self.sigma = sigma  # (B, N)
        self.var = sigma**2  # (B, N) bearing variances
        self.batch = batch
        self.opts = opts
        self.motion = opts.motion or "cv"
        self.dim = 5 if self.motion == "ct" else 4
        default_q = 0.005 if self.motion == "ct" else 0.02
        self.q = float(default_q if opts.q is None else opts.q)
        self.geom = pair_geometry(beacons)  # per-pair constants, once
        self._rows = np.arange(batch)
        self._p_invalid = np.broadcast_to(np.eye(4) * P_INVALID, (batch, 4, 4))
        self.reset()

    def reset(self) -> None:
        """Forget everything observed."""
        b, n = self.batch, self.n
        self.latest = np.full((b, n), np.nan)
        self.latest_t = np.full((b, n), -np.inf)
        self.x = np.zeros((b, self.dim))
        self.P = np.broadcast_to(np.eye(self.dim) * P_INVALID, (b, self.dim, self.dim)).copy()
        self.init = np.zeros(b, dtype=bool)
        self.t: float | None = None
        self.pair = np.full((b, 2), -1, dtype=np.int64)
        self.S = np.full(b, -1.0)
        self._version = 0  # bumped by every observation: keys the estimate cache
        self._cached: Estimate | None = None
        self._cached_key: tuple[int, float] | None = None

    # -- interface --------------------------------------------------------------------------
    def observe(self, t: float, i: int, theta: ArrayLike) -> None:
        """Take one bearing per element (B,) rad from beacon i measured at t s (NaN = none)."""
        th = self._check(t, i, theta)
        self._version += 1
        newer = np.isfinite(th) & (t >= self.latest_t[:, i])
        if every(newer):
            self.latest[:, i] = th
            self.latest_t[:, i] = t
        else:
            self.latest[:, i] = np.where(newer, th, self.latest[:, i])
            self.latest_t[:, i] = np.where(newer, t, self.latest_t[:, i])
        self._on_bearing(float(t), i, th)

    def lost(self, i: int, mask: ArrayLike | None = None) -> None:
        """Beacon i no longer sees the robot: forget its latest bearing (in the elements of
        `mask` (B,) bool, default all), so no fix uses it again, however fresh it is."""
        if not (0 <= int(i) < self.n):
            raise IndexError(f"beacon index {i} out of range 0..{self.n - 1}")
        self._version += 1
        if mask is None:
            self.latest[:, i] = np.nan
            self.latest_t[:, i] = -np.inf
        else:
            m = np.asarray(mask, dtype=bool).reshape(-1)
            self.latest[:, i] = np.where(m, np.nan, self.latest[:, i])
            self.latest_t[:, i] = np.where(m, -np.inf, self.latest_t[:, i])

    def estimate(self, t: float) -> Estimate:
        """State predicted to time t (the internal state is not changed by the prediction).

        Between two observations the answer for a given t is computed once and shared: its
        arrays are read-only.
        """
        self._settle()
        t = float(t)
        key = (self._version, t)
        if self._cached_key == key and self._cached is not None:
            return self._cached
        x, p = self.x, self.P
        if self.t is not None and t > self.t:
            x, p = self._predict(x, p, t - self.t)
        e = self._package(t, x[:, :4], p[:, :4, :4])
        self._cached, self._cached_key = e, key
        return e

    def predict_bearings(self, t: float) -> Array:
        """Bearing (B, N) rad from every beacon to the predicted position at t.

        Where an element has no estimate: its beacon's latest bearing, else 0.
        """
        e = self.estimate(t)
        d = e.x[:, None, :2] - self.beacons
        pred = np.arctan2(d[..., 1], d[..., 0])
        fallback = np.where(np.isfinite(self.latest), self.latest, 0.0)
        return np.where(e.valid[:, None], pred, fallback)

    def predict_bearing_rates(self, t: float) -> Array:
        """Rate of change (B, N) rad/s of the predicted bearings at t (0 where no estimate)."""
        e = self.estimate(t)
        d = e.x[:, None, :2] - self.beacons
        r2 = np.maximum(d[..., 0] ** 2 + d[..., 1] ** 2, 1e-12)
        rate = (d[..., 0] * e.x[:, None, 3] - d[..., 1] * e.x[:, None, 2]) / r2
        return np.where(e.valid[:, None], rate, 0.0)

    # -- helpers for strategies ---------------------------------------------------------------
    def _check(self, t: float, i: int, theta: ArrayLike) -> Array:
        if not (0 <= int(i) < self.n):
            raise IndexError(f"beacon index {i} out of range 0..{self.n - 1}")
        if not math.isfinite(t):
            raise ValueError("observation time must be finite")
        th = np.asarray(theta, dtype=float).reshape(-1)
        if th.shape[0] == 1 and self.batch > 1:
            th = np.broadcast_to(th, (self.batch,))
        if th.shape[0] != self.batch:
            raise ValueError(f"theta must have shape ({self.batch},), got {th.shape}")
        return th

    def _fresh_bearings(self, t: float) -> Array:
        fresh = self.latest_t >= t - self.opts.max_age
        if every(fresh):
            return self.latest
        return np.where(fresh, self.latest, np.nan)

    def _ref(self) -> Array | None:
        """The track's position (B, 2) as the pair search's reference; NaN without a track."""
        if not some(self.init):
            return None
        if every(self.init):
            return self.x[:, :2]
        return np.where(self.init[:, None], self.x[:, :2], np.nan)

    def _predict(self, x: Array, p: Array, dt: float) -> tuple[Array, Array]:
        if self.motion == "ct":
            return kalman.ct_predict(x, p, dt, self.q, self.opts.q_turn)
        return kalman.predict(x, p, dt, self.q)

    def _advance(self, t: float) -> None:
        """Predict the initialised elements to t (never backwards)."""
        if self.t is None:
            self.t = t
            return
        if t > self.t:
            if some(self.init):
                x, p = self._predict(self.x, self.P, t - self.t)
                keep = self.init & (p[:, 0, 0] + p[:, 1, 1] <= self.opts.lost_var)
                if every(keep):
                    self.x, self.P = x, p
                else:
                    self.x = np.where(keep[:, None], x, self.x)
                    self.P = np.where(keep[:, None, None], p, self.P)
                    self.init = keep
            self.t = t

    def _start(self, mask: NDArray[np.bool_], pos: Array, pos_cov: Array) -> None:
        """Initialise the masked elements at `pos` with `pos_cov` and a zero-mean velocity."""
        if not some(mask):
            return
        x0 = np.zeros((self.batch, self.dim))
        x0[:, :2] = pos
        p0 = np.zeros((self.batch, self.dim, self.dim))
        p0[:, :2, :2] = pos_cov
        p0[:, 2, 2] = p0[:, 3, 3] = self.opts.v0_std**2
        if self.dim == 5:
            p0[:, 4, 4] = self.opts.turn_std0**2
        self.x = np.where(mask[:, None], x0, self.x)
        self.P = np.where(mask[:, None, None], p0, self.P)
        self.init = self.init | mask

    def _package(self, t: float, x: Array, p: Array) -> Estimate:
        ok = self.init & (p[:, 0, 0] + p[:, 1, 1] <= self.opts.lost_var)
        if not (every(np.isfinite(x)) and every(np.isfinite(p))):
            ok &= np.isfinite(x).all(axis=-1) & np.isfinite(p).all(axis=(-2, -1))
        if every(ok):  # (S is finite by construction: set only from fixes with S <= S_MAX)
            x, p, pair, s = x.copy(), p.copy(), self.pair.copy(), self.S.copy()
        else:
            x = np.where(ok[:, None], x, 0.0)
            p = np.where(ok[:, None, None], p, self._p_invalid)
            s = np.where(np.isfinite(self.S) & ok, self.S, -1.0)
            pair = np.where(ok[:, None], self.pair, -1)
        for a in (x, p, pair, s, ok):
            a.flags.writeable = False
        return Estimate(t, x, p, pair, s, ok)

    def _settle(self) -> None:  # noqa: B027 - optional hook, a no-op unless epochs are pending
        """Fuse anything pending (epoch-based strategies)."""

    @abstractmethod
    def _on_bearing(self, t: float, i: int, th: Array) -> None:
        """Take one bearing of beacon ``i`` measured at ``t``."""


class EpochEstimator(Estimator):
    """Strategies that fuse the latest bearing of every beacon once per timestamp (epoch)."""

    def reset(self) -> None:
        super().reset()
        self._pending: float | None = None

    def _on_bearing(self, t: float, i: int, th: Array) -> None:
        if self._pending is not None and t > self._pending and not self.hold:
            self._flush(self._pending)
            self._pending = None
        self._pending = t if self._pending is None else max(self._pending, t)

    def _settle(self) -> None:
        if self._pending is not None:
            self._flush(self._pending)
            self._pending = None

    @abstractmethod
    def _flush(self, t: float) -> None:
        """Fuse the latest bearings as one epoch at time ``t``."""


class PairKF(EpochEstimator):
    """mins-* and avg-*: a pair fix per epoch into a constant-velocity Kalman filter."""

    def __init__(self, method: str, beacons: Array, sigma: Array, batch: int,
                 opts: EstimatorOptions, r_fixed: Array | None) -> None:
        self.method = method
        self.average = method.startswith("avg")
        self.r_fixed = None if r_fixed is None else np.broadcast_to(r_fixed, (batch, 2, 2))
        self.align = (not self.average) if opts.align is None else bool(opts.align)
        super().__init__(beacons, sigma, batch, opts)
        self._no_pair = np.full((batch, 2), -1, dtype=np.int64)

    def _flush(self, t: float) -> None:
        self._advance(t)  # the state's time: t, or later for an epoch that arrived late
        assert self.t is not None
        th = self._fresh_bearings(self.t)
        lagged = self._aligned(th) if self.align else None
        if lagged is not None:
            th = lagged[0]
        if self.average:
            fix, jac, ok = pair_average_fix(th, self.beacons, geom=self.geom, ref=self._ref(),
                                            search=self.opts.search)
            s = sensitivity(jac, self.opts.norm)
            pair = self._no_pair
            if self.r_fixed is None:  # R = J Σθ Jᵀ over every bearing that took part
                var = np.where(np.isfinite(th), self.var, 0.0)
                r = (jac * var[:, None, :]) @ jac.swapaxes(-1, -2)
        else:
            fix, pair, s, jac, ok = min_s_fix(th, self.beacons, self.opts.norm, geom=self.geom,
                                              ref=self._ref(), search=self.opts.search)
            if self.r_fixed is None:  # R = J Σθ Jᵀ over the chosen pair's two bearings
                var = self.var[self._rows[:, None], np.maximum(pair, 0)]
                r = (jac * var[:, None, :]) @ jac.swapaxes(-1, -2)
        if self.r_fixed is not None:
            r = self.r_fixed
        hv = None
        if lagged is not None:
            # The fix from the bearings as measured is p − G v, G = Σ_n age_n J[:, n] h_nᵀ
            # (h_n = ∂θ_n/∂p): its measurement matrix is H = [I, −G]. Taking the velocity out
            # of H instead would leave the filter blind to its own velocity error.
            _, age, grad = lagged
            if not self.average:
                rows = self._rows[:, None]
                cols = np.maximum(pair, 0)
                age, grad = age[rows, cols], grad[rows, cols]
            hv = -((jac * age[:, None, :]) @ grad)
        ok &= s <= S_MAX  # also False where s is inf or NaN
        upd = ok & self.init
        if some(upd):
            self.x, self.P = kalman.update_position(self.x, self.P, fix, r, upd, hv=hv)
        self._start(ok & ~self.init, fix, r)
        if every(ok):
            self.pair, self.S = pair, s
        else:
            self.pair = np.where(ok[:, None], pair, self.pair)
            self.S = np.where(ok, s, self.S)

    def _aligned(self, th: Array) -> tuple[Array, Array, Array] | None:
        """Bearings (B, N) moved from their own times to the state's time (self.t).

        A bearing measured `age` seconds before the state's time is turned by what the track's
        velocity v turns it in that time, to first order: θ + age · ∂θ/∂p · v, with ∂θ/∂p at
        the predicted position — the same linearisation as the update's H = [I, −G], so the
        innovation is exactly that of the linear model. (Over a poll period the second-order
        term is ~(age·v/r)² ≈ 1e-5 rad.) Returns (bearings, age (B, N), ∂θ/∂p (B, N, 2)), or
        None when nothing needs moving (no track yet, or every bearing is of the state's time:
        a synchronous epoch). Elements without a track are left as measured (age 0).
        """
        if not some(self.init):
            return None
        assert self.t is not None
        age = self.t - self.latest_t  # (B, N) ≥ 0 (inf where never seen: NaN bearing)
        late = np.isfinite(th) & (age > 0.0)
        if not some(late):
            return None
        if not every(self.init):
            late &= self.init[:, None]
        age = np.where(late, age, 0.0)
        now = self.x[:, None, :2] - self.beacons  # (B, N, 2) beacon → predicted position
        r2 = np.maximum((now * now).sum(axis=-1), 1e-12)
        grad = now[..., ::-1] * (_PERP / r2[..., None])  # ∂θ/∂p = [−dy, dx] / r²
        turn = age * (grad * self.x[:, None, 2:4]).sum(axis=-1)
        return th + turn, age, grad


class MLStatic(EpochEstimator):
    """ml-static: Gauss–Newton ML fix from all fresh bearings each epoch; no motion model."""

    method = "ml-static"

    def _flush(self, t: float) -> None:
        th = self._fresh_bearings(t)
        p, cov, ok = ml_fix(th, self.beacons, self.sigma, geom=self.geom, ref=self._ref(),
                            search=self.opts.search)
        self.t = t
        x = np.zeros((self.batch, 4))
        x[:, :2] = p
        pm = np.zeros((self.batch, 4, 4))
        pm[:, :2, :2] = cov
        pm[:, 2, 2] = pm[:, 3, 3] = self.opts.v0_std**2
        if every(ok):
            self.x, self.P = x, pm
        else:
            self.x = np.where(ok[:, None], x, self.x)
            self.P = np.where(ok[:, None, None], pm, self.P)
        self.init |= ok

    def estimate(self, t: float) -> Estimate:
        self._settle()
        t = float(t)
        key = (self._version, t)
        if self._cached_key == key and self._cached is not None:
            return self._cached
        e = self._package(t, self.x[:, :4], self.P[:, :4, :4])
        self._cached, self._cached_key = e, key
        return e


class BearingEKF(Estimator):
    """ekf-angle and bearing-filter: each bearing updates a CV state at its own timestamp."""

    def __init__(self, method: str, beacons: Array, sigma: Array, batch: int,
                 opts: EstimatorOptions) -> None:
        self.method = method
        self.best = method == "bearing-filter"
        super().__init__(beacons, sigma, batch, opts)

    def reset(self) -> None:
        super().reset()
        self.rejected_run = np.zeros(self.batch, dtype=np.int64)
        self.wait_start = np.full(self.batch, np.nan)
        self.updates = 0
        self.rejections = 0

    def _on_bearing(self, t: float, i: int, th: Array) -> None:
        self._advance(t)
        assert self.t is not None
        lag = self.t - t  # > 0 only for a bearing older than the state (out of sequence)
        have = np.isfinite(th)
        if self.best:
            it, gate = self.opts.iterations, self.opts.gate
        else:
            it, gate = 1, np.inf
        upd = self.init & have
        if some(upd):
            z = th if every(have) else np.where(have, th, 0.0)
            self.x, self.P, applied, _ = kalman.update_bearing(
                self.x, self.P, z, self.beacons[i], self.var[:, i],
                lag=lag, iterations=it, gate=gate, mask=upd,
            )
            rejected = upd & ~applied
            n_applied = int(applied.sum())
            self.updates += n_applied
            if n_applied == self.batch:  # the common case: every element took the bearing
                self.rejected_run = np.maximum(self.rejected_run - 1, 0)
            else:
                self.rejections += int(rejected.sum())
                # a leaky count: rejections minus acceptances, floored at 0
                self.rejected_run = np.where(
                    rejected, self.rejected_run + 1,
                    np.where(applied, np.maximum(self.rejected_run - 1, 0), self.rejected_run))
                restart = self.rejected_run > self.opts.reinit_after
                if some(restart):
                    self.init = self.init & ~restart
                    self.rejected_run = np.where(restart, 0, self.rejected_run)
                    self.wait_start = np.where(restart, self.t, self.wait_start)
        self._try_start(t)

    def _try_start(self, t: float) -> None:
        todo = ~self.init
        if not some(todo):
            return
        assert self.t is not None
        th = self._fresh_bearings(self.t)
        self.wait_start = np.where(todo & np.isnan(self.wait_start), t, self.wait_start)
        count = np.isfinite(th).sum(axis=-1)
        if self.best:
            pos, cov, ok = ml_fix(th, self.beacons, self.sigma, geom=self.geom,
                                  search=self.opts.search)
        else:
            pos, pair, _, jac, ok = min_s_fix(th, self.beacons, self.opts.norm, geom=self.geom,
                                              search=self.opts.search)
            var = self.var[self._rows[:, None], np.maximum(pair, 0)]
            cov = (jac * var[:, None, :]) @ jac.swapaxes(-1, -2)
        # Bearings taken before the state's time: the robot may have moved v0_std * age since.
        age = self.t - np.min(np.where(np.isfinite(th), self.latest_t, np.inf), axis=-1)
        age = np.where(np.isfinite(age), age, 0.0)
        cov = cov + (self.opts.v0_std * age)[:, None, None] ** 2 * np.eye(2)
        trace = cov[:, 0, 0] + cov[:, 1, 1]
        waited = (self.t - self.wait_start) >= self.opts.init_wait
        ready = (count >= self.n) | (trace <= self.opts.init_var_max) | waited
        start = todo & ok & (count >= 2) & ready
        if some(start):
            self._start(start, pos, cov)
            self.wait_start = np.where(start, np.nan, self.wait_start)


def _as_sigma(sigma_rad: ArrayLike, batch: int, n: int) -> Array:
    s = np.asarray(sigma_rad, dtype=float)
    if s.ndim == 0:
        s = np.full(n, float(s))
    if s.ndim == 1 and s.shape[0] != n:
        raise ValueError(f"sigma_rad must have {n} entries (one per beacon), got {s.shape[0]}")
    s = np.broadcast_to(s, (batch, n)).astype(float)
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError("sigma_rad must be finite and > 0")
    return np.ascontiguousarray(s)


def _fixed_r(method: str, beacons: Array, sigma: Array, opts: EstimatorOptions) -> Array:
    if opts.r_fixed is not None:
        r = np.asarray(opts.r_fixed, dtype=float)
        if r.shape not in ((2, 2), (sigma.shape[0], 2, 2)) or not np.all(np.isfinite(r)):
            raise ValueError("r_fixed must be a finite (2, 2) or (batch, 2, 2) array")
        return np.broadcast_to(r, (sigma.shape[0], 2, 2))
    strategy = "avg" if method.startswith("avg") else "mins"
    uniq, inverse = np.unique(sigma, axis=0, return_inverse=True)
    rs = np.stack([
        calibrate_rc(beacons, row, opts.calib_locations, opts.calib_k, opts.calib_seed,
                     strategy, opts.norm)
        for row in uniq
    ])
    return rs[np.asarray(inverse).reshape(-1)]



#: Strategies defined in other modules of this package register here: name ->
#: builder(beacons, sigma, batch, options, r_fixed of the min-S pair). host/estimator/__init__.py
#: imports those modules, so they import this one and not the other way round.
EXTRA_METHODS: dict[str, Callable[..., Estimator]] = {}
#: The batch-1 float forms of PairKF ("pair"), MLStatic ("ml") and BearingEKF ("bearing"),
#: registered by host/estimator/single.py (which imports this module).
SCALAR_CLASSES: dict[str, type[Estimator]] = {}

def make_estimator(
    method: str, beacons: ArrayLike, sigma_rad: ArrayLike, batch: int = 1, **options: object
) -> Estimator:
    """Build the named strategy for `beacons` (N, 2) with bearing noise sigma_rad.

    Parameters
    ----------
    method : one of METHODS.
    beacons : (N, 2) beacon positions, grid units; N ≥ 2, no duplicates.
    sigma_rad : scalar, (N,) or (batch, N) bearing noise std, rad.
    batch : leading batch size B (1 for the daemon, trials for the study).
    **options : fields of EstimatorOptions.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    if int(batch) < 1:
        raise ValueError("batch must be >= 1")
    names = {f.name for f in fields(EstimatorOptions)}
    unknown = sorted(set(options) - names)
    if unknown:
        raise TypeError(f"unknown estimator option(s): {', '.join(unknown)}")
    opts = EstimatorOptions(**options)  # type: ignore[arg-type]
    if opts.norm not in ("inf", "frobenius", "fro"):
        raise ValueError(f"unknown sensitivity norm {opts.norm!r} (inf or frobenius)")
    if opts.motion is None:
        opts.motion = "ct" if method == "bearing-filter" else "cv"
    if opts.search not in SEARCHES:
        raise ValueError(f"unknown pair search {opts.search!r} ({', '.join(SEARCHES)})")
    if opts.motion not in ("cv", "ct"):
        raise ValueError(f"unknown motion model {opts.motion!r} (cv or ct)")
    if opts.motion == "ct" and method not in ("ekf-angle", "bearing-filter"):
        raise ValueError(f"motion 'ct' applies to ekf-angle and bearing-filter, not {method}")
    for name in ("q", "q_turn", "turn_std0", "v0_std", "max_age", "gate", "init_var_max"):
        v = getattr(opts, name)
        if v is not None and not (float(v) >= 0):
            raise ValueError(f"option {name} must be >= 0")
    b = validate_beacons(beacons)
    sig = _as_sigma(sigma_rad, int(batch), b.shape[0])
    one = int(batch) == 1 and bool(opts.scalar) and bool(SCALAR_CLASSES)
    if method in ("mins-fixed", "mins-variable", "avg-fixed", "avg-variable"):
        r = _fixed_r(method, b, sig, opts) if method.endswith("fixed") else None
        cls = SCALAR_CLASSES["pair"] if one else PairKF
        return cls(method, b, sig, int(batch), opts, r)  # type: ignore[call-arg]
    if method in EXTRA_METHODS:  # e.g. mins-fixed-int, the integer pipeline (intkf.py)
        return EXTRA_METHODS[method](b, sig, int(batch), opts, _fixed_r("mins", b, sig, opts))
    if method == "ml-static":
        return (SCALAR_CLASSES["ml"] if one else MLStatic)(b, sig, int(batch), opts)
    cls = SCALAR_CLASSES["bearing"] if one else BearingEKF
    return cls(method, b, sig, int(batch), opts)  # type: ignore[call-arg]
