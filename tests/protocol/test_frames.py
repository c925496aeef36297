"""encode_frame / decode_frame / FrameDecoder / FrameWriter on CPython: the happy paths."""

from __future__ import annotations

import msgpack
import pytest
from cobs import cobs as ref_cobs
from crc import Calculator, Crc16
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import frames, minipack
from protocol import messages as M
from protocol.errors import (
    FrameError,
    FrameTooLong,
    FrameTooShort,
    ShapeError,
    UnknownKind,
    VersionError,
)
from protocol.frames import (
    MAX_BODY,
    MAX_ENCODED,
    MAX_WIRE,
    Frame,
    FrameDecoder,
    FrameWriter,
    decode_frame,
    encode_frame,
)

CCITT_FALSE = Calculator(Crc16.IBM_3740)

EXAMPLES = {
    M.PING: {},
    M.STATUS: {},
    M.CONFIG: {M.F_SECTOR: 1 << 21, M.F_SPEED: 800},
    M.HOME: {},
    M.SCAN: {},
    M.HINT: {M.F_ANGLE: 4194304, M.F_RATE: -12000},
    M.GET_BEARING: {},
    M.SYNC: {M.F_HOST_TIME: 1765660000000000},
    M.PONG: {M.F_FW: "0.1.0", M.F_PROTO: 1, M.F_SPT: 3200, M.F_ADDR: 1, M.F_BOOT: 41},
    M.STATUS_REPLY: {M.F_STATE: M.ST_TRACKING, M.F_UPTIME: 5000,
                     M.F_ERRORS: {"crc": 0, "cobs": 1}, M.F_LAST_ERROR: 0},
    M.CONFIG_ACK: {M.F_SECTOR: 1 << 21, M.F_SPEED: 800, M.F_ACCEL: 4000, M.F_THRESH: 0,
                   M.F_LOST_K: 3},
    M.HOME_ACK: {M.F_STATE: M.ST_HOMING},
    M.SCAN_ACK: {M.F_STATE: M.ST_SCANNING},
    M.HINT_ACK: {M.F_STATE: M.ST_TRACKING},
    M.BEARING: {M.F_ANGLE: 8388608, M.F_TIME: 1000000, M.F_NOW: 1002500, M.F_AMP: 812,
                M.F_WIDTH: 93206, M.F_QUAL: M.Q_OK, M.F_MSEQ: 17, M.F_STATE: M.ST_TRACKING},
    M.ERROR: {M.F_CODE: M.E_UNKNOWN_KIND, M.F_TEXT: "unknown kind", M.F_REQ_KIND: 0x42},
    M.POLL: [3300, 174, 0, 1, 1, 2, 3],
    M.HINTS: [1, 4194304, -46603, 3, 12582912, 20000],
    M.BEARING2: [8388608, 1002500, 2500, 812, M.Q_OK, M.ST_TRACKING, 17],
}


def test_examples_cover_every_kind():
    assert set(EXAMPLES) == set(M.SHAPES) | set(M.ARRAY_SHAPES) == set(M.KIND_NAMES)
    assert set(M.REQUESTS) | set(M.REPLIES) == set(EXAMPLES)


def test_sizes():
    assert MAX_BODY == 250 and MAX_ENCODED == len(ref_cobs.encode(b"\x01" * 250)) == 251
    assert MAX_WIRE == 252


@pytest.mark.parametrize("kind", sorted(EXAMPLES), ids=M.kind_name)
def test_wire_layout_by_hand(kind):
    wire = encode_frame(0x05, 0x00, 200, kind, EXAMPLES[kind])
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
    body = ref_cobs.decode(wire[:-1])
    v = M.kind_version(kind)
    assert body[:5] == bytes([v, 0x05, 0x00, 200, kind])
    assert msgpack.unpackb(body[5:-2]) == EXAMPLES[kind]
    assert int.from_bytes(body[-2:], "big") == CCITT_FALSE.checksum(body[:-2])
    f = decode_frame(wire)
    assert (f.version, f.dst, f.src, f.seq, f.kind, f.payload, f.problem) == (
        v, 5, 0, 200, kind, EXAMPLES[kind], None)
    assert f.name == M.KIND_NAMES[kind]


@pytest.mark.parametrize("kind", sorted(EXAMPLES), ids=M.kind_name)
def test_every_example_fits_a_body(kind):
    # every message at its largest realistic values stays far below 250 bytes
    assert len(encode_frame(0xFE, 0xFE, 255, kind, EXAMPLES[kind])) < 120


