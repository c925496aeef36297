"""Maximum-likelihood static fix from N bearings: Gauss–Newton on wrapped, σ-weighted residuals.

Minimises Σ_i wrap(θ_i − atan2(p − B_i))² / σ_i² over p, batched over a leading axis, started
from the minimum-sensitivity pair fix. Each step solves the 2×2 normal equations in closed form
and backtracks when the cost does not fall: of the steps 1, ½, ¼, ⅛ (times the Gauss–Newton
step) the first whose cost is below the current one is taken, none if none is. The first that
falls, not the least of the four: the full step nearly always falls and was also the least of
the four in all but 5 of 8 777 such steps on the cost bench's two tracks, and the batch-1 float
path (host.estimator.scalar.ml_fix1) then evaluates one cost where it evaluated four.

A step too small to matter is taken whole, untested, and is the last: one whose predicted
decrease gᵀ·step is below SETTLED, or below what the cost resolves (FLAT × the cost). The cost
is χ² (weights 1/σ²), so gᵀ·step = stepᵀ·I·step is the step's squared length in the fix's own
standard deviations: below SETTLED = 1e-4 the step is under 0.01 σ, and Gauss–Newton converges
by a large factor per step (~50–100 at σ = 1° on the cost bench's tracks), so the fix it leaves
is far inside its own σ: against the fix iterated down to FLAT, 4000 random fixes each on a
32-beacon ring and the paper's triangle, σ 0.5–5°, moved by a median 1e-6–1.5e-4 σ and at most
3e-3 σ (the triangle at σ 5°), the covariance (below) by a median 4e-7–2.5e-4 and at most 4.5e-3
of its trace (the same), and no fix changed its ok: far less than the covariance's own error,
which is taken at the fix, not at the robot (~2 σ / range of itself, σ the position's). A fix so
takes 2.5–2.7 passes over the bearings on the cost bench's three sites, not 4.1–4.9, never more
steps than `iterations` (the cap); one whose step is within `tol` stops there too.

The returned covariance is the inverse Fisher information at the fix (the Cramér–Rao bound
there), or, after a last step under 0.01 σ, at the point that step started from: the same within
the figures above, and the float path then needs no pass over the bearings at the fix.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from host.estimator.geometry import (
    PairGeometry,
    inv2x2,
    pair_geometry,
    triangulate_pairs,
    wrap_angle,
)
from host.estimator.masks import every, some
from host.estimator.pairsearch import FULL_SEARCH_MAX, bounded_min_s

__all__ = ["ml_fix", "min_s_fix"]

Array = NDArray[np.float64]
_STEPS = np.array([1.0, 0.5, 0.25, 0.125])
#: A Gauss–Newton step whose predicted cost decrease is below FLAT × the cost is taken whole,
#: untested (~5000 ulp of the cost: far above its rounding, far below any step that matters).
FLAT = 1e-12
#: ... and so is one whose predicted decrease (χ²) is below SETTLED: a step under 0.01 σ of the
#: fix (module doc).
SETTLED = 1e-4


SEARCHES = ("auto", "full", "bounded")


def use_bounded(search: str, n: int) -> bool:
    """Does `search` ("auto", "full" or "bounded") mean the bounded pair search at N = n?"""
    if search not in SEARCHES:
        raise ValueError(f"unknown pair search {search!r} ({', '.join(SEARCHES)})")
    return search == "bounded" or (search == "auto" and n > FULL_SEARCH_MAX)


def min_s_fix(
    theta: Array, beacons: Array, norm: str = "inf", *, geom: PairGeometry | None = None,
    ref: Array | None = None, search: str = "auto",
) -> tuple[Array, NDArray[np.int64], Array, Array, NDArray[np.bool_]]:
    """The min-S pair's fix for bearings (B, N) (NaN = missing).

    Returns (fix (B, 2), pair (B, 2) (−1 where none), S (B,) (inf where none),
    jac (B, 2, 2), ok (B,)). `geom` = pair_geometry(beacons), to compute it only once.
    search: "full" forms every pair; "bounded" the range-bounded search of
    host.estimator.pairsearch from reference positions `ref` (B, 2) (NaN / None: none);
    "auto" is bounded above FULL_SEARCH_MAX beacons.
    """
    g = geom if geom is not None else pair_geometry(beacons)
    th = np.asarray(theta, dtype=float)
    if th.ndim == 1:
        th = th[None, :]
    if use_bounded(search, th.shape[1]) and g.m == th.shape[1] * (th.shape[1] - 1) // 2:
        return bounded_min_s(th, g, "inf" if norm == "inf" else "fro", ref)
    pf = triangulate_pairs(th, beacons, geom=g)
    s = pf.s_inf if norm == "inf" else pf.s_fro
    idx = s.argmin(axis=-1)
    rows = np.arange(s.shape[0])
    s_best = s[rows, idx]
    ok = np.isfinite(s_best)
    pair = g.pairs[idx]
    if not every(ok):
        pair = np.where(ok[:, None], pair, -1)
    return pf.fix[rows, idx], pair, s_best, pf.jac[rows, idx], ok


def _cost(p: Array, theta: Array, w: Array, beacons: Array) -> Array:
    """Weighted squared wrapped residuals at positions p (..., 2); theta, w (..., N)."""
    d = p[..., None, :] - beacons
    res = wrap_angle(theta - np.arctan2(d[..., 1], d[..., 0]))
    return (w * res**2).sum(axis=-1)


def ml_fix(
    theta: Array,
    beacons: Array,
    sigma: Array,
    p0: Array | None = None,
    iterations: int = 6,
    r_min: float = 1e-6,
    *,
    geom: PairGeometry | None = None,
    tol: float = 1e-13,
    ref: Array | None = None,
    search: str = "auto",
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """ML position from bearings theta (B, N) rad with std sigma (B, N) or (N,) rad.

    Missing bearings are NaN. Returns (p (B, 2), cov (B, 2, 2), ok (B,)); where ok is False
    (fewer than two usable bearings, or all collinear with the fix) p and cov are zero.
    At most `iterations` Gauss–Newton steps; an element stops once its step is within `tol`
    grid units, or after a step below what the cost resolves (module doc; the loop ends when
    every element has stopped). `geom` = pair_geometry(beacons), for
    the starting fix; `ref` and `search` choose its pair as in min_s_fix.
    """
    th = np.asarray(theta, dtype=float)
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), th.shape)
    have = np.isfinite(th)
    th = np.where(have, th, 0.0)
    if p0 is None:
        p0, _, _, _, ok0 = min_s_fix(np.where(have, th, np.nan), beacons, geom=geom, ref=ref,
                                     search=search)
    else:
        ok0 = np.isfinite(p0).all(axis=-1)
        p0 = np.where(ok0[:, None], p0, 0.0)
    w_base = np.where(have, 1.0 / sig**2, 0.0)
    p = p0.copy()
    info = np.zeros(p.shape[:-1] + (2, 2))
    rows = np.arange(p.shape[0])
    active = np.ones(p.shape[0], dtype=bool)  # elements still moving more than tol
    kept = np.zeros(p.shape[0], dtype=bool)  # elements whose last step was under 0.01 σ
    info_kept = info
    for it in range(iterations + 1):
        d = p[:, None, :] - beacons
        r2 = d[..., 0] ** 2 + d[..., 1] ** 2
        far = r2 > r_min**2
        r2 = np.where(far, r2, 1.0)
        w = np.where(far, w_base, 0.0)
        res = wrap_angle(th - np.arctan2(d[..., 1], d[..., 0]))
        hx, hy = -d[..., 1] / r2, d[..., 0] / r2
        whx, why = w * hx, w * hy
        info = np.empty(p.shape[:-1] + (2, 2))
        info[:, 0, 0] = (whx * hx).sum(axis=-1)
        info[:, 0, 1] = info[:, 1, 0] = (whx * hy).sum(axis=-1)
        info[:, 1, 1] = (why * hy).sum(axis=-1)
        if it == iterations:
            break
        g = np.empty(p.shape)
        g[:, 0] = (whx * res).sum(axis=-1)
        g[:, 1] = (why * res).sum(axis=-1)
        inv, det = inv2x2(info)
        step = (inv @ g[:, :, None])[:, :, 0]
        # An element whose step is within tol has converged and stays put (per element, so a
        # batch gives each element exactly what it would get alone).
        active &= ~(np.abs(step).max(axis=-1) <= tol)
        if not some(active):
            break
        c0 = (w * res**2).sum(axis=-1)
        cand = p[:, None, :] + _STEPS[None, :, None] * step[:, None, :]
        costs = _cost(cand, th[:, None, :], w_base[:, None, :], beacons)
        below = costs < c0[:, None]  # a NaN cost never is
        first = below.argmax(axis=-1)  # the first step whose cost falls (0 where none does)
        # The full step where its predicted decrease gᵀ·step is below SETTLED (a step under
        # 0.01 σ) or below what the cost can resolve (FLAT × c0): there a cost test would be
        # decided by rounding, leaving the fix defined only to ~1e-8 (the float path and the
        # batch would part there).
        dec = (g * step).sum(axis=-1)  # the predicted decrease
        flat = dec <= np.fmax(FLAT * c0, SETTLED)  # fmax: as the float path
        # a step under 0.01 σ leaves the information where it was (module doc): kept
        settle = active & flat & (dec <= SETTLED)
        if some(settle):
            info_kept = np.where(settle[:, None, None], info, info_kept)
            kept |= settle
        better = active & (below[rows, first] | flat)
        p = np.where(better[:, None], np.where(flat[:, None], cand[:, 0], cand[rows, first]), p)
        # and that step is the last: the next would be smaller by the convergence rate (module
        # doc), far below the fix's own precision
        active &= ~flat
    if some(kept):
        info = np.where(kept[:, None, None], info_kept, info)
    cov, det = inv2x2(info)
    scale = np.maximum(info[:, 0, 0] * info[:, 1, 1], 1e-300)
    ok = ok0 & (have.sum(axis=-1) >= 2) & (det > 1e-12 * scale) & np.isfinite(p).all(axis=-1)
    ok &= np.isfinite(cov).all(axis=(-2, -1))
    p = np.where(ok[:, None], p, 0.0)
    cov = np.where(ok[:, None, None], cov, 0.0)
    return p, cov, ok
