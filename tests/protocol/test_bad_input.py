"""FrameDecoder under bad input: it returns the good frames, counts the rest, never raises,
never grows without bound and never stalls."""

from __future__ import annotations

import random
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import messages as M
from protocol import minipack
from protocol.errors import FrameError
from protocol.frames import (
    MAX_BODY,
    MAX_ENCODED,
    FrameDecoder,
    decode_frame,
    encode_frame,
    wrap_body,
)


def hint(seq: int, dst: int = 1) -> bytes:
    return encode_frame(dst, 0, seq, M.HINT, {M.F_ANGLE: seq * 4099 % (1 << 24), M.F_RATE: -seq})


def bearing(seq: int) -> bytes:
    return encode_frame(0, 3, seq, M.BEARING, {
        M.F_ANGLE: seq * 65537 % (1 << 24), M.F_TIME: seq * 1000, M.F_NOW: seq * 1000 + 7,
        M.F_AMP: 500 + seq, M.F_WIDTH: 9000, M.F_QUAL: 0, M.F_MSEQ: seq, M.F_STATE: 4})


def deliver(dec: FrameDecoder, stream: bytes, how: str) -> list:
    """Feed a stream whole, in two halves, byte by byte, or in seeded random chunks."""
    out = []
    if how == "whole":
        out += dec.feed(stream)
    elif how == "halves":
        h = len(stream) // 2
        out += dec.feed(stream[:h])
        out += dec.feed(bytearray(stream[h:]))
    elif how == "bytes":
        for i in range(len(stream)):
            out += dec.feed(stream[i:i + 1])
    elif how == "memoryview":
        mv = memoryview(stream)
        rng = random.Random(7)
        i = 0
        while i < len(stream):
            j = i + rng.randint(1, 40)
            out += dec.feed(mv[i:j])
            i = j
    else:
        raise ValueError(how)
    return out


HOW = ["whole", "halves", "bytes", "memoryview"]
GARBAGE = bytes(range(1, 256)) + b"\x00\x01\x02\xff\xfe" + b"\x55" * 40


@pytest.mark.parametrize("how", HOW)
def test_garbage_before_after_and_between_frames(how):
    good = [hint(i) for i in range(4)]
    stream = GARBAGE + good[0] + good[1] + GARBAGE + good[2] + GARBAGE[:37] + good[3] + GARBAGE
    dec = FrameDecoder()
    got = deliver(dec, stream, how)
    assert [f.seq for f in got] == [0, 1, 2, 3]
    assert dec.frames == 4
    good_bytes = sum(len(g) - 1 for g in good)
    zeros = stream.count(0)
    assert dec.discarded + dec.buffered == len(stream) - zeros - good_bytes
    assert sum(dec.rejected.values()) >= 3
    assert dec.buffered <= MAX_ENCODED


@pytest.mark.parametrize("how", HOW)
def test_garbage_without_any_zero_before_a_frame(how):
    # 1000 bytes with no delimiter: the window slides, the frame after it is still found
    junk = bytes((i % 255) + 1 for i in range(1000))
    dec = FrameDecoder()
    got = deliver(dec, junk + bearing(5) + hint(6), how)
    assert [f.seq for f in got] == [5, 6]
    assert dec.rejected["long"] == 1 and dec.discarded == 1000


def test_frame_split_at_every_byte():
    stream = hint(1) + bearing(2) + hint(3)
    for cut in range(len(stream) + 1):
        dec = FrameDecoder()
        got = dec.feed(stream[:cut]) + dec.feed(stream[cut:])
        assert [f.seq for f in got] == [1, 2, 3], cut
        assert dec.discarded == 0 and sum(dec.rejected.values()) == 0


def test_split_at_every_pair_of_points():
    stream = hint(1) + hint(2)
    for a in range(len(stream) + 1):
        for b in range(a, len(stream) + 1):
            dec = FrameDecoder()
            got = dec.feed(stream[:a]) + dec.feed(stream[a:b]) + dec.feed(stream[b:])
            assert [f.seq for f in got] == [1, 2]


