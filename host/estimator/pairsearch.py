"""Pair selection at large N without forming all N(N−1)/2 pairs: a range-bounded min-S search.

The bound. For a pair (i, j) whose rays meet at the fix n, turning ray i by δ moves n along ray j
by t_i δ / |sin γ| (t_i = |n − B_i|, γ the angle between the rays), so the pair's Jacobian has
columns of length t_i / |sin γ| and t_j / |sin γ|, and both sensitivities obey

    S_inf = sqrt(‖Jx‖∞² + ‖Jy‖∞²) ≥ max(t_i, t_j) / |sin γ| ≥ max(t_i, t_j),
    S_fro = sqrt(t_i² + t_j²) / |sin γ|                      ≥ max(t_i, t_j).

So no pair that uses a beacon at range r can have S below r: once the best pair among the K
nearest beacons (ranges from a reference position) has S* ≤ the (K+1)-th nearest range, no
pair with a farther beacon can beat it, and the search stops.

The search, batched over the leading axis:
  1. the beacons with a bearing (the ones that see the robot) are ordered by range from the
     reference (the track's predicted position; without a track, the best pair among the first
     K0 beacons that have bearings gives a rough one);
  2. the K = K0 nearest form K(K−1)/2 pairs (28 at K0 = 8, against 496 for all of N = 32);
  3. where S* > MARGIN × range of the (K+1)-th nearest (the bound could be beaten: the ranges
     are the reference's, not each pair's fix's), K doubles, up to every beacon.
The reference's error moves a range by about the track's position error, far below the margin
MARGIN = 0.9 leaves, so the search returns the full search's pair (tests: every epoch of the
paper's study; 2000 random 32-beacon sites, S within 1% of the full search's, equal in ≥ 99%).

Averaging (avg-*) takes every pair among the beacons with bearings, up to K_AVG of them (the
nearest); with no more than K_AVG bearings this is exactly the mean over all N(N−1)/2 pairs
(pairs with a missing bearing are singular and left out either way).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from host.estimator.geometry import PairFixes, PairGeometry, triangulate_gathered
from host.estimator.masks import every, some

__all__ = ["K0", "K_AVG", "FULL_SEARCH_MAX", "MARGIN", "bounded_min_s", "subset_average"]

Array = NDArray[np.float64]

#: Beacons in the first round of the bounded search (K0(K0−1)/2 pairs).
K0 = 8
#: Most beacons whose pairs the average takes.
K_AVG = 12
#: Layouts of at most this many beacons are searched in full (the bounded search would form
#: the same pairs).
FULL_SEARCH_MAX = K0
#: The search widens unless S* ≤ MARGIN × the next beacon's range.
MARGIN = 0.9


@lru_cache(maxsize=64)
def _slots(k: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The pairs of slots (i < j) of a K-subset."""
    i, j = np.triu_indices(k, k=1)
    i, j = i.astype(np.int64), j.astype(np.int64)
    i.flags.writeable = j.flags.writeable = False
    return i, j


def _subset_pairs(th: Array, g: PairGeometry, sel: NDArray[np.int64]
                  ) -> tuple[PairFixes, NDArray[np.int64]]:
    """Triangulate every pair among each element's beacons `sel` (B, K): (fixes, pair ids)."""
    si, sj = _slots(sel.shape[1])
    ids = g.pid[sel[:, si], sel[:, sj]]  # (B, M') indices into the full pair list
    first, second = g.pairs[ids, 0], g.pairs[ids, 1]
    th12 = np.take_along_axis(th, np.concatenate([first, second], axis=1), axis=1)
    phi = g.phi[ids]
    pf = triangulate_gathered(th12, g.b1[ids], g.d[ids], np.concatenate([phi, phi], axis=1),
                              g.r_min[ids], ids.shape[1])
    return pf, ids


def _best(th: Array, g: PairGeometry, norm: str, sel: NDArray[np.int64]):
    pf, ids = _subset_pairs(th, g, sel)
    s = pf.s_inf if norm == "inf" else pf.s_fro
    k = s.argmin(axis=-1)
    rows = np.arange(s.shape[0])
    return pf.fix[rows, k], ids[rows, k], s[rows, k], pf.jac[rows, k]


