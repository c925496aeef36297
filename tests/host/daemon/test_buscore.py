"""The bus core without I/O: reply matching (split, echoed, late, unsolicited, damaged), the
reboot rule, and the timestamp checks that keep one forged or glitched BEARING from freezing
the poses (issue 12 #1), driven in virtual time through the fusion glue."""

from __future__ import annotations

import math

import pytest

from host.daemon.buscore import (
    BAD_TIME,
    LOST_SCAN,
    REPEAT,
    Bearing,
    BusCore,
    ReplyMatcher,
    wire_text,
)
from host.daemon.config import load_config
from host.daemon.fusion import Fusion
from host.daemon.sinks import Sink
from protocol import messages as m
from protocol.frames import encode_frame
from protocol.ticks import TICKS_HALF, ticks_add

BEACONS = ((-3.0, -3.0), (0.0, 0.0), (3.0, -3.0))
POLL_HZ = 50.0  # per node
SWEEP_S = 1 / 60


class Clock:
    """Host time = the virtual "monotonic" time (as in a replay)."""

    def __init__(self) -> None:
        self.t = 1000.0

    def now(self) -> float:
        return self.t

    def from_mono(self, mono: float) -> float:
        return mono


class Keep(Sink):
    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.poses: list[tuple[float, object]] = []

    def pose(self, pose) -> None:
        self.poses.append((self.clock.t, pose))


def truth(t: float) -> tuple[float, float]:
    a = 0.5 / 1.5 * t
    return 1.5 * math.cos(a), -2.0 + 1.5 * math.sin(a)


def bearing_payload(i: int, t_host: float, offset_us: int, mseq: int, t_meas: float) -> dict:
    x, y = truth(t_meas)
    bx, by = BEACONS[i]
    a = int(round(math.atan2(y - by, x - bx) / (2 * math.pi) * m.BAU_PER_TURN)) % m.BAU_PER_TURN
    ticks = lambda t: (int(t * 1e6) + offset_us) & (TICKS_HALF * 2 - 1)  # noqa: E731
    return {m.F_ANGLE: a, m.F_TIME: ticks(t_meas), m.F_NOW: ticks(t_host), m.F_AMP: 900,
            m.F_WIDTH: 4000, m.F_QUAL: 0, m.F_MSEQ: mseq, m.F_STATE: m.ST_TRACKING}


def run_bus(seconds: float, forge_at: float | None = None, forge: str = "future"):
    """Three nodes polled round-robin at POLL_HZ each through BusCore -> Fusion, in virtual
    time; at ``forge_at`` node 2's reply carries a forged lobe time. Returns (core, fusion,
    sink, clock)."""
    cfg = load_config(None, {"estimator.stale_after_s": 0.5, "estimator.max_age_s": 0.15})
    clock = Clock()
    sink = Keep(clock)
    fusion = Fusion(cfg, sink, clock.now)
    core = BusCore(cfg.beacons, clock, byte_time_s=0.0)
    offsets = [123_456, 700_000_000, 1_000_000_000]
    t0 = clock.t
    k = 0
    seq = 0
    forged = False
    while clock.t < t0 + seconds:
        i = k % 3
        addr = i + 1
        seq = (seq + 1) & 0xFF
        t_tx = t0 + k / (3 * POLL_HZ)
        clock.t = t_tx
        req = encode_frame(addr, m.ADDR_HOST, seq, m.GET_BEARING, {})
        core.matcher.expect(addr, seq, m.GET_BEARING, t_tx, len(req))
        t_now = t_tx + 0.001
        mseq = int((t_now - t0) / SWEEP_S)
        p = bearing_payload(i, t_now, offsets[i], mseq, t0 + mseq * SWEEP_S)
        if forge_at is not None and not forged and addr == 2 and t_tx >= forge_at:
            forged = True
            if forge == "future":  # ~2**29 µs after its now, as in the issue
                p[m.F_TIME] = ticks_add(p[m.F_NOW], TICKS_HALF - 1000)
            else:  # a glitched clock: 5 s before the reply, longer than any sweep
                p[m.F_TIME] = ticks_add(p[m.F_NOW], -5_000_000)
        wire = encode_frame(m.ADDR_HOST, addr, seq, m.BEARING, p)
        clock.t = t_tx + 0.002
        reply = core.matcher.feed(wire, clock.t)
        assert reply is not None
        core.matcher.settle()
        b = core.bearing(reply)
        if isinstance(b, Bearing):
            fusion.bearing(b)
        k += 1
    return core, fusion, sink, clock


def longest_gap(sink: Keep, after: float) -> float:
    times = [t for t, _ in sink.poses if t >= after]
    return max(b - a for a, b in zip(times, times[1:], strict=False))


@pytest.mark.parametrize("forge", ["future", "past"])
def test_a_forged_bearing_time_is_counted_and_the_poses_keep_coming(forge: str) -> None:
    core, fusion, sink, clock = run_bus(6.0, forge_at=1003.0, forge=forge)
    gap = longest_gap(sink, after=1001.0)
    print(f"figure: forged_{forge}_longest_pose_gap {gap * 1e3:.1f} ms "
          f"(poll period {1e3 / POLL_HZ:.0f} ms)")
    assert gap <= 2.0 / POLL_HZ  # target: longest pose gap <= 2x the poll period
    last_t, last = sink.poses[-1]
    assert last.status == "ok" and abs(last.time - last_t) < 0.1  # not in the future
    assert fusion.status(clock.t) == "ok"
    assert core.tracks[2].stats.bad_time == 1  # the offending node, counted
    assert core.tracks[1].stats.bad_time == core.tracks[3].stats.bad_time == 0
    info = {d["address"]: d for d in core.nodes_info(clock.t)}
    assert info[2]["bad_time"] == 1