@pytest.mark.parametrize("make", [hint, bearing], ids=["HINT", "BEARING"])
def test_a_flipped_bit_anywhere_costs_only_that_frame(make):
    victim = make(10)
    after = make(11)
    for bit in range(len(victim) * 8):
        bad = bytearray(victim)
        bad[bit // 8] ^= 1 << (bit % 8)
        dec = FrameDecoder()
        got = dec.feed(make(9) + bytes(bad) + after)
        seqs = [f.seq for f in got]
        assert seqs == [9, 11], (bit, seqs)
        assert sum(dec.rejected.values()) >= 1


@pytest.mark.parametrize("how", HOW)
def test_truncated_frame_followed_by_a_good_one(how):
    full = bearing(1)
    for keep in range(1, len(full) - 1):  # the delimiter is lost with the tail
        dec = FrameDecoder()
        got = deliver(dec, full[:keep] + hint(2) + hint(3), how)
        assert [f.seq for f in got] == [2, 3], keep
        assert dec.discarded == keep


def test_body_over_250_bytes():
    for extra in (1, 2, 10, 300):
        body = bytes([M.PROTOCOL_VERSION, 1, 0, 0, 0x40]) + minipack.packb(
            b"z" * (MAX_BODY - 7 - 2 + extra))
        assert len(body) + 2 > MAX_BODY
        with pytest.raises(FrameError):
            decode_frame(wrap_body(body), allow_invalid=True)
        dec = FrameDecoder(keep_invalid=True)
        got = dec.feed(wrap_body(body) + hint(4))
        assert [f.seq for f in got] == [4]
        assert dec.rejected["long"] == 1
    with pytest.raises(FrameError):
        encode_frame(1, 0, 0, M.ERROR, {M.F_CODE: 1, M.F_TEXT: "x" * 250})


def test_unknown_kind_dropped_by_host_kept_by_node():
    wire = encode_frame(1, 0, 5, 0x42, {"x": 1})
    host = FrameDecoder()
    assert host.feed(wire + hint(6))[0].seq == 6
    assert host.rejected["kind"] == 1 and host.frames == 1
    node = FrameDecoder(keep_invalid=True)
    f, g = node.feed(wire + hint(6))
    assert (f.kind, f.seq, f.src, f.problem, f.payload) == (0x42, 5, 0, "kind", {"x": 1})
    assert g.problem is None and node.flagged["kind"] == 1 and node.frames == 1


@pytest.mark.parametrize("payload", [
    [1, 2, 3], 7, "str", None, {M.F_ANGLE: 1}, {M.F_ANGLE: "1", M.F_RATE: 0},
    {M.F_ANGLE: 1.5, M.F_RATE: 0}, {M.F_ANGLE: None, M.F_RATE: 0},
])
def test_valid_messagepack_of_the_wrong_shape(payload):
    wire = encode_frame(1, 0, 8, M.HINT, payload, check=False)
    host = FrameDecoder()
    assert host.feed(wire + hint(9))[0].seq == 9
    assert host.rejected["shape"] == 1
    node = FrameDecoder(keep_invalid=True)
    f = node.feed(wire)[0]
    assert f.problem == "shape" and f.kind == M.HINT and f.payload == payload and f.detail


@pytest.mark.parametrize("payload", [b"\xc1", b"\x92\x01", b"\x01\x02", b"\xd4\x00\x00",
                                     b"\x81\x01\x01", b"\xa3ab"])
def test_payload_that_is_not_one_messagepack_value(payload):
    wire = wrap_body(bytes([M.PROTOCOL_VERSION, 1, 0, 3, M.HINT]) + payload)
    host = FrameDecoder()
    assert host.feed(wire) == [] and host.rejected["payload"] == 1
    node = FrameDecoder(keep_invalid=True)
    f = node.feed(wire)[0]
    assert f.problem == "payload" and f.seq == 3 and f.payload is None


@pytest.mark.parametrize("version", [0, 3, 255])
def test_unsupported_protocol_version(version):
    wire = encode_frame(1, 0, 1, M.PING, {}, version=version)
    host = FrameDecoder()
    assert host.feed(wire + hint(2))[0].seq == 2
    assert host.rejected["version"] == 1
    node = FrameDecoder(keep_invalid=True)
    f = node.feed(wire)[0]
    assert f.problem == "version" and f.version == version and f.payload is None


def test_too_short_bodies():
    # a body is header (5) + at least one payload byte + CRC (2): 8 bytes minimum
    dec = FrameDecoder()
    for n in range(0, 6):
        dec.feed(wrap_body(bytes([1, 1, 0, 0, 1, 0xC0][:n])))
    assert dec.rejected["short"] == 6 and dec.frames == 0
    assert dec.feed(b"\x00\x00\x00") == [] and dec.discarded == sum(
        len(wrap_body(bytes(n))) - 1 for n in range(0, 6))
    assert [f.payload for f in dec.feed(wrap_body(bytes([1, 1, 0, 0, M.PING, 0x80])))] == [{}]


def test_one_megabyte_of_random_bytes():
    rng = random.Random(20240601)
    junk = rng.randbytes(1 << 20)
    dec = FrameDecoder()
    t0 = time.perf_counter()
    got = []
    for i in range(0, len(junk), 4096):
        got += dec.feed(junk[i:i + 4096])
        assert dec.buffered <= MAX_ENCODED
    elapsed = time.perf_counter() - t0
    assert got == []
    got = dec.feed(b"\x00" + hint(1))
    assert [f.seq for f in got] == [1]
    assert dec.discarded == len(junk) - junk.count(0)
    print(f"1 MiB random: {elapsed * 1000:.0f} ms, rejected {dec.stats()['rejected']}")


@pytest.mark.parametrize("bad", ["text", 12, None, [1, 2], 3.0])
def test_feed_raises_only_frame_error(bad):
    with pytest.raises(FrameError):
        FrameDecoder().feed(bad)


def test_reset_forgets_a_partial_frame():
    dec = FrameDecoder()
    w = hint(1)
    dec.feed(w[:5])
    assert dec.buffered == 5
    dec.reset()
    assert dec.buffered == 0 and dec.discarded == 5
    assert [f.seq for f in dec.feed(hint(2))] == [2]


# --- fuzz --------------------------------------------------------------------------------

FRAMES = [hint(i) for i in range(8)] + [bearing(i) for i in range(8, 16)] + [
    encode_frame(0, 9, 16, M.ERROR, {M.F_CODE: 2, M.F_TEXT: "bad field \u00e9"}),
    encode_frame(0, 9, 17, M.PONG, {M.F_FW: "x" * 150, M.F_PROTO: 1, M.F_SPT: 1,
                                    M.F_ADDR: 9, M.F_BOOT: 1}),
]
segment = st.one_of(
    st.integers(0, len(FRAMES) - 1).map(lambda i: ("frame", FRAMES[i])),
    st.binary(max_size=300).map(lambda b: ("junk", b)),
    st.binary(min_size=1, max_size=40).map(lambda b: ("junk", b.replace(b"\x00", b"\x01"))),
    st.tuples(st.integers(0, len(FRAMES) - 1), st.integers(0, 10_000)).map(
        lambda t: ("damaged", FRAMES[t[0]], t[1])),
)


def _damage(frame: bytes, r: int) -> bytes:
    """Damage a frame: truncate it, flip a bit, or drop a byte (chosen by r)."""
    how, pos = r % 3, (r // 3) % (len(frame) - 1)
    if how == 0:
        return frame[:pos]
    b = bytearray(frame)
    if how == 1:
        b[pos] ^= 1 << (r % 8)
        return bytes(b)
    del b[pos]
    return bytes(b)


@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.lists(segment, min_size=3, max_size=40),
       st.lists(st.integers(1, 64), min_size=1, max_size=8))
def test_fuzz_every_undamaged_frame_comes_out(segments, chunks):
    _check_stream(segments, chunks)


def _check_stream(segments, chunks):
    stream = bytearray()
    expected = []
    for seg in segments:
        if seg[0] == "frame":
            stream += seg[1]
            expected.append(seg[1])
        elif seg[0] == "junk":
            stream += seg[1]
        else:
            stream += _damage(seg[1], seg[2])
    dec = FrameDecoder()
    got = []
    i = k = 0
    while i < len(stream):
        n = chunks[k % len(chunks)]
        got += dec.feed(bytes(stream[i:i + n]))
        assert dec.buffered <= MAX_ENCODED
        i += n
        k += 1
    got += dec.feed(b"\x00")  # end of stream
    want = [decode_frame(w) for w in expected]
    # every spliced valid frame comes out, in order; nothing else does unless junk happened
    # to contain a complete valid frame (it never does for these seeded examples)
    assert got == want
    assert dec.frames == len(want)


@pytest.mark.parametrize("seed", range(20))
def test_long_seeded_streams(seed):
    """Longer streams than hypothesis tends to build: 150 segments, seeded."""
    rng = random.Random(seed)
    segments = []
    for _ in range(150):
        r = rng.random()
        if r < 0.4:
            segments.append(("frame", rng.choice(FRAMES)))
        elif r < 0.7:
            segments.append(("junk", rng.randbytes(rng.randint(0, 400))))
        else:
            segments.append(("damaged", rng.choice(FRAMES), rng.randint(0, 10_000)))
    _check_stream(segments, [rng.randint(1, 300) for _ in range(5)])
