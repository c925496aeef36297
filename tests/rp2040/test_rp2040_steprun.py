"""The refill's batch of steps in machine code (firmware.faststep, viper) on the real rp2 port:
it loads from `make firmware`'s -march=armv6m build, leaves the same profile state, queue and
FIFO words as the plain loop (firmware.steprun.run_steps, which tests/firmware/test_steprun.py
holds to Stepper.step) over a random sequence of moves, stops, late passes and retirements,
and the words it writes into the state machine's TX FIFO register make the STEP edges of the
profile exactly (periods, DIR, positions: the harness's PIO timing model). One board, a few
emulated seconds."""

from __future__ import annotations

import pytest

from firmware.stepper import Stepper
from host.loopback.rp2040 import measure as M
from host.loopback.rp2040.repl import raw_finish, raw_start
from tests.rp2040.grace import stopped_in_grace

MOVES = (60, 25, 90)  # targets in turn: forward, a reversal, forward again
PROFILE = (2400, 400000, 1000)

_CODE = """
import time, random, uctypes
from array import array
import node_config as cfg
from firmware.board import Board
from firmware.stepgen import StepQueue
from firmware.stepper import Stepper
from firmware import steprun as R
class P:
    def on(self): pass
    def off(self): pass
    def value(self, v=None): pass
def noop(a, b):
    pass
print('@@loaded', R.run_steps_native is not None)
random.seed(7)
p = P()
a = Stepper(p, p, None, *PROF, dir_invert=True, pulse=noop)
b = Stepper(p, p, None, *PROF, dir_invert=True, pulse=noop)
qa = StepQueue(8)
qb = StepQueue(8)
wa = array('i', [0])
wb = array('i', [0])
def put(w):
    wa[0] = w
txf = uctypes.addressof(wb)
lv = array('i', [0])
lva = uctypes.addressof(lv)
now = 0x3FFFFFFF - 50000
bad = 0
steps = 0
for it in range(1500):
    r = random.randint(0, 99)
    if r < 12:
        t = a.pos + random.randint(-120, 120)
        a.move_to(t)
        b.move_to(t)
    elif r < 16:
        a.stop_here()
        b.stop_here()
    elif r < 19:
        g = random.randint(300, 3000)
        a.match_interval(g)
        b.match_interval(g)
    elif r < 60:
        lvl = random.randint(0, qa.n)  # the FIFO's level: the steps before it were pulled
        lv[0] = (lvl << 8) | 0x7F0F5  # the TX field of state machine 1, others' fields
        if R.retire_pulled(qa.s, qa.ring, lvl) != R.retire_pulled_native(qb.s, qb.ring,
                                                                          lva, 8):
            bad += 1
        now = (now + random.randint(0, 3000)) & 0x3FFFFFFF
        qa.expire(now)
        qb.expire(now)
    else:
        room = 8 - qa.n
        ka = R.run_steps(a.s, a.table, qa.s, qa.ring, room, now, put)
        kb = R.run_steps_native(b.s, b.table, qb.s, qb.ring, room, now, txf)
        steps += ka
        if ka != kb or (ka and wa[0] != wb[0]):
            bad += 1
    if list(a.s) != list(b.s) or list(qa.s) != list(qb.s) or list(qa.ring) != list(qb.ring):
        bad += 1
    if bad == 1:
        print('@@first', it, list(a.s), list(b.s), list(qa.s), list(qb.s))
        bad += 1
print('@@twin', bad, steps)
bd = Board(**getattr(cfg, 'BOARD', {}))
bd.en.value(0)
g = bd.stepgen
st = Stepper(p, p, None, *PROF, pulse=g.pulse)
n = 0
for tgt in MOVES:
    st.move_to(tgt)
    while not st.at_rest():
        n += g.queue(st.s, st.table, 8 - g.sync())
        x = 0
        for _ in range(30):  # Python busy between refills
            x += 1
while g.sync():
    pass
time.sleep_ms(3)
print('@@pio', n, g.steps_done(), g.overflows, st.pos)
bd.bus_release()
"""


@pytest.fixture(scope="module")
def board():
    yield from stopped_in_grace(record=True)


class _Pin:
    def on(self) -> None:
        pass

    def off(self) -> None:
        pass

    def value(self, v: int | None = None) -> None:
        pass


def _reference() -> tuple[list[int], list[int]]:
    """The profile's intervals and positions, from Stepper.step on CPython."""
    iv: list[int] = []
    st = Stepper(_Pin(), _Pin(), None, *PROFILE, pulse=lambda d, t: iv.append(t))
    pos = []
    for tgt in MOVES:
        st.move_to(tgt)
        while st.step():
            pos.append(st.pos)
    return iv, pos


def test_viper_batch_equals_the_plain_loop_and_drives_the_pio(board):
    code = _CODE.replace("PROF", repr(PROFILE)).replace("MOVES", repr(MOVES))
    n0 = len(board.events)
    out = raw_start(board, 1, code, board.t + 60_000_000)
    lines = raw_finish(board, 1, out, board.t + 60_000_000).splitlines()
    ev = board.events[n0:]
    got = {x.split()[0]: x.split()[1:] for x in lines if x.startswith("@@")}
    assert got["@@loaded"] == ["True"], "firmware.faststep did not load on the rp2 port"
    bad, steps = (int(v) for v in got["@@twin"])
    assert bad == 0, f"viper and plain batches differ: {lines}"
    assert steps > 500
    iv, pos = _reference()
    n, done, overflows, end = (int(v) for v in got["@@pio"])
    assert (n, done, overflows, end) == (len(iv), len(iv), 0, MOVES[-1])
    st = M.step_times(ev, 0)
    assert [p for _t, p in st] == pos  # every edge, DIR as the profile's
    periods = [b[0] - a[0] for a, b in zip(st, st[1:], strict=False)]
    err = [abs(p - i) for p, i in zip(periods, iv, strict=False)]
    print(f"batch steps on the emulated Pico: {len(st)} edges, worst period error "
          f"{max(err):.3f} µs")
    assert max(err) <= 0.01, f"a period was {max(err):.3f} µs off its word"