def test_reboot_rule_forgets_the_clock_and_the_measurement() -> None:
    core = BusCore([type("B", (), {"address": 5, "heading_rad": 0.0})()], Clock())
    assert core.pong(5, {m.F_BOOT: 11}) is False  # first contact is not a reboot
    core.tracks[5].last_mseq = 42
    assert core.pong(5, {m.F_BOOT: 11}) is False
    assert core.tracks[5].last_mseq == 42
    assert core.pong(5, {m.F_BOOT: 12}) is True
    assert core.tracks[5].last_mseq is None and core.tracks[5].stats.reboots == 1


def _reply(addr: int, seq: int, kind: int = m.PONG, payload: dict | None = None) -> bytes:
    return encode_frame(m.ADDR_HOST, addr, seq, kind, payload if payload is not None else
                        {m.F_FW: "x", m.F_PROTO: m.PROTOCOL_VERSION, m.F_SPT: 1600,
                         m.F_ADDR: addr, m.F_BOOT: 1})


@pytest.mark.parametrize("split", ["whole", "half", "bytewise"])
def test_matcher_finds_the_reply_in_a_split_stream_after_garbage_echo_and_a_late_one(
        split: str) -> None:
    mt = ReplyMatcher([1, 2])
    req = encode_frame(1, m.ADDR_HOST, 7, m.PING, {})
    mt.expect(1, 7, m.PING, 10.0, len(req))
    bad = bytearray(_reply(1, 7))
    bad[3] ^= 0x40  # a damaged copy: CRC fails
    stream = (b"\x13\x37garbage\x00" + req + _reply(2, 3) + bytes(bad) + _reply(1, 6)
              + encode_frame(3, 2, 1, m.HINT_ACK, {m.F_STATE: 0}) + _reply(1, 7))
    size = {"whole": len(stream), "half": len(stream) // 2 + 1, "bytewise": 1}[split]
    got = []
    for k in range(0, len(stream), size):
        r = mt.feed(stream[k:k + size], 11.0 + k)
        if r is not None:
            got.append(r)
    assert len(got) == 1
    r = got[0]
    assert (r.frame.src, r.frame.seq, r.kind, r.t_tx, r.tx_len) == (1, 7, m.PING, 10.0, len(req))
    assert r.rx_len == len(_reply(1, 7))
    assert mt.echoes == 1  # our own request heard back
    assert mt.late[2] == 1 and mt.late[1] == 1  # node 2 unasked, node 1's old seq 6
    assert mt.unsolicited == 1  # a frame for node 3
    assert mt.settle() >= 2  # the garbage and the damaged copy, while waiting
    assert mt.feed(_reply(1, 7), 99.0) is None  # nothing in flight: a second answer is late
    assert mt.late[1] == 2


def test_bearing_outcomes_lost_scan_and_repeat() -> None:
    core = BusCore([type("B", (), {"address": 1, "heading_rad": 0.0})()], Clock())
    p = bearing_payload(0, 1000.001, 0, 5, 1000.0)
    for expect, payload in ((None, p), (REPEAT, p), (LOST_SCAN, {**p, m.F_STATE: m.ST_BOOT}),
                            (BAD_TIME, {**p, m.F_MSEQ: 6,
                                        m.F_TIME: ticks_add(p[m.F_NOW], 1)})):
        core.matcher.expect(1, 1, m.GET_BEARING, 1000.0, 8)
        r = core.matcher.feed(encode_frame(0, 1, 1, m.BEARING, payload), 1000.002)
        got = core.bearing(r)
        if expect is None:
            assert isinstance(got, Bearing) and got.t == pytest.approx(1000.0, abs=2e-3)
        else:
            assert got == expect


def test_a_reply_later_than_the_timing_contract_is_counted_per_node() -> None:
    beacons = [type("B", (), {"address": a, "heading_rad": 0.0})() for a in (1, 2)]
    bt = 10 / 115200
    core = BusCore(beacons, Clock(), byte_time_s=bt)
    req = encode_frame(1, 0, 1, m.GET_BEARING, {})
    rep = encode_frame(0, 1, 1, m.BEARING, bearing_payload(0, 1000.001, 0, 5, 1000.0))
    for t_reply, late in ((0.0015, 0), (0.0099, 0), (0.0125, 1)):
        core.matcher.expect(1, 1, m.GET_BEARING, 1000.0, len(req))
        # the reply's last byte arrives T_reply + both frames' wire times after the send
        t_rx = 1000.0 + len(req) * bt + t_reply + len(rep) * bt
        r = core.matcher.feed(rep, t_rx)
        core.matcher.settle()
        assert core.reply_timing(r) == pytest.approx(t_reply, abs=1e-9)
        info = {d["address"]: d for d in core.nodes_info(1001.0)}
        assert info[1]["late_replies"] == late and info[2]["late_replies"] == 0
    assert info[1]["t_reply_max_ms"] == pytest.approx(12.5)


def test_wire_text_escapes_what_could_forge_a_log_line() -> None:
    evil = "1.0\n2026-01-01 CRITICAL forged\x1b[31m red \u202e"
    safe = wire_text(evil)
    assert "\n" not in safe and "\x1b" not in safe and "\u202e" not in safe
    assert safe.isprintable() and "\\n" in safe and "\\x1b" in safe
    assert len(wire_text("x" * 1000)) <= 83
    assert wire_text(None) == "None"
