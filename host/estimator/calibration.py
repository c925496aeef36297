"""The seed's fixed measurement covariance R_c: K repeated fixes at known locations.

    R_c = 1/K Σ_k (e_k − μ)(e_k − μ)ᵀ,   e_k = fix_k − truth,  μ = mean of e_k,

computed at each location and averaged over the locations (the paper used K = 50 at 3 points).
`rc_from_fixes` applies the formula to fixes you measured (the calibration tool); `calibrate_rc`
simulates them with Gaussian bearing noise (seeded) for the study and the `*-fixed` estimators.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from host.estimator.geometry import (
    PairGeometry,
    bearings_to,
    pair_geometry,
    pair_indices,
    triangulate_pairs,
    validate_beacons,
    wrap_angle,
)
from host.estimator.pairsearch import subset_average

__all__ = ["rc_from_fixes", "calibrate_rc", "default_calibration_locations", "pair_average_fix"]

Array = NDArray[np.float64]


def rc_from_fixes(fixes: ArrayLike, truths: ArrayLike | None = None) -> Array:
    """R_c from fixes (L, K, 2) at L locations (or (K, 2) at one), as the seed defines it.

    `truths` (L, 2) are the known locations; the formula subtracts the mean error, so they
    change nothing but are accepted for clarity. Non-finite fixes are ignored.
    """
    f = np.asarray(fixes, dtype=float)
    if f.ndim == 2:
        f = f[None]
    if truths is not None:
        f = f - np.asarray(truths, dtype=float).reshape(-1, 1, 2)
    covs = []
    for loc in f:
        e = loc[np.all(np.isfinite(loc), axis=-1)]
        if len(e) < 2:
            continue
        c = e - e.mean(axis=0)
        covs.append(c.T @ c / len(e))
    if not covs:
        raise ValueError("need at least 2 finite fixes at one location")
    return np.mean(covs, axis=0)


def pair_average_fix(
    theta: Array, beacons: Array, *, geom: PairGeometry | None = None,
    ref: Array | None = None, search: str = "auto",
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Mean of all non-singular pair fixes for bearings (B, N).

    Returns (fix (B, 2), jac (B, 2, N) of the mean w.r.t. every bearing, ok (B,)).
    `geom` = pair_geometry(beacons), to compute it only once. With the bounded search
    (search "bounded", or "auto" above FULL_SEARCH_MAX beacons) the mean is over the pairs
    among the K_AVG beacons with bearings nearest `ref` (all of them when no more have one:
    the same mean), host.estimator.pairsearch.subset_average.
    """
    from host.estimator.mlfix import use_bounded

    g = geom if geom is not None else pair_geometry(beacons)
    th = np.asarray(theta, dtype=float)
    if th.ndim == 1:
        th = th[None, :]
    if use_bounded(search, th.shape[1]) and g.m == th.shape[1] * (th.shape[1] - 1) // 2:
        return subset_average(th, g, ref)
    pf = triangulate_pairs(th, beacons, geom=g)
    count = (~pf.singular).sum(axis=-1)
    ok = count > 0
    inv_n = np.where(ok, 1.0 / np.maximum(count, 1), 0.0)
    fix = pf.fix.sum(axis=1) * inv_n[:, None]
    # d(mean)/dθ_n: every pair's column for its beacon n, summed (singular pairs are zero).
    b, m = pf.jac.shape[:2]
    per_pair = pf.jac.transpose(0, 2, 1, 3).reshape(b, 2, 2 * m)
    jac = (per_pair @ g.scatter) * inv_n[:, None, None]
    return fix, jac, ok


def default_calibration_locations(beacons: ArrayLike) -> Array:
    """Three points around the beacons' centroid, off every pair's line (3, 2).

    At 0.5× the beacons' RMS spread from the centroid, at 90°, 210° and 330°, turned in 7°
    steps until every point is at least 0.1× the spread from each pair's line.
    """
    b = validate_beacons(beacons)
    c = b.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((b - c) ** 2, axis=-1))))
    pairs = pair_indices(len(b))
    for k in range(52):
        ang = np.deg2rad(np.array([90.0, 210.0, 330.0]) + 7.0 * k)
        pts = c + 0.5 * spread * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        ok = True
        for i, j in pairs:
            u = (b[j] - b[i]) / np.linalg.norm(b[j] - b[i])
            rel = pts - b[i]
            dist = np.abs(rel[:, 0] * u[1] - rel[:, 1] * u[0])
            if np.any(dist < 0.1 * spread):
                ok = False
                break
        if ok:
            return pts
    return pts


def calibrate_rc(
    beacons: ArrayLike,
    sigma_rad: ArrayLike,
    locations: ArrayLike | None = None,
    k: int = 50,
    seed: int = 0,
    strategy: str = "mins",
    norm: str = "inf",
    visible: ArrayLike | None = None,
) -> Array:
    """Simulated R_c (2, 2): `k` repeated fixes at each location with bearing noise sigma_rad.

    `strategy` is the fix the filter will be fed: "mins" (min-S pair) or "avg" (mean of pairs).
    `sigma_rad` is a scalar or (N,). `visible` (L, N) bool: which beacons see each location
    (default all); the others give no bearing there. Seeded: same inputs, same R_c.
    """
    from host.estimator.mlfix import min_s_fix

    b = validate_beacons(beacons)
    locs = default_calibration_locations(b) if locations is None else np.asarray(locations, float)
    locs = locs.reshape(-1, 2)
    sig = np.broadcast_to(np.asarray(sigma_rad, dtype=float), (b.shape[0],))
    rng = np.random.default_rng(seed)
    truth = bearings_to(locs, b)  # (L, N)
    noisy = wrap_angle(truth[:, None, :] + sig * rng.standard_normal((len(locs), k, b.shape[0])))
    if visible is not None:
        vis = np.asarray(visible, dtype=bool).reshape(len(locs), 1, b.shape[0])
        noisy = np.where(vis, noisy, np.nan)
    flat = noisy.reshape(-1, b.shape[0])
    if strategy == "mins":
        fix, _, _, _, ok = min_s_fix(flat, b, norm)
    elif strategy == "avg":
        fix, _, ok = pair_average_fix(flat, b)
    else:
        raise ValueError(f"unknown calibration strategy {strategy!r} (mins or avg)")
    fix = np.where(ok[:, None], fix, np.nan).reshape(len(locs), k, 2)
    return rc_from_fixes(fix, locs)
