"""The estimators' math for one element (batch 1, the daemon's shape) in Python floats.

At B = 1 a numpy call costs more than its arithmetic (~1 µs each, hundreds per epoch), so the
daemon's path runs the same equations on floats and small lists: pair triangulation and its
Jacobian (geometry.triangulate_gathered), the min-S searches (mlfix.min_s_fix, full and
pairsearch.bounded_min_s), the pair averages (calibration.pair_average_fix,
pairsearch.subset_average), the CV and CT Kalman steps (kalman.predict, ct_predict,
update_position, update_bearing) and the ML fix (mlfix.ml_fix). Each function names the batched
one it follows. The searches and the ML fix repeat its operations in its order (their discrete
choices, argmin and backtracking, must come out the same); the KF products are written with
the matrices' zeros left out and reassociated, so they round differently by an ulp or so. Tests
hold the two paths to 1e-9 over whole tracks (tests/host/estimator/test_scalar.py).

Pairs a missing bearing makes singular are skipped rather than formed (a singular pair is never
chosen and adds nothing to a mean), so a search visits only the pairs of the beacons that see
the robot. States are lists: x [x, y, vx, vy(, ω)], P a list of rows. The hot functions are
written for CPython's costs (measured: an unrolled 4-state update 46 -> 19 µs, the pair search
24 -> 11 µs on this machine): locals rather than loops over indices, comparisons rather than
builtin calls.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from host.estimator.geometry import R_MIN_REL, S_MAX, SIN_EPS, PairGeometry
from host.estimator.mlfix import FLAT, SETTLED
from host.estimator.pairsearch import K0, K_AVG, MARGIN

__all__ = [
    "Geom1",
    "geom1",
    "Fix1",
    "min_s1",
    "average1",
    "predict1",
    "ct_predict1",
    "update_position1",
    "update_bearing1",
    "ml_fix1",
    "wrap1",
]

Vec = list[float]
Mat = list[list[float]]
_PI = math.pi
_TWO_PI = 2.0 * math.pi
_INF = math.inf
_isfinite = math.isfinite
_sin, _cos, _atan2, _hypot, _sqrt = math.sin, math.cos, math.atan2, math.hypot, math.sqrt
_BOUND_SLACK = 1.0 + 1e-9  # a lower bound beats the best S only beyond rounding
_STEPS = (1.0, 0.5, 0.25, 0.125)  # mlfix._STEPS: the ML fix's backtracking


def wrap1(a: float) -> float:
    """geometry.wrap_angle of one angle: [−π, π)."""
    return (a + _PI) % _TWO_PI - _PI


@dataclass(frozen=True)
class Geom1:
    """PairGeometry as tuples of floats: per pair (first, second, b1x, b1y, d, phi, r_min);
    pid[i][j] the pair of beacons i and j; beacons (N,) of (x, y)."""

    n: int
    pairs: tuple[tuple[int, int, float, float, float, float, float], ...]
    pid: tuple[tuple[int, ...], ...]
    beacons: tuple[tuple[float, float], ...]

    @cached_property
    def _slots(self) -> dict[tuple[int, ...], tuple[np.ndarray, ...]]:
        return {}

    def slots_of(self, order: list[int]) -> tuple[np.ndarray, ...]:
        """For _svec1, the constants of the pairs of slots of the beacons `order` (_colex1's
        order): (slot a's beacon (M,), slot b's beacon, the baselines' dx, dy from a to b,
        r_min). Kept per order (the ranking by range changes seldom from one epoch to the
        next: 2% of the cost bench's ring epochs), at most 256 of them."""
        key = tuple(order)
        hit = self._slots.get(key)
        if hit is None:
            if len(self._slots) >= 256:
                self._slots.clear()
            b = np.array(self.beacons, dtype=float).reshape(-1, 2)
            idx = np.array(order, dtype=np.intp)
            ia, ib = _colex1(len(order))
            ja, jb = idx[ia], idx[ib]
            d = b[jb] - b[ja]
            dx, dy = d[:, 0].copy(), d[:, 1].copy()
            hit = (ja, jb, dx, dy, R_MIN_REL * np.sqrt(dx * dx + dy * dy))
            for a in hit:
                a.flags.writeable = False
            self._slots[key] = hit
        return hit

    @cached_property
    def xy(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The beacons' x and y apart (one index each instead of two in the loops over them)."""
        return tuple(b[0] for b in self.beacons), tuple(b[1] for b in self.beacons)


def geom1(g: PairGeometry) -> Geom1:
    """The float form of `g` (every pair of its beacons, as pair_geometry makes by default)."""
    pairs = tuple(
        (int(i), int(j), float(b[0]), float(b[1]), float(d), float(phi), float(rm))
        for (i, j), b, d, phi, rm in zip(g.pairs.tolist(), g.b1, g.d, g.phi, g.r_min,
                                         strict=True))
    pid = tuple(tuple(int(v) for v in row) for row in g.pid.tolist())
    beacons = tuple((float(x), float(y)) for x, y in g.beacons.tolist())
    return Geom1(len(beacons), pairs, pid, beacons)


@dataclass(slots=True)
class Fix1:
    """One pair's (or one mean's) fix: position, Jacobian rows, S and the pair (−1 for a mean)."""

    x: float
    y: float
    jac: tuple[float, float, float, float]  # j00 j01 j10 j11: ∂n_r/∂θ_c, c = 0 the first beacon
    s: float
    i: int = -1
    j: int = -1


def tri1(th: Vec, p: tuple[int, int, float, float, float, float, float]
         ) -> tuple[float, float, float, float, float, float, float, float] | None:
    """triangulate_gathered for one pair: (x, y, j00, j01, j10, j11, s_inf, s_fro), None where
    singular (a missing bearing, parallel rays, a fix behind or on a beacon, S > S_MAX)."""
    th1, th2 = th[p[0]], th[p[1]]
    if th1 != th1 or th2 != th2:  # NaN: missing (the only non-finite a bearing list holds)
        return None
    d21 = th2 - th1
    s21 = _sin(d21)
    if abs(s21) < SIN_EPS:
        return None
    c21 = _cos(d21)
    phi = p[5]
    q = p[4] / s21
    t2 = _sin(th1 - phi) * q
    t1 = _sin(th2 - phi) * q
    if min(t1, t2) <= p[6]:
        return None
    c1, s1 = _cos(th1), _sin(th1)
    k1 = t1 * c21 / s21
    k2 = -t2 / s21
    j00 = k1 * c1 - t1 * s1
    j10 = k1 * s1 + t1 * c1
    j01 = k2 * c1
    j11 = k2 * s1
    s_fro = _sqrt(j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11)
    if not s_fro <= S_MAX:  # also catches a non-finite S, hence a non-finite t1, t2 or fix
        return None
    s_inf = _hypot(max(abs(j00), abs(j01)), max(abs(j10), abs(j11)))
    return p[2] + t1 * c1, p[3] + t1 * s1, j00, j01, j10, j11, s_inf, s_fro


def _best1(th: Vec, g: Geom1, fro: bool, sel: list[int],
           ranked_from: tuple[float, float] | None = None) -> Fix1 | None:
    """The min-S pair among the beacons `sel` (all with bearings), visited as pairsearch._best
    visits slots (i < j in sel's order): the first minimum wins. With `ranked_from`, the pairs
    are taken as if `sel` were ranked nearest first from there (_nearest_first1) without
    ranking it: only the order decides between pairs of equal S, so an exact tie goes to the
    pair whose slot that ranking puts first (_slot1). tri1 inlined, with a saving
    that leaves the answer alone: a pair whose lower bound
    S ≥ max(t1, t2) / |sin(θ2 − θ1)| ≥ d / (2 |sin(θ2 − θ1)|) (both norms: the Jacobian's
    columns have those lengths; t1 + t2 ≥ d) already exceeds the best S so far (by more than
    rounding) is dropped before its Jacobian, where it can be by d alone before t1 and t2
    (on the warehouse's track: 62% of the dropped pairs, two sin() calls each).
    Written for CPython's costs: locals, no builtin calls where a comparison does."""
    sin, cos, sqrt, hypot, eps = _sin, _cos, _sqrt, _hypot, SIN_EPS
    pid, pairs = g.pid, g.pairs
    todo = [pairs[pid[i][j]] for a, i in enumerate(sel) for j in sel[a + 1:]]
    best = None
    best_s = lim = _INF
    for p in todo:
        i1, i2, _, _, d, phi, r_min = p
        th1, th2 = th[i1], th[i2]
        d21 = th2 - th1
        s21 = sin(d21)
        a21 = s21 if s21 >= 0.0 else -s21
        if a21 < eps:
            continue
        if d * 0.5 > lim * a21:  # the bound below at its cheapest: t1 + t2 ≥ d (a triangle)
            continue
        q = d / s21
        t2 = sin(th1 - phi) * q
        t1 = sin(th2 - phi) * q
        if t1 <= r_min or t2 <= r_min:
            continue
        if (t1 if t1 > t2 else t2) > lim * a21:
            continue
        c21 = cos(d21)
        c1, s1 = cos(th1), sin(th1)  # here, not per beacon: most pairs fail the bound first
        k1 = t1 * c21 / s21
        k2 = -t2 / s21
        j00 = k1 * c1 - t1 * s1
        j10 = k1 * s1 + t1 * c1
        j01 = k2 * c1
        j11 = k2 * s1
        s_fro = sqrt(j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11)
        if not s_fro <= S_MAX:
            continue
        if fro:
            sv = s_fro
        else:
            m0, m1 = abs(j00), abs(j01)
            n0, n1 = abs(j10), abs(j11)
            sv = hypot(m0 if m0 > m1 else m1, n0 if n0 > n1 else n1)
        if sv < best_s or (sv == best_s and ranked_from is not None and best is not None
                           and _slot1(p, g, ranked_from) < _slot1(best[0], g, ranked_from)):
            best_s = sv
            lim = _BOUND_SLACK * sv
            best = (p, t1, c1, s1, j00, j01, j10, j11)
    if best is None:
        return None
    p, t1, c1, s1, j00, j01, j10, j11 = best
    return Fix1(p[2] + t1 * c1, p[3] + t1 * s1, (j00, j01, j10, j11), best_s, p[0], p[1])


def _nearest_first1(have: list[int], g: Geom1, ref: tuple[float, float] | None
                    ) -> list[tuple[float, int]]:
    """pairsearch._nearest_first over the beacons with bearings `have` (ascending): (range,
    beacon) by range from ref, stably (index order, range = index, without one). The beacons
    without a bearing, which _nearest_first puts last at range inf, are left out."""
    if ref is None:
        return [(float(i), i) for i in have]
    rx, ry = ref
    bs = g.beacons
    # (range, index) pairs sort as a stable sort by range of the ascending `have` does
    return sorted([(_hypot(rx - bs[i][0], ry - bs[i][1]), i) for i in have])


def _slot1(p: tuple[int, int, float, float, float, float, float], g: Geom1,
           ref: tuple[float, float]) -> tuple[tuple[float, int], tuple[float, int]]:
    """Where pairsearch._best has pair p's slot among beacons ranked nearest first from ref:
    (the nearer beacon's key, the farther's), a key (range, index) as _nearest_first1 sorts."""
    rx, ry = ref
    bs = g.beacons
    a = (_hypot(rx - bs[p[0]][0], ry - bs[p[0]][1]), p[0])
    b = (_hypot(rx - bs[p[1]][0], ry - bs[p[1]][1]), p[1])
    return (a, b) if a <= b else (b, a)


#: Pairs whose S² from _svec1 lies within this factor of the least are triangulated again by
#: _best1 (the search's own arithmetic decides among them): far wider than _svec1's rounding.
_SMAT_TIE2 = (1.0 + 1e-7) ** 2
_S_MAX2 = S_MAX * S_MAX
#: Beyond this many beacons with bearings the searches take their pairs from _svec1 (numpy,
#: ~60 µs for 496 pairs here) rather than _best1's loop (~1 µs a pair that passes its bound).
_SVEC_MIN = 16
#: Above this s⁴ = sin⁴(θ_b − θ_a), num / s⁴ cannot overflow (num ≤ 4 d², d < 1e50).
_S4_SAFE = 1e-200


@lru_cache(maxsize=64)
def _colex1(k: int) -> tuple[np.ndarray, np.ndarray]:
    """The pairs of slots a < b of k slots in colex order (b, then a): the first j(j−1)/2 are
    the pairs among the first j slots, for every j."""
    b, a = np.tril_indices(k, -1)
    a, b = a.astype(np.intp), b.astype(np.intp)
    a.flags.writeable = b.flags.writeable = False
    return a, b


@lru_cache(maxsize=64)
def _colex_ab1(k: int) -> tuple[tuple[int, int], ...]:
    """_colex1's pairs of slots as (a, b) tuples of ints (no numpy scalar to convert)."""
    a, b = _colex1(k)
    return tuple(zip(a.tolist(), b.tolist(), strict=True))


@lru_cache(maxsize=256)
def _rounds1(n: int, m: int) -> tuple[tuple[int, ...], int, int, np.ndarray]:
    """_wide1's rounds for N = n beacons, m of them with bearings (m > K0): the k of each
    round whose bound is asked, the k of the round that ends without one, and for one
    reduceat the pairs those rounds span and where each round's new pairs start."""
    k = min(K0, n)
    ks = []
    while k < n and k < m:
        ks.append(k)
        k = min(2 * k, n)
    cuts = [j * (j - 1) // 2 for j in ks]
    starts = np.array([0, *cuts[:-1]], dtype=np.intp)
    starts.flags.writeable = False
    return tuple(ks), min(k, m), cuts[-1] if cuts else 0, starts


def _svec1(th: Vec, g: Geom1, fro: bool, order: list[int]) -> np.ndarray:
    """S² of every pair of slots of the beacons `order` (all with bearings), in _colex1's
    order, inf where the pair is singular (tri1's tests): one numpy pass over all k(k−1)/2
    pairs, for the bounded search's wider rounds at large N (a round of the first j slots is
    a prefix). S > S_MAX is left in (as a finite S²): _pick1 tests the least.

    No trigonometry per pair: with s, c the sine and cosine of each bearing and (dx, dy) the
    baseline from beacon a to b, tri1's ranges are t_a = T_a / s_ab and t_b = T_b / s_ab with
    T_a = s_b dx − c_b dy, T_b = s_a dx − c_a dy, s_ab = c_a s_b − s_a c_b = sin(θ_b − θ_a),
    and its Jacobian is [[T_a c_b, −T_b c_a], [T_a s_b, −T_b s_a]] / s_ab² (columns of length
    t_a / |s_ab| and t_b / |s_ab|), so S_fro² = (T_a² + T_b²) / s_ab⁴ and
    S_inf² = (max(T_a² c_b², T_b² c_a²) + max(T_a² s_b², T_b² s_a²)) / s_ab⁴. Both are
    symmetric in a and b, so the orientation of the baseline does not matter. The values
    round differently from tri1's; _pick1 lets _best1 decide between near-equal ones.
    Singular: t_a or t_b ≤ r_min (as T·s_ab ≤ r_min·s_ab², which also takes parallel rays,
    s_ab = 0); |s_ab| < SIN_EPS with s_ab ≠ 0 gives S > S_MAX (S ≥ d / (2 |s_ab|))."""
    ja, jb, dx, dy, rs0 = g.slots_of(order)
    t = np.array(th)  # every beacon's (NaN where none: no pair of `order` gathers those)
    s, c = np.sin(t), np.cos(t)
    sa, sb, ca, cb = s[ja], s[jb], c[ja], c[jb]
    # in place where a product is used once (each saves an array: ~2-3 µs an epoch in all)
    sab = ca * sb
    sab -= sa * cb
    ta = sb * dx
    ta -= cb * dy
    tb = sa * dx
    tb -= ca * dy
    s2 = sab * sab
    ta2, tb2 = ta * ta, tb * tb
    if fro:
        num = ta2 + tb2
    else:
        c2, n2 = c * c, s * s
        num = np.maximum(ta2 * c2[jb], tb2 * c2[ja])
        num += np.maximum(ta2 * n2[jb], tb2 * n2[ja])
    s4 = s2 * s2
    # Only the division by s⁴ can raise (zero for parallel rays, or an overflow): numpy's
    # errstate costs ~8 µs an epoch here, so it is entered only where s⁴ comes near that
    # (the products above are bounded: |sin|, |cos| ≤ 1 times baselines).
    if np.minimum.reduce(s4) > _S4_SAFE:
        sv = np.divide(num, s4, out=num)
    else:
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            sv = np.divide(num, s4, out=num)
    # singular where min(t_a, t_b) · s_ab ≤ r_min · s_ab² (every number here is finite, so
    # ≤ is the complement of the > a pair must pass)
    ta *= sab
    tb *= sab
    np.minimum(ta, tb, out=ta)
    s2 *= rs0
    np.putmask(sv, ta <= s2, _INF)
    return sv


def _pick1(th: Vec, g: Geom1, fro: bool, order: list[int], sv: np.ndarray, k: int
           ) -> Fix1 | None:
    """What _best1(th, g, fro, order[:k]) returns, from _svec1's S² of `order`: the pairs of
    order[:k] are its first k(k−1)/2; the ones within _SMAT_TIE2 of the least are triangulated
    by _best1 itself, in its visiting order (slot a, then b: the first minimum wins), so its
    arithmetic, not _svec1's, picks the pair."""
    head = sv[:k * (k - 1) // 2]
    f0 = int(head.argmin())
    m = float(head[f0])
    if not m <= _S_MAX2:
        return None
    ab = _colex_ab1(len(order))
    close = head <= m * _SMAT_TIE2
    if np.count_nonzero(close) == 1:  # mostly the least alone: one count instead of a list
        a, b = ab[f0]
        return _best1(th, g, fro, [order[a], order[b]])
    best = None
    for a, b in sorted(ab[f] for f in close.nonzero()[0].tolist()):
        fx = _best1(th, g, fro, [order[a], order[b]])
        if fx is not None and (best is None or fx.s < best.s):
            best = fx
    return best


def _bounded1(th: Vec, have: list[int], g: Geom1, fro: bool,
              ref: tuple[float, float] | None) -> Fix1 | None:
    """pairsearch.bounded_min_s for one element."""
    n = g.n
    if ref is not None and len(have) <= min(K0, n):
        # the first round takes every beacon with a bearing and is the last: its pairs need no
        # ranking but for a tie (8–12 µs an epoch at N = 32 on this machine: hypot and sort)
        return _best1(th, g, fro, have, ranked_from=ref)
    if ref is None:  # a rough reference: the best pair among the first K0 beacons with bearings
        f1 = _best1(th, g, fro, have[:K0])
        ref = None if f1 is None else (f1.x, f1.y)
    if len(have) > _SVEC_MIN:
        return _wide1(th, have, g, fro, ref)
    ranked = _nearest_first1(have, g, ref)
    order = [i for _, i in ranked]
    k = min(K0, n)
    sv = None
    best = _best1(th, g, fro, order[:k])
    while k < n:
        if k >= len(ranked):  # every beacon with a bearing is in already (the next range: inf)
            break
        s = _INF if best is None else best.s
        if ref is not None and s <= MARGIN * ranked[k][0]:  # the bound: nothing farther can beat it
            break
        k = min(2 * k, n)
        if sv is None:
            sv = _svec1(th, g, fro, order)
        best = _pick1(th, g, fro, order, sv, min(k, len(order)))
    return best


def _wide1(th: Vec, have: list[int], g: Geom1, fro: bool, ref: tuple[float, float] | None
           ) -> Fix1 | None:
    """_bounded1's rounds where more than _SVEC_MIN beacons have bearings (a ring of 32 around
    the robot never cuts and takes every pair): all the pairs at once from _svec1, each round a
    prefix of them (an epoch there ~600 -> ~190 µs here, session 8). The rounds' bound comes
    from _svec1's least S of each round, the last round's pair from _pick1 (its S rounds as
    _best1's does, within _SMAT_TIE2: the bound, whose margin is 10%, decides as it would on
    _best1's S but where they straddle it by 1e-7). The ranking is _nearest_first1's (a
    stable sort by range of the ascending `have`), sorted by key rather than as (range,
    beacon) tuples, and the rounds' least S come from one reduceat over their new pairs, not
    a min per round (with _svec1's gathers by beacon, _pick1's tuple of slots, _rounds1 and
    single.py's _shifted1: a ring epoch of mins-fixed 151 -> 120 µs, tests/bench/cost_ab_bench
    at load 5.7).

    The loops over the beacons (the ranges here, the late bearings' move in single.py, the ML
    fix's passes) stay in Python: at N = 32 numpy's calls cost more than the loop (the move
    of 31 late bearings in numpy measured +57 µs an epoch against the loop, on this machine)."""
    n = g.n
    if ref is None:  # no ranking: index order, and no bound
        order, rs, ix = have, None, None
    else:
        rx, ry = ref
        bx, by = g.xy
        rs = [_hypot(rx - bx[i], ry - by[i]) for i in have]
        if len(have) == n:  # every beacon: slot i of `have` is beacon i
            order = ix = sorted(have, key=rs.__getitem__)
        else:
            ix = sorted(range(len(have)), key=rs.__getitem__)
            order = [have[j] for j in ix]
    ks, last, span, starts = _rounds1(n, len(order))
    if rs is not None and ix is not None and ks:
        # the rounds' bounds need only the pairs among the first ks[-1] slots (a prefix: the
        # same S² as in the pass over every pair); every pair only when no round cuts (the
        # ring's epochs all cut at 16 slots: 120 pairs, not 496)
        head = order[:ks[-1]]
        sv = _svec1(th, g, fro, head)
        seg = np.minimum.reduceat(sv[:span], starts).tolist()
        m = _INF
        for j, kk in enumerate(ks):
            v = seg[j]
            if v < m or v != v:  # the least so far (a NaN stays, as in numpy's min)
                m = v
            s = math.sqrt(m) if m <= _S_MAX2 else _INF
            if s <= MARGIN * rs[ix[kk]]:
                return _pick1(th, g, fro, head, sv, kk)
    return _pick1(th, g, fro, order, _svec1(th, g, fro, order), last)


def min_s1(th: Vec, have: list[int], g: Geom1, norm: str, ref: tuple[float, float] | None,
           bounded: bool) -> Fix1 | None:
    """mlfix.min_s_fix for one element: the min-S pair's fix, None where no pair is usable.

    th (N,) bearings, NaN where missing; have: the beacons with one, ascending. bounded: the
    range-bounded search (mlfix.use_bounded decides), else the full one (every pair among
    `have`, in lexicographic order).
    """
    fro = norm != "inf"
    if bounded:
        return _bounded1(th, have, g, fro, ref)
    if len(have) > _SVEC_MIN:
        return _pick1(th, g, fro, have, _svec1(th, g, fro, have), len(have))
    return _best1(th, g, fro, have)


def average1(th: Vec, have: list[int], g: Geom1, ref: tuple[float, float] | None,
             bounded: bool, cache: dict[int, tuple] | None = None
             ) -> tuple[float, float, dict[int, float], dict[int, float]] | None:
    """calibration.pair_average_fix (full) or pairsearch.subset_average (bounded) for one
    element: (x, y, ∂x/∂θ, ∂y/∂θ) of the mean of the non-singular pair fixes; the Jacobian
    rows as {beacon: value} over the beacons of `have` (every other column is zero).

    cache: pair → (θ1, θ2, its tri1) kept between calls; a pair whose two bearings are the
    ones it was triangulated from is not triangulated again (an epoch brings one new bearing,
    so only that beacon's pairs are).
    """
    if bounded and len(have) > K_AVG:
        sel = [i for _, i in _nearest_first1(have, g, ref)[:K_AVG]]
    else:  # every beacon with a bearing: the same pairs as the nearest-first K_AVG, summed in
        # index order (the mean differs by rounding only), with no ranges to sort
        sel = have
    sx = sy = 0.0
    count = 0
    jx = [0.0] * g.n  # by beacon (a list: cheaper to index than a dict)
    jy = [0.0] * g.n
    pid, pairs = g.pid, g.pairs
    for a, i in enumerate(sel):
        row = pid[i]
        for j in sel[a + 1:]:
            m = row[j]
            p = pairs[m]
            i1, i2 = p[0], p[1]
            if cache is None:
                f = tri1(th, p)
            else:
                th1, th2 = th[i1], th[i2]
                c = cache.get(m)
                if c is not None and c[0] == th1 and c[1] == th2:
                    f = c[2]
                else:
                    f = tri1(th, p)
                    cache[m] = (th1, th2, f)
            if f is None:
                continue
            count += 1
            sx += f[0]
            sy += f[1]
            jx[i1] += f[2]
            jy[i1] += f[4]
            jx[i2] += f[3]
            jy[i2] += f[5]
    if count == 0:
        return None
    inv_n = 1.0 / count
    return (sx * inv_n, sy * inv_n, {i: jx[i] * inv_n for i in have},
            {i: jy[i] * inv_n for i in have})


def sensitivity1(jx: Iterable[float], jy: Iterable[float], norm: str) -> float:
    """geometry.sensitivity of one (2, K) Jacobian given as its two rows' nonzero entries."""
    if norm == "inf":
        return _hypot(max(map(abs, jx), default=0.0), max(map(abs, jy), default=0.0))
    return _sqrt(sum(v * v for v in jx) + sum(v * v for v in jy))


# ------------------------------------------------------------------------------ Kalman steps
def predict1(x: Vec, p: Mat, dt: float, q: float) -> tuple[Vec, Mat]:
    """kalman.predict for one element: F P Fᵀ + Q, F = [[I, dt I], [0, I]] written out."""
    if dt == 0.0:
        return x, p
    a, b, c = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
    (p00, p01, p02, p03), (p10, p11, p12, p13), (p20, p21, p22, p23), (p30, p31, p32, p33) = p
    # G = F P: rows 0, 1 gain dt × rows 2, 3; then G Fᵀ: columns 0, 1 gain dt × columns 2, 3
    g00, g01, g02, g03 = p00 + dt * p20, p01 + dt * p21, p02 + dt * p22, p03 + dt * p23
    g10, g11, g12, g13 = p10 + dt * p30, p11 + dt * p31, p12 + dt * p32, p13 + dt * p33
    pn = [[g00 + dt * g02 + a, g01 + dt * g03, g02 + b, g03],
          [g10 + dt * g12, g11 + dt * g13 + a, g12, g13 + b],
          [p20 + dt * p22 + b, p21 + dt * p23, p22 + c, p23],
          [p30 + dt * p32, p31 + dt * p33 + b, p32, p33 + c]]
    return [x[0] + dt * x[2], x[1] + dt * x[3], x[2], x[3]], pn


def _turn_terms1(w: float, dt: float) -> tuple[float, float, float, float, float, float]:
    """kalman._turn_terms for one ω."""
    wt = w * dt
    s, c = _sin(wt), _cos(wt)
    if abs(wt) < 1e-4:
        w2 = w * w
        return (s, c, dt - w2 * dt**3 / 6.0, w * dt * dt / 2.0 - w2 * w * dt**4 / 24.0,
                -w * dt**3 / 3.0, dt * dt / 2.0 - w2 * dt**4 / 8.0)
    inv_w = 1.0 / w
    a = s * inv_w
    b = (1.0 - c) * inv_w
    return s, c, a, b, (dt * c - a) * inv_w, (dt * s - b) * inv_w


def ct_predict1(x: Vec, p: Mat, dt: float, q: float, q_w: float) -> tuple[Vec, Mat]:
    """kalman.ct_predict for one element (state [x, y, vx, vy, ω], P 5 × 5)."""
    if dt == 0.0:
        return x, p
    w, vx, vy = x[4], x[2], x[3]
    s, c, a, b, da, db = _turn_terms1(w, dt)
    svx, svy, cvx, cvy = s * vx, s * vy, c * vx, c * vy
    f04, f14 = da * vx - db * vy, db * vx + da * vy
    f24, f34 = -dt * (svx + cvy), dt * (cvx - svy)
    mb, ms = -b, -s
    xn = [x[0] + a * vx - b * vy, x[1] + b * vx + a * vy, cvx - svy, svx + cvy, w]
    # F = [[1, 0, a, −b, f04], [0, 1, b, a, f14], [0, 0, c, −s, f24], [0, 0, s, c, f34],
    # [0, 0, 0, 0, 1]]: F P Fᵀ + Q written out, every entry a local (measured 15 -> 7 µs per
    # step on this machine against comprehensions over the rows)
    qa, qb, qc, qw = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt, q_w * dt
    ((p00, p01, p02, p03, p04), (p10, p11, p12, p13, p14), (p20, p21, p22, p23, p24),
     (p30, p31, p32, p33, p34), (p40, p41, p42, p43, p44)) = p
    # G = F P by rows, F's zeros left out (G's row 4 is P's)
    g00 = p00 + a * p20 + mb * p30 + f04 * p40
    g01 = p01 + a * p21 + mb * p31 + f04 * p41
    g02 = p02 + a * p22 + mb * p32 + f04 * p42
    g03 = p03 + a * p23 + mb * p33 + f04 * p43
    g04 = p04 + a * p24 + mb * p34 + f04 * p44
    g10 = p10 + b * p20 + a * p30 + f14 * p40
    g11 = p11 + b * p21 + a * p31 + f14 * p41
    g12 = p12 + b * p22 + a * p32 + f14 * p42
    g13 = p13 + b * p23 + a * p33 + f14 * p43
    g14 = p14 + b * p24 + a * p34 + f14 * p44
    g20 = c * p20 + ms * p30 + f24 * p40
    g21 = c * p21 + ms * p31 + f24 * p41
    g22 = c * p22 + ms * p32 + f24 * p42
    g23 = c * p23 + ms * p33 + f24 * p43
    g24 = c * p24 + ms * p34 + f24 * p44
    g30 = s * p20 + c * p30 + f34 * p40
    g31 = s * p21 + c * p31 + f34 * p41
    g32 = s * p22 + c * p32 + f34 * p42
    g33 = s * p23 + c * p33 + f34 * p43
    g34 = s * p24 + c * p34 + f34 * p44
    # G Fᵀ + Q by columns
    pn = [[g00 + a * g02 + mb * g03 + f04 * g04 + qa, g01 + b * g02 + a * g03 + f14 * g04,
           c * g02 + ms * g03 + f24 * g04 + qb, s * g02 + c * g03 + f34 * g04, g04],
          [g10 + a * g12 + mb * g13 + f04 * g14, g11 + b * g12 + a * g13 + f14 * g14 + qa,
           c * g12 + ms * g13 + f24 * g14, s * g12 + c * g13 + f34 * g14 + qb, g14],
          [g20 + a * g22 + mb * g23 + f04 * g24 + qb, g21 + b * g22 + a * g23 + f14 * g24,
           c * g22 + ms * g23 + f24 * g24 + qc, s * g22 + c * g23 + f34 * g24, g24],
          [g30 + a * g32 + mb * g33 + f04 * g34, g31 + b * g32 + a * g33 + f14 * g34 + qb,
           c * g32 + ms * g33 + f24 * g34, s * g32 + c * g33 + f34 * g34 + qc, g34],
          [p40 + a * p42 + mb * p43 + f04 * p44, p41 + b * p42 + a * p43 + f14 * p44,
           c * p42 + ms * p43 + f24 * p44, s * p42 + c * p43 + f34 * p44, p44 + qw]]
    return xn, pn


def inv2x2_1(a00: float, a01: float, a10: float, a11: float
             ) -> tuple[float, float, float, float, float]:
    """geometry.inv2x2 of one matrix: (i00, i01, i10, i11, det); 0 where det is 0 or NaN."""
    det = a00 * a11 - a01 * a10
    inv_det = 1.0 / det if abs(det) > 0.0 else 0.0
    return a11 * inv_det, a01 * -inv_det, a10 * -inv_det, a00 * inv_det, det


def update_position1(x: Vec, p: Mat, zx: float, zy: float, r: tuple[float, float, float, float],
                     hv: tuple[float, float, float, float] | None = None) -> tuple[Vec, Mat]:
    """kalman.update_position for one element (state of 4): Joseph form, H = [I, hv].

    The products are written with H's shape (columns 2, 3 of H are hv, or zero), every entry a
    local (a loop or a comprehension costs more than this arithmetic in CPython):
    A = (I − KH) P = P − K (HP), then A (I − KH)ᵀ + K R Kᵀ = A + (K R − A Hᵀ) Kᵀ.
    """
    h00, h01, h10, h11 = (0.0, 0.0, 0.0, 0.0) if hv is None else hv
    r00, r01, r10, r11 = r
    (p00, p01, p02, p03), (p10, p11, p12, p13), (p20, p21, p22, p23), (p30, p31, p32, p33) = p
    # H P: two rows
    e0, e1 = p00 + h00 * p20 + h01 * p30, p01 + h00 * p21 + h01 * p31
    e2, e3 = p02 + h00 * p22 + h01 * p32, p03 + h00 * p23 + h01 * p33
    f0, f1 = p10 + h10 * p20 + h11 * p30, p11 + h10 * p21 + h11 * p31
    f2, f3 = p12 + h10 * p22 + h11 * p32, p13 + h10 * p23 + h11 * p33
    # P Hᵀ: two columns
    a00, a01 = p00 + p02 * h00 + p03 * h01, p01 + p02 * h10 + p03 * h11
    a10, a11 = p10 + p12 * h00 + p13 * h01, p11 + p12 * h10 + p13 * h11
    a20, a21 = p20 + p22 * h00 + p23 * h01, p21 + p22 * h10 + p23 * h11
    a30, a31 = p30 + p32 * h00 + p33 * h01, p31 + p32 * h10 + p33 * h11
    s00 = a00 + h00 * a20 + h01 * a30 + r00
    s01 = a01 + h00 * a21 + h01 * a31 + r01
    s10 = a10 + h10 * a20 + h11 * a30 + r10
    s11 = a11 + h10 * a21 + h11 * a31 + r11
    i00, i01, i10, i11, _ = inv2x2_1(s00, s01, s10, s11)
    k00, k01 = a00 * i00 + a01 * i10, a00 * i01 + a01 * i11
    k10, k11 = a10 * i00 + a11 * i10, a10 * i01 + a11 * i11
    k20, k21 = a20 * i00 + a21 * i10, a20 * i01 + a21 * i11
    k30, k31 = a30 * i00 + a31 * i10, a30 * i01 + a31 * i11
    y0, y1 = zx - x[0], zy - x[1]
    xn = [x[0] + (k00 * y0 + k01 * y1), x[1] + (k10 * y0 + k11 * y1),
          x[2] + (k20 * y0 + k21 * y1), x[3] + (k30 * y0 + k31 * y1)]
    pn = []
    for q0, q1, q2, q3, ka, kb in ((p00, p01, p02, p03, k00, k01), (p10, p11, p12, p13, k10, k11),
                                   (p20, p21, p22, p23, k20, k21), (p30, p31, p32, p33, k30, k31)):
        b0 = q0 - (ka * e0 + kb * f0)
        b1 = q1 - (ka * e1 + kb * f1)
        b2 = q2 - (ka * e2 + kb * f2)
        b3 = q3 - (ka * e3 + kb * f3)
        u0 = (ka * r00 + kb * r10) - (b0 + b2 * h00 + b3 * h01)
        u1 = (ka * r01 + kb * r11) - (b1 + b2 * h10 + b3 * h11)
        pn.append([b0 + (u0 * k00 + u1 * k01), b1 + (u0 * k10 + u1 * k11),
                   b2 + (u0 * k20 + u1 * k21), b3 + (u0 * k30 + u1 * k31)])
    return xn, pn


def update_bearing1(x: Vec, p: Mat, z: float, bx: float, by: float, var: float, *,
                    lag: float = 0.0, iterations: int = 1, gate: float = _INF,
                    r_min: float = 1e-6) -> tuple[Vec, Mat, bool, float]:
    """kalman.update_bearing for one element (state of 4, or 5 with the turn rate): (x, P,
    applied, d2).

    h has four nonzero entries at most ([∂/∂x, ∂/∂y, −lag ∂/∂x, −lag ∂/∂y]); the Joseph form is
    A = P − k (hᵀP), then A (I − k hᵀ)ᵀ + var k kᵀ = A + (var k − A h) kᵀ, symmetrised: each
    entry of the upper triangle from both (i, j) and (j, i). Written out, every entry a local
    (the daemon pays this per bearing; loops and comprehensions over the state cost more than
    its arithmetic in CPython: measured 18 -> 8 µs per update on this machine, 22 -> 10 µs with
    5 states, on the cost bench's calls replayed warm). A 5-state's fifth row and column (ω,
    which h does not touch) are the `five` lines.
    """
    five = len(x) == 5
    if five:
        ((p00, p01, p02, p03, p04), (p10, p11, p12, p13, p14), (p20, p21, p22, p23, p24),
         (p30, p31, p32, p33, p34), (p40, p41, p42, p43, p44)) = p
    else:
        (p00, p01, p02, p03), (p10, p11, p12, p13), (p20, p21, p22, p23), (p30, p31, p32, p33) = p
        p04 = p14 = p24 = p34 = p40 = p41 = p42 = p43 = p44 = 0.0
    x0 = xi = x
    ok = True
    d2 = 0.0
    h0 = h1 = h2 = h3 = 0.0
    k0 = k1 = k2 = k3 = k4 = 0.0
    for it in range(max(1, iterations)):
        if lag == 0.0:
            dx, dy = xi[0] - bx, xi[1] - by
        else:
            dx, dy = xi[0] - lag * xi[2] - bx, xi[1] - lag * xi[3] - by
        r2 = dx * dx + dy * dy
        near = r2 < r_min * r_min
        if near:
            r2 = 1.0
        h0 = -dy / r2
        h1 = dx / r2
        if lag != 0.0:
            h2, h3 = -lag * h0, -lag * h1
        nu = (z - _atan2(dy, dx) + _PI) % _TWO_PI - _PI  # wrap1
        if it > 0:  # Gauss–Newton: linearised about xi, not the prior
            nu = nu - (h0 * (x0[0] - xi[0]) + h1 * (x0[1] - xi[1])
                       + h2 * (x0[2] - xi[2]) + h3 * (x0[3] - xi[3]))
        ph0 = p00 * h0 + p01 * h1 + p02 * h2 + p03 * h3  # P h
        ph1 = p10 * h0 + p11 * h1 + p12 * h2 + p13 * h3
        ph2 = p20 * h0 + p21 * h1 + p22 * h2 + p23 * h3
        ph3 = p30 * h0 + p31 * h1 + p32 * h2 + p33 * h3
        s = (h0 * ph0 + h1 * ph1 + h2 * ph2 + h3 * ph3) + var
        k0, k1, k2, k3 = ph0 / s, ph1 / s, ph2 / s, ph3 / s
        if five:
            k4 = (p40 * h0 + p41 * h1 + p42 * h2 + p43 * h3) / s
        if it == 0:
            d2 = nu**2 / s
            ok = (not near) and d2 <= gate and _isfinite(z)
            if not ok:
                break
        xi = [x0[0] + k0 * nu, x0[1] + k1 * nu, x0[2] + k2 * nu, x0[3] + k3 * nu]
        if five:
            xi.append(x0[4] + k4 * nu)
    if not ok:
        return x0, _sym1(p), False, d2
    e0 = h0 * p00 + h1 * p10 + h2 * p20 + h3 * p30  # hᵀ P
    e1 = h0 * p01 + h1 * p11 + h2 * p21 + h3 * p31
    e2 = h0 * p02 + h1 * p12 + h2 * p22 + h3 * p32
    e3 = h0 * p03 + h1 * p13 + h2 * p23 + h3 * p33
    # u = var k − A h, A = P − k hᵀP
    u0 = var * k0 - ((p00 - k0 * e0) * h0 + (p01 - k0 * e1) * h1 + (p02 - k0 * e2) * h2
                     + (p03 - k0 * e3) * h3)
    u1 = var * k1 - ((p10 - k1 * e0) * h0 + (p11 - k1 * e1) * h1 + (p12 - k1 * e2) * h2
                     + (p13 - k1 * e3) * h3)
    u2 = var * k2 - ((p20 - k2 * e0) * h0 + (p21 - k2 * e1) * h1 + (p22 - k2 * e2) * h2
                     + (p23 - k2 * e3) * h3)
    u3 = var * k3 - ((p30 - k3 * e0) * h0 + (p31 - k3 * e1) * h1 + (p32 - k3 * e2) * h2
                     + (p33 - k3 * e3) * h3)
    # Joseph = A + u kᵀ: (i, j) and (j, i) averaged (on the diagonal both are one number)
    v00 = (p00 - k0 * e0) + u0 * k0
    v01 = 0.5 * (((p01 - k0 * e1) + u0 * k1) + ((p10 - k1 * e0) + u1 * k0))
    v02 = 0.5 * (((p02 - k0 * e2) + u0 * k2) + ((p20 - k2 * e0) + u2 * k0))
    v03 = 0.5 * (((p03 - k0 * e3) + u0 * k3) + ((p30 - k3 * e0) + u3 * k0))
    v11 = (p11 - k1 * e1) + u1 * k1
    v12 = 0.5 * (((p12 - k1 * e2) + u1 * k2) + ((p21 - k2 * e1) + u2 * k1))
    v13 = 0.5 * (((p13 - k1 * e3) + u1 * k3) + ((p31 - k3 * e1) + u3 * k1))
    v22 = (p22 - k2 * e2) + u2 * k2
    v23 = 0.5 * (((p23 - k2 * e3) + u2 * k3) + ((p32 - k3 * e2) + u3 * k2))
    v33 = (p33 - k3 * e3) + u3 * k3
    if not five:
        return xi, [[v00, v01, v02, v03], [v01, v11, v12, v13], [v02, v12, v22, v23],
                    [v03, v13, v23, v33]], True, d2
    e4 = h0 * p04 + h1 * p14 + h2 * p24 + h3 * p34
    u4 = var * k4 - ((p40 - k4 * e0) * h0 + (p41 - k4 * e1) * h1 + (p42 - k4 * e2) * h2
                     + (p43 - k4 * e3) * h3)
    v04 = 0.5 * (((p04 - k0 * e4) + u0 * k4) + ((p40 - k4 * e0) + u4 * k0))
    v14 = 0.5 * (((p14 - k1 * e4) + u1 * k4) + ((p41 - k4 * e1) + u4 * k1))
    v24 = 0.5 * (((p24 - k2 * e4) + u2 * k4) + ((p42 - k4 * e2) + u4 * k2))
    v34 = 0.5 * (((p34 - k3 * e4) + u3 * k4) + ((p43 - k4 * e3) + u4 * k3))
    v44 = (p44 - k4 * e4) + u4 * k4
    return xi, [[v00, v01, v02, v03, v04], [v01, v11, v12, v13, v14],
                [v02, v12, v22, v23, v24], [v03, v13, v23, v33, v34],
                [v04, v14, v24, v34, v44]], True, d2


def _sym1(p: Mat) -> Mat:
    """kalman.symmetrize for one matrix."""
    return [[0.5 * (a + b) for a, b in zip(row, col, strict=True)]
            for row, col in zip(p, zip(*p, strict=True), strict=True)]


# ------------------------------------------------------------------------------ the ML fix
def _ml_terms1(obs: list[tuple[float, float, float, float]], px: float, py: float,
               r_min2: float) -> tuple[float, float, float, float, float, float, float]:
    """What mlfix.ml_fix computes at p = (px, py) from the bearings obs (θ, 1/σ², bx, by), in
    its operations and order: the information (i00, i01, i11), the gradient (g0, g1) and the
    cost c0 (weight 0 at a beacon), and the backtracking's cost k (mlfix._cost: every weight).
    One pass serves both a candidate's cost test and, once it is taken, the next step.

    With no beacon within r_min of p (every weight in), k is c0, term by term, so the pass
    leaves k out (~12% of its time on the cost bench's ring); meeting one, it starts again as
    _ml_terms_near1."""
    atan2, pi, two_pi = _atan2, _PI, _TWO_PI
    i00 = i01 = i11 = g0 = g1 = c0 = 0.0
    for z, w, bx, by in obs:
        dx, dy = px - bx, py - by
        r2 = dx * dx + dy * dy
        if not r2 > r_min2:
            return _ml_terms_near1(obs, px, py, r_min2)
        r = (z - atan2(dy, dx) + pi) % two_pi - pi  # wrap1, inlined
        hx, hy = -dy / r2, dx / r2
        whx, why = w * hx, w * hy
        i00 += whx * hx
        i01 += whx * hy
        i11 += why * hy
        g0 += whx * r
        g1 += why * r
        c0 += w * (r * r)
    return i00, i01, i11, g0, g1, c0, c0


def _ml_terms_near1(obs: list[tuple[float, float, float, float]], px: float, py: float,
                    r_min2: float) -> tuple[float, float, float, float, float, float, float]:
    """_ml_terms1 where a beacon lies within r_min of p: its weight is 0 in the information,
    the gradient and c0, not in k."""
    atan2, pi, two_pi = _atan2, _PI, _TWO_PI
    i00 = i01 = i11 = g0 = g1 = c0 = k = 0.0
    for z, wb, bx, by in obs:
        dx, dy = px - bx, py - by
        r = (z - atan2(dy, dx) + pi) % two_pi - pi  # wrap1, inlined
        r2 = dx * dx + dy * dy
        if r2 > r_min2:
            w = wb
        else:
            r2, w = 1.0, 0.0
        hx, hy = -dy / r2, dx / r2
        whx, why = w * hx, w * hy
        i00 += whx * hx
        i01 += whx * hy
        i11 += why * hy
        g0 += whx * r
        g1 += why * r
        rr = r * r
        c0 += w * rr
        k += wb * rr
    return i00, i01, i11, g0, g1, c0, k


def ml_fix1(th: Vec, have: list[int], sigma: Vec, g: Geom1, ref: tuple[float, float] | None,
            bounded: bool,
            iterations: int = 6, r_min: float = 1e-6, tol: float = 1e-13,
            weights: Vec | None = None
            ) -> tuple[float, float, tuple[float, float, float, float]] | None:
    """mlfix.ml_fix for one element, started from min_s1: (x, y, cov (c00, c01, c10, c11)) or
    None where it is not ok (fewer than two bearings, no pair, a singular information).

    Its steps and choices, each pass over the bearings done once: the pass at a candidate that
    is taken is the next step's (ml_fix computes the same numbers again there), so a step
    costs one pass, not two. With the first-that-falls backtracking and the last step where it
    is too small to matter (mlfix's doc: SETTLED), a fix on the cost bench's tracks takes 2.5–2.7
    passes (4.1–4.9 when only the cost's resolution ended it; 6 steps and 67–108 atan2 calls
    on the paper's and warehouse's before the first-that-falls). weights: 1/σ² of every beacon,
    made once by the caller (else here)."""
    f0 = min_s1(th, have, g, "inf", ref, bounded)
    if f0 is None or len(have) < 2:
        return None
    gx, gy = g.xy
    if weights is None:
        weights = [1.0 / v**2 for v in sigma]
    obs = [(th[i], weights[i], gx[i], gy[i]) for i in have]
    px, py = f0.x, f0.y
    r_min2 = r_min**2
    terms = _ml_terms1(obs, px, py, r_min2)
    fresh = True  # terms are those at (px, py)
    for _ in range(iterations):
        i00, i01, i11, g0, g1, c0, _ = terms
        v00, v01, v10, v11, _ = inv2x2_1(i00, i01, i01, i11)
        sx, sy = v00 * g0 + v01 * g1, v10 * g0 + v11 * g1
        if abs(sx) <= tol and abs(sy) <= tol:  # converged: stays put (a NaN step does not)
            break
        dec, lim = g0 * sx + g1 * sy, FLAT * c0
        if dec <= (lim if lim > SETTLED else SETTLED):  # too small to matter: whole, and last
            px, py = px + sx, py + sy
            # the information of `terms`, under 0.01 σ away, is the fix's (mlfix's doc)
            fresh = dec <= SETTLED
            break
        # backtracking: the first of the steps 1, ½, ¼, ⅛ whose cost falls (a NaN cost does
        # not)
        for f in _STEPS:
            cx, cy = px + f * sx, py + f * sy
            cand = _ml_terms1(obs, cx, cy, r_min2)
            if cand[6] < c0:
                px, py, terms = cx, cy, cand
                break
        else:  # none falls: no move, and every later step would be this one again
            break
    if fresh:
        i00, i01, i11 = terms[0], terms[1], terms[2]
    else:  # the information at the fix (no residuals needed)
        i00 = i01 = i11 = 0.0
        for _, wb, bx, by in obs:
            dx, dy = px - bx, py - by
            r2 = dx * dx + dy * dy
            if r2 > r_min2:
                w = wb
            else:
                r2, w = 1.0, 0.0
            hx, hy = -dy / r2, dx / r2
            whx = w * hx
            i00 += whx * hx
            i01 += whx * hy
            i11 += (w * hy) * hy
    c00, c01, c10, c11, det = inv2x2_1(i00, i01, i01, i11)
    scale = max(i00 * i11, 1e-300)
    if not (det > 1e-12 * scale and _isfinite(px) and _isfinite(py)):
        return None
    if not (_isfinite(c00) and _isfinite(c01) and _isfinite(c10) and _isfinite(c11)):
        return None
    return px, py, (c00, c01, c10, c11)
