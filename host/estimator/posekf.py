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

**Batch 1** (the daemon, one robot) runs the same EKF in Python floats (``motion1`` and the
other ``…1`` functions): a numpy call per 6×6 matrix costs more than its arithmetic there.

**Late inputs: history and re-run.** Every event (bearing, odometry, gyro, start) is kept for
``horizon`` seconds in time order with the state after it. An event older than the newest
one is inserted in its place and the events after it are run again from the state before it
(lazily: once before the next estimate, however many late ones came in between), so each
input is fused at its own time, exactly as if it had arrived in order. Events older than the
horizon are folded into a checkpoint and an input older than that is refused (``False``).

Start: the filter needs a heading, which one position fix does not give. ``FusedEstimator``
wraps any bearing-only strategy of host.estimator: until the filter has a track its estimate
is the wrapped one's (the fall-back). It keeps the last ``start_window`` s of bearings and
odometry, and once the robot moves it fits them (``fit_start``): the odometry dead-reckons the
track in the frame of the robot's pose now, the bearings place and rotate that track in the
world (least squares in x, y, θ; covariance (Jᵀ W J)⁻¹), and the filter starts from the fit
when its heading σ ≤ ``heading_std0_max`` and no other heading fits about as well. So the
start uses every input of that window, not one young velocity (which was the
heading error's main part: a start at ~2.5 s, σ ~10°, took seconds to settle). Without
odometry for ``odom_timeout`` s the track is dropped and estimates are the wrapped
strategy's again. Nothing non-finite leaves the filter: an element whose state or covariance
stops being finite, or whose position variance passes ``lost_var``, is dropped and restarts.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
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
    start_window: the start fits the bearings and odometry of this many seconds (``fit_start``).
    start_every: a start is tried at most this often (s of input time) while one is due.
    start_bearings: the fewest bearings a start fits.
    gate: Mahalanobis distance² above which a bearing is not fused.
    iterations: Gauss-Newton iterations of the bearing update (1 = EKF).
    reinit_after: the track is dropped (and restarts) when its gated bearings outnumber the
        fused ones by more than this (a leaky count, as bearing-filter's).
    horizon: how far back (s) an input is still fused at its own time.
    odom_timeout: no odometry for this long (s) drops the track.
    lost_var: a position variance (trace, grid units²) beyond this drops the track.
    scalar: at batch 1 with iterations = 1, run the EKF in Python floats (the same equations;
        ``motion1`` and the other ``…1`` functions), not numpy.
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
    start_window: float = 4.0
    start_every: float = 0.2
    start_bearings: int = 12
    gate: float = 16.0
    iterations: int = 1
    reinit_after: int = 12
    horizon: float = 0.5
    odom_timeout: float = 0.5
    lost_var: float = 1e2
    scalar: bool = True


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


# ---------------------------------------------------------------------- batch 1: plain floats
# The daemon runs one robot (B = 1), where a numpy call per matrix costs more than the
# arithmetic: the same EKF in Python floats on lists (x: 6 floats, P: 6 rows of 6), with the
# sparsity of F and H written out. Same equations as motion / update_bearing / update_odom /
# update_gyro (tests: the two paths agree to 1e-12); the batch path stays for B > 1.

_TWO_PI = 2.0 * math.pi


def _wrap1(a: float) -> float:
    return (a + math.pi) % _TWO_PI - math.pi


def _sym1(p: list[list[float]]) -> list[list[float]]:
    return [[0.5 * (p[i][j] + p[j][i]) for j in range(DIM)] for i in range(DIM)]


def _finite1(x: list[float], p: list[list[float]]) -> bool:
    """Every number finite (a sum that overflows counts as not: such a state is lost anyway)."""
    return math.isfinite(sum(x) + sum(map(sum, p)))


def motion1(x: list[float], p: list[list[float]], dt: float, o: PoseFilterOptions
            ) -> tuple[list[float], list[list[float]]]:
    """``motion`` for one element in floats (P symmetric in, symmetric out)."""
    if dt <= 0.0:
        return x, p
    th, v, w = x[TH], x[V], x[W]
    mid = th + 0.5 * w * dt
    c, s = math.cos(mid), math.sin(mid)
    xn = [x[X] + v * dt * c, x[Y] + v * dt * s, _wrap1(th + w * dt), v, w, x[BIAS]]
    # F = I + E: E[X] = (TH a, V b, W cw), E[Y] = (TH d, V e, W f), E[TH] = (W g)
    a, b, cw = -v * dt * s, dt * c, -0.5 * v * dt * dt * s
    d, e, f, g = v * dt * c, dt * s, 0.5 * v * dt * dt * c, dt
    p0, p1, p2, p3, p4, p5 = p
    # G = F P (rows X, Y, TH change)
    g0 = [p0[j] + a * p2[j] + b * p3[j] + cw * p4[j] for j in range(DIM)]
    g1 = [p1[j] + d * p2[j] + e * p3[j] + f * p4[j] for j in range(DIM)]
    g2 = [p2[j] + g * p4[j] for j in range(DIM)]
    rows = (g0, g1, g2, p3, p4, p5)
    # P' = G Fᵀ: columns X, Y, TH change likewise
    pn = [[r[0] + a * r[2] + b * r[3] + cw * r[4], r[1] + d * r[2] + e * r[3] + f * r[4],
           r[2] + g * r[4], r[3], r[4], r[5]] for r in rows]
    # Q = Qc dt + (A Qc + Qc Aᵀ) dt²/2 + A Qc Aᵀ dt³/3, A = E / dt, Qc diagonal
    q_pos, q_th, q_v, q_w = o.q_pos, o.q_theta, o.q_v, o.q_w
    h2, h3 = 0.5 * dt * dt, dt**3 / 3.0
    aa, ab, ac, ad, ae, af = a / dt, b / dt, cw / dt, d / dt, e / dt, f / dt
    # (A Qc)[r][k] = A[r][k] Qc[k]; Qc Aᵀ its transpose; A Qc Aᵀ over rows X, Y, TH
    q02, q03, q04 = aa * q_th, ab * q_v, ac * q_w
    q12, q13, q14 = ad * q_th, ae * q_v, af * q_w
    q24 = q_w  # A[TH][W] = 1
    qq00 = aa * aa * q_th + ab * ab * q_v + ac * ac * q_w
    qq01 = aa * ad * q_th + ab * ae * q_v + ac * af * q_w
    qq11 = ad * ad * q_th + ae * ae * q_v + af * af * q_w
    qq02, qq12, qq22 = ac * q_w, af * q_w, q_w
    add = ((0, 0, q_pos * dt + qq00 * h3), (0, 1, qq01 * h3), (1, 1, q_pos * dt + qq11 * h3),
           (0, 2, q02 * h2 + qq02 * h3), (1, 2, q12 * h2 + qq12 * h3),
           (2, 2, q_th * dt + qq22 * h3), (0, 3, q03 * h2), (1, 3, q13 * h2),
           (0, 4, q04 * h2), (1, 4, q14 * h2), (2, 4, q24 * h2),
           (3, 3, q_v * dt), (4, 4, q_w * dt), (5, 5, o.q_b * dt))
    for i, j, val in add:
        pn[i][j] += val
    for i in range(DIM):  # the upper triangle rules (symmetric out)
        ri = pn[i]
        for j in range(i + 1, DIM):
            pn[j][i] = ri[j]
    return xn, pn


def update_bearing1(x: list[float], p: list[list[float]], z: float, bx: float, by: float,
                    var: float, gate: float, r_min: float = 1e-6
                    ) -> tuple[list[float], list[list[float]], bool]:
    """``kalman.update_bearing`` (EKF, one iteration) for one element in floats."""
    dx, dy = x[X] - bx, x[Y] - by
    r2 = dx * dx + dy * dy
    if r2 < r_min * r_min or not math.isfinite(z):
        return x, p, False
    h0, h1 = -dy / r2, dx / r2
    nu = _wrap1(z - math.atan2(dy, dx))
    ph = [p[i][0] * h0 + p[i][1] * h1 for i in range(DIM)]
    s = h0 * ph[0] + h1 * ph[1] + var
    if not nu * nu / s <= gate:
        return x, p, False
    k = [v / s for v in ph]
    xn = [x[i] + k[i] * nu for i in range(DIM)]
    return xn, _joseph_rank1(p, k, ph, s), True


def _joseph_rank1(p: list[list[float]], k: list[float], ph: list[float], s: float
                  ) -> list[list[float]]:
    """The Joseph form (I − k h) P (I − k h)ᵀ + r k kᵀ of a scalar update, expanded for a
    symmetric P: P − k phᵀ − ph kᵀ + s k kᵀ with ph = P hᵀ and s = h P hᵀ + r (the same for
    any gain k), computed on the upper triangle (symmetric out)."""
    out = [row[:] for row in p]
    for i in range(DIM):
        ki, pi_, ri = k[i], ph[i], out[i]
        ski = s * ki
        for j in range(i, DIM):
            val = ri[j] - ki * ph[j] - pi_ * k[j] + ski * k[j]
            ri[j] = val
            out[j][i] = val
    return out


def update_odom1(x: list[float], p: list[list[float]], zv: float, zw: float,
                 r: tuple[float, float, float, float]
                 ) -> tuple[list[float], list[list[float]]]:
    """``update_odom`` for one element in floats (r = r00, r01, r10, r11)."""
    r00, r01, r10, r11 = r
    s00, s01 = p[V][V] + r00, p[V][W] + r01
    s10, s11 = p[W][V] + r10, p[W][W] + r11
    det = s00 * s11 - s01 * s10
    if not det > 0.0:
        return x, p
    i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
    y0, y1 = zv - x[V], zw - x[W]
    k0 = [p[i][V] * i00 + p[i][W] * i10 for i in range(DIM)]  # K = P Hᵀ S⁻¹ (6 × 2)
    k1 = [p[i][V] * i01 + p[i][W] * i11 for i in range(DIM)]
    xn = [x[i] + k0[i] * y0 + k1[i] * y1 for i in range(DIM)]
    xn[TH] = _wrap1(xn[TH])
    # Joseph form expanded: P − K (H P) − (H P)ᵀ Kᵀ + K S Kᵀ, upper triangle (symmetric out)
    pv, pw = p[V], p[W]
    out = [row[:] for row in p]
    for i in range(DIM):
        a0, a1, ri = k0[i], k1[i], out[i]
        # row i of K S: (a0 s00 + a1 s10, a0 s01 + a1 s11)
        ks0, ks1 = a0 * s00 + a1 * s10, a0 * s01 + a1 * s11
        for j in range(i, DIM):
            val = (ri[j] - a0 * pv[j] - a1 * pw[j] - pv[i] * k0[j] - pw[i] * k1[j]
                   + ks0 * k0[j] + ks1 * k1[j])
            ri[j] = val
            out[j][i] = val
    return xn, out


def update_gyro1(x: list[float], p: list[list[float]], z: float, var: float
                 ) -> tuple[list[float], list[list[float]]]:
    """``update_gyro`` for one element in floats."""
    y = z - x[W] - x[BIAS]
    ph = [p[i][W] + p[i][BIAS] for i in range(DIM)]
    s = ph[W] + ph[BIAS] + var
    k = [v / s for v in ph]
    xn = [x[i] + k[i] * y for i in range(DIM)]
    xn[TH] = _wrap1(xn[TH])
    return xn, _joseph_rank1(p, k, ph, s)


@dataclass
class _State1:
    """_State of one element in floats (the batch-1 path)."""

    t: float
    x: list[float]
    p: list[list[float]]
    init: bool
    odom_t: float
    rej: int

    def arrays(self) -> _State:
        return _State(self.t, np.array([self.x]), np.array([self.p]), np.array([self.init]),
                      np.array([self.odom_t]), np.array([self.rej], dtype=np.int64))


def _invalid1() -> list[list[float]]:
    return [[P_INVALID if i == j else 0.0 for j in range(DIM)] for i in range(DIM)]


def _f1(a: ArrayLike) -> float:
    """The one value of a scalar or a (1,) array."""
    if isinstance(a, float | int):
        return float(a)
    return float(np.asarray(a, dtype=float).reshape(-1)[0])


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
        self.scalar = batch == 1 and self.opts.scalar and int(self.opts.iterations) == 1
        self._bxy = [(float(bx), float(by)) for bx, by in self.beacons]
        self._var1 = [float(v) for v in self.var.reshape(-1)] if self.scalar else []
        self.reset()

    def reset(self) -> None:
        b = self.batch
        self._check: _State | _State1
        if self.scalar:
            self._check = _State1(-math.inf, [0.0] * DIM, _invalid1(), False, -math.inf, 0)
        else:
            self._check = _State(-math.inf, np.zeros((b, DIM)),
                                 np.broadcast_to(_EYE * P_INVALID, (b, DIM, DIM)).copy(),
                                 np.zeros(b, dtype=bool), np.full(b, -math.inf),
                                 np.zeros(b, dtype=np.int64))
        self._events: list[_Event] = []
        self._keys: list[tuple[float, int]] = []
        self._after: list[Any] = []  # the state after each event (same index)
        self._dirty: int | None = None  # first event whose state must be recomputed
        self._seq = 0
        self.last_data: tuple[Any, ...] = ()
        self.newest = -math.inf
        self.reruns = 0  # events run again because an older one arrived later
        self.late = 0  # events that arrived after a newer one
        self.refused = 0  # events older than the history
        self.rejected = 0  # bearings the gate turned away (element count)

    # ------------------------------------------------------------------ events
    def bearing(self, t: float, i: int, theta: ArrayLike) -> bool:
        """One bearing per element (B,) rad from beacon i, measured at t (NaN = none)."""
        if self.scalar:
            return self._add(t, "bearing", (int(i), _f1(theta)))
        th = np.broadcast_to(np.asarray(theta, dtype=float), (self.batch,))
        return self._add(t, "bearing", (int(i), th.copy()))

    def odom(self, t: float, v: ArrayLike, w: ArrayLike, r: ArrayLike) -> bool:
        """Odometry (v, ω) (B,) each, covariance r (2, 2) or (B, 2, 2), measured at t."""
        if self.scalar:
            zv, zw = _f1(v), _f1(w)
            rl = [float(e) for e in np.asarray(r, dtype=float).reshape(-1)[:4]]
            r00, r01, r10, r11 = rl if len(rl) == 4 else (math.nan,) * 4
            ok = (abs(zv) <= MAX_RATE and abs(zw) <= MAX_RATE and all(map(math.isfinite, rl))
                  and r00 > 0 and r11 > 0 and r00 * r11 > r01 * r10)
            if not ok:
                zv, zw, r00, r01, r10, r11 = math.nan, math.nan, 1.0, 0.0, 0.0, 1.0
            return self._add(t, "odom", (zv, zw, (r00, r01, r10, r11)))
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
        if self.scalar:
            z1, v1 = _f1(wz), _f1(var)
            if not (abs(z1) <= MAX_RATE and math.isfinite(v1) and v1 > 0):
                z1, v1 = math.nan, 1.0
            return self._add(t, "gyro", (z1, v1))
        z = np.broadcast_to(np.asarray(wz, dtype=float), (self.batch,)).copy()
        vv = np.broadcast_to(np.asarray(var, dtype=float), (self.batch,)).copy()
        ok = (np.abs(z) <= MAX_RATE) & np.isfinite(vv) & (vv > 0)
        if not every(ok):
            z = np.where(ok, z, np.nan)
            vv = np.where(ok, vv, 1.0)
        return self._add(t, "gyro", (z, vv))

    def start(self, t: float, mask: Mask, x0: Array, p0: Array) -> bool:
        """Start the masked elements at time t from x0 (B, 6), p0 (B, 6, 6)."""
        if self.scalar:
            return self._add(t, "start", (bool(np.asarray(mask).reshape(-1)[0]),
                                          [float(v) for v in np.asarray(x0).reshape(-1)],
                                          np.asarray(p0, dtype=float).reshape(DIM, DIM).tolist()))
        return self._add(t, "start", (mask.copy(), x0.copy(), p0.copy()))

    def _add(self, t: float, kind: str, data: tuple[Any, ...]) -> bool:
        self.last_data = data  # the event as taken (FusedEstimator keeps it for a start)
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

    def _state_before(self, k: int) -> Any:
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
    def _run(self, st: Any, ev: _Event) -> Any:
        if self.scalar:
            return self._run1(st, ev)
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

    def _run1(self, st: _State1, ev: _Event) -> _State1:
        """``_run`` for one element in floats."""
        o = self.opts
        x, p, init, odom_t, rej = st.x, st.p, st.init, st.odom_t, st.rej
        if init and ev.t > st.t:
            x, p = motion1(x, p, ev.t - st.t, o)
            if ev.t - odom_t > o.odom_timeout or p[X][X] + p[Y][Y] > o.lost_var:
                init = False
        t = max(st.t, ev.t)
        kind = ev.kind
        if kind == "bearing":
            i, th = ev.data
            if init and math.isfinite(th):
                bx, by = self._bxy[i]
                x, p, applied = update_bearing1(x, p, th, bx, by, self._var1[i], o.gate)
                if applied:
                    rej = max(rej - 1, 0)
                else:
                    self.rejected += 1
                    rej += 1
                    if rej > o.reinit_after:
                        init, rej = False, 0
        elif kind == "odom":
            zv, zw, r = ev.data
            if math.isfinite(zv):
                if init:
                    x, p = update_odom1(x, p, zv, zw, r)
                odom_t = max(odom_t, ev.t)
        elif kind == "gyro":
            z, var = ev.data
            if init and math.isfinite(z):
                x, p = update_gyro1(x, p, z, var)
        else:  # start
            mask, x0, p0 = ev.data
            if mask:
                x, p, init, odom_t, rej = x0, p0, True, max(odom_t, ev.t), 0
        if not _finite1(x, p):  # never let a non-finite number out (or into the next step)
            x, p, init = [0.0] * DIM, _invalid1(), False
        return _State1(t, x, p, init, odom_t, rej)

    # ------------------------------------------------------------------ output
    def current(self) -> _State:
        """The state after every event so far (settled)."""
        self.settle()
        st = self._after[-1] if self._after else self._check
        return st.arrays() if self.scalar else st

    def untracked(self) -> bool:
        """Some element has no track (settled)."""
        self.settle()
        st = self._after[-1] if self._after else self._check
        return not st.init if self.scalar else not every(st.init)

    def estimate(self, t: float) -> tuple[Array, Array, Mask]:
        """(x (B, 6), P (B, 6, 6), valid (B,)) predicted to t (never backwards)."""
        if self.scalar:
            self.settle()
            s1 = self._after[-1] if self._after else self._check
            x1, p1, ok1 = s1.x, s1.p, s1.init
            if ok1 and t > s1.t:
                x1, p1 = motion1(x1, p1, t - s1.t, self.opts)
                ok1 = t - s1.odom_t <= self.opts.odom_timeout
            if not (ok1 and _finite1(x1, p1)):
                return np.zeros((1, DIM)), (_EYE * P_INVALID)[None], np.zeros(1, dtype=bool)
            return np.array([x1]), np.array([p1]), np.ones(1, dtype=bool)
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


def _dead_reckon(ts: Array, v: Array, w: Array, tq: Array) -> tuple[Array, Array]:
    """Positions (Q, B, 2) and headings (Q, B) at times tq (Q,) of a track integrated from
    odometry samples at ts (M,) (v, w (M, B) held until the next sample; midpoint heading),
    from pose 0 at ts[0]."""
    dt = np.diff(ts)[:, None]
    psi = np.zeros_like(v)
    pos = np.zeros(v.shape + (2,))
    if len(ts) > 1:
        mid = np.cumsum(np.vstack([np.zeros((1, v.shape[1])), w[:-1] * dt]), axis=0)
        psi = mid
        h = psi[:-1] + 0.5 * w[:-1] * dt
        step = np.stack([v[:-1] * dt * np.cos(h), v[:-1] * dt * np.sin(h)], axis=-1)
        pos[1:] = np.cumsum(step, axis=0)
    j = np.clip(np.searchsorted(ts, tq, side="right") - 1, 0, len(ts) - 1)
    d = (tq - ts[j])[:, None]
    vj, wj, pj = v[j], w[j], psi[j]
    h = pj + 0.5 * wj * d
    out = pos[j] + np.stack([vj * d * np.cos(h), vj * d * np.sin(h)], axis=-1)
    return out, pj + wj * d


def fit_start(beacons: Array, var: Array, tb: Array, ib: NDArray[np.int64], zb: Array,
              ts: Array, v: Array, w: Array, var_v: Array, var_w: Array, t: float,
              guess: Array, candidates: int = 8, iterations: int = 12, profile: int = 36
              ) -> tuple[Array, Array, Mask]:
    """The pose at time t from a window of bearings and the odometry over it (batch start).

    The odometry dead-reckons the robot's track in the frame of its pose at t; the bearings
    (times tb (N,), beacons ib (N,), values zb (N, B), NaN = none) then fix that track's place
    and rotation in the world: a weighted least squares in (x, y, θ) at t, by Gauss-Newton
    from ``candidates`` headings around the circle (positions from ``guess`` (B, 2)). Each
    bearing's variance is the beacon's (var (B, beacons)) plus the dead-reckoned position's
    (slip: var_v, var_w (B,) per sample, growing with the time from t) over the range².

    Returns (pose (B, 3), covariance (B, 3, 3) = (Jᵀ W J)⁻¹, ok (B,)): ok where the best fit's
    χ² is plausible (≤ n + 4 √(2 n), n = bearings − 3) and no other heading fits about as
    well: on a profile of ``profile`` headings around the circle (the position fitted again
    for each), none more than 3σ away has Δχ² < 9 (a track too short to tell is not yet one
    Gaussian peak, and an EKF started from it can settle on the wrong side).
    """
    b = zb.shape[1]
    q_abs, psi_abs = _dead_reckon(ts, v, w, np.append(tb, t))
    q_t, psi_t = q_abs[-1], psi_abs[-1]  # (B, 2), (B,)
    rel = q_abs[:-1] - q_t[None]
    c, s = np.cos(-psi_t), np.sin(-psi_t)
    q = np.stack([c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]], -1)
    have = np.isfinite(zb)
    z = np.where(have, zb, 0.0)
    gap = (ts[-1] - ts[0]) / max(len(ts) - 1, 1)
    span = np.abs(t - tb)[:, None]  # (N, 1)
    speed = np.sqrt(np.mean(v * v, axis=0))[None]  # (1, B)
    dr_var = var_v[None] * gap * span + speed**2 * var_w[None] * gap * span**3 / 3.0
    var_b = var[:, ib].T  # (N, B)
    bx, by = beacons[ib, 0][:, None], beacons[ib, 1][:, None]
    phi0 = 2 * math.pi * np.arange(candidates) / candidates
    # (C, B) parameters
    px = np.broadcast_to(guess[:, 0], (candidates, b)).copy()
    py = np.broadcast_to(guess[:, 1], (candidates, b)).copy()
    ph = np.broadcast_to(phi0[:, None], (candidates, b)).copy()
    lam = np.full((candidates, b), 1e-3)

    def terms(px: Array, py: Array, ph: Array) -> tuple[Array, ...]:
        c, s = np.cos(ph)[:, None], np.sin(ph)[:, None]  # (C, 1, B)
        qx, qy = q[None, ..., 0], q[None, ..., 1]  # (1, N, B)
        x = px[:, None] + c * qx - s * qy
        y = py[:, None] + s * qx + c * qy
        dx, dy = x - bx[None], y - by[None]
        r2 = np.maximum(dx * dx + dy * dy, 1e-12)
        res = np.where(have[None], wrap_angle(z[None] - np.arctan2(dy, dx)), 0.0)
        wt = np.where(have[None], 1.0 / (var_b[None] + dr_var[None] / r2), 0.0)
        gx, gy = -dy / r2, dx / r2
        gp = gx * (-s * qx - c * qy) + gy * (c * qx - s * qy)
        jac = np.stack([gx, gy, gp], axis=-1)  # (C, N, B, 3)
        return res, wt, jac

    def cost(px: Array, py: Array, ph: Array) -> Array:
        res, wt, _ = terms(px, py, ph)
        return (wt * res * res).sum(axis=1)

    chi = cost(px, py, ph)
    for _ in range(iterations):
        res, wt, jac = terms(px, py, ph)
        a = np.einsum("cnb,cnbi,cnbj->cbij", wt, jac, jac)
        g = np.einsum("cnb,cnbi,cnb->cbi", wt, jac, res)
        a_d = a + lam[..., None, None] * np.eye(3) * (np.trace(a, axis1=-2, axis2=-1)[..., None,
                                                                                      None] + 1e-9)
        try:
            step = np.linalg.solve(a_d, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        step = np.where(np.isfinite(step), step, 0.0)
        nx, ny, nph = px + step[..., 0], py + step[..., 1], ph + step[..., 2]
        new = cost(nx, ny, nph)
        better = np.isfinite(new) & (new <= chi)
        px, py, ph = np.where(better, nx, px), np.where(better, ny, py), np.where(better, nph, ph)
        chi = np.where(better, new, chi)
        lam = np.where(better, lam * 0.3, lam * 10.0)
    res, wt, jac = terms(px, py, ph)
    info = np.einsum("cnb,cnbi,cnbj->cbij", wt, jac, jac)
    best = np.argmin(np.where(np.isfinite(chi), chi, np.inf), axis=0)  # (B,)
    cols = np.arange(b)
    pose = np.stack([px[best, cols], py[best, cols], wrap_angle(ph[best, cols])], axis=-1)
    ok = np.isfinite(pose).all(axis=-1)
    info_b = np.where(ok[:, None, None], info[best, cols], np.eye(3))
    det = np.linalg.det(info_b)
    ok &= det > 1e-12
    cov = np.linalg.inv(np.where(ok[:, None, None], info_b, np.eye(3)))
    cov = 0.5 * (cov + cov.swapaxes(-1, -2))
    n = have.sum(axis=0) - 3
    chi_b = chi[best, cols]
    ok &= (n > 0) & (chi_b <= n + 4.0 * np.sqrt(2.0 * np.maximum(n, 1)))
    # the profile: χ² at headings around the circle, the position fitted again for each; a
    # heading more than 3σ away that fits about as well (Δχ² < 9) means the fit is not yet
    # one Gaussian peak (a short, nearly straight track: it turns before the data tell)
    sd = np.sqrt(np.maximum(cov[:, 2, 2], 0.0))
    grid = pose[None, :, 2] + 2 * math.pi * np.arange(1, profile)[:, None] / profile
    gx = np.broadcast_to(pose[:, 0], grid.shape).copy()
    gy = np.broadcast_to(pose[:, 1], grid.shape).copy()
    gchi = cost(gx, gy, grid)
    glam = np.full(grid.shape, 1e-3)
    for _ in range(iterations):
        res, wt, jac = terms(gx, gy, grid)
        j2 = jac[..., :2]
        a = np.einsum("cnb,cnbi,cnbj->cbij", wt, j2, j2)
        g = np.einsum("cnb,cnbi,cnb->cbi", wt, j2, res)
        a_d = a + glam[..., None, None] * np.eye(2) * (a[..., 0, 0] + a[..., 1, 1] + 1e-9)[
            ..., None, None]
        step = np.linalg.solve(a_d, g[..., None])[..., 0]
        step = np.where(np.isfinite(step), step, 0.0)
        nx, ny = gx + step[..., 0], gy + step[..., 1]
        new = cost(nx, ny, grid)
        better = np.isfinite(new) & (new <= gchi)
        gx, gy = np.where(better, nx, gx), np.where(better, ny, gy)
        gchi = np.where(better, new, gchi)
        glam = np.where(better, glam * 0.3, glam * 10.0)
    far = np.abs(wrap_angle(grid - pose[None, :, 2])) > 3.0 * sd[None]
    rival = far & (~np.isfinite(gchi) | (gchi - chi_b[None] < 9.0))
    ok &= ~rival.any(axis=0)
    pose = np.where(ok[:, None], pose, 0.0)
    return pose, cov, ok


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
        # newest odometry (t, v, w) and the start's window (fit_start): bearings (t, beacon,
        # value), odometry (t, v, w, var v, var w), each kept for opts.start_window s; values
        # are floats at batch 1 (the filter's float path), else (B,) arrays
        self._odom_last: tuple[float, Any, Any] | None = None
        self._win_b: deque[tuple[float, int, Any]] = deque()
        self._win_o: deque[tuple[float, Any, Any, Any, Any]] = deque()
        self._next_fit = -math.inf
        self._cache: tuple[float, int] | None = None
        self._cached: FusedEstimate | None = None
        self._version = 0

    # ------------------------------------------------------------------ inputs
    def observe(self, t: float, i: int, theta: ArrayLike) -> None:
        self.base.observe(t, i, theta)
        if self.pf.bearing(t, i, theta):  # kept for a start as the filter took it
            self._win_b.append((float(t), int(i), self.pf.last_data[1]))
        self._version += 1
        self._try_start()

    def lost(self, i: int, mask: ArrayLike | None = None) -> None:
        """Beacon i lost sight of the robot: the wrapped estimator forgets its last bearing
        (the pose filter takes each bearing once, at its own time, and keeps none to reuse)."""
        self.base.lost(i, mask)
        self._version += 1

    def odom(self, t: float, v: ArrayLike, w: ArrayLike, r: ArrayLike) -> bool:
        ok = self.pf.odom(t, v, w, r)
        if ok:  # as the filter took it: NaN where it is not a sample
            d = self.pf.last_data
            if self.pf.scalar:
                zv, zw, (r00, _, _, r11) = d
            else:
                zv, zw, r00, r11 = d[0][:, 0], d[0][:, 1], d[1][:, 0, 0], d[1][:, 1, 1]
            if self._odom_last is None or t >= self._odom_last[0]:
                self._odom_last = (float(t), zv, zw)
            self._win_o.append((float(t), zv, zw, r00, r11))
        self._version += 1
        return ok

    def gyro(self, t: float, wz: ArrayLike, var: ArrayLike) -> bool:
        ok = self.pf.gyro(t, wz, var)
        self._version += 1
        return ok

    # ------------------------------------------------------------------ start
    def _try_start(self) -> None:
        """Start the pose filter where it has no track, once odometry says the robot moves:
        the pose (x, y, θ) from ``fit_start`` on the window's bearings and odometry, speed and
        yaw rate from the newest odometry (module docstring)."""
        o = self.opts
        newest = self.pf.newest
        lo = newest - o.start_window
        for win in (self._win_b, self._win_o):
            while win and win[0][0] < lo:  # (nearly) in time order: the rest goes at the fit
                win.popleft()
        if self._odom_last is None or newest < self._next_fit or not self.pf.untracked():
            return
        st = self.pf.current()
        todo = ~st.init
        t_odom, v_last, w_last = self._odom_last
        if newest - t_odom > o.odom_timeout or len(self._win_o) < 2:
            return
        b = self.batch
        v_odom = np.broadcast_to(np.asarray(v_last, dtype=float), (b,))
        w_odom = np.broadcast_to(np.asarray(w_last, dtype=float), (b,))
        moving = np.abs(v_odom) >= o.v_min
        if not some(todo & moving):
            return
        odo = sorted((e for e in self._win_o if e[0] >= lo), key=lambda e: e[0])
        if len(odo) < 2:
            return
        t_s = min(odo[-1][0], max(e[0] for e in self._win_b) if self._win_b else -math.inf)
        t_s = max(t_s, st.t) if t_s >= self.pf._check.t else -math.inf
        bear = sorted((e for e in self._win_b if max(odo[0][0], lo) <= e[0] <= t_s),
                      key=lambda e: e[0])
        if len(bear) < o.start_bearings or not math.isfinite(t_s):
            return
        self._next_fit = newest + o.start_every
        ts = np.array([e[0] for e in odo])
        m = len(odo)
        v = np.array([e[1] for e in odo], dtype=float).reshape(m, b)
        w = np.array([e[2] for e in odo], dtype=float).reshape(m, b)
        good = np.isfinite(v).all(axis=0) & np.isfinite(w).all(axis=0)
        var_v = np.array([e[3] for e in odo], dtype=float).reshape(m, b).mean(axis=0)
        var_w = np.array([e[4] for e in odo], dtype=float).reshape(m, b).mean(axis=0)
        v, w = np.where(good, v, 0.0), np.where(good, w, 0.0)
        var_v = np.where(good & np.isfinite(var_v), var_v, 1.0)
        var_w = np.where(good & np.isfinite(var_w), var_w, 1.0)
        e = self.base.estimate(t_s)
        guess = np.where(e.valid[:, None], e.x[:, :2], self.beacons.mean(axis=0)[None])
        pose, cov, ok = fit_start(
            self.beacons, self.pf.var, np.array([e[0] for e in bear]),
            np.array([e[1] for e in bear], dtype=np.int64),
            np.array([e[2] for e in bear], dtype=float).reshape(len(bear), b),
            ts, v, w, var_v, var_w, t_s, guess)
        cand = todo & moving & good & ok & (cov[:, 2, 2] <= o.heading_std0_max**2)
        if not some(cand):
            return
        x0 = np.zeros((self.batch, DIM))
        x0[:, X:TH + 1] = pose
        x0[:, V] = v_odom
        x0[:, W] = w_odom
        p0 = np.zeros((self.batch, DIM, DIM))
        p0[:, :3, :3] = cov
        p0[:, V, V] = o.v_std0**2
        p0[:, W, W] = o.w_std0**2
        p0[:, BIAS, BIAS] = o.bias_std0**2
        self.pf.start(t_s, cand, x0, p0)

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
