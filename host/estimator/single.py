"""The strategies at batch 1 (the daemon's shape) in Python floats: the same estimates, faster.

`make_estimator(..., batch=1)` builds these unless the option ``scalar=False`` asks for the
numpy path. Each class is its batched strategy (PairKF, MLStatic, BearingEKF) with the per-epoch
work in host.estimator.scalar: state in lists (x, P rows, the latest bearings), numpy only in
what leaves (an Estimate of (1, ...) arrays, built once per new state). The batched attributes
(x, P, latest, latest_t, init, pair, S) stay readable as (1, ...) arrays. Tests
(tests/host/estimator/test_scalar.py) hold every method to the numpy path's estimates to 1e-9.
"""

from __future__ import annotations

import bisect
import math
import struct

import numpy as np
from numpy.typing import NDArray

from host.estimator.estimators import (
    P_INVALID,
    SCALAR_CLASSES,
    BearingEKF,
    Estimate,
    EstimateFloats,
    Estimator,
    MLStatic,
    PairKF,
)
from host.estimator.geometry import S_MAX
from host.estimator.mlfix import use_bounded
from host.estimator.scalar import (
    Mat,
    Vec,
    average1,
    ct_predict1,
    geom1,
    min_s1,
    ml_fix1,
    predict1,
    sensitivity1,
    update_bearing1,
    update_position1,
)

__all__ = ["PairKF1", "MLStatic1", "BearingEKF1", "Estimate1"]