payload_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.text(max_size=40)
    | st.binary(max_size=40) | st.floats(allow_nan=False),
    lambda kids: st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=8), kids,
                                                              max_size=5),
    max_leaves=12,
)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255),
       st.sampled_from([0x40, 0x41, 0x7E, 0xF0]),
       st.dictionaries(st.text(max_size=8), payload_values, max_size=6)
       | st.lists(payload_values, max_size=6))
def test_roundtrip_any_payload(dst, src, seq, kind, payload):
    body_len = 5 + len(msgpack.packb(payload)) + 2
    if body_len > MAX_BODY:
        with pytest.raises(FrameTooLong):
            encode_frame(dst, src, seq, kind, payload)
        return
    wire = encode_frame(dst, src, seq, kind, payload)
    assert len(wire) <= MAX_WIRE
    f = decode_frame(wire, allow_invalid=True)
    assert (f.dst, f.src, f.seq, f.kind, f.payload, f.problem) == (
        dst, src, seq, kind, payload, "kind")
    assert FrameDecoder(keep_invalid=True).feed(wire) == [f]


def test_body_of_exactly_250_bytes_is_accepted():
    # an unknown kind with a bin payload sized so the body is exactly 250 bytes
    payload = [b"x" * (MAX_BODY - 5 - 2 - 3)]  # 0x91, 0xc4 n, data
    wire = encode_frame(1, 0, 0, 0x40, payload)
    assert len(ref_cobs.decode(wire[:-1])) == MAX_BODY
    assert decode_frame(wire, allow_invalid=True).payload == payload
    with pytest.raises(FrameTooLong):
        encode_frame(1, 0, 0, 0x40, [b"x" * (MAX_BODY - 5 - 2 - 2)])


@pytest.mark.parametrize("field", ["dst", "src", "seq", "kind", "version"])
@pytest.mark.parametrize("bad", [-1, 256, True, 1.0])
def test_header_fields_are_bytes(field, bad):
    args = {"dst": 1, "src": 0, "seq": 0, "kind": M.PING, "payload": {}}
    args[field] = bad
    with pytest.raises(FrameError):
        encode_frame(**args)


def test_encode_checks_shape_of_known_kinds():
    with pytest.raises(ShapeError):
        encode_frame(1, 0, 0, M.HINT, {M.F_ANGLE: 1})
    with pytest.raises(ShapeError):
        encode_frame(1, 0, 0, M.CONFIG, {"bogus": 1})
    # check=False lets tests build wrong-shape frames
    wire = encode_frame(1, 0, 0, M.HINT, {M.F_ANGLE: 1}, check=False)
    assert decode_frame(wire, allow_invalid=True).problem == "shape"
    with pytest.raises(ShapeError):
        decode_frame(wire)


def test_decode_frame_raises_the_specific_error():
    with pytest.raises(VersionError):
        decode_frame(encode_frame(1, 0, 0, M.PING, {}, version=3))
    with pytest.raises(UnknownKind):
        decode_frame(encode_frame(1, 0, 0, 0x55, {}))
    with pytest.raises(FrameTooShort):
        decode_frame(frames.wrap_body(bytes([1, 1, 0, 0, M.PING])))
    with pytest.raises(FrameError):
        decode_frame("not bytes")


def test_frame_equality_and_repr():
    a = Frame(1, 2, 0, 3, M.PING, {})
    assert a == Frame(1, 2, 0, 3, M.PING, {}) and a != Frame(1, 2, 0, 4, M.PING, {})
    assert "PING" in repr(a) and "seq=3" in repr(a)


def test_unknown_fields_are_ignored_except_in_config():
    f = decode_frame(encode_frame(1, 0, 0, M.PING, {"future": 1}))
    assert f.payload == {"future": 1}
    with pytest.raises(ShapeError):
        M.validate(M.CONFIG, {"future": 1})


