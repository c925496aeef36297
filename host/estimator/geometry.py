"""Bearing geometry: pair triangulation, its analytic Jacobian, sensitivity S, the Cramér–Rao bound.

Conventions (../shared/DESIGN.md): a bearing θ_i = atan2(y − B_iy, x − B_ix), radians, CCW from
+x, in the world frame; units are grid units. For a pair (B1, B2) with φ = atan2(B2 − B1) and
d = |B2 − B1| the rays from both beacons meet at

    n = B1 + t1 u1,   t1 = d sin(θ2 − φ) / sin(θ2 − θ1),   t2 = d sin(θ1 − φ) / sin(θ2 − θ1),

u_k = [cos θk, sin θk]. Differentiating, ∂t1/∂θ1 = t1 cot(θ2 − θ1) and ∂t1/∂θ2 = −t2 / sin(θ2 − θ1):

    ∂n/∂θ1 = t1 [cot(θ2 − θ1) u1 + u1⊥],   ∂n/∂θ2 = −t2 / sin(θ2 − θ1) · u1,

with u1⊥ = [−sin θ1, cos θ1].

A pair is *singular* (S = inf, never chosen, its fix never used) when the rays are parallel, when
they do not meet in front of both beacons (t1 or t2 ≤ r_min: the fix would sit on or behind a
beacon — the robot on the pair's line or on top of a beacon), or when S exceeds S_MAX.
Everything is numpy with a leading batch axis; nothing here returns NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from host.estimator.masks import every, some

__all__ = [
    "S_MAX",
    "SIN_EPS",
    "R_MIN_REL",
    "PairFixes",
    "PairGeometry",
    "pair_geometry",
    "wrap_angle",
    "bearings_to",
    "pair_indices",
    "triangulate_pairs",
    "triangulate_gathered",
    "sensitivity",
    "inv2x2",
    "fisher_information",
    "crlb_covariance",
    "crlb_rmse",
    "sensitivity_map",
    "validate_beacons",
]

#: Above this S (grid units per radian of angle error) a pair counts as singular.
S_MAX = 1e6
#: Rays whose angle has |sin| below this are parallel (the pair is singular).
SIN_EPS = 1e-12
#: A fix closer than this × the baseline to either beacon (or behind one) is singular.
R_MIN_REL = 1e-9
_ADJ_SIGN = np.array([[1.0, -1.0], [-1.0, 1.0]])

Array = NDArray[np.float64]


def wrap_angle(a: ArrayLike) -> Array:
    """Wrap angles to [−π, π)."""
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def validate_beacons(beacons: ArrayLike) -> Array:
    """Return beacons as a float (N, 2) array; ValueError for N < 2, duplicates or non-finite."""
    b = np.asarray(beacons, dtype=float)
    if b.ndim != 2 or b.shape[1] != 2:
        raise ValueError(f"beacons must be an (N, 2) array, got shape {b.shape}")
    if b.shape[0] < 2:
        raise ValueError(f"need at least 2 beacons, got {b.shape[0]}")
    if not np.all(np.isfinite(b)):
        raise ValueError("beacon coordinates must be finite")
    d = np.linalg.norm(b[:, None, :] - b[None, :, :], axis=-1)
    d[np.diag_indices(len(b))] = np.inf
    if d.min() <= 1e-9:
        i, j = np.unravel_index(np.argmin(d), d.shape)
        raise ValueError(f"duplicate beacons {i} and {j} at ({b[i, 0]:g}, {b[i, 1]:g})")
    return b


def bearings_to(points: ArrayLike, beacons: ArrayLike) -> Array:
    """True bearings from every beacon to `points` (..., 2): shape (..., N)."""
    p = np.asarray(points, dtype=float)
    b = np.asarray(beacons, dtype=float)
    d = p[..., None, :] - b
    return np.arctan2(d[..., 1], d[..., 0])


def pair_indices(n: int) -> NDArray[np.int64]:
    """All N(N−1)/2 pairs (i, j), i < j, shape (M, 2), in lexicographic order (read-only)."""
    return _pair_indices(int(n))


@lru_cache(maxsize=64)
def _pair_indices(n: int) -> NDArray[np.int64]:
    i, j = np.triu_indices(n, k=1)
    out = np.stack([i, j], axis=-1).astype(np.int64)
    out.flags.writeable = False
    return out


@dataclass
class PairFixes:
    """Per-pair fixes for a batch: shapes (B, M, 2), (B, M, 2, 2), (B, M), (B, M).

    `jac[..., r, c]` is ∂n_r / ∂θ_c with c = 0 for the pair's first beacon. Singular pairs have
    `singular` True, `s_inf`/`s_fro` = inf and fix/Jacobian zero (so they cannot poison sums).
    """

    fix: Array
    jac: Array
    s_inf: Array
    s_fro: Array
    singular: NDArray[np.bool_]


def sensitivity(jac: Array, norm: str = "inf") -> Array:
    """S of Jacobians (..., 2, K). 'inf': the seed's sqrt(‖Jx‖∞² + ‖Jy‖∞²); 'fro': ‖J‖_F."""
    if norm == "inf":
        a = np.abs(jac).max(axis=-1)
        return np.hypot(a[..., 0], a[..., 1])
    if norm in ("fro", "frobenius"):
        return np.sqrt(np.square(jac).sum(axis=(-2, -1)))
    raise ValueError(f"unknown sensitivity norm {norm!r} (inf or frobenius)")


