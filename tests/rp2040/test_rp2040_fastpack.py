"""The replies' packers in machine code (firmware.fastpack, viper) on the real rp2 port: they load
from `make firmware`'s -march=armv6m build and write the same bytes as firmware.pack's plain
twins (minipack's, which are msgpack's) for ints at every MessagePack size boundary of the
node's range and random ones, after keys of several lengths, and both refuse (-1, nothing
written) what would not fit; and a node's replies built through them decode on the host to the
fields the node holds. The POLL path's machine code too: fastpack.poll_take reads 100 POLLs
(well formed and broken) as wire.poll_take_py does, fastpack.bearing2 writes pack.bearing2_py's
bytes, fastpack.map_ints pack.map_ints_py's, fastloops.frame_end frames.end_frame_py's.
tests/firmware/test_viper_twins.py checks the same source's logic on CPython. One board, a few
emulated seconds."""

from __future__ import annotations

import pytest

from host.loopback.rp2040.repl import raw_finish, raw_start
from protocol import messages as m
from protocol.frames import FrameDecoder, encode_frame
from tests.rp2040.grace import make_bare, stopped_in_grace

_CODE = """
import random
import firmware.pack as P
print('@@loaded', P.put_kv is not P.put_kv_py)
random.seed(5)
V = [0, 1, 0x7F, 0x80, 0xFF, 0x100, 0xFFFF, 0x10000, (1 << 30) - 1,
     -1, -32, -33, -0x80, -0x81, -0x8000, -0x8001, -(1 << 30)]
for _ in range(300):
    V.append(random.randint(-(1 << 30), (1 << 30) - 1) >> random.randint(0, 30))
K = (b'\\xa1a', b'\\xa2st', b'\\xa9slot_late', b'\\xa1w')
bad = 0
for i in range(len(V)):
    v = V[i]
    k = K[i % 4]
    for cap in (64, 3 + len(k) + 4, 3 + len(k) + 5):
        a = bytearray(cap)
        b = bytearray(cap)
        if P.put_kv(a, 3, k, v) != P.put_kv_py(b, 3, k, v) or a != b:
            bad += 1
        a = bytearray(cap)
        b = bytearray(cap)
        if P.put_int(a, 3, v) != P.put_int_py(b, 3, v) or a != b:
            bad += 1
        if P.put_raw(a, 3, k) != P.put_raw_py(b, 3, k) or a != b:
            bad += 1
print('@@pack', bad, len(V))
from main import preload
preload()
from firmware.board import Board
from firmware.node import Node
n = Node(Board(), 1)
n.b_angle = 4200000
n.b_t = 1041234567
n.b_amp = 812
n.b_width = 93206
n.b_q = 0
n.b_n = 517
n.err['late'] = 3
n.err['slot_late'] = 70000
sent = []
n.commands._send = lambda f: sent.append(bytes(f))
c = n.commands
c._reply_bearing(9)
c._reply_status(10)
c._reply_pong(11)
c._reply_state(12, SCAN_ACK)
c._reply_config(13)
sent.append(bytes(c._bearing2(14, 123456)))
c._error(False, 15, 6, 3, 'not scanning', 'bad_state')
print('@@frames', b''.join(sent).hex())
"""


_CODE2 = """
import random
import firmware.pack as P
random.seed(7)
import firmware.wire as W
from array import array
from protocol import crc16 as C, frames as F
print('@@loaded2', W.poll_take is not W.poll_take_py, P.bearing2 is not P.bearing2_py,
      F.end_frame is not F.end_frame_py)
bad = 0
for h in POLLS:
    p = bytes.fromhex(h)
    body = bytearray(3) + p + bytearray(2)
    e = 3 + len(p)
    for addr in (1, 2, 5):
        o1 = array('i', [7] * 5)
        o2 = array('i', [7] * 5)
        if W.poll_take(body, 3, e, addr, o1) != W.poll_take_py(body, 3, e, addr, o2) or o1 != o2:
            bad += 1
print('@@poll', bad, len(POLLS))
bad = 0
sc = array('i', bytes(28))
for i in range(200):
    n = 6 + (i * 37) % 240
    body = bytearray(n + 2)
    for j in range(n):
        body[j] = random.getrandbits(8) if random.getrandbits(2) else 0
    b2 = bytearray(body)
    w1 = bytearray(n + 4)
    w2 = bytearray(n + 4)
    if F.end_frame(body, n, w1, C.TABLE) != F.end_frame_py(b2, n, w2) or body != b2 or w1 != w2:
        bad += 1
    v = (random.getrandbits(24), random.getrandbits(30), random.getrandbits(30),
         random.getrandbits(12) - 100, random.getrandbits(8), random.getrandbits(3),
         random.getrandbits(30))
    a1 = bytearray(32)
    a2 = bytearray(32)
    r1 = P.bearing2(a1, sc, i & 0xFF, v[0], v[1], v[2], v[3], v[4], v[5], v[6])
    r2 = P.bearing2_py(a2, sc, i & 0xFF, v[0], v[1], v[2], v[3], v[4], v[5], v[6])
    if r1 != r2 or a1 != a2:
        bad += 1
print('@@end', bad)
bad = 0
KEYS = b'\xa1a\xa1t\xa3now\xa3amp\xa1w\xa1q\xa1n\xa2st'
sc = array('i', bytes(32))
for i in range(200):
    for j in range(8):
        sc[j] = (random.getrandbits(30) >> random.getrandbits(5)) * (1 - 2 * (i & 1))
    k = i % 9
    m1 = bytearray(64)
    m2 = bytearray(64)
    if P.map_ints(m1, 6, KEYS, sc, k) != P.map_ints_py(m2, 6, KEYS, sc, k) or m1 != m2:
        bad += 1
print('@@map', bad, P.map_ints is not P.map_ints_py)
"""


