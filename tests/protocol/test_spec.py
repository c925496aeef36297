"""protocol/SPEC.md is complete and its example frames are what the implementation sends."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from cobs import cobs as ref_cobs

from protocol import messages as M
from protocol.frames import decode_frame, encode_frame

SPEC = (Path(__file__).resolve().parents[2] / "protocol" / "SPEC.md").read_text(encoding="utf-8")
EXAMPLE = re.compile(
    r"^Example (?P<name>\w+):\n\n"
    r"    example: dst=0x(?P<dst>[0-9a-f]{2}) src=0x(?P<src>[0-9a-f]{2}) "
    r"seq=0x(?P<seq>[0-9a-f]{2}) payload=(?P<payload>.*)\n"
    r"    body:    (?P<body>[0-9a-f ]+)\n"
    r"    wire:    (?P<wire>[0-9a-f ]+)\n",
    re.M,
)
EXAMPLES = {m["name"]: m for m in EXAMPLE.finditer(SPEC)}


def test_one_example_per_kind():
    assert sorted(EXAMPLES) == sorted(M.KIND_NAMES.values())
    assert len(EXAMPLE.findall(SPEC)) == len(M.KIND_NAMES)


@pytest.mark.parametrize("kind", sorted(M.KIND_NAMES), ids=M.kind_name)
def test_example_frame_is_what_encode_frame_sends(kind):
    ex = EXAMPLES[M.KIND_NAMES[kind]]
    dst, src, seq = int(ex["dst"], 16), int(ex["src"], 16), int(ex["seq"], 16)
    payload = json.loads(ex["payload"])
    wire = bytes.fromhex(ex["wire"])
    assert encode_frame(dst, src, seq, kind, payload) == wire
    assert ref_cobs.decode(wire[:-1]) == bytes.fromhex(ex["body"])
    f = decode_frame(wire)
    assert (f.dst, f.src, f.seq, f.kind, f.payload) == (dst, src, seq, kind, payload)
    assert wire[1] == M.kind_version(kind)  # the header's version (the body's first byte)
    if kind in M.REQUESTS and kind not in (M.SYNC, M.POLL, M.HINTS):
        assert dst != M.ADDR_BROADCAST and src == M.ADDR_HOST
    if kind in (M.SYNC, M.POLL, M.HINTS):
        assert dst == M.ADDR_BROADCAST
    if kind in M.REPLIES:
        assert dst == M.ADDR_HOST and src != M.ADDR_HOST


def test_requests_and_replies_pair_in_the_examples():
    for req in M.REQUESTS:
        if req in (M.SYNC, M.HINTS):  # broadcasts never answered
            continue
        a, b = EXAMPLES[M.KIND_NAMES[req]], EXAMPLES[M.KIND_NAMES[req | M.REPLY_BIT]]
        if req == M.POLL:  # a broadcast answered by the nodes it names
            assert a["dst"] == "ff" and int(b["src"], 16) in json.loads(a["payload"])[M.P_ADDRS:]
        else:
            assert a["dst"] == b["src"]
        assert a["seq"] == b["seq"]


def test_every_field_of_every_kind_is_documented():
    for kind, (required, optional, _closed) in M.SHAPES.items():
        for name, _t in required + optional:
            assert f"| `{name}`" in SPEC, (M.kind_name(kind), name)
    # the positional payloads: every index named in its table, in the code's order
    for names, first in ((("slot_us", "first_us", "late_us", "rounds", "addr"), M.P_SLOT),
                         (("a", "now", "age", "amp", "q", "st", "n"), M.B2_ANGLE)):
        for i, name in enumerate(names):
            assert re.search(rf"^\| {first + i}(\.\.)? \| `{name}` ", SPEC, re.M), name


def test_bearing2_is_at_most_the_documented_32_bytes():
    big = [M.BAU_MASK, M.TICKS_MASK, M.TICKS_MASK, 65535, 0x7F, M.ST_FAULT, 255]
    assert len(encode_frame(0, 254, 255, M.BEARING2, big)) == 32
    assert "at most 32 bytes" in SPEC


def _constants(prefix: str) -> dict[str, int]:
    return {k: v for k, v in vars(M).items() if k.startswith(prefix) and isinstance(v, int)}


@pytest.mark.parametrize("prefix", ["E_", "ST_", "Q_"])
def test_every_code_state_and_flag_is_documented(prefix):
    consts = _constants(prefix)
    assert consts
    for name, value in consts.items():
        if prefix == "Q_":
            assert f"`{name} = {value}`" in SPEC, name
        else:
            assert re.search(rf"^\| {value} \| `{name}`", SPEC, re.M), name


def test_layout_facts_match_the_code():
    from protocol.crc16 import CHECK
    from protocol.frames import MAX_BODY, MAX_ENCODED, MAX_WIRE, MIN_BODY, REASONS

    assert f"PROTOCOL_VERSION = {M.PROTOCOL_VERSION}" in SPEC
    assert f"`0x{CHECK:04X}`" in SPEC
    assert f"8 <= body <= {MAX_BODY} bytes" in SPEC and MIN_BODY == 8
    assert f"at most {MAX_ENCODED} bytes and a wire frame at most {MAX_WIRE}" in SPEC
    assert "2^24" in SPEC and M.BAU_PER_TURN == 1 << 24
    assert "modulo 2^30" in SPEC and M.TICKS_PERIOD == 1 << 30
    for reason in REASONS:
        assert re.search(rf"^\| `{reason}` +\|", SPEC, re.M), reason
