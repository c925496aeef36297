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
