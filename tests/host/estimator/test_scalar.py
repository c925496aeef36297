"""The batch-1 float path (host.estimator.single) gives the numpy path's estimates, to 1e-9.

Every method, on the paper's triangle and the 32-beacon warehouse (with its visibility: beacons
that lose sight are reported lost), over hundreds of epochs of asynchronous round-robin bearings
with noise, dropouts, a kidnapped robot and a long blind spell; and against a batch of several
elements, each element on its own.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from host.estimator import make_estimator
from host.estimator.single import BearingEKF1, MLStatic1, PairKF1
from host.scene import DEFAULT_PATH, DEFAULT_SPEED, PAPER_BEACONS, parse_path
from host.site import WAREHOUSE, load_site

METHODS = ("mins-fixed", "mins-variable", "avg-fixed", "avg-variable", "ekf-angle",
           "ml-static", "bearing-filter")
SIG = math.radians(1.0)
TOL = 1e-9


def _events(layout: str, epochs: int, seed: int, rate: float = 50.0):
    """(beacons, events): events are ("obs", t, i, theta) / ("lost", i) / ("est", t)."""
    rng = np.random.default_rng(seed)
    if layout == "paper":
        beacons = np.array(PAPER_BEACONS, dtype=float)
        path, speed, site = parse_path(DEFAULT_PATH), DEFAULT_SPEED, None
    else:  # "warehouse" with its walls and fields of view, "open": every beacon sees
        site = load_site(WAREHOUSE)
        beacons = site.positions
        path, speed = parse_path(site.path), float(site.speed or 1.0)
        if layout == "open":
            site = None
    n = len(beacons)
    ev: list[tuple] = []
    t, k, vis_prev = 0.0, 0, np.zeros(n, dtype=bool)
    start = 0.37 * path.lap_time(speed)
    jump = np.zeros(2)
    while sum(e[0] == "est" for e in ev) < epochs:
        if abs(t - 3.0) < 1e-9 or (3.0 < t < 3.0 + 1.0 / rate):
            jump = np.array([0.7, -0.5])  # kidnapped: the robot is carried off its path
        pos = path.position(start + t, speed) + jump
        vis = site.visible(pos) if site is not None else np.ones(n, dtype=bool)
        if 5.0 < t < 6.5 and layout == "paper":
            vis = np.array([True, False, False])  # a long spell with one beacon
        for i in np.flatnonzero(vis_prev & ~vis):
            ev.append(("lost", int(i)))
        vis_prev = vis
        seen = np.flatnonzero(vis)
        if len(seen) == 0:
            t += 1.0 / rate
            continue
        if rng.random() < 0.15 and len(seen) >= 2:
            # a synchronous epoch: every seeing beacon at one time
            for i in seen:
                d = pos - beacons[i]
                ev.append(("obs", t, int(i), math.atan2(d[1], d[0]) + SIG * rng.standard_normal()))
        else:
            i = int(seen[k % len(seen)])
            k += 1
            d = pos - beacons[i]
            th = math.atan2(d[1], d[0]) + SIG * rng.standard_normal()
            if rng.random() < 0.03:
                th = math.nan  # a reading without a bearing
            if rng.random() < 0.02:
                th += 0.5  # an outlier
            ev.append(("obs", t, i, th))
        ev.append(("est", t + (0.01 if rng.random() < 0.2 else 0.0)))
        t += 1.0 / (rate * len(seen))
    return beacons, ev


def _play(est, ev) -> list:
    out = []
    for e in ev:
        if e[0] == "obs":
            est.observe(e[1], e[2], np.array([e[3]]))
        elif e[0] == "lost":
            est.lost(e[1])
        else:
            out.append(est.estimate(e[1]))
    return out


def _same(a, b, where: str) -> None:
    assert a.t == b.t
    assert bool(a.valid[0]) == bool(b.valid[0]), where
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=TOL, err_msg=where)
    scale = max(1.0, float(np.abs(b.P).max()))
    np.testing.assert_allclose(a.P, b.P, rtol=0, atol=TOL * scale, err_msg=where)
    assert a.pair.tolist() == b.pair.tolist(), where
    np.testing.assert_allclose(a.S, b.S, rtol=1e-9, atol=TOL, err_msg=where)


@pytest.mark.parametrize("layout", ["paper", "warehouse", "open"])
@pytest.mark.parametrize("method", METHODS)
def test_batch_one_floats_match_numpy(method: str, layout: str) -> None:
    """Also "open": 32 beacons all with bearings, so the bounded search widens past K0."""
    beacons, ev = _events(layout, 400 if layout != "open" else 150, seed=7)
    fast = make_estimator(method, beacons, SIG, batch=1)
    slow = make_estimator(method, beacons, SIG, batch=1, scalar=False)
    assert isinstance(fast, (PairKF1, MLStatic1, BearingEKF1))
    assert not isinstance(slow, (PairKF1, MLStatic1, BearingEKF1))
    a, b = _play(fast, ev), _play(slow, ev)
    assert len(a) == len(b) == len(ev and [e for e in ev if e[0] == "est"])
    for k, (ea, eb) in enumerate(zip(a, b, strict=True)):
        _same(ea, eb, f"{method} on {layout}, epoch {k}")
    valid = sum(bool(e.valid[0]) for e in b)
    assert valid > len(b) // 2, f"only {valid} valid epochs: the comparison would prove little"
    np.testing.assert_array_equal(fast.latest_t, slow.latest_t)
    np.testing.assert_allclose(fast.x, slow.x, rtol=0, atol=TOL)
    assert fast.init.tolist() == slow.init.tolist()


@pytest.mark.parametrize("method", ["mins-variable", "avg-fixed", "bearing-filter", "ml-static"])
def test_batch_one_floats_match_each_element_of_a_batch(method: str) -> None:
    """Three tracks in one numpy batch; each alone through the float path gives the same."""
    runs = [_events("warehouse", 200, seed=s) for s in (1, 2, 3)]
    beacons = runs[0][0]
    # one event stream with each element's bearing in its own slot: run the same schedule
    # (seed 1's), the bearings of each seed's noise draw
    sched = runs[0][1]
    rng = np.random.default_rng(11)
    noise = rng.standard_normal((len(sched), 3)) * SIG
    batch = make_estimator(method, beacons, SIG, batch=3, scalar=False)
    singles = [make_estimator(method, beacons, SIG, batch=1) for _ in range(3)]
    for k, e in enumerate(sched):
        if e[0] == "obs":
            th = e[3] + noise[k]
            batch.observe(e[1], e[2], th)
            for j, s in enumerate(singles):
                s.observe(e[1], e[2], th[j:j + 1])
        elif e[0] == "lost":
            batch.lost(e[1])
            for s in singles:
                s.lost(e[1])
        else:
            eb = batch.estimate(e[1])
            for j, s in enumerate(singles):
                es = s.estimate(e[1])
                assert bool(es.valid[0]) == bool(eb.valid[j])
                np.testing.assert_allclose(es.x[0], eb.x[j], rtol=0, atol=TOL)
                np.testing.assert_allclose(es.P[0], eb.P[j], rtol=0,
                                           atol=TOL * max(1.0, float(np.abs(eb.P[j]).max())))
                assert es.pair[0].tolist() == eb.pair[j].tolist()


def test_batch_one_bad_input_is_refused_as_by_numpy() -> None:
    est = make_estimator("mins-fixed", np.array(PAPER_BEACONS, float), SIG)
    with pytest.raises(IndexError, match="out of range"):
        est.observe(0.0, 3, np.array([0.1]))
    with pytest.raises(ValueError, match="finite"):
        est.observe(math.inf, 0, np.array([0.1]))
    with pytest.raises(ValueError, match="shape"):
        est.observe(0.0, 0, np.array([0.1, 0.2]))
    with pytest.raises(IndexError, match="out of range"):
        est.lost(-1)
    e = est.estimate(0.0)
    assert not e.valid[0] and e.S[0] == -1.0 and e.pair.tolist() == [[-1, -1]]
    with pytest.raises(ValueError):
        e.x[0, 0] = 1.0  # read-only, as the numpy path's


_LINE = np.array([[float(x), 0.0] for x in range(16)]
                 + [[float(x), 9.0 if x % 2 else -9.0] for x in range(0, 32, 2)])


def _on_the_line(estimators, epochs: int = 150, nudge: bool = False):
    """The robot moves along a line of 16 beacons (their pairs near-singular from there), with
    16 more far off it; bearings round-robin. Yields each epoch's estimates (and the robot's
    position); with nudge the second estimator gets every bearing 1 ulp up."""
    rng = np.random.default_rng(5)
    for k in range(epochs):
        t = k * 0.01
        pos = np.array([2.0 + 0.03 * k, 0.05 + 0.05 * math.sin(0.05 * k)])
        i = k % len(_LINE)
        d = pos - _LINE[i]
        th = math.atan2(d[1], d[0]) + SIG * rng.standard_normal()
        for j, est in enumerate(estimators):
            est.observe(t, i, np.array([np.nextafter(th, 9.0) if nudge and j else th]))
        yield [est.estimate(t) for est in estimators], pos


def test_batch_one_floats_match_numpy_where_the_search_widens() -> None:
    """The bounded search must widen past its first 8 beacons here: ml-static's starting pair
    (the bounded min-S search, widening included) and its fix agree to 1e-9 every epoch."""
    fast = make_estimator("ml-static", _LINE, SIG, batch=1)
    slow = make_estimator("ml-static", _LINE, SIG, batch=1, scalar=False)
    pairs = make_estimator("mins-fixed", _LINE, SIG, batch=1, scalar=False)
    far = 0
    for k, ((a, b, c), pos) in enumerate(_on_the_line([fast, slow, pairs])):
        _same(a, b, f"ml-static, epoch {k}")
        near8 = set(np.argsort(np.hypot(*(_LINE - pos).T))[:8].tolist())
        far += bool(c.valid[0]) and not set(c.pair[0].tolist()) <= near8
    assert far > 20, f"a pair beyond the nearest 8 beacons won in only {far} epochs"


def test_where_rounding_decides_the_floats_part_no_more_than_numpy_from_itself() -> None:
    """On the line the pair KF is ill-conditioned (S in the hundreds): the two paths' rounding
    differences grow to ~1e-4 there. The numpy path parts as far from itself when every bearing
    moves by 1 ulp, so this is the geometry's doing, not the float path's; the test holds the
    float path within 2x of that."""
    def worst(nudge: bool, scalar: bool) -> float:
        ests = [make_estimator("mins-variable", _LINE, SIG, batch=1, scalar=scalar),
                make_estimator("mins-variable", _LINE, SIG, batch=1, scalar=False)]
        return max(float(np.abs(a.x - b.x).max()) for (a, b), _ in _on_the_line(ests, nudge=nudge))
    ulp = worst(nudge=True, scalar=False)
    floats = worst(nudge=False, scalar=True)
    assert ulp > 1e-6  # the geometry is as ill-conditioned as claimed
    assert floats <= 2.0 * ulp, (floats, ulp)




def test_pair_search_without_ranking_breaks_an_exact_tie_as_the_ranked_one() -> None:
    """With every beacon in the first round the bounded search skips ranking them; where two
    pairs have exactly equal S (made equal here on purpose: the same constants, the same
    bearings) the pair the nearest-first ranking visits first must still win."""
    from host.estimator.scalar import Geom1, _best1, _nearest_first1

    p01 = (0, 1, 0.0, 0.0, 10.0, 0.0, 1e-6)
    p02 = (0, 2, 0.0, 0.0, 5.0, 0.3, 1e-6)
    p12 = (1, 2, 0.0, 0.0, 5.0, 0.3, 1e-6)  # pair (0, 2)'s twin
    g = Geom1(3, (p01, p02, p12), ((-1, 0, 1), (0, -1, 2), (1, 2, -1)),
              ((10.0, 0.0), (0.0, 0.0), (4.0, 4.0)))
    th, have = [1.2, 1.2, 2.5], [0, 1, 2]
    for ref, winner in (((0.5, 0.2), (1, 2)), ((9.0, 0.5), (0, 2))):
        ranked = _best1(th, g, False, [i for _, i in _nearest_first1(have, g, ref)])
        fast = _best1(th, g, False, have, ranked_from=ref)
        assert ranked is not None and fast is not None
        assert (ranked.i, ranked.j) == (fast.i, fast.j) == winner
        assert ranked.s == fast.s and (ranked.x, ranked.y) == (fast.x, fast.y)
    plain = _best1(th, g, False, have)  # index order: the tie would go to (0, 2)
    assert plain is not None and (plain.i, plain.j) == (0, 2)


def test_the_numpy_pass_over_all_pairs_picks_what_the_loop_over_them_picks() -> None:
    """The pair searches take their wider rounds from one numpy pass (_svec1: S without
    trigonometry per pair) and let _best1 decide among the near-equal: every round (the first
    8, 16, all beacons of a ranking) must give _best1's own pair, S and fix, bit for bit. Random
    layouts and rings of 9–32 beacons, with noise-free bearings from the ring's centre (exact
    ties between symmetric pairs that rounding splits), missing bearings, both norms."""
    from host.estimator.geometry import pair_geometry
    from host.estimator.scalar import _best1, _pick1, _svec1, geom1

    rng = np.random.default_rng(11)
    rounds = ties = 0
    for trial in range(400):
        n = int(rng.choice([9, 12, 17, 24, 32]))
        ring = trial % 2 == 1
        if ring:
            a = 2 * math.pi * np.arange(n) / n
            beacons = np.stack([5 * np.cos(a), 5 * np.sin(a)], axis=1)
        else:
            beacons = rng.uniform(-10, 10, (n, 2))
        g = geom1(pair_geometry(beacons))
        robot = np.zeros(2) if ring and trial % 4 == 1 else rng.uniform(-4, 4, 2)
        sig = float(rng.choice([0.0, 1e-3, 0.02, 0.3]))
        th = [math.atan2(robot[1] - by, robot[0] - bx) + sig * rng.standard_normal()
              for bx, by in beacons]
        if rng.random() < 0.3:
            for i in rng.choice(n, n // 3, replace=False):
                th[int(i)] = math.nan
        order = [i for i in rng.permutation(n).tolist() if th[i] == th[i]]
        for fro in (False, True):
            sv = _svec1(th, g, fro, order)
            for k in sorted({min(8, len(order)), min(16, len(order)), len(order)}):
                want = _best1(th, g, fro, order[:k])
                got = _pick1(th, g, fro, order, sv, k)
                assert (want is None) == (got is None), (trial, fro, k)
                if want is not None:
                    assert (got.i, got.j, got.s, got.x, got.y) == (want.i, want.j, want.s,
                                                                   want.x, want.y), (trial, k)
                    head = sv[:k * (k - 1) // 2]
                    ties += int(np.sum(head <= head.min() * (1 + 1e-12) ** 2)) > 1
                rounds += 1
    assert rounds > 1500
    assert ties > 20, f"only {ties} rounds had an exact tie to break"


# ---------------------------------------------------------------- the ring's numpy passes
def _ring(n: int = 32) -> np.ndarray:
    """The cost bench's ring (host.sim.bench._cost_scene("ring")): every beacon sees."""
    a = 2 * math.pi * np.arange(n) / n
    return np.stack([5.0 * np.cos(a), -2.0 + 5.0 * np.sin(a)], axis=1)


