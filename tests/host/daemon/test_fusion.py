"""Estimation glue: bearings in, poses out, status ok/degraded/stale, hints, heartbeats."""

from __future__ import annotations

import math

import pytest

from host.daemon.buscore import Bearing
from host.daemon.config import load_config
from host.daemon.fusion import Fusion, estimator_options
from host.errors import ConfigError

BEACONS = [(-3.0, -3.0), (0.0, 0.0), (3.0, -3.0)]


class Collect:
    def __init__(self) -> None:
        self.poses = []
        self.bearings = []

    def pose(self, p) -> None:
        self.poses.append(p)

    def bearing(self, b) -> None:
        self.bearings.append(b)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def truth(t: float) -> tuple[float, float]:
    return 1.5 * math.cos(0.3 * t), -2 + 1.5 * math.sin(0.3 * t)


def feed(f: Fusion, clock: Clock, t0: float, t1: float, beacons=(0, 1, 2), rate=50.0):
    k = 0
    t = t0
    while t < t1:
        i = beacons[k % len(beacons)]
        x, y = truth(t)
        bx, by = BEACONS[i]
        clock.t = t + 0.002
        f.bearing(Bearing(address=i + 1, index=i, t=t, theta=math.atan2(y - by, x - bx)))
        k += 1
        t = t0 + k / (rate * len(beacons))


def make(**over):
    cfg = load_config(None, {"estimator.stale_after_s": 0.5, "estimator.max_age_s": 0.3,
                             "server.heartbeat_s": 0.2, **over})
    clock = Clock()
    sink = Collect()
    return Fusion(cfg, sink, clock), clock, sink


def test_tracks_and_reports_ok_with_pair_and_s():
    f, clock, sink = make()
    feed(f, clock, 100.0, 103.0)
    p = sink.poses[-1]
    x, y = truth(p.time)
    assert math.hypot(p.x - x, p.y - y) < 0.01
    assert p.status == "ok" and p.beacons == (1, 2, 3)
    assert p.pair is not None and set(p.pair) <= {1, 2, 3} and p.S > 0
    assert p.age == pytest.approx(0.002, abs=1e-6)
    assert [q.seq for q in sink.poses] == list(range(1, len(sink.poses) + 1))
    assert len(sink.bearings) == f.bearings  # every bearing went to the sinks too


def test_degraded_with_two_then_stale_heartbeat():
    f, clock, sink = make()
    feed(f, clock, 100.0, 102.0)
    feed(f, clock, 102.0, 104.0, beacons=(0, 1))
    p = sink.poses[-1]
    assert p.status == "degraded" and p.beacons == (1, 2)
    x, y = truth(p.time)
    assert math.hypot(p.x - x, p.y - y) < 0.02
    n = len(sink.poses)
    clock.t = p.time + 0.2
    assert f.tick() is None  # not stale yet
    clock.t = p.time + 0.35  # past max_age_s: no beacon is live, no fix is possible
    hb = f.tick()
    assert hb is not None and hb.status == "stale" and hb.reissue and hb.seq == p.seq + 1
    assert hb.x == p.x and hb.age == pytest.approx(0.35)
    clock.t += 0.1
    assert f.tick() is None  # heartbeats are heartbeat_s apart
    clock.t += 0.15
    assert f.tick() is not None
    assert len(sink.poses) == n + 2
    assert f.current().status == "stale"


def test_old_or_repeated_bearings_are_ignored():
    f, clock, sink = make()
    feed(f, clock, 100.0, 101.0)
    n = len(sink.poses)
    b = Bearing(address=1, index=0, t=100.5, theta=0.3)
    assert f.bearing(b) is None
    assert len(sink.poses) == n and f.rejected_old == 1


