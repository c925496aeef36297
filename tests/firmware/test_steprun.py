"""firmware.steprun.run_steps, the refill's batch of steps, is ``room`` calls of Stepper.step
through a generator's pulse (StepQueue.push, the PIO word), and retire_pulled the sync's
StepQueue.retire_n: the same profile state, queue state, ring and FIFO words after every
refill of a random sequence of moves, stops, late passes, retirements, reconfigurations and
the clock's wrap; and the boards' ``queue`` (the
Pico's StepGen against a stand-in rp2, SimBoard's generator) give what their ``pulse`` does.
Its viper twin (firmware.faststep) is held to it on the emulated Pico:
tests/rp2040/test_rp2040_steprun.py."""

from __future__ import annotations

import random

import pytest

from firmware.board import STEP_OVERHEAD
from firmware.stepgen import StepQueue
from firmware.stepper import Stepper
from firmware.steprun import retire_pulled, run_steps
from protocol.ticks import TICKS_MASK


class _Pin:
    def on(self) -> None:
        pass

    def off(self) -> None:
        pass

    def value(self, v: int | None = None) -> None:
        pass


def _word(dir_level: int, after_us: int) -> int:
    x = after_us - STEP_OVERHEAD
    return ((x if x > 0 else 0) << 1) | dir_level


class _Pair:
    """The same motion twice: through Stepper.step + pulse, and through run_steps."""

    def __init__(self, rng: random.Random, depth: int = 8) -> None:
        inv = rng.random() < 0.5
        prof = (2400, 400000, 1000)
        self.now = rng.choice((0, TICKS_MASK - 20_000, rng.randrange(TICKS_MASK)))
        self.qa, self.qb = StepQueue(depth), StepQueue(depth)
        self.wa: list[int] = []
        self.wb: list[int] = []

        def pulse(dir_level: int, after_us: int) -> None:
            self.qa.push(self.now, dir_level, after_us)
            self.wa.append(_word(dir_level, after_us))

        self.a = Stepper(_Pin(), _Pin(), None, *prof, dir_invert=inv, pulse=pulse)
        self.b = Stepper(_Pin(), _Pin(), None, *prof, dir_invert=inv, pulse=lambda d, t: None)

    def refill(self) -> int:
        room = self.qa.depth - self.qa.n
        ref = 0
        while ref < room and self.a.step() != 0:
            ref += 1
        got = run_steps(self.b.s, self.b.table, self.qb.s, self.qb.ring, room, self.now,
                        self.wb.append)
        assert got == ref
        return got

    def check(self) -> None:
        assert list(self.a.s) == list(self.b.s)
        assert list(self.qa.s) == list(self.qb.s)
        assert list(self.qa.ring) == list(self.qb.ring)
        assert self.wa == self.wb


@pytest.mark.parametrize("seed", range(6))
def test_run_steps_is_room_calls_of_step_on_random_sequences(seed: int) -> None:
    rng = random.Random(seed)
    p = _Pair(rng)
    steps = 0
    for _ in range(4000):
        r = rng.random()
        if r < 0.12:
            t = p.a.pos + rng.randint(-120, 120)
            p.a.move_to(t)
            p.b.move_to(t)
        elif r < 0.16:
            p.a.stop_here()
            p.b.stop_here()
        elif r < 0.19:
            gap = rng.randint(300, 3000)  # a late pass: the level the gap corresponds to
            p.a.match_interval(gap)
            p.b.match_interval(gap)
        elif r < 0.21 and p.a.at_rest():
            prof = rng.choice(((2400, 400000, 1000), (1200, 50000, 400), (3000, 10**6, 3000)))
            p.a.configure(*prof)
            p.b.configure(*prof)
        elif r < 0.6:
            k = rng.randint(0, p.qa.n)
            if k:  # retire_pulled is retire_n and the count of taken steps
                p.qa.retire_n(k)
                p.qa.taken = (p.qa.taken + k) & TICKS_MASK
            assert retire_pulled(p.qb.s, p.qb.ring, p.qb.n - k) == p.qa.n
            p.now = (p.now + rng.randint(0, 3000)) & TICKS_MASK
            if rng.random() < 0.05:  # the generator sat idle for a while
                p.now = (p.now + rng.randint(10_000, 3_000_000)) & TICKS_MASK
            p.qa.expire(p.now)
            p.qb.expire(p.now)
        else:
            steps += p.refill()
        p.check()
    assert steps > 2000  # the sequences did move


def test_a_batch_stops_at_rest_and_at_the_queue_s_room() -> None:
    rng = random.Random(9)
    p = _Pair(rng)
    p.a.move_to(3)
    p.b.move_to(3)
    assert p.refill() == 3  # three steps, then at rest: no fourth
    p.check()
    assert p.b.at_rest() and p.b.pos == 3
    q = p.qb
    assert run_steps(p.b.s, p.b.table, q.s, q.ring, 5, p.now, None) == 0
    p.b.move_to(100)
    assert run_steps(p.b.s, p.b.table, q.s, q.ring, 20, p.now, None) == 8 - 3  # the room


def test_the_pico_stepgen_queue_puts_the_words_pulse_would() -> None:
    from tests.firmware.test_board_stepgen import _gen

    ga, _ = _gen()
    gb, _ = _gen()
    for g in (ga, gb):
        g.sm.level = 8  # the stand-in state machine pulls nothing: words stay queued
    a = Stepper(_Pin(), _Pin(), None, pulse=ga.pulse)
    b = Stepper(_Pin(), _Pin(), None, pulse=gb.pulse)
    a.move_to(-40)
    b.move_to(-40)
    for _ in range(10):
        room = 8 - ga.q.n
        n = 0
        while n < room and a.step():
            n += 1
        assert gb.queue(b.s, b.table, 8 - gb.q.n) == n
        assert ga.sm.words == gb.sm.words and list(a.s) == list(b.s)
        for g in (ga, gb):
            g.sm.level = 0
            g.sync()
            g.sm.level = 8
    assert a.pos == -40 and a.at_rest()


def test_simboard_queue_takes_a_due_step_at_once_as_pulse_does() -> None:
    from firmware.simboard import SimBoard

    ba, bb = SimBoard(), SimBoard()
    a = Stepper(ba.step, ba.dir, ba.en, pulse=ba.pulse)
    b = Stepper(bb.step, bb.dir, bb.en, pulse=bb.pulse)
    for st in (a, b):
        st.enable(True)
        st.move_to(30)
    for t in range(0, 40_000, 700):
        ba.now_us = bb.now_us = t
        room_a = 8 - ba.stepgen.sync()
        while room_a > 0 and a.step():
            room_a -= 1
        bb.stepgen.queue(b.s, b.table, 8 - bb.stepgen.sync())
        assert (ba.rotor, ba.stepgen.taken, list(ba.stepgen.q.s)) == \
            (bb.rotor, bb.stepgen.taken, list(bb.stepgen.q.s))
    assert bb.rotor - SimBoard().rotor == 30  # every step taken, at its edge
