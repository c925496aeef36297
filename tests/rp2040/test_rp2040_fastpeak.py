"""The detector's per-sample path in machine code (firmware.fastpeak, viper) on the real rp2
port: it loads from `make firmware`'s -march=armv6m build and a detector using it ends every
sweep of a random sequence (lobes of every height, noise, ambient edges inside the triplet,
rails, missed slots, an overflowing sweep, a dropped one) in exactly the state of one running
the plain add/add3 (results, statistics, samples, runs). tests/firmware/test_viper_twins.py
checks the same source's logic on CPython. One board, a few emulated seconds."""

from __future__ import annotations

import pytest

from host.loopback.rp2040.repl import raw_finish, raw_start
from tests.rp2040.grace import stopped_in_grace

_CODE = """
import random
from firmware.peak import F_MISS, PeakDetector
import firmware.peak as P
print('@@loaded', P._add_slot_native is not None)
random.seed(11)
ST = ('n', 'overflow', 'last_end', 'spikes', 'saturated_samples', 'amb_samples',
      'disturbed', 'disturbed_total', 'missed', 'base16', 'mad16', 'jmad16', 'thr',
      'jthr', '_jref4', '_nruns', '_good', '_imax', '_vmax', 'found', 'centre_q8', 't',
      'amp', 'width', 'flags', 'steer_q8', 'clipped')
def snap(d):
    return ([getattr(d, k) for k in ST], list(d.val[:d.n]), list(d.tim[:d.n]),
            bytes(d.flg[:d.n]), list(d._rs), list(d._re), list(d._rp), bytes(d._rmul))
def noise():
    return random.randint(-4, 4) + random.randint(-4, 4)
LOBE = (0, 1, 6, 22, 59, 100, 100, 59, 22, 6, 1, 0)  # ~ a beam 2.7 samples wide, % of peak
a = PeakDetector(80)
b = PeakDetector(80)
a._native = None
bad = 0
fasts = 0
t = 1000
for sw in range(40):
    n = (18, 36, 60, 90)[random.randint(0, 3)]
    kind = random.randint(0, 2)
    amp = (0, 40, 300, 3000)[random.randint(0, 3)]
    c = random.randint(0, n - 12)
    amb = random.randint(5, 300)
    a.begin()
    b.begin()
    fasts += 1 if b._fast else 0
    for i in range(n):
        lobe = amp * LOBE[i - c] // 100 if c <= i < c + 12 else 0
        o1 = amb + noise()
        o2 = amb + noise()
        if kind and random.randint(0, 99) < 8:
            o2 += random.randint(20, 400) * (1 if random.randint(0, 1) else -1)
        on = amb + lobe + noise()
        v = [min(4095, max(0, x)) for x in (o1, on, o2)]
        if kind == 2 and random.randint(0, 99) < 3:
            v[random.randint(0, 2)] = 4095 if random.randint(0, 1) else 0
        miss = random.randint(1, 2) if random.randint(0, 99) < 10 else 0
        t = (t + 834 * (1 + miss)) & 0x3FFFFFFF
        for _ in range(miss):
            a.add(0, t, F_MISS)
        a.add3(v[0], v[1], v[2], t)
        b.add_slot(v[0], v[1], v[2], t, miss)
        if b.count() != a.n:
            bad += 1
    if random.randint(0, 9) == 0:
        continue
    if a.finish(0) != b.finish(0) or snap(a) != snap(b):
        bad += 1
        if bad == 1:
            print('@@first', sw, snap(a)[0], snap(b)[0])
print('@@peak', bad, fasts)
"""


@pytest.fixture(scope="module")
def board():
    yield from stopped_in_grace(record=False)


def test_viper_slot_path_ends_every_sweep_as_the_plain_one(board):
    out = raw_start(board, 1, _CODE, board.t + 120_000_000)
    lines = raw_finish(board, 1, out, board.t + 120_000_000).splitlines()
    got = {x.split()[0]: x.split()[1:] for x in lines if x.startswith("@@")}
    assert got["@@loaded"] == ["True"], "firmware.fastpeak did not load on the rp2 port"
    bad, fasts = (int(v) for v in got["@@peak"])
    assert bad == 0, f"the viper and plain detectors differ: {lines}"
    assert fasts >= 30  # every sweep after the priming one took the machine code
