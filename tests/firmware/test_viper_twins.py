"""The viper modules' source (firmware.fastpeak, faststep, fastpack; protocol.fastloops) run on
CPython with stand-ins for viper's typed pointers (ptr8/ptr16/ptr32: unsigned reads of 8/16
bits, the buffer's own integers written back) equals the plain paths they replace: the
detector's add/add3 per slot over random sweeps (lobes, noise, ambient jumps, rails, missed
slots, an overflow, a dropped sweep), steprun's batch and sync over random step sequences, the
reply packers and the POLL path (fastpack: poll_take over well-formed and broken POLLs,
bearing2) and a frame's end (fastloops: the table CRC, frame_end) against their plain twins.
This checks the code's logic; the compiled machine code is held to the same plain paths on the
emulated Pico (tests/rp2040/test_rp2040_fastpeak.py, test_rp2040_steprun.py,
test_rp2040_fastpack.py)."""

from __future__ import annotations

import math
import random
import sys
import types
from array import array
from pathlib import Path

import pytest

import firmware.peak as peak_mod
from firmware.peak import PeakDetector
from firmware.stepgen import StepQueue
from firmware.stepper import Stepper
from firmware.steprun import retire_pulled, run_steps
from protocol.ticks import TICKS_MASK

ROOT = Path(__file__).resolve().parents[2]


class _Ptr:
    """A viper pointer into a buffer: reads the element's low ``bits`` unsigned (ptr32: as
    viper's signed int), writes the value's low bits in the buffer's own integer type."""

    def __init__(self, buf, bits: int) -> None:
        self.b = buf
        self.bits = bits
        self.signed = isinstance(buf, array) and buf.typecode in "bhil"

    def _wrap(self, v: int, signed: bool) -> int:
        v &= (1 << self.bits) - 1
        if signed and v >= 1 << (self.bits - 1):
            v -= 1 << self.bits
        return v

    def __getitem__(self, i: int) -> int:
        return self._wrap(self.b[i], self.bits == 32)

    def __setitem__(self, i: int, v: int) -> None:
        self.b[i] = self._wrap(v, self.signed)


class _Reg:
    """ptr32(address): a hardware register; keeps what was written."""

    def __init__(self) -> None:
        self.words: list[int] = []

    def __setitem__(self, i: int, v: int) -> None:
        self.words.append(v)


_REGS: dict[int, _Reg] = {}


def _ptr(bits: int):
    def make(x):
        if isinstance(x, int):
            return _REGS.setdefault(x, _Reg())
        return _Ptr(x, bits)
    return make


def _load_viper(rel: str) -> dict:
    """Execute a viper module's source as Python, its pointers the stand-ins above."""
    mp = types.ModuleType("micropython")
    mp.viper = lambda f: f
    mp.const = lambda x: x
    saved = sys.modules.get("micropython")
    sys.modules["micropython"] = mp
    try:
        ns = {"ptr8": _ptr(8), "ptr16": _ptr(16), "ptr32": _ptr(32), "__name__": rel}
        exec(compile((ROOT / rel).read_text(), rel, "exec"), ns)  # noqa: S102
    finally:
        if saved is None:
            del sys.modules["micropython"]
        else:
            sys.modules["micropython"] = saved
    return ns


FASTPEAK = _load_viper("firmware/fastpeak.py")
FASTSTEP = _load_viper("firmware/faststep.py")

_STATE = ("n", "overflow", "last_end", "spikes", "saturated_samples", "amb_samples",
          "disturbed", "disturbed_total", "missed", "base16", "mad16", "jmad16", "thr",
          "jthr", "_jref4", "_nruns", "_good", "_imax", "_vmax", "found", "centre_q8", "t",
          "amp", "width", "flags", "steer_q8", "clipped")


def _snapshot(d: PeakDetector) -> tuple:
    return (tuple(getattr(d, k) for k in _STATE), list(d.val[:d.n]), list(d.tim[:d.n]),
            bytes(d.flg[:d.n]), list(d._rs), list(d._re), list(d._rp), bytes(d._rmul))


