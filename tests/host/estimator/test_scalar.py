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
    else:
        site = load_site(WAREHOUSE)
        beacons = site.positions
        path, speed = parse_path(site.path), float(site.speed or 1.0)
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


@pytest.mark.parametrize("layout", ["paper", "warehouse"])
@pytest.mark.parametrize("method", METHODS)
def test_batch_one_floats_match_numpy(method: str, layout: str) -> None:
    beacons, ev = _events(layout, 400, seed=7)
    fast = make_estimator(method, beacons, SIG, batch=1)
    slow = make_estimator(method, beacons, SIG, batch=1, scalar=False)
    assert isinstance(fast, (PairKF1, MLStatic1, BearingEKF1))
    assert not isinstance(slow, (PairKF1, MLStatic1, BearingEKF1))
    a, b = _play(fast, ev), _play(slow, ev)
    assert len(a) == len(b) == 400
    for k, (ea, eb) in enumerate(zip(a, b, strict=True)):
        _same(ea, eb, f"{method} on {layout}, epoch {k}")
    valid = sum(bool(e.valid[0]) for e in b)
    assert valid > 200, f"only {valid} valid epochs: the comparison would prove little"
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
