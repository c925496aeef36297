"""firmware.board.StepGen (the PIO step generator's Python side) against a stand-in rp2 module
whose state machine pulls words as fast as they come: the words are the intervals and DIR
levels, and a caller that never syncs (homing pulses one step at a time) is not cut off after
a FIFO's worth of steps (on the emulated Pico every beacon's homing stopped after 8 steps)."""

from __future__ import annotations

from firmware.board import STEP_OVERHEAD, StepGen


class _SM:
    def __init__(self, *_a, **_k) -> None:
        self.words: list[int] = []
        self.level = 0  # the stand-in state machine has pulled everything

    def put(self, w: int) -> None:
        self.words.append(w)

    def tx_fifo(self) -> int:
        return self.level

    def active(self, _on: int) -> None:
        pass


class _PIO:
    OUT_LOW = 0
    SHIFT_RIGHT = 1
    JOIN_TX = 2


class _RP2:
    PIO = _PIO
    StateMachine = _SM

    @staticmethod
    def asm_pio(**_kw):
        return lambda f: f


def _gen() -> tuple[StepGen, list[int]]:
    t = [0]

    def ticks() -> int:
        t[0] += 1250
        return t[0]

    g = StepGen(_RP2, None, None, ticks)
    return g, t


def test_homing_pulses_without_sync_are_not_dropped():
    g, _ = _gen()
    for _ in range(40):
        g.pulse(1, 1000)  # homing: no sync() between pulses
    assert g.overflows == 0 and len(g.sm.words) == 40
    assert g.steps_done() == 40 and g.steps_pending() == 0


def test_words_carry_the_interval_and_dir_and_a_full_fifo_drops_and_counts():
    g, _ = _gen()
    g.pulse(1, 417)
    g.pulse(0, 1000)
    assert g.sm.words == [(417 - STEP_OVERHEAD) << 1 | 1, (1000 - STEP_OVERHEAD) << 1]
    g.sm.level = 8  # the state machine stalls: its FIFO really is full
    g.sync()
    for _ in range(8):
        g.pulse(1, 417)
    g.sm.level = 8
    assert g.step_room() == 0
    g.pulse(1, 417)
    assert g.overflows >= 1
