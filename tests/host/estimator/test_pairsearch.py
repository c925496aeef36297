"""The range-bounded min-S pair search (host/estimator/pairsearch.py) against the full search,
and Estimator.lost (a beacon that lost sight gives no bearing to any fix)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from host.estimator import make_estimator
from host.estimator.calibration import pair_average_fix
from host.estimator.geometry import bearings_to, pair_geometry
from host.estimator.mlfix import min_s_fix, ml_fix
from host.estimator.pairsearch import K_AVG, bounded_min_s
from host.scene import DEFAULT_PATH, PAPER_BEACONS, parse_path
from host.site import WAREHOUSE, load_site


def _sorted(pair: np.ndarray) -> np.ndarray:
    return np.sort(pair, axis=-1)


@pytest.mark.parametrize("k0", [2, 3])
def test_paper_geometry_same_pair_as_full_search_every_epoch(k0: int) -> None:
    """Along the paper study's circle (which crosses every pair's baseline), with 1° noise
    and the previous epoch's fix as the reference, the bounded search started from only k0
    beacons picks the full search's pair at every one of 600 epochs x 20 trials."""
    b = np.array(PAPER_BEACONS)
    g = pair_geometry(b)
    path = parse_path(DEFAULT_PATH)
    t = np.linspace(0.0, path.lap_time(0.5), 600)
    truth = path.position(t, 0.5)
    rng = np.random.default_rng(0)
    th = bearings_to(truth, b)[:, None, :] + math.radians(1.0) * rng.standard_normal((600, 20, 3))
    ref = None
    for k in range(600):
        full = min_s_fix(th[k], b, geom=g, search="full")
        bnd = bounded_min_s(th[k], g, "inf", ref, k0=k0)
        assert (_sorted(full[1]) == _sorted(bnd[1])).all()
        assert np.array_equal(full[2], bnd[2])
        assert np.allclose(full[0], bnd[0], rtol=0, atol=1e-12)
        ref = bnd[0]


@pytest.mark.parametrize("norm", ["inf", "fro"])
def test_random_32_beacon_sites_within_one_percent_of_min_s(norm: str) -> None:
    """2000 random sites of 32 beacons (uniform on a 30 x 30 floor, a random 40% of them seeing
    the robot), noisy bearings, a reference 0.3 units off the truth: S of the bounded search's
    pair is within 1% of the full search's min S everywhere and equal in at least 99%."""
    rng = np.random.default_rng(7)
    ratios, same = [], 0
    for _ in range(250):
        b = rng.uniform(0.0, 30.0, (32, 2))
        g = pair_geometry(b)
        p = rng.uniform(3.0, 27.0, (8, 2))
        th = bearings_to(p, b) + math.radians(1.0) * rng.standard_normal((8, 32))
        th = np.where(rng.random((8, 32)) < 0.4, th, np.nan)
        ref = p + 0.3 * rng.standard_normal((8, 2))
        full = min_s_fix(th, b, norm, geom=g, search="full")
        bnd = min_s_fix(th, b, norm, geom=g, search="bounded", ref=ref)
        ok = np.isfinite(full[2])
        assert (np.isfinite(bnd[2]) == ok).all()
        ratios.extend((bnd[2][ok] / full[2][ok]).tolist())
        same += int(np.isclose(bnd[2][ok], full[2][ok], rtol=1e-12).sum())
    ratios = np.array(ratios)
    assert ratios.min() >= 1.0 - 1e-12  # never below the true minimum (it is one of the pairs)
    assert ratios.max() <= 1.01
    assert same >= 0.99 * len(ratios)


def test_no_reference_and_every_beacon_seeing() -> None:
    """No reference (a track's first fix) and all 32 beacons with bearings: the rough first
    round, then the bound; still the full search's S within 1%."""
    rng = np.random.default_rng(11)
    for _ in range(40):
        b = rng.uniform(0.0, 30.0, (32, 2))
        g = pair_geometry(b)
        p = rng.uniform(3.0, 27.0, (5, 2))
        th = bearings_to(p, b) + math.radians(0.5) * rng.standard_normal((5, 32))
        full = min_s_fix(th, b, geom=g, search="full")
        bnd = min_s_fix(th, b, geom=g, search="bounded")
        assert (bnd[2] <= 1.01 * full[2]).all()


def test_average_over_visible_beacons_is_the_full_average() -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        b = rng.uniform(0.0, 30.0, (32, 2))
        g = pair_geometry(b)
        p = rng.uniform(3.0, 27.0, (6, 2))
        th = bearings_to(p, b) + 0.01 * rng.standard_normal((6, 32))
        keep = rng.random((6, 32)) < 0.3
        keep &= np.cumsum(keep, axis=1) <= K_AVG  # no more than K_AVG have bearings
        th = np.where(keep, th, np.nan)
        f1, j1, ok1 = pair_average_fix(th, b, geom=g, search="full")
        f2, j2, ok2 = pair_average_fix(th, b, geom=g, search="bounded", ref=p)
        assert (ok1 == ok2).all()
        assert np.allclose(f1, f2, atol=1e-12) and np.allclose(j1, j2, atol=1e-12)


def test_estimators_bounded_and_full_agree_on_the_warehouse() -> None:
    """mins-variable with the bounded search and with the full one, fed the same bearings of
    the beacons that see the robot along 30 s of the warehouse route: the same pairs."""
    site = load_site(WAREHOUSE)
    b = site.positions
    route = parse_path(site.path)
    rng = np.random.default_rng(2)
    ests = {s: make_estimator("mins-variable", b, math.radians(1.0), batch=4, search=s)
            for s in ("full", "bounded")}
    for k in range(300):
        t = k / 10.0
        pos = route.position(t, 1.0)
        vis = site.visible(pos)
        th = bearings_to(pos, b)
        for i in np.flatnonzero(vis):
            z = th[i] + math.radians(1.0) * rng.standard_normal(4)
            for e in ests.values():
                e.observe(t, int(i), z)
        for i in np.flatnonzero(~vis):
            for e in ests.values():
                e.lost(int(i))
        a, c = ests["full"].estimate(t), ests["bounded"].estimate(t)
        assert (_sorted(a.pair) == _sorted(c.pair)).all()
        assert np.allclose(a.x, c.x, atol=1e-9)


def test_lost_beacon_bearing_is_never_used_again() -> None:
    b = np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 10.0]])
    p = np.array([5.0, 3.0])
    th = bearings_to(p, b)
    est = make_estimator("ml-static", b, math.radians(1.0), batch=2)
    for i in range(3):
        est.observe(0.0, i, [th[i], th[i]])
    est.estimate(0.0)
    est.lost(2, mask=[True, False])  # element 0 is told beacon 2 lost sight, element 1 not
    moved = np.array([5.5, 3.0])
    th2 = bearings_to(moved, b)
    for i in (0, 1):
        est.observe(0.1, i, [th2[i], th2[i]])
    e = est.estimate(0.1)
    two, _, _ = ml_fix(np.array([[th2[0], th2[1], np.nan]]), b, np.full(3, 0.01))
    assert np.allclose(e.x[0, :2], two[0], atol=1e-9)  # from beacons 0 and 1 alone: exact
    assert np.allclose(e.x[0, :2], moved, atol=1e-9)
    assert not np.allclose(e.x[1, :2], moved, atol=1e-3)  # the stale bearing pulled it off
    with pytest.raises(IndexError):
        est.lost(3)