_NAN = math.nan
_NO_LAG = (0.0, 0.0, 0.0)  # age and ∂θ/∂p of a bearing of the state's own time
_INF = math.inf


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class _Single:
    """What every batch-1 strategy shares: the latest bearings, a state, the Estimate."""

    n: int
    dim: int
    q: float
    motion: str
    t: float | None

    def _setup1(self: Estimator) -> None:  # type: ignore[misc]
        """Float forms of the layout, once (after Estimator.__init__)."""
        self._g1 = geom1(self.geom)
        self._bounded = use_bounded(self.opts.search, self.n)
        self._var1 = [float(v) for v in self.var[0]]
        self._sig1 = [float(v) for v in self.sigma[0]]
        self._w1 = [1.0 / v**2 for v in self._sig1]  # ml_fix1's weights
        self._bxy = [tuple(b) for b in self.beacons.tolist()]
        self._bx1, self._by1 = [b[0] for b in self._bxy], [b[1] for b in self._bxy]

    def _reset1(self) -> None:
        n, dim = self.n, self.dim
        self._lat: Vec = [_NAN] * n
        self._nan: Vec = [_NAN] * n
        self._have: list[int] = []  # the beacons whose latest bearing is finite, ascending
        self._lat_t: Vec = [-_INF] * n
        self._x: Vec = [0.0] * dim
        self._P: Mat = [[P_INVALID if i == j else 0.0 for j in range(dim)] for i in range(dim)]
        self._init = False
        self.t = None
        self._pair = (-1, -1)
        self._S = -1.0
        self._version = 0
        self._cached: Estimate | None = None
        self._cached_key: tuple[int, float] | None = None

    # -- the batched attributes, as (1, ...) arrays for readers --------------------------------
    @property
    def latest(self) -> NDArray[np.float64]:
        return _frozen(np.array([self._lat]))

    @property
    def latest_t(self) -> NDArray[np.float64]:
        return _frozen(np.array([self._lat_t]))

    @property
    def x(self) -> NDArray[np.float64]:
        return _frozen(np.array([self._x]))

    @property
    def P(self) -> NDArray[np.float64]:  # noqa: N802 - the filter's name for it
        return _frozen(np.array([self._P]))

    @property
    def init(self) -> NDArray[np.bool_]:
        return _frozen(np.array([self._init]))

    @property
    def pair(self) -> NDArray[np.int64]:
        return _frozen(np.array([self._pair], dtype=np.int64))

    @property
    def S(self) -> NDArray[np.float64]:  # noqa: N802 - the estimate's name for it
        return _frozen(np.array([self._S]))

    # -- interface ------------------------------------------------------------------------------
    def observe(self, t: float, i: int, theta: object) -> None:
        """Estimator.observe: one bearing (shape (1,) or a scalar) from beacon i at t s."""
        k = i if type(i) is int else int(i)  # (a type test costs a third of int())
        if not 0 <= k < self.n:
            raise IndexError(f"beacon index {i} out of range 0..{self.n - 1}")
        i = k
        t = float(t)
        if not math.isfinite(t):
            raise ValueError("observation time must be finite")
        if type(theta) is np.ndarray and theta.size == 1:  # the daemon's call: shape (1,)
            v = float(theta.item())  # (item() and size: a fifth of th[0] and shape == (1,))
        else:
            th = np.asarray(theta, dtype=float).reshape(-1)
            if th.shape[0] != 1:
                raise ValueError(f"theta must have shape (1,), got {th.shape}")
            v = float(th[0])
        self._version += 1
        if math.isfinite(v) and t >= self._lat_t[i]:
            if self._lat[i] != self._lat[i]:
                bisect.insort(self._have, i)
            self._lat[i] = v
            self._lat_t[i] = t
        self._on_bearing1(t, i, v)

    def lost(self, i: int, mask: object = None) -> None:
        """Estimator.lost: beacon i's latest bearing is void (where mask (1,) says, default
        yes)."""
        if not (0 <= int(i) < self.n):
            raise IndexError(f"beacon index {i} out of range 0..{self.n - 1}")
        self._version += 1
        if mask is not None and not bool(np.asarray(mask, dtype=bool).reshape(-1)[0]):
            return
        i = int(i)
        if self._lat[i] == self._lat[i]:
            self._have.remove(i)
        self._lat[i] = _NAN
        self._lat_t[i] = -_INF

    def estimate(self, t: float) -> Estimate:
        """Estimator.estimate: the state predicted to t (cached until the next observation)."""
        self._settle()
        t = float(t)
        key = (self._version, t)
        if self._cached_key == key and self._cached is not None:
            return self._cached
        x, p = self._x, self._P
        if self._predicts and self._init and self.t is not None and t > self.t:
            x, p = self._predict1(x, p, t - self.t)
        e = self._package1(t, x, p)
        self._cached, self._cached_key = e, key
        return e

    _predicts = True  # ml-static has no motion model: its estimate is the last fix

    # -- helpers ----------------------------------------------------------------------------------
    def _on_bearing1(self, t: float, i: int, th: float) -> None:
        raise NotImplementedError

    def _settle(self) -> None:
        pass

    def _fresh1(self, t: float) -> tuple[Vec, list[int]]:
        """The latest bearings no older than max_age at t (NaN elsewhere), and their beacons."""
        lim = t - self.opts.max_age
        lat_t, lat = self._lat_t, self._lat
        have = [i for i in self._have if lat_t[i] >= lim]
        if len(have) == len(self._have):  # all fresh: `lat` is NaN wherever `have` is not
            return lat.copy(), have
        th = self._nan.copy()
        for i in have:
            th[i] = lat[i]
        return th, have

    def _ref1(self) -> tuple[float, float] | None:
        if not self._init:
            return None
        x, y = self._x[0], self._x[1]
        return (x, y) if math.isfinite(x) and math.isfinite(y) else None

    def _predict1(self, x: Vec, p: Mat, dt: float) -> tuple[Vec, Mat]:
        if self.motion == "ct":
            return ct_predict1(x, p, dt, self.q, self.opts.q_turn)
        return predict1(x, p, dt, self.q)

    def _advance1(self, t: float) -> None:
        """Estimator._advance: predict an initialised state to t (never backwards)."""
        if self.t is None:
            self.t = t
            return
        if t > self.t:
            if self._init:
                x, p = self._predict1(self._x, self._P, t - self.t)
                if p[0][0] + p[1][1] <= self.opts.lost_var:
                    self._x, self._P = x, p
                else:
                    self._init = False
            self.t = t

    def _start1(self, px: float, py: float, cov: tuple[float, float, float, float]) -> None:
        """Estimator._start: the state at (px, py) with cov, a zero-mean velocity."""
        c00, c01, c10, c11 = cov
        v = self.opts.v0_std**2
        if self.dim == 4:  # (ml-static starts a state per bearing: written out)
            self._x = [px, py, 0.0, 0.0]
            self._P = [[c00, c01, 0.0, 0.0], [c10, c11, 0.0, 0.0], [0.0, 0.0, v, 0.0],
                       [0.0, 0.0, 0.0, v]]
        else:
            self._x = [px, py, 0.0, 0.0, 0.0]
            self._P = [[c00, c01, 0.0, 0.0, 0.0], [c10, c11, 0.0, 0.0, 0.0],
                       [0.0, 0.0, v, 0.0, 0.0], [0.0, 0.0, 0.0, v, 0.0],
                       [0.0, 0.0, 0.0, 0.0, self.opts.turn_std0**2]]
        self._init = True

    def _package1(self, t: float, x: Vec, p: Mat) -> Estimate:
        """Estimator._package of the state (x, p) at t."""
        ok = self._init and p[0][0] + p[1][1] <= self.opts.lost_var
        if ok:  # [x, y, vx, vy] and its covariance finite (a CT state's ω is not asked)
            (p00, p01, p02, p03), (p10, p11, p12, p13) = p[0][:4], p[1][:4]
            (p20, p21, p22, p23), (p30, p31, p32, p33) = p[2][:4], p[3][:4]
            if not math.isfinite(x[0] + x[1] + x[2] + x[3] + p00 + p01 + p02 + p03 + p10 + p11
                                 + p12 + p13 + p20 + p21 + p22 + p23 + p30 + p31 + p32 + p33):
                # the sum can overflow where every number is finite: ask each
                ok = all(map(math.isfinite, x[:4] + p[0][:4] + p[1][:4] + p[2][:4] + p[3][:4]))
        if not ok:
            return Estimate1(t, None, None, (-1, -1), -1.0)
        return Estimate1(t, x, p, self._pair, self._S)


