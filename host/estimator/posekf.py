"""A whole pose: bearings, wheel odometry and a gyro fused in one EKF, each at its own time.

State (B, 6), batched like the other estimators::

    s = [x, y, θ, v, ω, b]   position (grid units), heading (rad, CCW from +x), forward speed
                             (grid units/s), yaw rate (rad/s), the gyro's bias (rad/s)

Why this state: a differential-drive robot moves along its heading (unicycle), so v and θ
replace the bearing filters' (vx, vy); odometry measures (v, ω) directly and a gyro measures
ω + b, so both are plain linear updates, and the bias must be in the state or it turns into a
heading drift (0.5°/s is 1.5° in the 3 s of an occlusion). With odometry the heading is
observable: a heading error makes the dead-reckoned track leave the bearings' fixes sideways.

Motion between two events dt apart (v, ω held; midpoint heading, exact to O(v ω² dt³)):

    x += v dt cos(θ + ω dt/2),  y += v dt sin(θ + ω dt/2),  θ += ω dt,  v, ω, b held

Process noise: white acceleration q_v on v, white yaw acceleration q_w on ω, a random walk q_b
on b, and small white q_pos / q_theta on position and heading (wheel side-slip, model error),
discretised as Q = Qc dt + (A Qc + Qc Aᵀ) dt²/2 + A Qc Aᵀ dt³/3 with A the motion Jacobian.

Measurements: a bearing θ_i = atan2(y − B_iy, x − B_ix) (EKF, wrapped innovation, Mahalanobis
gate: ``kalman.update_bearing``); odometry z = (v, ω) with its 2×2 covariance (closed-form
inverse, Joseph form); gyro z = ω + b.

**Late inputs: history and re-run.** Every event (bearing, odometry, gyro, start) is kept for
``horizon`` seconds in time order with the state after it. An event older than the newest
one is inserted in its place and the events after it are run again from the state before it
(lazily: once before the next estimate, however many late ones came in between), so each
input is fused at its own time, exactly as if it had arrived in order. Events older than the
horizon are folded into a checkpoint and an input older than that is refused (``False``).

Start: the filter needs a heading, which one position fix does not give. ``FusedEstimator``
wraps any bearing-only strategy of host.estimator: until the filter has a track its estimate
is the wrapped one's (the fall-back), and it starts the filter from that strategy's fix and
velocity (heading = direction of travel, its variance from the velocity's covariance) once
the robot moves and odometry says which way. Without odometry for ``odom_timeout`` s the
track is dropped and estimates are the wrapped strategy's again. Nothing non-finite leaves
the filter: an element whose state or covariance stops being finite, or whose position
variance passes ``lost_var``, is dropped and restarts.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from host.estimator import kalman
from host.estimator.estimators import Estimate, Estimator
from host.estimator.geometry import inv2x2, wrap_angle
from host.estimator.masks import every, some

__all__ = ["PoseFilter", "PoseFilterOptions", "FusedEstimator", "FusedEstimate", "DIM"]

Array = NDArray[np.float64]
Mask = NDArray[np.bool_]

DIM = 6
X, Y, TH, V, W, BIAS = range(DIM)
_EYE = np.eye(DIM)
_H_ODOM = np.zeros((2, DIM))
_H_ODOM[0, V] = _H_ODOM[1, W] = 1.0
_H_GYRO = np.zeros(DIM)
_H_GYRO[W] = _H_GYRO[BIAS] = 1.0
P_INVALID = 1e6
#: Largest speed (grid units/s) or rate (rad/s) taken as a measurement; beyond it, not one.
MAX_RATE = 1e3


@dataclass
class PoseFilterOptions:
    """Tuning of the pose filter (defaults are what the study and the daemon use).

    q_v, q_w: white forward / yaw acceleration densities (grid units²/s³, rad²/s³).
    q_b: random walk of the gyro bias (rad²/s³).
    q_pos, q_theta: white noise on position (grid units²/s) and heading (rad²/s).
    bias_std0: prior σ of the gyro bias (rad/s).
    v_std0, w_std0: prior σ of speed and yaw rate at the start, when no odometry is at hand.
    v_min: the robot must move at least this fast (grid units/s) to start the heading.
    heading_std0_max: largest heading σ (rad) the start accepts.
    start_after: the wrapped strategy's track must be this old (s) before a start: its first
        velocities are too confident (a start from one of them was 30° off in 3 of 400 trials).
    heading_inflate: the start's heading variance is this times the velocity direction's
        (the direction of travel is not quite the heading, and the track is young).
    gate: Mahalanobis distance² above which a bearing is not fused.
    iterations: Gauss-Newton iterations of the bearing update (1 = EKF).
    reinit_after: the track is dropped (and restarts) when its gated bearings outnumber the
        fused ones by more than this (a leaky count, as bearing-filter's).
    horizon: how far back (s) an input is still fused at its own time.
    odom_timeout: no odometry for this long (s) drops the track.
    lost_var: a position variance (trace, grid units²) beyond this drops the track.
    """

    q_v: float = 0.01
    q_w: float = 0.01
    q_b: float = 1e-6
    q_pos: float = 1e-7
    q_theta: float = 1e-7
    bias_std0: float = 0.02
    v_std0: float = 0.3
    w_std0: float = 0.5
    v_min: float = 0.05
    heading_std0_max: float = math.radians(10.0)
    start_after: float = 1.0
    heading_inflate: float = 2.0
    gate: float = 16.0
    iterations: int = 1
    reinit_after: int = 12
    horizon: float = 0.5
    odom_timeout: float = 0.5
    lost_var: float = 1e2


@dataclass
class _State:
    """The filter after some prefix of the events."""

    t: float
    x: Array  # (B, 6)
    p: Array  # (B, 6, 6)
    init: Mask  # (B,)
    odom_t: Array  # (B,) time of the newest odometry fused into each element
    rej: NDArray[np.int64]  # (B,) leaky count of gated bearings (+1 rejected, -1 taken)


@dataclass
class _Event:
    t: float
    seq: int
    kind: str  # "bearing", "odom", "gyro", "start"
    data: tuple[Any, ...]

    @property
    def key(self) -> tuple[float, int]:
        return (self.t, self.seq)


def motion(x: Array, p: Array, dt: float, o: PoseFilterOptions) -> tuple[Array, Array]:
    """Predict (B, 6) states and (B, 6, 6) covariances dt ≥ 0 s ahead (module docstring)."""
    if dt <= 0.0:
        return x, p
    th, v, w = x[:, TH], x[:, V], x[:, W]
    mid = th + 0.5 * w * dt
    c, s = np.cos(mid), np.sin(mid)
    x_new = x.copy()
    x_new[:, X] += v * dt * c
    x_new[:, Y] += v * dt * s
    x_new[:, TH] = wrap_angle(th + w * dt)
    b = x.shape[0]
    f = np.broadcast_to(_EYE, (b, DIM, DIM)).copy()
    f[:, X, TH] = -v * dt * s
    f[:, Y, TH] = v * dt * c
    f[:, X, V] = dt * c
    f[:, Y, V] = dt * s
    f[:, X, W] = -0.5 * v * dt * dt * s
    f[:, Y, W] = 0.5 * v * dt * dt * c
    f[:, TH, W] = dt
    qc = np.zeros((DIM, DIM))
    qc[X, X] = qc[Y, Y] = o.q_pos
    qc[TH, TH] = o.q_theta
    qc[V, V] = o.q_v
    qc[W, W] = o.q_w
    qc[BIAS, BIAS] = o.q_b
    a = (f - _EYE) / dt  # the continuous Jacobian, to first order
    aq = a @ qc
    q = qc * dt + (aq + aq.swapaxes(-1, -2)) * (0.5 * dt * dt) \
        + (aq @ a.swapaxes(-1, -2)) * (dt**3 / 3.0)
    p_new = f @ p @ f.swapaxes(-1, -2) + q
    return x_new, kalman.symmetrize(p_new)


def _select(mask: Mask, new: Array, old: Array) -> Array:
    if every(mask):
        return new
    return np.where(mask.reshape(mask.shape + (1,) * (new.ndim - 1)), new, old)


def update_odom(x: Array, p: Array, z: Array, r: Array, mask: Mask) -> tuple[Array, Array]:
    """Odometry z (B, 2) = (v, ω) with covariance r (B, 2, 2): Joseph-form update."""
    y = z - x[:, V:W + 1]
    ph = p[:, :, V:W + 1]  # P Hᵀ (B, 6, 2)
    s = p[:, V:W + 1, V:W + 1] + r
    s_inv, det = inv2x2(s)
    k = ph @ s_inv
    x_new = x + (k @ y[:, :, None])[:, :, 0]
    x_new[:, TH] = wrap_angle(x_new[:, TH])
    i_kh = _EYE - k @ _H_ODOM
    p_new = i_kh @ p @ i_kh.swapaxes(-1, -2) + k @ r @ k.swapaxes(-1, -2)
    ok = mask & (det > 0.0)
    return _select(ok, x_new, x), _select(ok, kalman.symmetrize(p_new), p)


def update_gyro(x: Array, p: Array, z: Array, var: Array, mask: Mask) -> tuple[Array, Array]:
    """Gyro z (B,) = ω + b with variance var (B,): scalar Joseph-form update."""
    y = z - x[:, W] - x[:, BIAS]
    ph = p[:, :, W] + p[:, :, BIAS]  # P hᵀ (B, 6)
    s = ph[:, W] + ph[:, BIAS] + var
    k = ph / s[:, None]
    x_new = x + k * y[:, None]
    x_new[:, TH] = wrap_angle(x_new[:, TH])
    i_kh = _EYE - k[:, :, None] * _H_GYRO[None, None, :]
    p_new = i_kh @ p @ i_kh.swapaxes(-1, -2) + var[:, None, None] * (
        k[:, :, None] * k[:, None, :])
    return _select(mask, x_new, x), _select(mask, kalman.symmetrize(p_new), p)


class PoseFilter:
    """The EKF of the module docstring, over a batch of B elements that share event times.

    ``bearing`` / ``odom`` / ``gyro`` / ``start`` take one event each (returns False when it
    is older than the history holds); ``estimate(t)`` settles any re-run and predicts.
    """

    def __init__(self, beacons: Array, sigma: Array, batch: int,
                 opts: PoseFilterOptions | None = None) -> None:
        self.beacons = np.asarray(beacons, dtype=float)
        self.var = np.asarray(sigma, dtype=float) ** 2  # (B, N)
        self.batch = batch
        self.opts = opts or PoseFilterOptions()
        self.reset()

    def reset(self) -> None:
        b = self.batch
        self._check = _State(-math.inf, np.zeros((b, DIM)),
                             np.broadcast_to(_EYE * P_INVALID, (b, DIM, DIM)).copy(),
                             np.zeros(b, dtype=bool), np.full(b, -math.inf),
                             np.zeros(b, dtype=np.int64))
        self._events: list[_Event] = []
        self._keys: list[tuple[float, int]] = []
        self._after: list[_State] = []  # the state after each event (same index)
        self._dirty: int | None = None  # first event whose state must be recomputed
        self._seq = 0
        self.newest = -math.inf
        self.reruns = 0  # events run again because an older one arrived later
        self.late = 0  # events that arrived after a newer one
        self.refused = 0  # events older than the history
        self.rejected = 0  # bearings the gate turned away (element count)

    # ------------------------------------------------------------------ events
    def bearing(self, t: float, i: int, theta: ArrayLike) -> bool:
        """One bearing per element (B,) rad from beacon i, measured at t (NaN = none)."""
        th = np.broadcast_to(np.asarray(theta, dtype=float), (self.batch,))
        return self._add(t, "bearing", (int(i), th.copy()))

    def odom(self, t: float, v: ArrayLike, w: ArrayLike, r: ArrayLike) -> bool:
        """Odometry (v, ω) (B,) each, covariance r (2, 2) or (B, 2, 2), measured at t."""
        z = np.empty((self.batch, 2))
        z[:, 0] = v
        z[:, 1] = w
        rr = np.broadcast_to(np.asarray(r, dtype=float), (self.batch, 2, 2))
        ok = (np.abs(z) <= MAX_RATE).all(axis=-1) & np.isfinite(rr).all(axis=(-2, -1))
        ok &= (rr[:, 0, 0] > 0) & (rr[:, 1, 1] > 0)
        ok &= rr[:, 0, 0] * rr[:, 1, 1] > rr[:, 0, 1] * rr[:, 1, 0]
        if not every(ok):  # no speed of 1e300, no covariance that is not one: not a sample
            z = np.where(ok[:, None], z, np.nan)
            rr = np.where(ok[:, None, None], rr, np.eye(2))
        return self._add(t, "odom", (z, rr))

    def gyro(self, t: float, wz: ArrayLike, var: ArrayLike) -> bool:
        """Gyro yaw rate (B,) with variance var (scalar or (B,)), measured at t."""
        z = np.broadcast_to(np.asarray(wz, dtype=float), (self.batch,)).copy()
        vv = np.broadcast_to(np.asarray(var, dtype=float), (self.batch,)).copy()
        ok = (np.abs(z) <= MAX_RATE) & np.isfinite(vv) & (vv > 0)
        if not every(ok):
            z = np.where(ok, z, np.nan)
            vv = np.where(ok, vv, 1.0)
        return self._add(t, "gyro", (z, vv))

    def start(self, t: float, mask: Mask, x0: Array, p0: Array) -> bool:
        """Start the masked elements at time t from x0 (B, 6), p0 (B, 6, 6)."""
        return self._add(t, "start", (mask.copy(), x0.copy(), p0.copy()))

    def _add(self, t: float, kind: str, data: tuple[Any, ...]) -> bool:
        t = float(t)
        if not math.isfinite(t) or t < self._check.t:
            self.refused += 1
            return False
        self._seq += 1
        ev = _Event(t, self._seq, kind, data)
        k = bisect.bisect_right(self._keys, ev.key)
        self._events.insert(k, ev)
        self._keys.insert(k, ev.key)
        if k < len(self._after):
            self.late += 1
            self._after.insert(k, self._after[k])  # placeholder, recomputed by _settle
            self._dirty = k if self._dirty is None else min(self._dirty, k)
        elif self._dirty is None:
            self._after.append(self._run(self._state_before(k), ev))
        else:
            self._after.append(self._after[-1])  # recomputed with the rest
        self.newest = max(self.newest, t)
        self._prune()
        return True

    def _state_before(self, k: int) -> _State:
        return self._after[k - 1] if k > 0 else self._check

    def settle(self) -> None:
        """Run again every event from the first one that an older arrival displaced."""
        if self._dirty is None:
            return
        k = self._dirty
        self._dirty = None
        st = self._state_before(k)
        for j in range(k, len(self._events)):
            st = self._run(st, self._events[j])
            self._after[j] = st
        self.reruns += len(self._events) - k

    def _prune(self) -> None:
        """Fold events older than the horizon into the checkpoint."""
        limit = self.newest - self.opts.horizon
        n = bisect.bisect_left(self._keys, (limit, -1))
        if n <= 0:
            return
        if self._dirty is not None and self._dirty < n:
            self.settle()
        self._check = self._after[n - 1]
        del self._events[:n], self._keys[:n], self._after[:n]
        if self._dirty is not None:
            self._dirty -= n

    # ------------------------------------------------------------------ one event
    def _run(self, st: _State, ev: _Event) -> _State:
        o = self.opts
        x, p, init, odom_t, rej = st.x, st.p, st.init, st.odom_t, st.rej
        t0 = st.t
        if some(init) and ev.t > t0:
            xp, pp = motion(x, p, ev.t - t0, o)
            x, p = _select(init, xp, x), _select(init, pp, p)
            keep = init & (ev.t - odom_t <= o.odom_timeout)
            keep &= (p[:, X, X] + p[:, Y, Y]) <= o.lost_var
            if not every(keep | ~init):
                init = keep
        t = max(t0, ev.t)
        if ev.kind == "bearing":
            i, th = ev.data
            have = init & np.isfinite(th)
            if some(have):
                z = np.where(have, th, 0.0)
                x, p, applied, _ = kalman.update_bearing(
                    x, p, z, self.beacons[i], self.var[:, i], gate=o.gate, mask=have,
                    iterations=int(o.iterations))
                if every(applied | ~have):
                    rej = np.maximum(rej - have, 0)
                else:  # a track the bearings keep contradicting is dropped and restarts
                    gated = have & ~applied
                    self.rejected += int(gated.sum())
                    rej = np.maximum(rej + gated - applied, 0)
                    lost = rej > o.reinit_after
                    if some(lost):
                        init = init & ~lost
                        rej = np.where(lost, 0, rej)
        elif ev.kind == "odom":
            z, r = ev.data
            have = init & np.isfinite(z).all(axis=-1)
            if some(have):
                x, p = update_odom(x, p, z, r, have)
            odom_t = np.where(np.isfinite(z).all(axis=-1), np.maximum(odom_t, ev.t), odom_t)
        elif ev.kind == "gyro":
            z, var = ev.data
            have = init & np.isfinite(z)
            if some(have):
                x, p = update_gyro(x, p, z, var, have)
        else:  # start
            mask, x0, p0 = ev.data
            x = _select(mask, x0, x)
            p = _select(mask, p0, p)
            init = init | mask
            odom_t = np.where(mask, np.maximum(odom_t, ev.t), odom_t)
            rej = np.where(mask, 0, rej)
        ok = np.isfinite(x).all(axis=-1) & np.isfinite(p).all(axis=(-2, -1))
        if not every(ok):  # never let a non-finite number out (or into the next step)
            init = init & ok
            x = np.where(ok[:, None], x, 0.0)
            p = np.where(ok[:, None, None], p, _EYE * P_INVALID)
        return _State(t, x, p, init, odom_t, rej)

    # ------------------------------------------------------------------ output
    def current(self) -> _State:
        """The state after every event so far (settled)."""
        self.settle()
        return self._after[-1] if self._after else self._check

    def estimate(self, t: float) -> tuple[Array, Array, Mask]:
        """(x (B, 6), P (B, 6, 6), valid (B,)) predicted to t (never backwards)."""
        st = self.current()
        x, p, valid = st.x, st.p, st.init.copy()
        if some(valid) and t > st.t:
            xp, pp = motion(x, p, t - st.t, self.opts)
            x, p = _select(valid, xp, x), _select(valid, pp, p)
            valid &= (t - st.odom_t) <= self.opts.odom_timeout
        ok = valid & np.isfinite(x).all(axis=-1) & np.isfinite(p).all(axis=(-2, -1))
        x = np.where(ok[:, None], x, 0.0)
        p = np.where(ok[:, None, None], p, _EYE * P_INVALID)
        return x, p, ok


@dataclass
class FusedEstimate(Estimate):
    """An Estimate (x, P as [x, y, vx, vy]) plus the pose filter's heading where it has one.

    fused (B,): the element's estimate is the pose filter's (else the wrapped strategy's);
    heading (B,) rad and heading_var (B,) rad² (0 and P_INVALID where not fused);
    full (B, 6) and full_P (B, 6, 6): the pose filter's own state [x, y, θ, v, ω, b].
    """

    fused: Mask | None = None
    heading: Array | None = None
    heading_var: Array | None = None
    full: Array | None = None
    full_P: Array | None = None


def to_cartesian(x: Array, p: Array) -> tuple[Array, Array]:
    """[x, y, θ, v, ...] (B, 6) → [x, y, vx, vy] (B, 4) and its covariance (first order)."""
    th, v = x[:, TH], x[:, V]
    c, s = np.cos(th), np.sin(th)
    out = np.empty((x.shape[0], 4))
    out[:, 0], out[:, 1] = x[:, X], x[:, Y]
    out[:, 2], out[:, 3] = v * c, v * s
    j = np.zeros((x.shape[0], 4, DIM))
    j[:, 0, X] = j[:, 1, Y] = 1.0
    j[:, 2, TH], j[:, 2, V] = -v * s, c
    j[:, 3, TH], j[:, 3, V] = v * c, s
    return out, j @ p @ j.swapaxes(-1, -2)


class FusedEstimator:
    """A bearing-only strategy plus the pose filter: the filter where it has a track, the
    strategy elsewhere (and before odometry arrives, and after it stops).

    Same interface as host.estimator's strategies (observe, estimate, reset) plus
    ``odom(t, v, w, r)`` and ``gyro(t, wz, var)``.
    """

    def __init__(self, base: Estimator, opts: PoseFilterOptions | None = None,
                 bias_std0: float | None = None) -> None:
        self.base = base
        self.method = f"{base.method}+odom"
        self.batch = base.batch
        self.beacons = base.beacons
        self.opts = opts or PoseFilterOptions()
        if bias_std0 is not None:
            self.opts.bias_std0 = float(bias_std0)
        self.pf = PoseFilter(base.beacons, base.sigma, base.batch, self.opts)
        self.reset()

    def reset(self) -> None:
        self.base.reset()
        self.pf.reset()
        self._odom_last: tuple[float, Array, Array] | None = None  # newest odometry: t, v, w
        self._base_since = np.full(self.batch, np.inf)  # since when the wrapped one is valid
        self._cache: tuple[float, int] | None = None
        self._cached: FusedEstimate | None = None
        self._version = 0

    # ------------------------------------------------------------------ inputs
    def observe(self, t: float, i: int, theta: ArrayLike) -> None:
        self.base.observe(t, i, theta)
        self.pf.bearing(t, i, theta)
        self._version += 1
        self._try_start()

    def lost(self, i: int, mask: ArrayLike | None = None) -> None:
        """Beacon i lost sight of the robot: the wrapped estimator forgets its last bearing
        (the pose filter takes each bearing once, at its own time, and keeps none to reuse)."""
        self.base.lost(i, mask)
        self._version += 1

    def odom(self, t: float, v: ArrayLike, w: ArrayLike, r: ArrayLike) -> bool:
        ok = self.pf.odom(t, v, w, r)
        if ok and (self._odom_last is None or t >= self._odom_last[0]):
            vb = np.broadcast_to(np.asarray(v, dtype=float), (self.batch,)).copy()
            wb = np.broadcast_to(np.asarray(w, dtype=float), (self.batch,)).copy()
            self._odom_last = (float(t), vb, wb)
        self._version += 1
        return ok

    def gyro(self, t: float, wz: ArrayLike, var: ArrayLike) -> bool:
        ok = self.pf.gyro(t, wz, var)
        self._version += 1
        return ok

    # ------------------------------------------------------------------ start
    def _try_start(self) -> None:
        """Start the pose filter where it has no track, from the wrapped strategy's fix and
        velocity, once odometry says the robot moves (module docstring)."""
        st = self.pf.current()
        todo = ~st.init
        if not some(todo) or self._odom_last is None:
            return
        t_odom, v_odom, w_odom = self._odom_last
        t = max(st.t, self.pf.newest)
        if t - t_odom > self.opts.odom_timeout:
            return
        e = self.base.estimate(t)
        self._base_since = np.where(e.valid, np.minimum(self._base_since, t), np.inf)
        vel = e.x[:, 2:4]
        speed = np.hypot(vel[:, 0], vel[:, 1])
        moving = (np.abs(v_odom) >= self.opts.v_min) & (speed >= self.opts.v_min)
        cand = todo & e.valid & moving & (t - self._base_since >= self.opts.start_after)
        if not some(cand):
            return
        heading = np.arctan2(vel[:, 1], vel[:, 0]) + np.where(v_odom < 0.0, math.pi, 0.0)
        n = np.stack([-np.sin(heading), np.cos(heading)], axis=-1)
        pv = e.P[:, 2:4, 2:4]
        var_th = np.einsum("bi,bij,bj->b", n, pv, n) / np.maximum(speed, 1e-9) ** 2
        cand &= var_th <= self.opts.heading_std0_max**2
        if not some(cand):
            return
        x0 = np.zeros((self.batch, DIM))
        x0[:, X:Y + 1] = e.x[:, :2]
        x0[:, TH] = wrap_angle(heading)
        x0[:, V] = v_odom
        x0[:, W] = w_odom
        p0 = np.zeros((self.batch, DIM, DIM))
        p0[:, :2, :2] = e.P[:, :2, :2]
        p0[:, TH, TH] = self.opts.heading_inflate * var_th
        p0[:, V, V] = self.opts.v_std0**2
        p0[:, W, W] = self.opts.w_std0**2
        p0[:, BIAS, BIAS] = self.opts.bias_std0**2
        self.pf.start(t, cand, x0, p0)

    # ------------------------------------------------------------------ output
    def estimate(self, t: float) -> FusedEstimate:
        t = float(t)
        if self._cache == (t, self._version) and self._cached is not None:
            return self._cached
        self._try_start()
        base = self.base.estimate(t)
        full, full_p, fused = self.pf.estimate(t)
        x4, p4 = to_cartesian(full, full_p)
        x = _select(fused, x4, base.x)
        p = _select(fused, p4, base.P)
        valid = base.valid | fused
        heading = np.where(fused, full[:, TH], 0.0)
        heading_var = np.where(fused, full_p[:, TH, TH], P_INVALID)
        out = FusedEstimate(t, x, p, base.pair, base.S, valid, fused=fused, heading=heading,
                            heading_var=heading_var, full=full, full_P=full_p)
        self._cache, self._cached = (t, self._version), out
        return out

    def inputs_info(self) -> dict[str, int]:
        """Counters for ?INPUTS: late arrivals, events run again, refused, gated bearings."""
        return {"late": self.pf.late, "rerun_events": self.pf.reruns,
                "history_refused": self.pf.refused, "gated_bearings": self.pf.rejected}
