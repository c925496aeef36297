"""Batched Kalman filter steps in float64 numpy: constant-velocity and coordinated-turn motion.

Constant velocity (``predict``, state [x, y, vx, vy]): continuous white acceleration with
spectral density q (grid units² / s³) per axis,

    F = [[I, dt I], [0, I]],   Q = q [[dt³/3 I, dt²/2 I], [dt²/2 I, dt I]].

Coordinated turn (``ct_predict``, state [x, y, vx, vy, ω]): the velocity turns at rate ω; the
covariance goes through the exact Jacobian (see its docstring).

Updates use closed-form 2×2 (position) or scalar (bearing) innovation inverses and the Joseph
form, so no general matrix inverse runs per step. Every function takes a leading batch axis B
and an optional boolean mask (B,): masked-out elements pass through unchanged.
The arithmetic follows FilterPy's KalmanFilter (predict / update with Joseph form) exactly.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from host.estimator.geometry import inv2x2, wrap_angle
from host.estimator.masks import every, some

__all__ = [
    "cv_transition",
    "cv_process_noise",
    "predict",
    "ct_predict",
    "update_position",
    "update_bearing",
    "symmetrize",
]

Array = NDArray[np.float64]
_EYE4 = np.eye(4)
_H_POS = np.eye(2, 4)  # H = [I 0]: a position measurement


def cv_transition(dt: float) -> Array:
    """F for a step of dt seconds, (4, 4)."""
    f = _EYE4.copy()
    f[0, 2] = f[1, 3] = dt
    return f


def cv_process_noise(dt: float, q: float) -> Array:
    """Q for a step of dt seconds with white-acceleration density q, (4, 4)."""
    a, b, c = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
    m = np.zeros((4, 4))
    m[0, 0] = m[1, 1] = a
    m[0, 2] = m[2, 0] = m[1, 3] = m[3, 1] = b
    m[2, 2] = m[3, 3] = c
    return m


def symmetrize(p: Array) -> Array:
    """(P + Pᵀ) / 2 over the last two axes."""
    return 0.5 * (p + p.swapaxes(-1, -2))


def _select(mask: NDArray[np.bool_] | None, new: Array, old: Array) -> Array:
    """new where mask (over the leading axis), else old; no copy when every element is in."""
    if mask is None or every(mask):
        return new
    return np.where(mask.reshape(mask.shape + (1,) * (new.ndim - 1)), new, old)


def predict(x: Array, p: Array, dt: float, q: float) -> tuple[Array, Array]:
    """Predict (B, 4) states and (B, 4, 4) covariances dt ≥ 0 seconds ahead."""
    if dt == 0.0:
        return x, p
    f = cv_transition(dt)
    x_new = x.copy()
    x_new[:, :2] += dt * x[:, 2:4]  # F x
    return x_new, f @ p @ f.T + cv_process_noise(dt, q)


def _turn_terms(w: Array, dt: float) -> tuple[Array, Array, Array, Array, Array, Array]:
    """sin ωdt, cos ωdt, a = sin(ωdt)/ω, b = (1 − cos ωdt)/ω and their ω-derivatives."""
    wt = w * dt
    s, c = np.sin(wt), np.cos(wt)
    small = np.abs(wt) < 1e-4
    # Series forms where |ω dt| < 1e-4, exact ones elsewhere; only the kind present is computed.
    if every(small):
        w2 = w * w
        a = dt - w2 * dt**3 / 6.0
        b = w * dt * dt / 2.0 - w2 * w * dt**4 / 24.0
        da = -w * dt**3 / 3.0
        db = dt * dt / 2.0 - w2 * dt**4 / 8.0
        return s, c, a, b, da, db
    inv_w = 1.0 / np.where(small, 1.0, w)
    a = s * inv_w
    b = (1.0 - c) * inv_w
    da = (dt * c - a) * inv_w  # = (dt c ω − sin ωdt) / ω²
    db = (dt * s - b) * inv_w  # = (dt s ω − (1 − cos ωdt)) / ω²
    if some(small):
        w2 = w * w
        a = np.where(small, dt - w2 * dt**3 / 6.0, a)
        b = np.where(small, w * dt * dt / 2.0 - w2 * w * dt**4 / 24.0, b)
        da = np.where(small, -w * dt**3 / 3.0, da)
        db = np.where(small, dt * dt / 2.0 - w2 * dt**4 / 8.0, db)
    return s, c, a, b, da, db


def ct_predict(x: Array, p: Array, dt: float, q: float, q_w: float) -> tuple[Array, Array]:
    """Coordinated-turn prediction of (B, 5) states [x, y, vx, vy, ω] and (B, 5, 5) covariances.

    The velocity turns at rate ω (rad/s) while its magnitude holds; ω = 0 is the CV model.
    Process noise: the CV model's white acceleration q on [x, y, vx, vy] plus a random walk of
    density q_w (rad² / s³) on ω. The covariance is propagated with the exact Jacobian
    (series forms for |ω dt| < 1e-4).
    """
    if dt == 0.0:
        return x, p
    w, vx, vy = x[:, 4], x[:, 2], x[:, 3]
    s, c, a, b, da, db = _turn_terms(w, dt)
    f = np.zeros((x.shape[0], 5, 5))
    f[:, 0, 0] = f[:, 1, 1] = f[:, 4, 4] = 1.0
    f[:, 0, 2] = f[:, 1, 3] = a
    f[:, 1, 2] = b
    f[:, 0, 3] = -b
    f[:, 2, 2] = f[:, 3, 3] = c
    f[:, 3, 2] = s
    f[:, 2, 3] = -s
    svx, svy, cvx, cvy = s * vx, s * vy, c * vx, c * vy
    f[:, 0, 4] = da * vx - db * vy
    f[:, 1, 4] = db * vx + da * vy
    f[:, 2, 4] = -dt * (svx + cvy)
    f[:, 3, 4] = dt * (cvx - svy)
    x_new = np.empty_like(x)
    x_new[:, 0] = x[:, 0] + a * vx - b * vy
    x_new[:, 1] = x[:, 1] + b * vx + a * vy
    x_new[:, 2] = cvx - svy
    x_new[:, 3] = svx + cvy
    x_new[:, 4] = w
    qm = np.zeros((5, 5))
    qm[:4, :4] = cv_process_noise(dt, q)
    qm[4, 4] = q_w * dt
    return x_new, f @ p @ f.swapaxes(-1, -2) + qm


def update_position(
    x: Array,
    p: Array,
    z: Array,
    r: Array,
    mask: NDArray[np.bool_] | None = None,
    hv: Array | None = None,
) -> tuple[Array, Array]:
    """Kalman update with a position measurement z (B, 2), covariance r (2, 2) or (B, 2, 2).

    Joseph form: P = (I − KH) P (I − KH)ᵀ + K R Kᵀ, K = P Hᵀ (H P Hᵀ + R)⁻¹ with H = [I 0].
    `hv` (B, 2, 2): the measurement also depends on the velocity, H = [I, hv], and z is the
    measurement minus hv·v at the prior state (so the innovation is still z − x[:2]) — a fix
    from bearings of earlier times, referred to the state's time with the state's velocity.
    """
    y = z - x[:, :2]
    if hv is None:
        h = _H_POS
        ph = p[:, :, :2]  # P Hᵀ
        s = p[:, :2, :2] + r
    else:
        h = np.empty((x.shape[0], 2, 4))
        h[:, :, :2] = _H_POS[:, :2]
        h[:, :, 2:] = hv
        ph = p @ h.swapaxes(-1, -2)
        s = h @ ph + r
    s_inv, _ = inv2x2(s)
    k = ph @ s_inv
    x_new = x + (k @ y[:, :, None])[:, :, 0]
    i_kh = _EYE4 - k @ h  # I − K H
    kt = k.swapaxes(-1, -2)
    p_new = (i_kh @ p) @ i_kh.swapaxes(-1, -2) + (k @ r) @ kt
    return _select(mask, x_new, x), _select(mask, p_new, p)


def update_bearing(
    x: Array,
    p: Array,
    z: Array,
    beacon: Array,
    var: Array,
    *,
    lag: float = 0.0,
    iterations: int = 1,
    gate: float = np.inf,
    r_min: float = 1e-6,
    mask: NDArray[np.bool_] | None = None,
) -> tuple[Array, Array, NDArray[np.bool_], Array]:
    """(Iterated) EKF update with one bearing z (B,) rad from `beacon` (2,), variance var (B,).

    States are (B, D), D ≥ 4, with [x, y, vx, vy] first (D = 5 adds the turn rate).
    The bearing was measured `lag` ≥ 0 seconds before the state's time; the measurement model is
    h(x) = atan2(p − lag·v − beacon), exact for the constant-velocity mean. Innovations are
    wrapped to [−π, π). `iterations` = 1 is the EKF; more is the iterated EKF (Gauss–Newton on
    the MAP cost). Elements whose prior Mahalanobis distance² exceeds `gate` are not updated.

    Returns (x, P, applied (B,), d2 (B,)) — d2 is the prior normalised innovation squared.
    """
    b = np.asarray(beacon, dtype=float)
    x0 = x
    xi = x
    d2 = np.zeros(x.shape[0])
    ok = np.ones(x.shape[0], dtype=bool) if mask is None else mask.copy()
    k = np.zeros_like(x)
    h_row = np.zeros_like(x)
    for it in range(max(1, iterations)):
        dp = xi[:, :2] - b if lag == 0.0 else xi[:, :2] - lag * xi[:, 2:4] - b
        dx, dy = dp[:, 0], dp[:, 1]
        r2 = dx * dx + dy * dy
        near = r2 < r_min**2
        if some(near):
            r2 = np.where(near, 1.0, r2)
        h_row = np.zeros_like(x)
        h_row[:, 0] = -dy / r2
        h_row[:, 1] = dx / r2
        if lag != 0.0:
            h_row[:, 2:4] = -lag * h_row[:, 0:2]
        nu = wrap_angle(z - np.arctan2(dy, dx))
        if it > 0:  # Gauss–Newton: linearised about xi, not the prior
            nu = nu - (h_row * (x0 - xi)).sum(axis=-1)
        ph = (p @ h_row[:, :, None])[:, :, 0]
        s = (h_row * ph).sum(axis=-1) + var
        k = ph / s[:, None]
        if it == 0:
            d2 = nu**2 / s
            ok &= ~near & (d2 <= gate) & np.isfinite(z)
        xi = x0 + k * np.where(ok, nu, 0.0)[:, None]
    i_kh = np.eye(x.shape[1]) - k[:, :, None] * h_row[:, None, :]
    p_new = i_kh @ p @ i_kh.swapaxes(-1, -2) + var[:, None, None] * (
        k[:, :, None] * k[:, None, :]
    )
    x_new = _select(ok, xi, x0)
    p_new = _select(ok, p_new, p)
    return x_new, symmetrize(p_new), ok, d2