@dataclass(frozen=True)
class PairGeometry:
    """What triangulation needs of a beacon layout, computed once per layout.

    pairs (M, 2); idx (2M,) = first beacons then second beacons (one gather fetches both
    bearings of every pair); b1 (M, 2) first beacon; d (M,) baseline length; phi (M,) baseline
    azimuth; r_min (M,) closest a fix may sit to either beacon; scatter (2M, N) 0/1, row
    2m + c picks beacon pairs[m, c] (sums per-pair Jacobian columns into per-beacon ones).
    """

    pairs: NDArray[np.int64]
    idx: NDArray[np.int64]
    b1: Array
    d: Array
    phi: Array
    r_min: Array
    scatter: Array
    phi2: Array  # (2M,) phi twice, to go with idx
    m: int  # number of pairs
    pid: NDArray[np.int64]  # (N, N): the index in `pairs` of pair {i, j} either way round, or -1
    beacons: Array  # (N, 2)


def pair_geometry(beacons: ArrayLike, pairs: NDArray[np.int64] | None = None) -> PairGeometry:
    """The per-pair constants of `beacons` (N, 2) for `pairs` (default: every pair)."""
    b = np.asarray(beacons, dtype=float)
    if pairs is None:
        pairs = pair_indices(b.shape[0])
    pairs = np.asarray(pairs, dtype=np.int64)
    b1, b2 = b[pairs[:, 0]], b[pairs[:, 1]]
    base = b2 - b1
    d = np.hypot(base[:, 0], base[:, 1])
    phi = np.arctan2(base[:, 1], base[:, 0])
    idx = np.concatenate([pairs[:, 0], pairs[:, 1]])
    scatter = (pairs.reshape(-1)[:, None] == np.arange(b.shape[0])[None, :]).astype(float)
    pid = np.full((b.shape[0], b.shape[0]), -1, dtype=np.int64)
    pid[pairs[:, 0], pairs[:, 1]] = pid[pairs[:, 1], pairs[:, 0]] = np.arange(len(pairs))
    return PairGeometry(pairs, idx, b1, d, phi, R_MIN_REL * d, scatter, np.concatenate([phi, phi]),
                        int(pairs.shape[0]), pid, b)