def test_hint_is_predicted_bearing_and_rate():
    f, clock, sink = make()
    feed(f, clock, 100.0, 103.0)
    t = sink.poses[-1].time + 0.05
    for i, (bx, by) in enumerate(BEACONS):
        a, r = f.hint(i, t)
        x, y = truth(t)
        assert abs(math.remainder(a - math.atan2(y - by, x - bx), 2 * math.pi)) < 0.01
        x2, y2 = truth(t + 1e-3)
        rate = math.remainder(math.atan2(y2 - by, x2 - bx) - math.atan2(y - by, x - bx),
                              2 * math.pi) / 1e-3
        assert r == pytest.approx(rate, abs=0.05)


def test_estimator_options_from_config_and_bad_option():
    cfg = load_config(None, {"estimator.q": 0.5,
                             "estimator.options": {"R": [[0.01, 0], [0, 0.01]]}})
    opts = estimator_options(cfg)
    assert opts["q"] == 0.5 and opts["r_fixed"] == [[0.01, 0.0], [0.0, 0.01]]
    with pytest.raises(ConfigError) as info:
        make(**{"estimator.options": {"nonsense": 1}})
    assert info.value.key == "estimator.options"


@pytest.mark.parametrize(("method", "own_q"), [("bearing-filter", 0.005), ("mins-fixed", 0.02)])
def test_unset_q_leaves_the_method_its_own_default(method: str, own_q: float):
    f, _, _ = make(**{"estimator.method": method})
    assert "q" not in estimator_options(f.cfg)
    assert f.est.q == own_q
    f, _, _ = make(**{"estimator.method": method, "estimator.q": 0.07})
    assert f.est.q == 0.07


def test_a_long_outage_restarts_the_track():
    f, clock, sink = make(**{"estimator.reset_after_s": 2.0})
    feed(f, clock, 100.0, 102.0)
    assert f.resets == 0
    feed(f, clock, 105.0, 106.0)
    assert f.resets == 1
    p = sink.poses[-1]
    x, y = truth(p.time)
    assert math.hypot(p.x - x, p.y - y) < 0.02


def test_one_live_beacon_gives_no_fresh_pose():
    f, clock, sink = make()
    feed(f, clock, 100.0, 102.0)
    feed(f, clock, 102.0, 103.0, beacons=(2,))
    late = [p for p in sink.poses if p.time > 102.0 + 0.3]  # the others' bearings are too old
    assert late == []  # bearings still go in, but no pose claims a fix from one beacon
    assert sink.poses[-1].status == "degraded"  # the last one still had two live beacons
    assert f.status(clock.t) == "stale"
    assert f.tick().status == "stale"


def test_a_bearing_from_the_future_cannot_freeze_the_poses():
    """Issue 12 #1 at the glue: one bearing ~536 s ahead (a forged or glitched time from any
    source) is dropped and counted; poses keep coming, and an ``ok`` pose is always a fresh one."""
    f, clock, sink = make()
    feed(f, clock, 100.0, 102.0)
    f.bearing(Bearing(address=2, index=1, t=clock.t + 536.0, theta=0.0))
    n = len(sink.poses)
    feed(f, clock, 102.0, 104.0)
    assert f.rejected_future == 1
    assert len(sink.poses) > n + 200
    for p in sink.poses[n:]:
        assert p.status == "ok" and abs(p.time - clock.t) < 2.1
    p = f.current()
    assert p is not None and p.status == "ok" and p.time <= clock.t
    clock.t += 1.0  # then nothing more arrives: the pose is no longer ok
    assert f.current().status == "stale"


