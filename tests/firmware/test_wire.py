"""firmware.wire: the node's allocation-free frame reader and MessagePack map reader, checked
against the host's reference decoder (protocol.frames.FrameDecoder) and the msgpack package."""

from __future__ import annotations

import random

import msgpack
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware.wire import (
    INT_HUGE,
    INT_OK,
    INT_WRONG_TYPE,
    MapReader,
    RequestReader,
    encode_keys,
)
from protocol import cobs
from protocol import messages as M
from protocol.frames import FrameDecoder, encode_frame, wrap_body


def frames_of(data: bytes, chunk: int = 64) -> list[bytes]:
    """Bodies (header + payload, CRC stripped) RequestReader delivers for a byte stream."""
    rd = RequestReader()
    out = []
    for i in range(0, len(data), chunk):
        buf = data[i:i + chunk]
        j = 0
        while j < len(buf):
            j = rd.feed(buf, j, len(buf))
            if rd.ready:
                rd.ready = False
                out.append(bytes(rd.body[:rd.size - 2]))
    return out


def reference(data: bytes) -> list[bytes]:
    dec = FrameDecoder(keep_invalid=True)
    out = []
    for f in dec.feed(data):
        out.append(bytes((f.version, f.dst, f.src, f.seq, f.kind)) + msgpack.packb(f.payload))
    return out


def _payload():
    scalar = st.one_of(st.integers(-(2**63), 2**64 - 1), st.booleans(), st.none(),
                       st.text(max_size=8), st.binary(max_size=8))
    return st.dictionaries(st.text(min_size=1, max_size=6), scalar, max_size=5)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 255), st.integers(1, 0x7F), _payload(),
                          st.binary(max_size=20)), min_size=1, max_size=6),
       st.sampled_from([1, 3, 7, 64, 251]))
def test_same_frames_as_the_reference_decoder(items, chunk) -> None:
    stream = b""
    for seq, kind, payload, garbage in items:
        stream += garbage.replace(b"\x00", b"") + b"\x00"  # garbage ends at a delimiter
        stream += encode_frame(5, 0, seq, kind, payload, check=False)
    assert frames_of(stream, chunk) == reference(stream)


def _read_all(rd: RequestReader, data: bytes, chunk: int) -> list[bytes]:
    out = []
    for i in range(0, len(data), chunk):
        buf = data[i:i + chunk]
        j = 0
        while j < len(buf):
            j = rd.feed(buf, j, len(buf))
            if rd.ready:
                rd.ready = False
                out.append(bytes(rd.body[:rd.size]))
    return out


def _damage(frame: bytes, how: int, rnd: random.Random) -> bytes:
    """0: intact, 1: a flipped bit, 2: truncated (its end lost), 3: a byte dropped."""
    if how == 0 or len(frame) < 3:
        return frame
    k = rnd.randrange(len(frame) - 1)
    if how == 1:
        return frame[:k] + bytes((frame[k] ^ (1 << rnd.randrange(8)),)) + frame[k + 1:]
    if how == 2:
        return frame[:k] + b"\x00"
    return frame[:k] + frame[k + 1:]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([0, 5, 6, 0xFF, 1]), st.sampled_from([0, 5, 9]),
                          st.integers(0, 255), st.integers(1, 0x7F), _payload(),
                          st.integers(0, 3), st.binary(max_size=12)), min_size=1, max_size=8),
       st.sampled_from([1, 5, 64]), st.integers(0, 2**32))
def test_frames_for_other_nodes_are_skipped_and_ours_all_taken(items, chunk, seed) -> None:
    """A reader for node 5 delivers exactly the frames for node 5 and the broadcasts that a
    reader taking everything delivers (each frame here follows a delimiter), and skips every
    intact frame for another node or the host without decoding it."""
    rnd = random.Random(seed)
    stream = b""
    foreign = 0
    for dst, src, seq, kind, payload, how, garbage in items:
        stream += garbage + b"\x00"
        if dst not in (5, 0xFF) and how == 0:
            foreign += 1
        stream += _damage(encode_frame(dst, src, seq, kind, payload, check=False), how, rnd)
    everything, mine = RequestReader(), RequestReader(accept=5)
    got_all = _read_all(everything, stream, chunk)
    got_mine = _read_all(mine, stream, chunk)
    assert got_mine == [b for b in got_all if b[1] in (5, 0xFF)]
    assert mine.skipped >= foreign
    assert mine.frames == len(got_mine)