def _slots(rng: random.Random, n: int, kind: int):
    """A sweep's slots: (off1, on, off2, missed) — a lobe, noise, PWM-like jumps, rails."""
    c = rng.uniform(5, n - 5)
    amp = rng.choice((0.0, 40.0, 300.0, 3000.0))
    amb = rng.uniform(5, 300)
    for i in range(n):
        lobe = amp * math.exp(-((i - c) ** 2) / (2 * 2.7 ** 2))
        o1 = amb + rng.gauss(0, 3)
        o2 = amb + rng.gauss(0, 3)
        if kind and rng.random() < 0.08:  # an ambient edge inside the triplet
            o2 += rng.choice((-1, 1)) * rng.uniform(20, 400)
        on = amb + lobe + rng.gauss(0, 3)
        vals = [max(0, min(4095, int(round(v)))) for v in (o1, on, o2)]
        if kind == 2 and rng.random() < 0.03:
            vals[rng.randrange(3)] = rng.choice((0, 4095))  # a rail
        miss = rng.choice((0, 0, 0, 1, 2)) if rng.random() < 0.3 else 0
        yield vals[0], vals[1], vals[2], miss


@pytest.mark.parametrize("seed", range(4))
def test_fastpeak_source_equals_the_detector_s_plain_path(seed: int) -> None:
    rng = random.Random(seed)
    plain = PeakDetector(120)
    fast = PeakDetector(120)
    fast._native = FASTPEAK["add_slot"]  # the viper source, on the pointer stand-ins
    plain.sat_level = fast.sat_level = rng.choice((4087, 3700))
    fasts = 0
    t = rng.randrange(TICKS_MASK)
    for sweep in range(60):
        n = rng.choice((18, 36, 60, 130))  # 130: past the capacity (an overflow)
        kind = rng.randrange(3)
        for d in (plain, fast):
            d.begin()
        fasts += fast._fast
        assert fast._fast == (plain.mad16 >= 0)  # the plain path only until primed
        for off1, on, off2, miss in _slots(rng, n, kind):
            t = (t + 834 * (1 + miss)) & TICKS_MASK
            for _ in range(miss):
                plain.add(0, t, peak_mod.F_MISS)
            plain.add3(off1, on, off2, t)
            fast.add_slot(off1, on, off2, t, miss)
            assert fast.count() == plain.n
        if rng.random() < 0.1:
            continue  # a sweep dropped without finish() (an abort): begin() again
        assert plain.finish(0) == fast.finish(0)
        assert _snapshot(plain) == _snapshot(fast), f"sweep {sweep}"
    assert fasts > 40  # the machine code's path was the one taken


def _pair_steps(rng: random.Random):
    inv = rng.random() < 0.5

    class Pin:
        def on(self):
            pass

        def off(self):
            pass

        def value(self, v=None):
            pass

    a = Stepper(Pin(), Pin(), None, dir_invert=inv, pulse=lambda d, t: None)
    b = Stepper(Pin(), Pin(), None, dir_invert=inv, pulse=lambda d, t: None)
    return a, b, StepQueue(8), StepQueue(8)


@pytest.mark.parametrize("seed", range(3))
def test_faststep_source_equals_steprun(seed: int) -> None:
    rng = random.Random(seed)
    a, b, qa, qb = _pair_steps(rng)
    now = TICKS_MASK - 30_000
    words: list[int] = []
    txf = 0x50200010
    reg = _REGS.setdefault(txf, _Reg())
    reg.words.clear()
    flevel = array("i", [0])
    steps = 0
    for _ in range(3000):
        r = rng.random()
        if r < 0.12:
            tgt = a.pos + rng.randint(-120, 120)
            a.move_to(tgt)
            b.move_to(tgt)
        elif r < 0.16:
            a.stop_here()
            b.stop_here()
        elif r < 0.19:
            gap = rng.randint(300, 3000)
            a.match_interval(gap)
            b.match_interval(gap)
        elif r < 0.6:
            lvl = rng.randint(0, qa.n)
            flevel[0] = (lvl << 8) | 0x7F0F5  # state machine 1's TX field, others' fields
            assert retire_pulled(qa.s, qa.ring, lvl) == \
                FASTSTEP["retire_pulled"](qb.s, qb.ring, flevel, 8)
            now = (now + rng.randint(0, 3000)) & TICKS_MASK
            qa.expire(now)
            qb.expire(now)
        else:
            room = rng.randint(0, 10)
            k = run_steps(a.s, a.table, qa.s, qa.ring, room, now, words.append)
            assert FASTSTEP["run_steps"](b.s, b.table, qb.s, qb.ring, room, now, txf) == k
            steps += k
        assert list(a.s) == list(b.s) and list(qa.s) == list(qb.s)
        assert list(qa.ring) == list(qb.ring) and reg.words == words
    assert steps > 1500