class Estimate1(Estimate):
    """The float path's Estimate: element 0 kept as floats, handed out by floats() without a
    numpy call; the (1, ...) arrays (read-only, as the numpy path's) are made when first read.
    One is made per bearing, and making its arrays cost more than some methods' whole epoch
    (measured in the cost bench's epochs: _package1 ~26 µs of wall time, most of it numpy
    calls, against 5–8 µs now). x, p: the state's lists, of 4 or 5 (the estimator makes new
    ones at every step and never changes one in place), None where the estimate is invalid;
    the estimate is their [x, y, vx, vy] part."""

    def __init__(self, t: float, x: Vec | None, p: Mat | None, pair: tuple[int, int],
                 s: float) -> None:
        self.t = t
        self._x4, self._p4, self._pair1, self._s1 = x, p, pair, s
        self._arrays: tuple[np.ndarray, ...] | None = None

    def floats(self) -> EstimateFloats:
        x, p = self._x4, self._p4
        if x is None or p is None:
            return EstimateFloats(False, [0.0] * 4, [row[:] for row in _P_INVALID1],
                                  (-1, -1), -1.0)
        return EstimateFloats(True, x[:4], [p[0][:4], p[1][:4], p[2][:4], p[3][:4]],
                              self._pair1, self._s1)

    def _made(self) -> tuple[np.ndarray, ...]:
        """(x, P, pair, S, valid) as (1, ...) arrays, made once."""
        a = self._arrays
        if a is None:
            x, p = self._x4, self._p4
            if x is None or p is None:
                a = _INVALID
            else:
                pair = _PAIRS.get(self._pair1)
                if pair is None:
                    pair = _PAIRS.setdefault(
                        self._pair1, _frozen(np.array([self._pair1], dtype=np.int64)))
                # one buffer of bytes (so read-only), three views: x (1, 4), P (1, 4, 4), S (1,)
                buf = np.frombuffer(_PACK21.pack(*x[:4], *p[0][:4], *p[1][:4], *p[2][:4],
                                                 *p[3][:4], self._s1))
                a = (buf[None, :4], buf[4:20].reshape(1, 4, 4), pair, buf[20:], _VALID)
            self._arrays = a
        return a

    x = property(lambda self: self._made()[0])
    P = property(lambda self: self._made()[1])  # noqa: N815 - the filter's name for it
    pair = property(lambda self: self._made()[2])
    S = property(lambda self: self._made()[3])  # noqa: N815 - the estimate's name for it
    valid = property(lambda self: self._made()[4])


