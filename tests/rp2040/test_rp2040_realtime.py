"""Issue 13 on the real MicroPython rp2 port (the emulated Pico), where CPython cannot show it:
the viper loops of `make firmware`'s -march=armv6m build load and agree with the plain ones,
and the PIO step generator, assembled by MicroPython's rp2.asm_pio and fed through
firmware.board.StepGen, makes STEP edges exactly at the queued intervals (the harness's PIO
timing model) while Python is busy elsewhere. Short: one board, a fraction of a second."""

from __future__ import annotations

import pytest

from host.loopback.rp2040 import measure as M
from host.loopback.rp2040.repl import raw_finish, raw_start
from tests.rp2040.grace import make_bare, stopped_in_grace

INTERVALS = (1000, 745, 620, 542, 488, 447, 417, 417, 417, 417, 417, 417, 488, 620, 1000)

_CODE = """
import time
import node_config as cfg
from firmware.board import Board
from protocol import cobs as K, crc16 as C
buf = bytearray(range(1, 58))
e1 = bytearray(70)
m1 = K.encode_into(buf, 0, 57, e1)
d1 = bytearray(70)
n1 = K.decode_into(e1, 0, m1, d1)
e2 = bytearray(70)
m2 = K.encode_into_py(buf, 0, 57, e2)
print('@@native', C._native is not None, K._nencode is not None,
      C.crc16(buf, 0, 57, 0xFFFF) == C.crc16_py(buf, 0, 57, 0xFFFF) == 0x%04X,
      m1 == m2 and e1 == e2, n1 == 57 and d1[:57] == buf)
b = Board(**getattr(cfg, 'BOARD', {}))
b.en.value(0)
t0 = time.ticks_us()
k = 0
while k < len(IV):
    while k < len(IV) and b.step_room():  # top the FIFO up, as the sweeper does
        b.pulse(1, IV[k])
        k += 1
    x = 0
    for _ in range(40):  # Python busy between refills (~250 us a pass here)
        x += 1
while b.steps_pending():
    pass
time.sleep_ms(2)
print('@@steps', b.steps_done(), b.stepgen.overflows, time.ticks_diff(time.ticks_us(), t0))
b.bus_release()
"""


@pytest.fixture(scope="module")
def board():
    for eng in stopped_in_grace(record=True):
        make_bare(eng, 1)  # the script's Board is the only one
        yield eng


def _run(eng) -> tuple[list[str], list[list]]:
    from protocol.crc16 import crc16

    code = _CODE.replace("IV", repr(INTERVALS)) % crc16(bytes(range(1, 58)))
    n0 = len(eng.events)
    out = raw_start(eng, 1, code, eng.t + 20_000_000)
    text = raw_finish(eng, 1, out, eng.t + 20_000_000)
    return text.splitlines(), eng.events[n0:]


# (Once a strict xfail: a period 221 us off. The loop above refilled one step per pass, and
# a pass (a bytecode busy loop of 40 iterations, step_room, pulse) takes ~600 emulated us
# here, longer than a 417 us step: the FIFO ran dry and the PIO waited for Python. The
# sweeper tops the FIFO up to 8 steps each pass; so does this loop now.)
def test_native_loops_load_and_agree_and_pio_steps_keep_their_intervals(board):
    lines, ev = _run(board)
    nat = next(x for x in lines if x.startswith("@@native")).split()[1:]
    assert nat == ["True"] * 5, f"native loaded (crc, cobs), crc, encode, decode: {nat}"
    steps = next(x for x in lines if x.startswith("@@steps")).split()[1:]
    assert int(steps[0]) == len(INTERVALS) and int(steps[1]) == 0, steps
    st = M.step_times(ev, 0)
    assert len(st) == len(INTERVALS)
    periods = [b[0] - a[0] for a, b in zip(st, st[1:], strict=False)]
    err = [abs(p - iv) for p, iv in zip(periods, INTERVALS, strict=False)]
    print(f"PIO step periods on the emulated Pico: {[round(p, 3) for p in periods]}")
    assert max(err) <= 0.01, f"a period was {max(err):.3f} us off its word"
    assert [p for _t, p in st] == list(range(1, len(INTERVALS) + 1))  # DIR high: forward