FASTPACK = _load_viper("firmware/fastpack.py")


def _pack_values(rng: random.Random) -> list[int]:
    """Ints at every MessagePack size boundary of the node's range (|v| < 2**30), and random."""
    edges = [0, 1, 0x7F, 0x80, 0xFF, 0x100, 0xFFFF, 0x10000, (1 << 30) - 1,
             -1, -32, -33, -0x80, -0x81, -0x8000, -0x8001, -(1 << 30)]
    return edges + [rng.randrange(-(1 << 30), 1 << 30) >> rng.randrange(31)
                    for _ in range(300)]


@pytest.mark.parametrize("seed", range(3))
def test_fastpack_source_equals_the_plain_packers_and_msgpack(seed: int) -> None:
    from firmware import pack
    from protocol.minipack import packb

    rng = random.Random(seed)
    for v in _pack_values(rng):
        key = packb(rng.choice(("a", "st", "slot_late", "w")))
        want = key + packb(v)
        for cap in (len(want) + 5, len(want) + 4, 64):
            fits = cap >= 3 + len(key) + 5  # the packers ask for an int's widest form
            for f_kv, f_int, f_raw in ((FASTPACK["put_kv"], FASTPACK["put_int"],
                                        FASTPACK["put_raw"]),
                                       (pack.put_kv_py, pack.put_int_py, pack.put_raw_py)):
                b = bytearray(cap)
                n = f_kv(b, 3, key, v)
                assert n == (3 + len(want) if fits else -1)
                if fits:
                    assert bytes(b[3:n]) == want
                b = bytearray(cap)
                n = f_raw(b, 3, key)
                n = f_int(b, n, v)
                assert bytes(b[3:n]) == want if fits else n in (-1, 3 + len(want))
                assert f_int(b, -1, v) == -1 and f_raw(b, -1, key) == -1


FASTLOOPS = _load_viper("protocol/fastloops.py")


@pytest.mark.parametrize("seed", range(3))
def test_fastloops_frame_try_judges_every_window_as_the_plain_reader(seed: int) -> None:
    """protocol.fastloops.frame_try's source gives RequestReader._try's verdict (plain: the
    COBS check, the decode, the CRC) on good frames of every size, and on the same with a
    byte changed, zeroed, cut or added, on garbage and on runs longer than a body; the body
    decoded is the plain one's; copy_span copies a span as a slice would."""
    from firmware.wire import MAX_ENCODED, RequestReader
    from protocol.crc16 import TABLE
    from protocol.frames import encode_frame

    rng = random.Random(seed)
    try_ = FASTLOOPS["frame_try"]
    seen = set()
    for _ in range(1500):
        size = rng.choice((0, 1, 3, 20, 120, 238))
        wire = bytearray(encode_frame(1, 0, rng.randrange(256), 0x07,
                                      {"x": bytes(rng.randrange(256) for _ in range(size))}
                                      if size else {}, check=False)[:-1])
        how = rng.randrange(7)
        if how == 6:  # well-formed COBS decoding to more than a body: too long
            wire = bytearray([0xFF]) + bytearray(rng.randrange(1, 256) for _ in range(254))
            wire += bytearray([3, 7, 7])
        elif how == 1:
            wire[rng.randrange(len(wire))] ^= 1 << rng.randrange(8)
        elif how == 2:
            wire[rng.randrange(len(wire))] = 0
        elif how == 3:
            wire = wire[:rng.randrange(1, len(wire) + 1)]
        elif how == 4:
            wire = bytearray(rng.randrange(1, 256) for _ in range(rng.randrange(1, 260)))
        elif how == 5:
            wire += bytearray(rng.randrange(1, 256) for _ in range(rng.randrange(1, 9)))
        k = rng.choice((0, 0, 1))
        win = bytearray(MAX_ENCODED + 8)
        n = min(k + len(wire), len(win))
        win[k:n] = wire[:n - k]
        rd = RequestReader(1)
        rd.win = win
        want = rd._try(k, n)
        body = bytearray(len(rd.body))
        got = try_(win, k, n, body, TABLE)
        assert (-got if got < 0 else 0) == want, (how, bytes(wire).hex())
        if want == 0:
            assert got == rd.size and body[:got] == rd.body[:got]
        seen.add(want)
    assert seen == {0, 1, 2, 3, 4}
    src = bytes(range(40))
    dst = bytearray(50)
    assert FASTLOOPS["copy_span"](dst, 7, src, 3, 30) == 34 and dst[7:34] == src[3:30]