def test_a_beacon_that_cannot_see_gets_no_hint_and_its_bearing_is_void():
    """With a site's visibility: beacon 3 (index 2) sees nothing; the others see everything.
    Its hint is withheld (the bus master then sends none: the node keeps scanning), and its
    last bearing is voided in the estimator, so the fix no longer uses it."""
    cfg = load_config(None, {"estimator.method": "ml-static", "estimator.max_age_s": 5.0})
    clock, sink = Clock(), Collect()
    f = Fusion(cfg, sink, clock, visible=lambda i, x, y: i != 2)
    feed(f, clock, 100.0, 101.0)
    assert f.est.latest_t[0, 2] > 100.0
    t = sink.poses[-1].time + 0.01
    assert f.hint(0, t) is not None and f.hint(1, t) is not None
    assert f.hint(2, t) is None
    assert f.out_of_sight == 1 and f.lost_sight == 1
    assert not math.isfinite(f.est.latest_t[0, 2])  # the estimator forgot it
    f.hint(2, t)
    assert f.lost_sight == 1  # once per loss, not per hint
    # a later bearing from it counts again (until the next loss)
    feed(f, clock, 101.0, 101.1)
    assert math.isfinite(f.est.latest_t[0, 2])
    f.lost(2)
    assert f.lost_sight == 2 and not math.isfinite(f.est.latest_t[0, 2])


def test_with_a_site_ok_means_every_beacon_that_sees_is_live():
    cfg = load_config(None, {"estimator.max_age_s": 0.3})
    clock, sink = Clock(), Collect()
    f = Fusion(cfg, sink, clock, visible=lambda i, x, y: i != 2)
    feed(f, clock, 100.0, 101.0, beacons=(0, 1))
    assert sink.poses[-1].status == "degraded"  # beacon 3 was never found out of sight yet
    f.hint(2, clock.t)  # the hint finds it cannot see: it is not expected to be live
    feed(f, clock, 101.0, 101.5, beacons=(0, 1))
    assert sink.poses[-1].status == "ok" and f.status(clock.t) == "ok"


# ---------------------------------------------------------------- one pose per POLL

def _bearings(t0: float, n: int, rate: float = 150.0) -> list[Bearing]:
    out = []
    for k in range(n):
        t = t0 + k / rate
        i = k % 3
        x, y = truth(t)
        bx, by = BEACONS[i]
        out.append(Bearing(address=i + 1, index=i, t=t, theta=math.atan2(y - by, x - bx)))
    return out


def test_cycle_mode_publishes_the_last_bearings_pose_once_per_poll():
    """publish = "cycle": the bearings of a POLL are fused as they come, and one pose goes out
    when the POLL is over -- the very pose that publish = "bearing" gives after the POLL's
    last bearing, with the seqs still counting 1, 2, 3 ... (with estimator.epochs = "bearing":
    each bearing its own epoch, as publish = "bearing" has them)."""
    fc, cc, sc = make(**{"estimator.publish": "cycle", "estimator.epochs": "bearing"})
    fb, cb, sb = make(**{"estimator.publish": "bearing"})
    assert not fc.hold and not fb.hold
    assert fc.per_cycle and not fb.per_cycle
    bs = _bearings(100.0, 300)
    last_of_cycle = []
    for k in range(0, len(bs), 3):
        fc.cycle(True)
        for b in bs[k:k + 3]:
            cc.t = cb.t = b.t + 0.002
            assert fc.bearing(b) is None  # held for the POLL's end
            pb = fb.bearing(b)
        last_of_cycle.append(pb)
        fc.cycle(False)
    want = [p for p in last_of_cycle if p is not None]
    assert len(want) > 90
    assert len(sc.poses) == len(want)
    assert [p.seq for p in sc.poses] == list(range(1, len(want) + 1))
    for got, ref in zip(sc.poses, want, strict=True):
        assert (got.time, got.x, got.y, got.vx, got.vy) == (ref.time, ref.x, ref.y, ref.vx,
                                                             ref.vy)
        assert got.cov == ref.cov and got.pair == ref.pair and got.S == ref.S
        assert got.status == ref.status and got.beacons == ref.beacons
        assert got.age == pytest.approx(0.002, abs=1e-9)
    assert len(sb.poses) > 2.5 * len(sc.poses)  # what the cycle saves the sinks
    assert fc.superseded == 2 * len(last_of_cycle)  # 3 estimates a POLL, 1 published
    assert len(sc.bearings) == len(bs)  # every bearing still reaches the sinks