def triangulate_pairs(
    theta: ArrayLike,
    beacons: ArrayLike,
    pairs: NDArray[np.int64] | None = None,
    *,
    geom: PairGeometry | None = None,
) -> PairFixes:
    """Triangulate every pair from bearings `theta` (B, N) rad (non-finite = missing).

    `geom` (from `pair_geometry(beacons, pairs)`) saves recomputing the per-pair constants;
    given, it overrides `beacons` and `pairs`.
    """
    th = np.asarray(theta, dtype=float)
    if th.ndim == 1:
        th = th[None, :]
    g = geom if geom is not None else pair_geometry(beacons, pairs)
    return triangulate_gathered(th[:, g.idx], g.b1, g.d, g.phi2, g.r_min, g.m)


def triangulate_gathered(
    th12: Array, b1: Array, d: Array, phi2: Array, r_min: Array, m: int
) -> PairFixes:
    """The triangulation of M pairs whose bearings are gathered already.

    th12 (B, 2M): every pair's first bearings, then its second ones (non-finite = missing);
    b1 (M, 2) or (B, M, 2) the first beacons; d, r_min (M,) or (B, M); phi2 (2M,) or (B, 2M)
    the baseline azimuths twice. Per-element pair sets (the bounded pair search) pass (B, ...)
    constants, a fixed set of pairs passes (M, ...) ones.
    """
    have = np.isfinite(th12)
    missing = None
    if not every(have):
        missing = ~(have[:, :m] & have[:, m:])
        th12 = np.where(have, th12, 0.0)
    th1, th2 = th12[:, :m], th12[:, m:]
    d21 = th2 - th1
    s21 = np.sin(d21)
    c21 = np.cos(d21)
    parallel = np.abs(s21) < SIN_EPS
    if some(parallel):
        s21 = np.where(parallel, 1.0, s21)
    else:
        parallel = None
    # [sin(θ1 − φ), sin(θ2 − φ)] · d / sin(θ2 − θ1) = [t2, t1]: both ranges in one pass
    tt = np.sin(th12 - phi2).reshape(-1, 2, m) * (d / s21)[:, None, :]
    t2, t1 = tt[:, 0], tt[:, 1]
    c1, s1 = np.cos(th1), np.sin(th1)
    fix = np.empty(th1.shape + (2,))
    fix[..., 0] = b1[..., 0] + t1 * c1
    fix[..., 1] = b1[..., 1] + t1 * s1
    k1 = t1 * c21 / s21
    k2 = -t2 / s21
    jac = np.empty(th1.shape + (2, 2))
    jac[..., 0, 0] = k1 * c1 - t1 * s1
    jac[..., 1, 0] = k1 * s1 + t1 * c1
    jac[..., 0, 1] = k2 * c1
    jac[..., 1, 1] = k2 * s1
    s_inf = sensitivity(jac, "inf")
    s_fro = sensitivity(jac, "fro")
    # ~(s_fro <= S_MAX) also catches a non-finite S, hence a non-finite t1, t2 or fix.
    singular = (np.minimum(t1, t2) <= r_min) | ~(s_fro <= S_MAX)
    if missing is not None:
        singular |= missing
    if parallel is not None:
        singular |= parallel
    if some(singular):
        fix = np.where(singular[..., None], 0.0, fix)
        jac = np.where(singular[..., None, None], 0.0, jac)
        s_inf = np.where(singular, np.inf, s_inf)
        s_fro = np.where(singular, np.inf, s_fro)
    return PairFixes(fix, jac, s_inf, s_fro, singular)


def inv2x2(a: Array) -> tuple[Array, Array]:
    """Closed-form inverse of (..., 2, 2) matrices; returns (inverse, determinant).

    Where the determinant is 0 the returned inverse is 0 (callers check the determinant).
    """
    det = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    inv_det = 1.0 / np.where(np.abs(det) > 0.0, det, np.inf)  # 0 where det is 0 (or NaN)
    # adj(a) = [[a11, −a01], [−a10, a00]]: a flipped on both axes, transposed, signs on the
    # off-diagonal.
    inv = a[..., ::-1, ::-1].swapaxes(-1, -2) * (_ADJ_SIGN * inv_det[..., None, None])
    return inv, det


