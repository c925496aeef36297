"""The step generator's PIO program (firmware/board.py STEP_PROGRAM) in a cycle-accurate PIO
model (PyPI rp2040-pio-emulator): every STEP period equals the FIFO word's interval to the
cycle (1 µs at the generator's 1 MHz), DIR is set before STEP rises, the pulse is 2 µs long,
and an empty FIFO holds the next step back (an underrun) instead of making one early.
rp2040js, the emulated Pico, runs PIO instructions but not their timing (the harness adds a
timing model: host/loopback/rp2040/pico.mjs); this is the proof of the program's timing."""

from __future__ import annotations

from collections import deque

import pytest

from firmware.board import STEP_OVERHEAD, STEP_PROGRAM
from firmware.stepper import Stepper

pioemu = pytest.importorskip("pioemu")

STEP, DIR = 10, 11


def _run(words: list[int], cycles: int) -> list[tuple[int, int, int]]:
    """(rising edge clock, DIR level at it, high time) of every STEP pulse."""
    st = pioemu.State(transmit_fifo=deque(words))
    edges: list[list[int]] = []
    prev = 0
    for before, after in pioemu.emulate(
            list(STEP_PROGRAM), stop_when=lambda _op, s: s.clock > cycles, initial_state=st,
            out_base=DIR, out_count=1, set_base=STEP, set_count=1, shift_osr_right=True,
            wrap_target=0, wrap_top=len(STEP_PROGRAM) - 1):
        v = after.pin_values
        if (v >> STEP) & 1 and not (prev >> STEP) & 1:
            edges.append([before.clock, (v >> DIR) & 1, -1])
        elif not (v >> STEP) & 1 and (prev >> STEP) & 1:
            edges[-1][2] = before.clock - edges[-1][0]
        prev = v
    return [tuple(e) for e in edges]


class _Rec:
    """Collects what the Stepper queues (dir level, interval)."""

    def __init__(self) -> None:
        self.q: list[tuple[int, int]] = []

    def pulse(self, d: int, after: int) -> None:
        self.q.append((d, after))


class _Pin:
    def on(self) -> None:
        pass

    def off(self) -> None:
        pass

    def value(self, v=None):
        return 0


def _profile() -> list[tuple[int, int]]:
    """The default profile's steps: a tracking sweep of 36 steps and back (ramps, cruise,
    a reversal; ~33 000 PIO cycles: the model runs ~4 000 a second)."""
    r = _Rec()
    s = Stepper(_Pin(), _Pin(), None, 2400, 400000, 1000, pulse=r.pulse)
    for target in (36, 0):
        s.move_to(target)
        while s.step():
            pass
    return r.q


def test_every_step_period_is_its_word_to_the_cycle():
    prof = _profile()
    words = [(after - STEP_OVERHEAD) << 1 | d for d, after in prof]
    total = sum(a for _d, a in prof)
    edges = _run(words, total + 100)
    assert len(edges) == len(prof) == 72
    periods = [b[0] - a[0] for a, b in zip(edges, edges[1:], strict=False)]
    errors = [p - a for p, (_d, a) in zip(periods, prof, strict=False)]
    assert max(abs(e) for e in errors) == 0  # p99 <= 2 µs: every one is exact
    assert {p for p in periods} >= {417, 1000}  # cruise at 2400/s and the start speed
    assert [e[1] for e in edges] == [d for d, _a in prof]  # DIR of each step, set before it
    assert {e[2] for e in edges} == {2}  # 2 µs pulses


def test_an_empty_fifo_delays_the_step_never_advances_it():
    w = (417 - STEP_OVERHEAD) << 1 | 1
    st = pioemu.State(transmit_fifo=deque([w, w]))
    gen = pioemu.emulate(list(STEP_PROGRAM), stop_when=lambda _op, s: s.clock > 5000,
                         initial_state=st, out_base=DIR, out_count=1, set_base=STEP,
                         set_count=1, shift_osr_right=True, wrap_target=0, wrap_top=5)
    rises = []
    prev = 0
    for _b, after in gen:
        if after.clock == 2000:  # the refill comes late: 1166 µs after the FIFO ran dry
            after.transmit_fifo.append(w)
        v = after.pin_values
        if (v >> STEP) & 1 and not (prev >> STEP) & 1:
            rises.append(after.clock)
        prev = v
    assert rises[1] - rises[0] == 417
    assert rises[2] - rises[1] > 417 and rises[2] >= 2000  # late, by the refill's delay