@pytest.mark.parametrize("kind,payload", [
    (M.PING, [1]), (M.HINT, {M.F_ANGLE: "1", M.F_RATE: 0}), (M.HINT, {M.F_ANGLE: True,
                                                                      M.F_RATE: 0}),
    (M.PONG, {M.F_FW: 1, M.F_PROTO: 1, M.F_SPT: 1, M.F_ADDR: 1, M.F_BOOT: 1}),
    (M.STATUS_REPLY, {M.F_STATE: 1, M.F_UPTIME: 1, M.F_ERRORS: {"x": "y"},
                      M.F_LAST_ERROR: 0}),
    (M.ERROR, {M.F_CODE: 1, M.F_TEXT: "x", M.F_REQ_KIND: "k"}),
    (M.BEARING, {k: v for k, v in EXAMPLES[M.BEARING].items() if k != M.F_MSEQ}),
])
def test_validate_rejects_wrong_shapes(kind, payload):
    with pytest.raises(ShapeError):
        M.validate(kind, payload)


# --- FrameWriter -------------------------------------------------------------------------

def _write(w: FrameWriter, dst, src, seq, kind, payload: dict) -> bytes:
    w.begin(dst, src, seq, kind, M.kind_version(kind))
    if isinstance(payload, list):
        w.array_header(len(payload))
        for v in payload:
            w.put_int(v)
        return bytes(w.finish())
    w.map_header(len(payload))
    for k, v in payload.items():
        w.put_key(k)
        if v is None:
            w.put_nil()
        elif isinstance(v, bool):
            w.put_bool(v)
        elif isinstance(v, int):
            w.put_int(v)
        elif isinstance(v, str):
            w.put_str(v)
        elif isinstance(v, bytes):
            w.put_bytes(v)
        elif isinstance(v, float):
            w.put_float(v)
        else:
            w.put(v)
    mv = w.finish()
    assert isinstance(mv, memoryview)
    return bytes(mv)


@pytest.mark.parametrize("kind", sorted(EXAMPLES), ids=M.kind_name)
def test_writer_equals_encode_frame_for_every_kind(kind):
    w = FrameWriter()
    assert _write(w, 0, 7, 99, kind, EXAMPLES[kind]) == encode_frame(0, 7, 99, kind,
                                                                     EXAMPLES[kind])


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.integers(0, 255), st.dictionaries(
    st.text(max_size=6),
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.text(max_size=20)
    | st.binary(max_size=20) | st.floats(allow_nan=False)
    | st.lists(st.integers(-5, 5), max_size=4),
    max_size=10))
def test_writer_equals_encode_frame_for_any_map(seq, payload):
    w = FrameWriter()
    try:
        expect = encode_frame(1, 2, seq, 0x40, payload)
    except FrameTooLong:
        with pytest.raises(FrameTooLong):
            _write(w, 1, 2, seq, 0x40, payload)
        return
    assert _write(w, 1, 2, seq, 0x40, payload) == expect
    # the writer is reusable
    assert _write(w, 1, 2, seq, 0x40, payload) == expect


def test_writer_arrays_and_key_bytes():
    w = FrameWriter()
    w.begin(0, 1, 2, 0x40)
    w.map_header(1)
    w.put_key(b"xs")
    w.array_header(3)
    for i in (1, -1, 300):
        w.put_int(i)
    assert bytes(w.finish()) == encode_frame(0, 1, 2, 0x40, {"xs": [1, -1, 300]})


def test_writer_raw_items():
    w = FrameWriter()
    w.begin(0, 1, 2, 0x40)
    w.map_header(2)
    w.put_raw(minipack.packb("k"))
    w.put_raw(minipack.packb([1, "x", None]))
    w.put_key("z")
    w.put_raw(b"\xc3")
    assert bytes(w.finish()) == encode_frame(0, 1, 2, 0x40, {"k": [1, "x", None], "z": True})


def test_writer_misuse():
    w = FrameWriter()
    with pytest.raises(FrameError):
        w.put_int(1)
    with pytest.raises(FrameError):
        w.finish()
    w.begin(0, 1, 2, M.PING)
    with pytest.raises(FrameTooShort):
        w.finish()
    with pytest.raises(FrameError):
        w.begin(256, 0, 0, M.PING)
    w.begin(0, 1, 258, M.PING)  # seq is taken modulo 256
    w.map_header(0)
    assert decode_frame(bytes(w.finish())).seq == 2


def test_small_writer_limits_payload():
    w = FrameWriter(max_body=32)
    w.begin(0, 1, 0, M.ERROR)
    w.map_header(2)
    w.put_key(M.F_CODE)
    w.put_int(1)
    w.put_key(M.F_TEXT)
    with pytest.raises(FrameTooLong):
        w.put_str("x" * 40)
    with pytest.raises(FrameError):
        FrameWriter(max_body=300)