def fisher_information(points: ArrayLike, beacons: ArrayLike, sigma: ArrayLike) -> Array:
    """Fisher information of N bearings about a position: Σ u uᵀ / (σ² r²), shape (..., 2, 2).

    A beacon within 1e-9 of the point contributes nothing (its bearing is undefined there).
    `sigma` is (N,) or broadcastable to points.shape[:-1] + (N,).
    """
    p = np.asarray(points, dtype=float)
    b = np.asarray(beacons, dtype=float)
    sig = np.asarray(sigma, dtype=float)
    d = p[..., None, :] - b
    r2 = np.sum(d**2, axis=-1)
    far = r2 > 1e-18
    w = np.where(far, 1.0 / (np.where(far, r2, 1.0) * sig**2), 0.0)
    # u u^T / r^2 with u = [-dy, dx]/r  ->  [-dy, dx][-dy, dx]^T / r^4; fold one 1/r^2 into w.
    r2s = np.where(far, r2, 1.0)
    ux, uy = -d[..., 1] / np.sqrt(r2s), d[..., 0] / np.sqrt(r2s)
    info = np.empty(p.shape[:-1] + (2, 2))
    info[..., 0, 0] = np.sum(w * ux * ux, axis=-1)
    info[..., 0, 1] = np.sum(w * ux * uy, axis=-1)
    info[..., 1, 0] = info[..., 0, 1]
    info[..., 1, 1] = np.sum(w * uy * uy, axis=-1)
    return info


def crlb_covariance(points: ArrayLike, beacons: ArrayLike, sigma: ArrayLike) -> Array:
    """Cramér–Rao bound J⁻¹ on the position covariance, (..., 2, 2); inf where J is singular."""
    info = fisher_information(points, beacons, sigma)
    inv, det = inv2x2(info)
    scale = np.maximum(np.abs(info[..., 0, 0] * info[..., 1, 1]), 1e-300)
    bad = np.abs(det) <= 1e-12 * scale
    return np.where(bad[..., None, None], np.inf, inv)


def crlb_rmse(points: ArrayLike, beacons: ArrayLike, sigma: ArrayLike) -> Array:
    """Position RMSE bound sqrt(tr J⁻¹) at each point, shape points.shape[:-1]."""
    cov = crlb_covariance(points, beacons, sigma)
    return np.sqrt(cov[..., 0, 0] + cov[..., 1, 1])


def sensitivity_map(
    beacons: ArrayLike, xs: ArrayLike, ys: ArrayLike, norm: str = "inf"
) -> tuple[Array, NDArray[np.int64], NDArray[np.int64]]:
    """S of the best pair at every grid point and which pair that is.

    Returns (s_min (H, W), pair_index (H, W), pairs (M, 2)); s_min is inf and pair_index −1
    where every pair is singular (e.g. on top of a beacon of a two-beacon layout).
    """
    b = validate_beacons(beacons)
    gx, gy = np.meshgrid(np.asarray(xs, float), np.asarray(ys, float))
    pts = np.stack([gx, gy], axis=-1).reshape(-1, 2)
    pairs = pair_indices(len(b))
    pf = triangulate_pairs(bearings_to(pts, b), b, pairs)
    s = pf.s_inf if norm == "inf" else pf.s_fro
    # A point on top of a beacon: that beacon's bearing is undefined, its pairs are singular.
    on_beacon = np.linalg.norm(pts[:, None, :] - b[None, :, :], axis=-1) < 1e-9
    touch = on_beacon[:, pairs[:, 0]] | on_beacon[:, pairs[:, 1]]
    s = np.where(touch, np.inf, s)
    idx = np.argmin(s, axis=-1)
    s_min = np.take_along_axis(s, idx[:, None], axis=-1)[:, 0]
    idx = np.where(np.isfinite(s_min), idx, -1)
    return s_min.reshape(gx.shape), idx.reshape(gx.shape), pairs
