"""Node clock mapping: wrap, drift, round-trip bounds, reset on a jump."""

from __future__ import annotations

import random

import pytest

from host.daemon.clock import HostClock, NodeClock

WRAP = 1 << 30


def simulate(clock: NodeClock, *, offset_s: float, ppm: float, start_us: int, seconds: float,
             rate: float = 50.0, seed: int = 0):
    """Round trips of a node whose counter runs (1 + ppm) fast; returns max mapping error."""
    rng = random.Random(seed)
    worst = 0.0
    n = int(seconds * rate)
    for k in range(n):
        host_true = 1000.0 + k / rate  # when the node read its counter
        node_us = int(start_us + (host_true - 1000.0) * 1e6 * (1 + ppm * 1e-6)) % WRAP
        lo = host_true - rng.uniform(0.0, 0.002)  # request finished this much earlier
        hi = host_true + rng.expovariate(1 / 0.0005)  # reply delay, sometimes long
        got = clock.observe(node_us, lo, hi)
        if k > n // 2:
            worst = max(worst, abs(got - host_true))
    return worst


def test_maps_within_a_fraction_of_a_millisecond_with_drift_and_wrap():
    c = NodeClock()
    start = WRAP - 5_000_000  # wraps after 5 s
    worst = simulate(c, offset_s=0, ppm=80.0, start_us=start, seconds=40.0)
    assert worst < 0.0005
    assert -c.skew * 1e6 == pytest.approx(80.0, abs=15.0)  # host s per node s, minus one
    assert c.resets == 0


def test_lobe_time_before_now_across_the_wrap():
    c = NodeClock()
    h = c.observe(100, 10.0, 10.0)
    assert c.to_host(h, 100, WRAP - 900) == pytest.approx(10.0 - 1000e-6)


def test_a_jump_resets_the_model():
    c = NodeClock()
    for k in range(100):
        c.observe(k * 20_000, 5.0 + k * 0.02, 5.0 + k * 0.02 + 1e-4)
    assert c.resets == 0
    got = c.observe(123, 7.0, 7.0001)  # the counter restarted (reboot)
    assert c.resets == 1
    assert got == pytest.approx(7.00005, abs=1e-4)


async def test_host_clock_round_trips_the_loop_time():
    hc = HostClock()  # on the running loop's time()
    t = hc.now()
    assert hc.from_mono(hc.to_mono(t)) == pytest.approx(t)
    assert hc.now() >= t