def _wires(rng) -> list[str]:
    """Byte streams for the node's reader: requests to node 1 (good, one byte flipped, cut,
    glued behind garbage), frames for other nodes, runs without a delimiter."""
    out = []
    for i in range(60):
        f = bytearray(encode_frame(1 if i % 4 else 2, 0, i, m.HINT,
                                   {"a": rng.randrange(1 << 24), "r": rng.randrange(-999, 999)}))
        j = i % 5
        if j == 1:
            f[rng.randrange(len(f) - 1)] ^= 0x10
        elif j == 2:
            f = f[:rng.randrange(2, len(f) - 1)] + b"\x00"
        elif j == 3:
            f = bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 12))) + f
        out.append(bytes(f).hex())
    return out


_CODE3 = """
import firmware.wire as W
WIRES = WIRESLIST
def wire_run():
    rd = W.RequestReader(1)
    out = []
    for h in WIRES:
        b = bytes.fromhex(h)
        i = 0
        while i < len(b):
            i = rd.feed(b, i, len(b))
            if rd.ready:
                rd.ready = False
                out.append(bytes(rd.body[:rd.size]))
    return (out, rd.frames, rd.skipped, rd.bad, rd.discarded,
            [rd.errors[k] for k in ('cobs', 'short', 'long', 'crc')])
nat = W._ntry is not None and W._ncopy is not None
r1 = wire_run()
keep = (W._ntry, W._ncopy)
W._ntry = W._ncopy = None
r2 = wire_run()
W._ntry, W._ncopy = keep
print('@@wire', nat, r1 == r2, len(r1[0]), r1[3])
"""


@pytest.fixture(scope="module")
def board():
    for eng in stopped_in_grace(record=False):
        make_bare(eng, 1)  # this script's node is the only one
        yield eng


def test_viper_packers_write_the_plain_bytes_and_the_replies_decode(board):
    import random

    from tests.firmware.test_viper_twins import _poll_payload

    rng = random.Random(11)
    polls = [_poll_payload(rng).hex() for _ in range(100)]  # (the script is compiled on the board)
    # the POLL path first, a script of its own: its POLLs as constants beside the script's Node
    # did not fit in the heap, and run after it (its Board's interrupts still armed) the
    # board stopped with "FATAL: uncaught exception"
    wires = _wires(rng)
    out = raw_start(board, 1, _CODE2.replace("POLLS", repr(polls)), board.t + 120_000_000)
    lines = raw_finish(board, 1, out, board.t + 120_000_000).splitlines()
    out = raw_start(board, 1, _CODE3.replace("WIRESLIST", repr(wires)), board.t + 120_000_000)
    lines += raw_finish(board, 1, out, board.t + 120_000_000).splitlines()
    code = _CODE.replace("SCAN_ACK", str(m.SCAN_ACK))
    out = raw_start(board, 1, code, board.t + 120_000_000)
    lines += raw_finish(board, 1, out, board.t + 120_000_000).splitlines()
    got = {x.split()[0]: x.split()[1:] for x in lines if x.startswith("@@")}
    assert got["@@loaded"] == ["True"], "firmware.fastpack did not load on the rp2 port"
    bad, n = (int(v) for v in got["@@pack"])
    assert bad == 0 and n >= 300, lines
    frames = FrameDecoder().feed(bytes.fromhex(got["@@frames"][0]))
    assert [f.kind for f in frames] == [m.BEARING, m.STATUS_REPLY, m.PONG, m.SCAN_ACK,
                                         m.CONFIG_ACK, m.BEARING2, m.ERROR]
    b = frames[0].payload
    assert (b[m.F_ANGLE], b[m.F_TIME], b[m.F_AMP], b[m.F_WIDTH], b[m.F_QUAL], b[m.F_MSEQ]) \
        == (4200000, 1041234567, 812, 93206, 0, 517)
    assert frames[1].payload[m.F_ERRORS] == {"late": 3, "slot_late": 70000}
    assert frames[2].payload[m.F_ADDR] == 1 and frames[2].payload[m.F_TFIRST] == 3500
    b2 = frames[5].payload
    assert b2[m.B2_ANGLE] == 4200000 and b2[m.B2_NOW] == 123456 and b2[m.B2_MSEQ] == 517 & 0xFF
    e = frames[6]  # the ERROR: its text through fastpack.put_str (a str's own bytes)
    assert e.seq == 15 and e.payload == {m.F_CODE: 3, m.F_TEXT: "not scanning", m.F_REQ_KIND: 6}
    assert got["@@loaded2"] == ["True", "True", "True"], "the POLL path's machine code"
    bad, n = (int(v) for v in got["@@poll"])
    assert bad == 0 and n == 100, lines
    assert got["@@end"] == ["0"], lines
    assert got["@@map"] == ["0", "True"], lines  # map_ints: machine code, the plain bytes
    # the reader's frame check and copy in machine code (fastloops.frame_try, copy_span):
    # the same frames, bodies and counters as the plain path on good, damaged and foreign ones
    assert got["@@wire"][:2] == ["True", "True"], lines
    assert int(got["@@wire"][2]) >= 20 and int(got["@@wire"][3]) >= 10, lines