@pytest.mark.parametrize("seed", range(3))
def test_fastloops_frame_end_and_crc_equal_the_plain_encoder(seed: int) -> None:
    """The table CRC loop and the frame's end in one call (protocol.fastloops) give the CRC,
    body and wire bytes of protocol.crc16 / cobs / encode_frame, zeros and long runs
    included, and refuse a body or wire without room."""
    from protocol import crc16 as crc_mod
    from protocol.cobs import encode
    from protocol.frames import end_frame_py

    rng = random.Random(seed)
    span = FASTLOOPS["crc16_span"]
    end = FASTLOOPS["frame_end"]
    for _ in range(200):
        n = rng.choice((6, 8, 30, 120, 248))
        zeros = rng.random()
        body = bytearray(0 if rng.random() < zeros else rng.randrange(1, 256)
                         for _ in range(n))
        body[0] = rng.choice((1, 2))
        a, b = sorted(rng.randrange(n + 1) for _ in range(2))
        assert span(body, a, b, 0xFFFF, crc_mod.TABLE) == crc_mod.crc16_py(body, a, b)
        b1 = bytearray(body) + bytearray(2)
        b2 = bytearray(b1)
        w1 = bytearray(n + 4)
        w2 = bytearray(n + 4)
        m = end(b1, n, w1, crc_mod.TABLE)
        assert m == end_frame_py(b2, n, w2) and b1 == b2 and w1 == w2
        c = crc_mod.crc16_py(body)
        assert bytes(w1[:m]) == encode(bytes(body) + bytes((c >> 8, c & 0xFF))) + b"\x00"
        for f in (end, end_frame_py):
            assert f(b1, n, bytearray(n + 3), crc_mod.TABLE) == -1
            assert f(bytearray(n + 1), n, w1, crc_mod.TABLE) == -1


def _int_form(rng: random.Random, v: int) -> bytes:
    """``v`` in a random MessagePack int form that holds it (not only the shortest)."""
    forms = []
    if 0 <= v < 0x80:
        forms.append(bytes((v,)))
    if -32 <= v < 0:
        forms.append(bytes((v & 0xFF,)))
    if 0 <= v <= 0xFF:
        forms.append(bytes((0xCC, v)))
    if 0 <= v <= 0xFFFF:
        forms.append(bytes((0xCD,)) + v.to_bytes(2, "big"))
    if 0 <= v < 1 << 32:
        forms.append(bytes((0xCE,)) + v.to_bytes(4, "big"))
    if 0 <= v < 1 << 64:
        forms.append(bytes((0xCF,)) + v.to_bytes(8, "big"))
    if -0x80 <= v < 0x80:
        forms.append(bytes((0xD0,)) + v.to_bytes(1, "big", signed=True))
    if -0x8000 <= v < 0x8000:
        forms.append(bytes((0xD1,)) + v.to_bytes(2, "big", signed=True))
    if -(1 << 31) <= v < 1 << 31:
        forms.append(bytes((0xD2,)) + v.to_bytes(4, "big", signed=True))
    forms.append(bytes((0xD3,)) + v.to_bytes(8, "big", signed=True))
    return rng.choice(forms)