#: Read-only arrays every estimate can share: the invalid answer, valid = [True], the pairs.
_INVALID = (_frozen(np.zeros((1, 4))), _frozen(np.eye(4)[None] * P_INVALID),
            _frozen(np.array([[-1, -1]], dtype=np.int64)), _frozen(np.array([-1.0])),
            _frozen(np.array([False])))
_P_INVALID1 = _INVALID[1][0].tolist()
_VALID = _frozen(np.array([True]))
_PAIRS: dict[tuple[int, int], np.ndarray] = {}
_PACK21 = struct.Struct("=21d")


class PairKF1(_Single, PairKF):
    """PairKF (mins-* and avg-*) at batch 1 in floats."""

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self._setup1()
        self._rf = None if self.r_fixed is None else tuple(
            float(v) for v in np.asarray(self.r_fixed[0]).reshape(-1))

    def reset(self) -> None:
        self._reset1()
        self._pending: float | None = None
        self._tri_cache: dict[int, tuple] = {}

    def _on_bearing1(self, t: float, i: int, th: float) -> None:
        if self._pending is not None and t > self._pending and not self.hold:
            self._flush(self._pending)
            self._pending = None
        self._pending = t if self._pending is None else max(self._pending, t)

    def _settle(self) -> None:
        if self._pending is not None:
            self._flush(self._pending)
            self._pending = None

    def _flush(self, t: float) -> None:
        """PairKF._flush: one epoch's fix into the KF."""
        self._advance1(t)
        assert self.t is not None
        th, have = self._fresh1(self.t)
        if self.average:  # (th moved in place)
            late = self._aligned1(th, have) if self.align else None
            moved = late is not None
        else:
            late = None
            moved = self.align and self._shifted1(th, have)
        ref = self._ref1()
        hv = None
        if self.average:
            a = average1(th, have, self._g1, ref, self._bounded, self._tri_cache)
            if a is None:
                return
            fx, fy, jx, jy = a
            s = sensitivity1(jx.values(), jy.values(), self.opts.norm)
            pair = (-1, -1)
            if self._rf is None:  # R = J Σθ Jᵀ over the bearings that took part
                r00 = r01 = r10 = r11 = 0.0
                for n in have:
                    v, ax, ay = self._var1[n], jx[n], jy[n]
                    wx, wy = ax * v, ay * v
                    r00 += wx * ax
                    r01 += wx * ay
                    r10 += wy * ax
                    r11 += wy * ay
                r = (r00, r01, r10, r11)
            if late is not None:
                h00 = h01 = h10 = h11 = 0.0
                for n, (age, g0, g1) in late.items():
                    cx, cy = jx[n] * age, jy[n] * age
                    h00 += cx * g0
                    h01 += cx * g1
                    h10 += cy * g0
                    h11 += cy * g1
                hv = (-h00, -h01, -h10, -h11)
        else:
            f = min_s1(th, have, self._g1, self.opts.norm, ref, self._bounded)
            if f is None:
                return
            fx, fy, s, pair = f.x, f.y, f.s, (f.i, f.j)
            j00, j01, j10, j11 = f.jac
            if self._rf is None:
                v0, v1 = self._var1[f.i], self._var1[f.j]
                a0, a1, b0, b1 = j00 * v0, j01 * v1, j10 * v0, j11 * v1
                r = (a0 * j00 + a1 * j01, a0 * j10 + a1 * j11,
                     b0 * j00 + b1 * j01, b0 * j10 + b1 * j11)
            if moved:  # a bearing of the state's time: age 0, no term
                age0, g00, g01 = self._lag1(f.i)
                age1, g10, g11 = self._lag1(f.j)
                a0, a1 = j00 * age0, j01 * age1
                b0, b1 = j10 * age0, j11 * age1
                hv = (-(a0 * g00 + a1 * g10), -(a0 * g01 + a1 * g11),
                      -(b0 * g00 + b1 * g10), -(b0 * g01 + b1 * g11))
        if self._rf is not None:
            r = self._rf
        if not s <= S_MAX:
            return
        if self._init:
            self._x, self._P = update_position1(self._x, self._P, fx, fy, r, hv)
        else:
            self._start1(fx, fy, r)
        self._pair, self._S = pair, s

    def _aligned1(self, th: Vec, have: list[int]) -> dict[int, tuple[float, float, float]] | None:
        """PairKF._aligned for one element: moves the late bearings of `th` to the state's time
        in place and returns {beacon: (age, ∂θ/∂x, ∂θ/∂y)} of those; None where none is late
        (or there is no track)."""
        if not self._init:
            return None
        assert self.t is not None
        t = self.t
        lat_t, bxy = self._lat_t, self._bxy
        px, py, vx, vy = self._x[0], self._x[1], self._x[2], self._x[3]
        late = {}
        for n in have:
            age = t - lat_t[n]
            if age > 0.0:
                bx, by = bxy[n]
                dx, dy = px - bx, py - by
                r2 = dx * dx + dy * dy
                if r2 < 1e-12:
                    r2 = 1e-12
                g0, g1 = dy * (-1.0 / r2), dx * (1.0 / r2)
                th[n] += age * (g0 * vx + g1 * vy)
                late[n] = (age, g0, g1)
        return late or None

    def _shifted1(self, th: Vec, have: list[int]) -> bool:
        """_aligned1's move of the late bearings of `th`, in place, without its map (the min-S
        pair needs the terms of two beacons: _lag1 gives them, in the same arithmetic): True
        where one was late. Its loop without the map's tuple per beacon: 20 -> 15 µs an epoch
        on the cost bench's ring (31 late bearings; a profile's medians at load ~2.5)."""
        if not self._init:
            return False
        assert self.t is not None
        t = self.t
        lat_t, bx, by = self._lat_t, self._bx1, self._by1
        px, py, vx, vy = self._x[0], self._x[1], self._x[2], self._x[3]
        moved = False
        for n in have:
            age = t - lat_t[n]
            if age > 0.0:
                dx, dy = px - bx[n], py - by[n]
                r2 = dx * dx + dy * dy
                if r2 < 1e-12:
                    r2 = 1e-12
                th[n] += age * ((dy * (-1.0 / r2)) * vx + (dx * (1.0 / r2)) * vy)
                moved = True
        return moved

    def _lag1(self, n: int) -> tuple[float, float, float]:
        """_aligned1's (age, ∂θ/∂x, ∂θ/∂y) of beacon n (_NO_LAG where its bearing is not late),
        from the state _shifted1 moved the bearings with."""
        assert self.t is not None
        age = self.t - self._lat_t[n]
        if not age > 0.0:
            return _NO_LAG
        bx, by = self._bxy[n]
        dx, dy = self._x[0] - bx, self._x[1] - by
        r2 = dx * dx + dy * dy
        if r2 < 1e-12:
            r2 = 1e-12
        return age, dy * (-1.0 / r2), dx * (1.0 / r2)