def _nearest_first(th: Array, g: PairGeometry, ref: Array | None
                   ) -> tuple[NDArray[np.int64], Array, NDArray[np.bool_]]:
    """Beacons ordered nearest first from ref (those without a bearing last), their ranges
    (inf without a bearing), and which elements had a usable reference."""
    have = np.isfinite(th)
    b, n = th.shape
    if ref is None:
        ref_ok = np.zeros(b, dtype=bool)
    else:
        ref_ok = np.isfinite(ref).all(axis=-1)
    if some(ref_ok):
        rp = ref if every(ref_ok) else np.where(ref_ok[:, None], ref, 0.0)
        d = rp[:, None, :] - g.beacons
        r = np.hypot(d[..., 0], d[..., 1])
    else:
        r = np.zeros((b, n))
    if not every(ref_ok):  # no reference: beacon index order (a bound that proves nothing)
        r = np.where(ref_ok[:, None], r, np.arange(n, dtype=float))
    if not every(have):
        r = np.where(have, r, np.inf)
    order = np.argsort(r, axis=1, kind="stable")
    return order, np.take_along_axis(r, order, axis=1), ref_ok


def bounded_min_s(th: Array, g: PairGeometry, norm: str = "inf", ref: Array | None = None,
                  k0: int = K0):
    """The min-S pair of bearings th (B, N) by the bounded search (module doc).

    ref (B, 2) reference positions (NaN rows / None: none). Returns what min_s_fix returns:
    (fix (B, 2), pair (B, 2) (−1 where none), S (B,) (inf where none), jac (B, 2, 2), ok (B,)).
    """
    b, n = th.shape
    if ref is None or not every(np.isfinite(ref)):
        # A rough reference first: the best pair among the first k0 beacons with bearings.
        order, _, _ = _nearest_first(th, g, None)
        fix1, _, s1, _ = _best(th, g, norm, order[:, :min(k0, n)])
        ok1 = np.isfinite(s1)
        if ref is None:
            ref = np.where(ok1[:, None], fix1, np.nan)
        else:
            have_ref = np.isfinite(ref).all(axis=-1)
            ref = np.where(have_ref[:, None], ref, np.where(ok1[:, None], fix1, np.nan))
    order, rs, ref_ok = _nearest_first(th, g, ref)
    k = min(k0, n)
    fix, ids, s, jac = _best(th, g, norm, order[:, :k])
    while k < n:
        done = ref_ok & (s <= MARGIN * rs[:, k])  # the bound: nothing farther can beat it
        done |= ~np.isfinite(rs[:, k])  # every beacon with a bearing is in already
        if every(done):
            break
        k = min(2 * k, n)
        f2, i2, s2, j2 = _best(th, g, norm, order[:, :k])
        fix = np.where(done[:, None], fix, f2)
        ids = np.where(done, ids, i2)
        s = np.where(done, s, s2)
        jac = np.where(done[:, None, None], jac, j2)
    ok = np.isfinite(s)
    pair = g.pairs[ids]
    if not every(ok):
        pair = np.where(ok[:, None], pair, -1)
    return fix, pair, s, jac, ok


def subset_average(th: Array, g: PairGeometry, ref: Array | None = None, k_max: int = K_AVG
                   ) -> tuple[Array, Array, NDArray[np.bool_]]:
    """Mean of every non-singular pair fix among the (at most k_max nearest) beacons with
    bearings: (fix (B, 2), jac (B, 2, N), ok (B,)), as pair_average_fix returns."""
    b, n = th.shape
    order, _, _ = _nearest_first(th, g, ref)
    k = min(k_max, n)
    sel = order[:, :k]
    pf, ids = _subset_pairs(th, g, sel)
    count = (~pf.singular).sum(axis=-1)
    ok = count > 0
    inv_n = np.where(ok, 1.0 / np.maximum(count, 1), 0.0)
    fix = pf.fix.sum(axis=1) * inv_n[:, None]
    m = pf.jac.shape[1]
    per_pair = pf.jac.transpose(0, 2, 1, 3).reshape(b, 2, 2 * m)  # column 2m + c: pair m's c
    cols = g.pairs[ids].reshape(b, 2 * m)  # the beacon of each of those columns
    onehot = (cols[:, :, None] == np.arange(n)).astype(float)  # (B, 2M', N)
    jac = (per_pair @ onehot) * inv_n[:, None, None]  # singular pairs' columns are zero
    return fix, jac, ok