def _poll_payload(rng: random.Random) -> bytes:
    """A POLL's payload: mostly well formed, else one of the ways one goes wrong."""
    vals = [rng.choice((3300, 174, 0, 1 << 22, (1 << 22) - 1, rng.randrange(1 << 23))),
            rng.choice((3500, 0, 1 << 22, rng.randrange(1 << 23))),
            rng.choice((1000, 0, (1 << 22) + 5, rng.randrange(1 << 23))),
            rng.choice((1, 1, 2, 255, 0, 256)),
            *[rng.randrange(1, 12) for _ in range(rng.choice((0, 1, 3, 5, 14, 20)))]]
    bad = rng.random()
    if bad < 0.1:
        vals[rng.randrange(len(vals))] = rng.choice((-1, -40, -300, 1 << 30, 1 << 31, 1 << 40))
    items = [_int_form(rng, v) for v in vals]
    if 0.1 <= bad < 0.15:
        items[rng.randrange(len(items))] = rng.choice((b"\xc0", b"\xc3", b"\xa1a", b"\x90"))
    n = len(items)
    head = bytes((0x90 | n,)) if n < 16 and rng.random() < 0.8 else \
        bytes((0xDC,)) + n.to_bytes(2, "big")
    if 0.15 <= bad < 0.2:
        head = bytes((0x90 | (n + rng.choice((-1, 1))) & 0x0F,))
    p = head + b"".join(items)
    if 0.2 <= bad < 0.25:
        p = p[:rng.randrange(len(p))]
    elif 0.25 <= bad < 0.28:
        p += b"\x01"
    return p


@pytest.mark.parametrize("seed", range(3))
def test_fastpack_map_ints_equals_the_plain_one_and_msgpack(seed: int) -> None:
    """firmware.fastpack.map_ints' source writes pack.map_ints_py's bytes: a map of up to 8
    short-string keys, each with its int at every MessagePack size boundary, that msgpack
    reads back as the same dict; both say -1 when the map does not fit (the same bytes up to
    where each stopped are not required then)."""
    import msgpack

    from firmware import pack

    rng = random.Random(seed)
    values = _pack_values(rng)
    names = ["a", "t", "now", "amp", "w", "q", "n", "st", "x" * 31, ""]
    for _ in range(600):
        k = rng.randrange(9)
        ks = rng.sample(names, k)
        keys = b"".join(msgpack.packb(x) for x in ks)
        sc = array("i", [rng.choice(values) for _ in range(8)])
        cap = rng.choice((64, 80, rng.randrange(8, 64)))
        n0 = rng.randrange(3)
        b1 = bytearray(cap)
        b2 = bytearray(cap)
        e1 = FASTPACK["map_ints"](b1, n0, keys, sc, k)
        e2 = pack.map_ints_py(b2, n0, keys, sc, k)
        assert e1 == e2
        if e1 < 0:
            continue
        assert b1 == b2
        got = msgpack.unpackb(bytes([0x80 | k]) + bytes(b1[n0:e1]))
        assert got == dict(zip(ks, sc[:k], strict=False))
    assert FASTPACK["map_ints"](bytearray(64), 0, b"", array("i", [1]), 1) == -1  # no keys


def test_fastpack_put_str_equals_the_plain_one_and_msgpack() -> None:
    """firmware.fastpack.put_str's source writes pack.put_str_py's fixstr (the text's bytes:
    the machine code reads a str's own buffer) that msgpack reads back; both refuse 32
    characters and a text that does not fit."""
    import msgpack

    from firmware import pack

    for text in ("", "bad field", "not scanning", "x" * 31, "x" * 32, "hint out of range"):
        for cap in (8, 40):
            for n in (0, 3, -1):
                b1 = bytearray(cap)
                b2 = bytearray(cap)
                e1 = FASTPACK["put_str"](b1, n, text.encode())
                e2 = pack.put_str_py(b2, n, text)
                assert e1 == e2 and b1 == b2
                if e1 >= 0:
                    assert msgpack.unpackb(bytes(b1[n:e1])) == text
                else:
                    assert len(text) > 31 or n < 0 or n + 1 + len(text) > cap