def _ring_events(epochs: int, seed: int):
    """The robot on the ring's circle, round-robin bearings of all 32 (noise, some outliers,
    some missing, a few synchronous epochs) and estimates: _events' shape."""
    beacons = _ring()
    path = parse_path("circle:0,-2,2")
    rng = np.random.default_rng(seed)
    ev: list[tuple] = []
    t, k = 0.0, 0
    while sum(e[0] == "est" for e in ev) < epochs:
        pos = path.position(0.37 * path.lap_time(DEFAULT_SPEED) + t, DEFAULT_SPEED)
        seen = range(len(beacons)) if rng.random() < 0.05 else [k % len(beacons)]
        k += 1
        for i in seen:
            d = pos - beacons[i]
            th = math.atan2(d[1], d[0]) + SIG * rng.standard_normal()
            if rng.random() < 0.02:
                th = math.nan
            if rng.random() < 0.02:
                th += 0.3
            ev.append(("obs", t, int(i), th))
        if rng.random() < 0.01:
            ev.append(("lost", int(rng.integers(len(beacons)))))
        ev.append(("est", t))
        t += 1.0 / (50.0 * len(beacons))
    return beacons, ev


def _plain(monkeypatch: pytest.MonkeyPatch) -> None:
    """The float path with its per-beacon and per-pair loops in plain Python, as before the
    numpy passes and shortcuts: every round of the pair search by _best1's loop over its
    pairs (no _svec1), the late bearings through _aligned1's map, _fresh1's loop, the ML pass
    that sums k itself."""
    from host.estimator import scalar, single

    def best_of_round(th, g, fro, order, sv, k):
        return scalar._best1(th, g, fro, order[:k])

    def fresh_loop(self, t):
        lim = t - self.opts.max_age
        have = [i for i in self._have if self._lat_t[i] >= lim]
        th = self._nan.copy()
        for i in have:
            th[i] = self._lat[i]
        return th, have

    def shifted_by_map(self, th, have):
        self._late_ref = self._aligned1(th, have) or {}
        return bool(self._late_ref)

    monkeypatch.setattr(scalar, "_SVEC_MIN", 10**9)
    monkeypatch.setattr(scalar, "_svec1", lambda th, g, fro, order: None)
    monkeypatch.setattr(scalar, "_pick1", best_of_round)
    monkeypatch.setattr(scalar, "_ml_terms1", scalar._ml_terms_near1)
    monkeypatch.setattr(single._Single, "_fresh1", fresh_loop)
    monkeypatch.setattr(single.PairKF1, "_shifted1", shifted_by_map)
    monkeypatch.setattr(single.PairKF1, "_lag1",
                        lambda self, n: self._late_ref.get(n, single._NO_LAG))