class _Counting:
    """An estimator that counts its epochs (its _flush calls)."""

    def __init__(self, est) -> None:
        self.flushes = 0
        inner = est._flush

        def flush(t):
            self.flushes += 1
            inner(t)
        est._flush = flush


@pytest.mark.parametrize("method", ["mins-fixed", "ml-static", "bearing-filter"])
def test_one_epoch_per_poll_is_the_estimators_epoch_of_the_polls_bearings(method):
    """estimator.epochs = "cycle" (the default with publish = "cycle"): a POLL's bearings are
    one epoch, fused once when the POLL is over at the newest bearing's time -- the pose an
    estimator with hold gives when it is asked once after them. A bearing filter updates on
    every bearing either way (the pose of publish = cycle with per-bearing epochs)."""
    from host.daemon.fusion import build_estimator

    fc, cc, sc = make(**{"estimator.method": method})
    assert fc.hold and fc.cfg.estimator.epochs == "cycle"
    ref_cfg = load_config(None, {"estimator.stale_after_s": 0.5, "estimator.max_age_s": 0.3,
                                 "estimator.method": method})
    ref = build_estimator(ref_cfg)
    ref.hold = True
    epochs = _Counting(fc.est) if method != "bearing-filter" else None
    bs = _bearings(100.0, 300)
    theta = [0.0]
    cycles = 0
    for k in range(0, len(bs), 3):
        fc.cycle(True)
        for b in bs[k:k + 3]:
            cc.t = b.t + 0.002
            assert fc.bearing(b) is None
            theta[0] = b.theta
            ref.observe(b.t, b.index, theta)
        p = fc.cycle(False)
        cycles += 1
        want = ref.estimate(bs[min(k + 2, len(bs) - 1)].t).floats()
        if p is None:
            assert not want.valid or k < 6
            continue
        assert (p.x, p.y, p.vx, p.vy) == tuple(want.x)
        assert p.time == bs[min(k + 2, len(bs) - 1)].t
    assert len(sc.poses) > cycles - 5
    if epochs is not None:
        assert epochs.flushes == cycles  # one epoch per POLL, not one per bearing
    assert fc.superseded == 2 * cycles


def test_cycle_mode_outside_a_poll_and_across_two_buses():
    f, clock, sink = make(**{"estimator.publish": "cycle"})
    feed(f, clock, 100.0, 101.0)  # no POLL under way (v1 nodes): a pose per bearing
    n = len(sink.poses)
    assert n > 100
    b1, b2, b3 = _bearings(101.0, 3)
    clock.t = 101.1
    f.cycle(True)   # bus 0's POLL
    f.bearing(b1)
    f.cycle(True)   # bus 1's POLL, overlapping
    f.bearing(b2)
    assert len(sink.poses) == n
    f.cycle(False)  # the first to end publishes what is waiting
    assert len(sink.poses) == n + 1 and sink.poses[-1].time == b2.t
    f.bearing(b3)
    assert len(sink.poses) == n + 1  # bus 1's POLL is still under way
    assert f.tick() is None and len(sink.poses) == n + 1  # the heartbeat leaves it waiting
    p = f.cycle(False)
    assert p is sink.poses[-1] and p.time == b3.t and len(sink.poses) == n + 2
    assert f.cycle(False) is None and f._cycles == 0  # an unmatched end is harmless
    assert len(sink.poses) == n + 2  # and repeats nothing


def test_a_reset_drops_the_estimate_waiting_for_the_polls_end():
    f, clock, sink = make(**{"estimator.publish": "cycle"})
    feed(f, clock, 100.0, 101.0)
    n = len(sink.poses)
    f.cycle(True)
    b = _bearings(101.0, 1)[0]
    clock.t = b.t + 0.002
    f.bearing(b)
    f.reset()
    assert f.cycle(False) is None and len(sink.poses) == n