@pytest.mark.parametrize("seed", range(3))
def test_fastpack_poll_take_equals_the_plain_walk(seed: int) -> None:
    """firmware.fastpack.poll_take's source reads every POLL payload as wire.poll_take_py
    (MapReader's walk: the node's path before it): the same index or verdict, the same
    slot, first, late, rounds and count; over well-formed POLLs (every int form, array16,
    the node named twice or not at all) and broken ones (negative, huge or non-int items,
    counts that lie, cut or padded payloads, rounds 0 or 256, slot 0, times of 2**22)."""
    from firmware.wire import POLL_NOT_ASKED, POLL_RANGE, POLL_SHAPE, poll_take_py

    rng = random.Random(seed)
    seen = set()
    for _ in range(3000):
        p = _poll_payload(rng)
        p0 = rng.randrange(6)
        p1 = p0 + len(p)
        body = bytearray(p0) + bytearray(p) + bytearray(rng.randrange(3))
        addr = rng.randrange(1, 12)
        o1 = array("i", [7] * 5)
        o2 = array("i", [7] * 5)
        k = FASTPACK["poll_take"](body, p0, p1, addr, o1)
        assert k == poll_take_py(body, p0, p1, addr, o2), p.hex()
        assert o1 == o2
        seen.add(k if k < 0 else 0)
    assert seen == {0, POLL_NOT_ASKED, POLL_SHAPE, POLL_RANGE}


@pytest.mark.parametrize("seed", range(3))
def test_fastpack_bearing2_equals_the_plain_one_and_decodes(seed: int) -> None:
    """firmware.fastpack.bearing2's source writes pack.bearing2_py's bytes (the ints by
    msgpack's shortest forms), and a frame ended with end_frame decodes on the host to the
    node's fields: the age from now and t across the clock's wrap, 0 with Q_NONE or a t
    after now, amp clamped at 0, n mod 256."""
    from firmware import pack
    from protocol import messages as m
    from protocol.frames import decode_frame, end_frame

    rng = random.Random(seed)
    for _ in range(500):
        head = bytes((m.PROTOCOL_V2, m.ADDR_HOST, rng.randrange(1, 255), 0, m.BEARING2,
                      0x90 | m.B2_LEN))
        b1 = bytearray(head) + bytearray(26)
        b2 = bytearray(b1)
        seq = rng.randrange(256)
        a = rng.choice((0, 0x7F, 0x80, 0xFFFF, 0x10000, m.BAU_MASK, rng.randrange(1 << 24)))
        now = rng.choice((0, 5, rng.randrange(TICKS_MASK + 1), TICKS_MASK))
        t = (now - rng.choice((0, 1, 200, 0x10000, 1 << 28, -5))) & TICKS_MASK
        amp = rng.choice((0, -3, 812, 0xFF, 0x100, 4095))
        q = rng.choice((0, m.Q_NONE, m.Q_WEAK | m.Q_MISSED, 0x7F, 0xFF))
        st = rng.randrange(8)
        n = rng.randrange(TICKS_MASK + 1)
        sc = array("i", bytes(4 * m.B2_LEN))
        e1 = FASTPACK["bearing2"](b1, sc, seq, a, now, t, amp, q, st, n)
        e2 = pack.bearing2_py(b2, sc, seq, a, now, t, amp, q, st, n)
        assert e1 == e2 and b1 == b2
        w = bytearray(34)
        f = decode_frame(bytes(w[:end_frame(b1, e1, w, None)]))
        p = f.payload
        age = 0 if q & m.Q_NONE else max(0, ((now - t + (1 << 29)) & TICKS_MASK) - (1 << 29))
        assert (f.kind, f.seq, f.version) == (m.BEARING2, seq, m.PROTOCOL_V2)
        assert p == [a, now, age, max(amp, 0), q, st, n & 0xFF]