class MLStatic1(_Single, MLStatic):
    """MLStatic at batch 1 in floats."""

    _predicts = False

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self._setup1()

    def reset(self) -> None:
        self._reset1()
        self._pending: float | None = None

    _on_bearing1 = PairKF1._on_bearing1
    _settle = PairKF1._settle

    def _flush(self, t: float) -> None:
        th, have = self._fresh1(t)
        f = ml_fix1(th, have, self._sig1, self._g1, self._ref1(), self._bounded,
                     weights=self._w1)
        self.t = t
        if f is None:
            return
        self._start1(f[0], f[1], f[2])


class BearingEKF1(_Single, BearingEKF):
    """BearingEKF (ekf-angle, bearing-filter) at batch 1 in floats."""

    def __init__(self, *args: object, **kw: object) -> None:
        super().__init__(*args, **kw)  # type: ignore[arg-type]
        self._setup1()

    def reset(self) -> None:
        self._reset1()
        self._rejected_run = 0
        self._wait_start = _NAN
        self.updates = 0
        self.rejections = 0

    @property
    def rejected_run(self) -> NDArray[np.int64]:
        return _frozen(np.array([self._rejected_run], dtype=np.int64))

    @property
    def wait_start(self) -> NDArray[np.float64]:
        return _frozen(np.array([self._wait_start]))

    def _on_bearing1(self, t: float, i: int, th: float) -> None:
        self._advance1(t)
        assert self.t is not None
        lag = self.t - t
        if self.best:
            it, gate = self.opts.iterations, self.opts.gate
        else:
            it, gate = 1, _INF
        if self._init and math.isfinite(th):
            bx, by = self._bxy[i]
            self._x, self._P, applied, _ = update_bearing1(
                self._x, self._P, th, bx, by, self._var1[i], lag=lag, iterations=it, gate=gate)
            if applied:
                self.updates += 1
                self._rejected_run = max(self._rejected_run - 1, 0)
            else:
                self.rejections += 1
                self._rejected_run += 1
                if self._rejected_run > self.opts.reinit_after:
                    self._init = False
                    self._rejected_run = 0
                    self._wait_start = self.t
        self._try_start1(t)

    def _try_start1(self, t: float) -> None:
        """BearingEKF._try_start for one element."""
        if self._init:
            return
        assert self.t is not None
        th, have = self._fresh1(self.t)
        if self._wait_start != self._wait_start:
            self._wait_start = t
        count = len(have)
        if self.best:
            f = ml_fix1(th, have, self._sig1, self._g1, None, self._bounded, weights=self._w1)
            if f is None:
                return
            px, py, (c00, c01, c10, c11) = f
        else:
            m = min_s1(th, have, self._g1, self.opts.norm, None, self._bounded)
            if m is None:
                return
            px, py = m.x, m.y
            j00, j01, j10, j11 = m.jac
            v0, v1 = self._var1[m.i], self._var1[m.j]
            a0, a1, b0, b1 = j00 * v0, j01 * v1, j10 * v0, j11 * v1
            c00, c01 = a0 * j00 + a1 * j01, a0 * j10 + a1 * j11
            c10, c11 = b0 * j00 + b1 * j01, b0 * j10 + b1 * j11
        age = self.t - min((self._lat_t[n] for n in have), default=_INF)
        if not math.isfinite(age):
            age = 0.0
        grow = (self.opts.v0_std * age) ** 2
        c00, c11 = c00 + grow, c11 + grow
        trace = c00 + c11
        waited = (self.t - self._wait_start) >= self.opts.init_wait
        ready = count >= self.n or trace <= self.opts.init_var_max or waited
        if count >= 2 and ready:
            self._start1(px, py, (c00, c01, c10, c11))
            self._wait_start = _NAN


SCALAR_CLASSES.update({"pair": PairKF1, "ml": MLStatic1, "bearing": BearingEKF1})
