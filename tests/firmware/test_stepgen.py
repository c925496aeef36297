"""firmware.stepgen.StepQueue: the predicted STEP edge times of the queued steps (the PIO's
and SimBoard's generator): back to back when queued in time, at once when the generator is
idle, across the clock's wrap, and a free time remembered across the wrap is forgotten."""

from __future__ import annotations

import random

from firmware.stepgen import StepQueue
from protocol.ticks import TICKS_MASK


def test_edges_follow_the_intervals_and_an_idle_generator_steps_at_once():
    q = StepQueue(8)
    assert q.push(1000, 1, 417) == 1000  # idle: the edge is the push
    assert q.push(1100, 1, 417) == 1417  # queued: the previous step's interval runs out first
    assert q.push(1200, 0, 1000) == 1834
    q.retire_n(3)
    assert q.n == 0 and q.last_edge == 1834
    q.expire(5000)  # long past the last step's interval
    assert q.push(5000, 1, 417) == 5000


def test_across_the_wrap_and_a_stale_free_time_is_forgotten():
    q = StepQueue(8)
    t = TICKS_MASK - 200
    assert q.push(t, 1, 417) == t
    assert q.push(t + 1, 1, 417) == (t + 417) & TICKS_MASK
    q.retire_n(2)
    q.expire(1000)
    # the very first push after a restart must not read free_at=0 as "ahead"
    fresh = StepQueue(8)
    assert fresh.push(TICKS_MASK - 1_500_000, 1, 417) == TICKS_MASK - 1_500_000


def test_retire_n_is_k_retires():
    rng = random.Random(4)
    q1, q2 = StepQueue(8), StepQueue(8)
    t = 0
    for _ in range(3000):
        for _ in range(rng.randint(0, 8 - q1.n)):
            t += rng.randint(0, 300)
            a = rng.randint(100, 1000)
            q1.push(t, 1, a)
            q2.push(t, 1, a)
        k = rng.randint(0, q1.n)
        for _ in range(k):
            q1.retire()
        if k:
            q2.retire_n(k)
        assert (q1.head, q1.n, q1.last_edge) == (q2.head, q2.n, q2.last_edge)