def _floats(est, ev) -> list[str]:
    """Every estimate of the run as the daemon reads it, in repr (so -0.0 is not 0.0)."""
    out = []
    for e in ev:
        if e[0] == "obs":
            est.observe(e[1], e[2], np.array([e[3]]))
        elif e[0] == "lost":
            est.lost(e[1])
        else:
            out.append(repr(est.estimate(e[1]).floats()))
    return out


@pytest.mark.parametrize("layout", ["ring", "open", "line"])
@pytest.mark.parametrize("method", ["mins-fixed", "mins-variable", "avg-variable", "ml-static",
                                    "bearing-filter"])
def test_the_numpy_passes_give_the_plain_loops_estimates_bit_for_bit(
        method: str, layout: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Where 17 or more beacons have bearings the float path takes the pair search's rounds
    from one numpy pass (_wide1: _svec1, reduceat, _pick1), the min-S pair's lag terms for
    its two beacons alone, and an ML pass without k: each estimate must be the plain loops'
    (_plain), every float equal. The ring of the cost bench (all 32 see: the bound never
    cuts), the open warehouse (it cuts at 8 or 16) and the line (near-singular pairs)."""
    if layout == "ring":
        beacons, ev = _ring_events(300, seed=3)
    elif layout == "open":
        beacons, ev = _events("open", 300, seed=4)
    else:
        beacons, ev = _LINE, []
        rng = np.random.default_rng(6)
        for k in range(300):
            t = k * 0.002
            pos = np.array([2.0 + 0.006 * k, 0.05 + 0.05 * math.sin(0.01 * k)])
            d = pos - beacons[k % len(beacons)]
            ev += [("obs", t, k % len(beacons), math.atan2(d[1], d[0])
                    + SIG * rng.standard_normal()), ("est", t)]
    fast = _floats(make_estimator(method, beacons, SIG, batch=1), ev)
    with monkeypatch.context() as m:
        _plain(m)
        plain = _floats(make_estimator(method, beacons, SIG, batch=1), ev)
    assert len(fast) == len(plain) == 300
    for k, (a, b) in enumerate(zip(fast, plain, strict=True)):
        assert a == b, f"{method} on the {layout}, epoch {k}"
    valid = sum(s.startswith("EstimateFloats(valid=True") for s in fast)
    assert valid > 200, f"only {valid} valid epochs: the comparison would prove little"


def _svec_before(th, g, fro, order):
    """_svec1 as it was (session 8): constants by slot, an errstate always, np.where."""
    from host.estimator.geometry import R_MIN_REL
    from host.estimator.scalar import _colex1

    b = np.array(g.beacons, dtype=float).reshape(-1, 2)
    idx = np.array(order, dtype=np.intp)
    ia, ib = _colex1(len(order))
    d = b[idx[ib]] - b[idx[ia]]
    dx, dy = d[:, 0].copy(), d[:, 1].copy()
    rs0 = R_MIN_REL * np.sqrt(dx * dx + dy * dy)
    t = np.array(th)[idx]
    s, c = np.sin(t), np.cos(t)
    sa, sb, ca, cb = s[ia], s[ib], c[ia], c[ib]
    sab = ca * sb - sa * cb
    ta = sb * dx - cb * dy
    tb = sa * dx - ca * dy
    s2 = sab * sab
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ta2, tb2 = ta * ta, tb * tb
        if fro:
            num = ta2 + tb2
        else:
            c2, n2 = c * c, s * s
            num = (np.maximum(ta2 * c2[ib], tb2 * c2[ia])
                   + np.maximum(ta2 * n2[ib], tb2 * n2[ia]))
        sv = num / (s2 * s2)
        ok = np.minimum(ta * sab, tb * sab) > rs0 * s2
    return np.where(ok, sv, math.inf)


def test_the_numpy_pass_is_the_one_before_bit_for_bit() -> None:
    """_svec1 computes each pair's S² as it did before its gathers by beacon, its products in
    place and its errstate only near s⁴ = 0: every element equal (inf where singular). Random
    layouts and rings, missing bearings, both norms, and rays exactly parallel (beacons in
    line with the robot: s_ab = 0, the errstate's branch)."""
    import warnings

    from host.estimator.geometry import pair_geometry
    from host.estimator.scalar import _svec1, geom1

    rng = np.random.default_rng(12)
    parallel = 0
    for trial in range(300):
        n = int(rng.choice([9, 17, 24, 32]))
        if trial % 3 == 0:
            beacons = _ring(n)
        else:
            beacons = rng.uniform(-10, 10, (n, 2))
        robot = rng.uniform(-4, 4, 2)
        if trial % 5 == 0:  # two more beacons on one ray from the robot: equal bearings
            u = rng.normal(size=2)
            beacons[:2] = robot + np.outer([2.0, 4.0], u / np.linalg.norm(u))
        g = geom1(pair_geometry(beacons))
        th = [math.atan2(robot[1] - by, robot[0] - bx) + (0 if trial % 5 == 0 and i < 2 else
                                                          0.02 * rng.standard_normal())
              for i, (bx, by) in enumerate(beacons)]
        if trial % 5 == 0:
            th[1] = th[0]
        if rng.random() < 0.3:
            for i in rng.choice(np.arange(2, n), n // 3, replace=False):
                th[int(i)] = math.nan
        order = [i for i in rng.permutation(n).tolist() if th[i] == th[i]]
        for fro in (False, True):
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # the new pass must not warn where the old hid it
                got = _svec1(th, g, fro, order)
            want = _svec_before(th, g, fro, order)
            assert got.tobytes() == want.tobytes(), (trial, fro)
            parallel += bool(th[0] == th[1] and 0 in order and 1 in order)
    assert parallel > 20


def test_the_ml_pass_without_k_is_the_pass_with_it_bit_for_bit() -> None:
    """_ml_terms1 leaves k out where no beacon lies within r_min (k is c0 then, term by term)
    and hands over to _ml_terms_near1 (the pass as it was) where one does."""
    from host.estimator.scalar import _ml_terms1, _ml_terms_near1

    rng = np.random.default_rng(13)
    near = 0
    for trial in range(500):
        n = int(rng.integers(2, 33))
        b = rng.uniform(-8, 8, (n, 2))
        obs = [(float(rng.uniform(-4, 4)), float(rng.uniform(1, 1e5)), float(x), float(y))
               for x, y in b]
        px, py = (float(v) for v in rng.uniform(-8, 8, 2))
        if trial % 7 == 0:  # on a beacon
            px, py = obs[int(rng.integers(n))][2:]
            near += 1
        got, want = _ml_terms1(obs, px, py, 1e-12), _ml_terms_near1(obs, px, py, 1e-12)
        assert repr(got) == repr(want), trial
    assert near > 50


def test_the_wide_rounds_end_where_the_plain_rounds_end(monkeypatch: pytest.MonkeyPatch) -> None:
    """_wide1 (17 or more beacons with bearings) takes its rounds' least S from one reduceat
    over _svec1 and ranks by key: each search must end at the round pairsearch's plain
    rounds end at (_nearest_first1's ranking, _best1 per round, the bound on its S) and give
    that round's pair bit for bit. Random layouts, rings and lines of 17–32 beacons (a quarter
    with 3 bearings missing), the reference a little off the robot, both norms; every ending
    (8, 16, all) is met."""
    from host.estimator import scalar
    from host.estimator.geometry import pair_geometry
    from host.estimator.pairsearch import K0, MARGIN

    ends: dict[int, int] = {}
    picked: list[int] = []
    pick = scalar._pick1

    def recording(th, g, fro, order, sv, k):
        picked.append(k)
        return pick(th, g, fro, order, sv, k)

    monkeypatch.setattr(scalar, "_pick1", recording)
    rng = np.random.default_rng(14)
    for trial in range(240):
        n = int(rng.choice([17, 24, 32]))
        kind = trial % 3
        if kind == 0:
            beacons = _ring(n) * rng.uniform(0.5, 3.0)
        elif kind == 1:
            beacons = rng.uniform(-12, 12, (n, 2))
        else:  # a line: the pairs near it near-singular, the best often far down the ranking
            beacons = np.array([[float(x), 0.0] for x in range(n // 2)]
                               + [[float(x), 9.0 if x % 2 else -9.0]
                                  for x in range(0, 2 * (n - n // 2), 2)])
        g = scalar.geom1(pair_geometry(beacons))
        robot = rng.uniform(-3, 3, 2) if kind != 2 else np.array([rng.uniform(1, 5), 0.05])
        th = [math.atan2(robot[1] - by, robot[0] - bx) + SIG * rng.standard_normal()
              for bx, by in beacons]
        have = list(range(n))
        if trial % 4 == 3:  # some without a bearing
            for i in rng.choice(n, 3, replace=False).tolist():
                th[i] = math.nan
                have.remove(i)
        ref = (float(robot[0] + 0.05 * rng.standard_normal()),
               float(robot[1] + 0.05 * rng.standard_normal()))
        for fro in (False, True):
            ranked = scalar._nearest_first1(have, g, ref)
            order = [i for _, i in ranked]
            k = min(K0, n)
            want = scalar._best1(th, g, fro, order[:k])
            while k < n and k < len(ranked):
                if want is not None and want.s <= MARGIN * ranked[k][0]:
                    break
                k = min(2 * k, n)
                want = scalar._best1(th, g, fro, order[:k])
            picked.clear()
            got = scalar._wide1(th, have, g, fro, ref)
            k = min(k, len(have))  # (the plain path asks _pick1 for no more slots than it has)
            assert picked == [k], (trial, fro, picked, k)
            ends[k] = ends.get(k, 0) + 1
            assert (got is None) == (want is None), (trial, fro)
            if want is not None:
                assert (got.i, got.j, got.s, got.x, got.y, got.jac) == (
                    want.i, want.j, want.s, want.x, want.y, want.jac), (trial, fro)
    assert ends.get(8, 0) > 20 and ends.get(16, 0) > 20 and sum(
        v for k, v in ends.items() if k > 16) > 20, ends