def test_a_skipped_frame_costs_no_copy_and_no_check() -> None:
    """Another node's reply is skipped after its header: the window holds three bytes of
    it, nothing is counted as an error even if it is damaged, and the next frame for this
    node is taken."""
    reply = encode_frame(0, 9, 1, M.BEARING, {M.F_ANGLE: 123, M.F_NOW: 5}, check=False)
    to_six = encode_frame(6, 0, 2, M.GET_BEARING, {})
    mine = encode_frame(5, 0, 3, M.PING, {})
    bad = reply[:9] + bytes((reply[9] ^ 0x40,)) + reply[10:]
    rd = RequestReader(accept=5)
    half = len(reply) // 2
    assert _read_all(rd, reply[:half], 64) == [] and rd.n == 3 + half - 3 and rd.skipping
    got = _read_all(rd, reply[half:] + bad + to_six + mine, 64)
    assert len(got) == 1 and got[0][3] == 3
    assert rd.skipped == 3 and rd.frames == 1 and rd.errors == {
        "cobs": 0, "short": 0, "long": 0, "crc": 0}
    rd2 = RequestReader(accept=5)
    long_run = bytes((3, 1, 9)) + bytes([7] * 400) + b"\x00"
    assert _read_all(rd2, long_run + mine, 64) != [] and rd2.errors["long"] == 1


def test_garbage_without_delimiter_before_a_frame_costs_only_the_garbage() -> None:
    good = encode_frame(5, 0, 9, M.PING, {})
    for garbage in (b"\x11\x22", bytes(range(1, 200)), bytes([7] * 400)):
        got = frames_of(garbage + good)
        assert len(got) == 1 and got[0][3] == 9


def test_damaged_frames_are_counted_not_delivered() -> None:
    good = encode_frame(5, 0, 1, M.PING, {})
    bad_crc = cobs.encode(bytes((1, 5, 0, 1, M.PING, 0x80, 0x12, 0x34))) + b"\x00"
    rd = RequestReader()
    streams = [bad_crc, good[:4] + b"\x00", bytes([9] * 600) + b"\x00",
               wrap_body(bytes((1, 5, 0, 2, 1)) + bytes([0xC0] * 300))]
    for s in streams:
        j = 0
        while j < len(s):
            j = rd.feed(s, j, len(s))
            assert not rd.ready
    e = rd.errors
    assert e["crc"] == 1 and e["short"] + e["cobs"] >= 1 and e["long"] >= 2
    assert rd.discarded >= 600


@settings(max_examples=300, deadline=None)
@given(st.integers(-(2**63), 2**64 - 1))
def test_read_int_matches_msgpack(v: int) -> None:
    data = msgpack.packb({"a": v})
    r = MapReader()
    assert r.begin(data, 0, len(data)) == 1
    assert r.key(encode_keys(("x", "a"))) == 1
    res = r.read_int()
    if -(2**30) <= v < 2**30:
        assert res == INT_OK and r.value == v and r.done()
    else:
        assert res == INT_HUGE and r.done()


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**64 - 1))
def test_low30_keeps_the_low_bits(v: int) -> None:
    data = msgpack.packb(v)
    r = MapReader()
    r.buf, r.pos, r.end = data, 0, len(data)
    assert r.low30() == v & ((1 << 30) - 1)


def test_map_reader_rejects_other_shapes() -> None:
    r = MapReader()
    for payload in ([1, 2], 5, "x", None):
        data = msgpack.packb(payload)
        assert r.begin(data, 0, len(data)) == -1
    data = msgpack.packb({"a": "text"})
    r.begin(data, 0, len(data))
    r.key(encode_keys(("a",)))
    assert r.read_int() == INT_WRONG_TYPE
    data = msgpack.packb({"a": [1]})
    r.begin(data, 0, len(data))
    r.key(())
    assert not r.skip()
    data = b"\x81\x01\x02"  # {1: 2}
    r.begin(data, 0, len(data))
    assert r.key(()) == -2  # an int key
    truncated = msgpack.packb({"abc": 1})[:-2]
    r.begin(truncated, 0, len(truncated))
    assert r.key(encode_keys(("abc",))) == -2


def test_skip_every_scalar() -> None:
    rnd = random.Random(3)
    values = [None, True, False, 0, 127, -32, 200, -200, 70000, -70000, 2**40, -(2**40), 1.5,
              "", "x" * 40, b"", b"\x00" * 300, "é"]
    for _ in range(50):
        d = {f"k{i}": rnd.choice(values) for i in range(rnd.randint(1, 6))}
        data = msgpack.packb(d)
        r = MapReader()
        n = r.begin(data, 0, len(data))
        for _ in range(n):
            assert r.key(()) == -1
            assert r.skip()
        assert r.done()
