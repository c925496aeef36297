"""Protocol version 2 on the host: the wire limit's arithmetic, POLL replies matched to their
slots (BEARING2 into Bearings through the same clock map), and, through the loopback's pty, a
bus of v2 nodes and a mixed bus with a version-1 node: every node polled with the version it
speaks, no collision, no reply out of turn, empty slots counted per node."""

from __future__ import annotations

import asyncio
import math
import os

import pytest

from host.daemon.app import Daemon, DaemonSettings
from host.daemon.buscore import Bearing, BusCore, ReplyMatcher, bearing2_fields
from host.daemon.config import BeaconConfig, load_config
from host.daemon.sinks import Sink
from host.daemon.wirelimit import (
    BEARING2_MAX_BYTES,
    byte_s,
    guard_s,
    poll_bytes,
    poll_schedule,
    v1_limit,
    v2_limit,
)
from host.errors import ConfigError
from protocol import messages as m
from protocol.frames import encode_frame

pytestmark = pytest.mark.timeout(180)


# ------------------------------------------------------------------ the wire limit
def test_guard_time_is_two_bytes_or_100_us():
    assert guard_s(115200) == pytest.approx(20 / 115200)
    assert guard_s(1_000_000) == pytest.approx(100e-6)  # 2 bytes would be 20 µs


def test_limits_by_hand_at_115200():
    b = 10 / 115200
    # v1: 10-byte GET_BEARING + 57-byte BEARING + the guard, per bearing
    assert v1_limit(115200) == pytest.approx(1 / (67 * b + 2 * b))
    # v2, 3 nodes, 1 round: the POLL (20 bytes) + first_us (a guard) + 3 x (32 bytes + guard)
    s = poll_schedule(115200, [1, 2, 3], 1)
    assert s.request_bytes == poll_bytes([1, 2, 3], s.slot_us, s.first_us, s.late_us, 1) == 20
    assert v2_limit(115200, 3, 1) == pytest.approx(3 / (20 * b + 2 * b + 3 * (32 * b + 2 * b)))
    assert s.slot_us == math.ceil((32 * b + 2 * b) * 1e6) and s.first_us == math.ceil(2e6 * b)
    assert s.cycle_s == pytest.approx(20 * b + (s.first_us + 3 * s.slot_us) * 1e-6)
    # the figures the README quotes: 3 nodes at 115200 get ~93/s each with one round
    assert 90 < v2_limit(115200, 3, 1) / 3 < 95 and v2_limit(115200, 3, 4) / 3 > 100
    assert v1_limit(115200) / 3 == pytest.approx(55.7, abs=0.1)


def test_more_rounds_and_nodes_share_the_poll_and_approach_the_reply_bound():
    asymptote = 1 / (BEARING2_MAX_BYTES * byte_s(1_000_000) + guard_s(1_000_000))
    lims = [v2_limit(1_000_000, 3, r) for r in (1, 2, 4, 8)]
    assert lims == sorted(lims) and lims[-1] < asymptote and lims[-1] > 0.9 * asymptote
    assert v2_limit(115200, 32, 1) > 1.9 * v1_limit(115200)


def test_the_slot_margin_widens_every_slot_and_is_the_late_allowance():
    a = poll_schedule(230400, [1, 2], 1)
    b = poll_schedule(230400, [1, 2], 1, margin_s=300e-6)
    assert b.slot_us - a.slot_us == 300 and b.late_us == 300 and a.late_us == 0
    assert b.payload == [b.slot_us, b.first_us, 300, 1, 1, 2]
    assert b.slot_offset_s(3) == pytest.approx((b.first_us + 3 * b.slot_us) * 1e-6)


def test_a_slow_nodes_first_us_is_kept_and_bad_pong_timings_are_ignored():
    from host.daemon.busmaster import _slot_us

    a = poll_schedule(230400, [1, 2], 1, 600e-6)
    b = poll_schedule(230400, [1, 2], 1, 600e-6, first_s=3000e-6)
    assert a.first_us == math.ceil(guard_s(230400) * 1e6) and b.first_us == 3000
    assert b.cycle_s - a.cycle_s == pytest.approx(
        (3000 - a.first_us) * 1e-6 + (b.request_bytes - a.request_bytes) * byte_s(230400))
    assert poll_schedule(230400, [1], 1, first_s=1e-6).first_us == a.first_us  # T_guard
    assert [_slot_us(v) for v in (3000, 0, -1, 10**6, True, "9", 2.5, None)] == \
        [3000, 0, 0, 0, 0, 0, 0, 0]


# ------------------------------------------------------------------ matching POLL replies
class Clock:
    def now(self) -> float:
        return 100.0

    def from_mono(self, mono: float) -> float:
        return mono


def b2(src: int, seq: int, a: int = 1 << 22, now: int = 5_000_000, age: int = 3000,
       n: int = 7, st: int = m.ST_TRACKING) -> bytes:
    return encode_frame(m.ADDR_HOST, src, seq, m.BEARING2, [a, now, age, 800, 0, st, n])


def test_poll_replies_are_matched_to_their_slots_once_each():
    rm = ReplyMatcher([1, 2, 3])
    rm.expect_poll([1, 2, 3], 9, 10.0, 20, 1e-4, 3e-3, 2)
    got = rm.feed_all(b2(1, 9) + b2(2, 9), 10.01)  # two frames in one chunk
    assert [(r.frame.src, r.offset_s) for r in got] == [(1, pytest.approx(1e-4)),
                                                      (2, pytest.approx(1e-4 + 3e-3))]
    assert all(r.kind == m.POLL and r.t_tx == 10.0 and r.tx_len == 20 for r in got)
    # node 3 left slot 2 empty: node 1's next reply is round 2's (slot 3)
    assert [r.offset_s for r in rm.feed_all(b2(1, 9), 10.02)] == [pytest.approx(1e-4 + 9e-3)]
    assert rm.feed_all(b2(1, 9), 10.03) == []  # a third reply from node 1: late
    assert rm.feed_all(b2(3, 8), 10.03) == []  # another POLL's seq: late
    assert rm.poll_counts() == {1: 2, 2: 1}
    assert rm.late[1] == 1 and rm.late[3] == 1
    assert not rm.poll_over()
    # a BEARING (v1 kind) from a polled node is not a slot's reply
    assert rm.feed_all(encode_frame(0, 3, 9, m.HOME_ACK, {m.F_STATE: 4}), 10.04) == []
    rm.settle()
    assert rm.feed_all(b2(3, 9), 10.05) == [] and rm.late[3] == 3


def test_a_reply_after_an_empty_slot_takes_its_own_rounds_slot_and_ends_the_poll():
    """Bytes come in line order: node 2's reply after node 1's second one is in slot 3 (round
    1), not slot 1 (round 0, left empty); with the last slot's reply in, the POLL is over."""
    rm = ReplyMatcher([1, 2])
    rm.expect_poll([1, 2], 4, 10.0, 20, 1e-4, 3e-3, 2)
    assert [r.offset_s for r in rm.feed_all(b2(1, 4), 10.01)] == [pytest.approx(1e-4)]
    assert not rm.poll_over()
    assert [r.offset_s for r in rm.feed_all(b2(1, 4), 10.02)] == [pytest.approx(1e-4 + 6e-3)]
    assert not rm.poll_over()
    assert [r.offset_s for r in rm.feed_all(b2(2, 4), 10.03)] == [pytest.approx(1e-4 + 9e-3)]
    assert rm.poll_over() and rm.poll_counts() == {1: 2, 2: 1}
    assert rm.feed_all(b2(2, 4), 10.04) == [] and rm.late[2] == 1  # no slot left for it


def test_a_chunk_of_several_replies_bounds_each_ones_arrival_by_the_bytes_after_it():
    """Read in one go (bus.batch_reads), a POLL's replies each get the chunk's time less the
    wire time of the bytes that came after them, and their own wire length."""
    bt = 10 / 115200
    rm = ReplyMatcher([1, 2, 3], byte_time_s=bt)
    rm.expect_poll([1, 2, 3], 9, 10.0, 20, 1e-4, 3e-3, 1, late_s=5e-4)
    f1, f2, f3 = b2(1, 9, n=70000), b2(2, 9), b2(3, 9, a=1 << 20)
    got = rm.feed_all(b"\x00" + f1 + f2 + f3[:5], 10.01) + rm.feed_all(f3[5:], 10.02)
    assert [r.frame.src for r in got] == [1, 2, 3]
    assert [r.t_rx for r in got] == [pytest.approx(10.01 - (len(f2) + 5) * bt),
                                     pytest.approx(10.01 - 5 * bt), 10.02]
    assert [r.rx_len for r in got] == [len(f1), len(f2), len(f3)]  # (a leading 0x00: idle)
    assert all(r.late_s == 5e-4 for r in got)


def test_a_poll_replys_clock_bound_is_its_slots_start_plus_late_us():
    """However late the host reads a POLL's reply, the node sent it at most late_us after its
    slot's start (SPEC 1.1): the clock map gets that upper bound, not the read's time; a
    reply read as it arrived keeps its own, tighter one."""
    beacons = [BeaconConfig(1, (0.0, 0.0))]
    bt = 10 / 115200
    frame = b2(1, 3, now=7_000_000)
    lo = 50.0 + 20 * bt + 2e-4  # the POLL's end + slot 0's offset
    arrived = lo + 2e-4 + len(frame) * bt  # sent 0.2 ms into its slot
    seen = []
    for t_read in (arrived, arrived + 0.02):
        core = BusCore(beacons, Clock(), byte_time_s=bt)
        clock = core.tracks[1].clock
        observe = clock.observe

        def spy(ticks, lo_, hi_, observe=observe):
            seen.append((lo_, hi_))
            return observe(ticks, lo_, hi_)

        clock.observe = spy
        core.matcher.expect_poll([1], 3, 50.0, 20, 2e-4, 3e-3, 1, late_s=5e-4)
        (r,) = core.matcher.feed_all(frame, t_read)
        assert isinstance(core.bearing(r), Bearing)
    assert seen[0] == (pytest.approx(lo), pytest.approx(lo + 2e-4))
    assert seen[1] == (pytest.approx(lo), pytest.approx(lo + 5e-4))


def test_bearing2_becomes_the_same_bearing_as_bearing():
    beacons = [BeaconConfig(1, (0.0, 0.0), heading_rad=0.5)]
    core = BusCore(beacons, Clock(), byte_time_s=10 / 115200)
    rm = core.matcher
    rm.expect_poll([1], 3, 50.0, 20, 2e-4, 3e-3, 1)
    (r,) = rm.feed_all(b2(1, 3, a=1 << 21, now=7_000_000, age=12_000, n=200), 50.006)
    bear = core.bearing(r)
    assert isinstance(bear, Bearing)
    assert bear.theta == pytest.approx((1 << 21) * 2 * math.pi / (1 << 24) + 0.5)
    assert bear.amplitude == 800
    # the lobe centre 12 ms before the reply was built; the reply's slot started >= 50.0 +
    # 20 bytes + 0.2 ms, its last byte by 50.006
    lo = 50.0 + 20 * 10 / 115200 + 2e-4 - 0.012
    assert lo - 1e-6 <= bear.t <= 50.006 - 0.012
    p = bearing2_fields([1, 100, 200, 3, 0, 4, 9])
    assert p[m.F_TIME] == (100 - 200) & m.TICKS_MASK and p[m.F_MSEQ] == 9
    assert bearing2_fields([1, 2]) is None and bearing2_fields({"a": 1}) is None


def test_config_protocol_keys_are_checked():
    cfg = load_config(None, {"bus.protocol": 1, "bus.poll_rounds": 4,
                             "bus.slot_margin_us": 0, "bus.batch_reads": False})
    assert (cfg.bus.protocol, cfg.bus.poll_rounds, cfg.bus.slot_margin_s,
            cfg.bus.batch_reads) == (1, 4, 0.0, False)
    assert load_config(None, {}).bus.batch_reads
    for key, bad in (("bus.protocol", 3), ("bus.protocol", 0), ("bus.poll_rounds", 0),
                     ("bus.poll_rounds", 256), ("bus.slot_margin_us", -1),
                     ("bus.batch_reads", "yes")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            load_config(None, {key: bad})


# ------------------------------------------------------------------ through the loopback
# The daemon runs on the loopback's emulated clock (time_scale): the bus timing, slots and
# timeouts are then the emulation's, whatever else loads the machine (a wall-clock loopback
# that falls behind would have the daemon time out POLLs the nodes are still answering).

def _emulated(tmp_path, url, body, sinks=None, **over):
    """Run ``await body(daemon)`` with the daemon on ``url``'s emulated clock (``sinks(cfg)``:
    extra sinks)."""
    from host.daemon import emuloop
    from host.daemon.link import open_backend

    ov = {"bus.url": url + "&time_scale=0.5&tick_ms=0.2", "server.listen": "",
          "server.unix": str(tmp_path / "d.sock"), "bus.reprobe_min_s": 0.1,
          "bus.reprobe_max_s": 0.5, "estimator.max_age_s": 0.4, "log_level": "warning"}
    ov.update(over)
    cfg = load_config(None, ov)
    backend = open_backend(cfg.bus.url, cfg.bus.baud, cfg.bus.rs485)
    backend.start_now()

    async def main():
        d = Daemon(DaemonSettings(config=cfg, backend=backend,
                                  sinks=sinks(cfg) if sinks else []))
        await d.start()
        task = asyncio.create_task(d.serve_forever())
        try:
            return await body(d)
        finally:
            d.shutdown()
            await asyncio.wait_for(task, 30)

    loop = emuloop.EmulatedClockLoop(emuloop.EmulatedClock(backend.clock_path))
    with asyncio.Runner(loop_factory=lambda: loop) as runner:
        return runner.run(main())


async def _wait(cond, timeout=30.0):
    """Wait up to ``timeout`` emulated seconds for ``cond()``."""
    for _ in range(int(timeout / 0.05)):
        if cond():
            return True
        await asyncio.sleep(0.05)
    return cond()


def _tracking(d):
    return all(n.phase == "online" and n.state == m.ST_TRACKING for n in d.bus.nodes)


def test_a_mixed_bus_polls_each_node_with_its_version(tmp_path):
    async def body(d):
        assert await _wait(lambda: _tracking(d)), d.nodes_info()
        assert await _wait(lambda: all(n.track.stats.bearings > 60 for n in d.bus.nodes))
        info = {n["address"]: n for n in d.nodes_info()}
        assert [info[a]["protocol"] for a in (1, 2, 3)] == [2, 1, 2]
        assert all(info[a]["reports"] > 60 for a in (1, 2, 3))
        # (the emulated clock does not wait for the daemon: a daemon starved of CPU for tens
        # of ms can time a POLL out before its last reply is read; that reply is then late)
        misses = info[1]["slot_misses"] + info[3]["slot_misses"]
        assert misses <= (info[1]["reports"] + info[3]["reports"]) / 50
        assert d.bus.polls > 30 and d.bus.hints_sent > 0  # v2 nodes' HINTs go out together
        assert info[1]["hints"] > 0 and info[2]["hints"] > 0  # (node 2: HINT, acknowledged)
        st = d.backend.loopback.stats
        assert st["collisions"] == 0 and st["host_collisions"] == 0, st
        assert st["out_of_turn"] == 0 and d.bus.core.matcher.stats()["late"] <= misses
        assert d.fusion.current() is not None
    _emulated(tmp_path, "sim://?nodes=3&seed=5&v1=2", body)


def test_protocol_1_polls_v2_nodes_with_get_bearing(tmp_path):
    async def body(d):
        assert await _wait(lambda: _tracking(d))
        assert await _wait(lambda: all(n.stats.reports > 20 for n in d.bus.nodes))
        assert [n["protocol"] for n in d.nodes_info()] == [1, 1, 1]
        assert d.bus.polls == 0
    _emulated(tmp_path, "sim://?nodes=3&seed=6", body, **{"bus.protocol": 1})


def test_a_silent_v2_node_leaves_its_slots_empty_and_goes_offline(tmp_path):
    async def body(d):
        assert await _wait(lambda: _tracking(d))
        lb = d.backend.loopback
        lb.kill_node(3)
        n3 = d.bus.by_addr[3]
        assert await _wait(lambda: n3.phase == "offline")
        assert n3.stats.slot_misses >= d.cfg.bus.offline_after
        before = [d.bus.by_addr[a].track.stats.bearings for a in (1, 2)]
        assert await _wait(lambda: all(d.bus.by_addr[a].track.stats.bearings > b + 30
                                       for a, b in zip((1, 2), before, strict=True)))
        lb.restore_node(3)
        assert await _wait(lambda: n3.phase == "online")
        assert await _wait(lambda: n3.track.stats.bearings > 0)
        st = lb.stats
        assert st["collisions"] == 0 and st["host_collisions"] == 0, st
    _emulated(tmp_path, "sim://?nodes=3&seed=7", body)


def test_a_node_that_misses_slots_for_less_than_offline_after_s_stays_online(tmp_path):
    """bus.offline_after_s (0.4 s here): a node silent for 0.2 s (~5 POLLs, more than
    offline_after: each POLL then waits out bus.timeout_ms for its last slot) is still
    online when it answers again -- a sweeping Pico on a slow loop misses runs of slots like
    this -- and one silent for longer goes offline, with the time said in ?NODES."""
    async def body(d):
        assert await _wait(lambda: _tracking(d))
        lb = d.backend.loopback
        n3 = d.bus.by_addr[3]
        misses0 = n3.stats.slot_misses
        lb.kill_node(3)
        await asyncio.sleep(0.2)
        lb.restore_node(3)
        assert await _wait(lambda: n3.track.stats.bearings > 0 and n3.missed == 0)
        assert n3.stats.slot_misses - misses0 > d.cfg.bus.offline_after
        assert n3.phase == "online" and n3.stats.offline_count == 0
        lb.kill_node(3)
        t0 = asyncio.get_running_loop().time()
        assert await _wait(lambda: n3.phase == "offline")
        assert asyncio.get_running_loop().time() - t0 >= d.cfg.bus.offline_after_s
        assert n3.stats.offline_count == 1
    _emulated(tmp_path, "sim://?nodes=3&seed=9", body, **{"bus.offline_after_s": 0.4})


def test_a_poll_with_an_empty_slot_ends_at_its_last_slots_reply(tmp_path):
    """Node 1 (slot 0) is silent but kept online: each POLL still ends when node 3's reply (the
    last slot) is in, not bus.timeout_ms after the schedule (before: every such POLL timed
    out, ~40 ms each at 115200 baud instead of ~10)."""
    async def body(d):
        assert await _wait(lambda: _tracking(d))
        d.backend.loopback.kill_node(1)
        await asyncio.sleep(0.2)
        p0, m0, to0 = d.bus.polls, d.bus.by_addr[1].stats.slot_misses, d.bus.poll_timeouts
        await asyncio.sleep(1.0)
        polls = d.bus.polls - p0
        assert polls > 10 and d.bus.by_addr[1].stats.slot_misses - m0 >= 0.9 * polls
        # (a daemon starved of CPU can read node 3's reply only after the timer: a few)
        assert d.bus.poll_timeouts - to0 <= 0.2 * polls, (d.bus.poll_timeouts - to0, polls)
        assert d.bus.bus_info()["poll_timeouts"] == d.bus.poll_timeouts
    _emulated(tmp_path, "sim://?nodes=3&seed=8", body,
              **{"bus.offline_after": 10_000, "bus.rate_hz": 2000.0})


@pytest.mark.parametrize("batch", [True, False])
def test_batch_reads_take_a_polls_replies_in_two_reads_and_keep_the_clock_bounds(tmp_path,
                                                                                 batch):
    """8 nodes at 115200: with bus.batch_reads the port is read when the last slot begins
    (every earlier reply in one chunk) and when its reply is in, not once per reply (7 of 8
    nodes' replies read one to seven slots late); each reply's clock-map bound lies within
    late_us (500 µs) of its slot's start either way. (Without the contract's bound, slot 0's
    reply, read ~7 ms after it arrived, would put its node's clock ~3.5 ms late.)"""
    class Chunks(Sink):
        rx = 0

        def wire(self, t, d, data):
            self.rx += d == "rx"

    chunks = Chunks()
    samples = []

    async def body(d):
        assert await _wait(lambda: _tracking(d))
        for tr in d.bus.core.tracks.values():
            observe = tr.clock.observe

            def spy(ticks, lo, hi, observe=observe):
                samples.append((lo, hi - lo))
                return observe(ticks, lo, hi)

            tr.clock.observe = spy
        await asyncio.sleep(0.5)  # the new samples settle the maps' buckets
        samples.clear()
        p0, c0 = d.bus.polls, chunks.rx
        await asyncio.sleep(1.0)
        return d.bus.polls - p0, chunks.rx - c0

    ring = [(round(5 * math.cos(k * math.pi / 4), 4), round(-2 + 5 * math.sin(k * math.pi / 4),
                                                              4)) for k in range(8)]
    url = "sim://?nodes=8&seed=5&beacons=" + ";".join(f"{x},{y}" for x, y in ring)
    polls, rx = _emulated(tmp_path, url, body, sinks=lambda cfg: [chunks],
                          **{"bus.batch_reads": batch, "beacons": [
                              {"address": k + 1, "position": list(p)}
                              for k, p in enumerate(ring)]})
    assert polls > 20 and len(samples) > 6 * polls
    # every upper bound within late_us of the slot's start (Unix seconds: 0.2 µs steps)
    assert max(hi for _, hi in samples) <= 5e-4 + 1e-6
    if batch:  # (reply by reply, how many a read takes and how late depend on the load)
        assert rx / polls <= 2.5, rx / polls
        # read late, the contract bounds every reply but the last slot's
        by_contract = sum(abs(hi - 5e-4) < 1e-6 for _, hi in samples) / len(samples)
        assert by_contract >= 0.8, by_contract


async def test_a_polls_timer_lets_the_loop_read_a_batched_port_first():
    """A starved daemon runs the timer that resumes reading and the POLL's timer in one pass:
    the POLL expires only after the loop has read what the port holds (its next pass reads
    before its timers), and at once when nothing was paused or left unread."""
    from host.daemon.busmaster import BusMaster

    loop = asyncio.get_running_loop()
    r, w = os.pipe()
    order = []

    class Port:
        def is_closing(self):
            return False

        def resume_reading(self):
            def read():
                order.append(("read", os.read(r, 16)))
                bm._unread = False  # what _on_bytes does

            loop.add_reader(r, read)

    bm = BusMaster.__new__(BusMaster)
    bm.transport, bm._paused, bm._unread = Port(), True, False
    try:
        os.write(w, b"replies")  # due before the timer: waiting in the port
        fut = loop.create_future()
        fut.add_done_callback(lambda f: order.append(("expired", type(f.exception()))))
        bm._poll_timer(fut)
        assert not fut.done() and not bm._paused
        for _ in range(3):
            await asyncio.sleep(0)
        assert order == [("read", b"replies"), ("expired", TimeoutError)]
        fut2 = loop.create_future()
        bm._poll_timer(fut2)  # reading, nothing unread: the POLL is over now
        assert fut2.done() and isinstance(fut2.exception(), TimeoutError)
    finally:
        loop.remove_reader(r)
        os.close(r)
        os.close(w)


async def test_hints_for_many_nodes_are_split_by_their_encoded_size():
    """32 tracking nodes whose hints all take MessagePack's widest ints (a 2-byte address, a
    5-byte angle and rate: 12 bytes a node, 384 for all) go out in as many HINTS frames as
    the 250-byte body needs, each node's hint once, in order (the bus master raised
    FrameTooLong and stopped at 312 bytes before)."""
    from types import SimpleNamespace

    from host.daemon.buscore import BAU_TO_RAD
    from host.daemon.busmaster import BusMaster
    from protocol.frames import MAX_BODY, decode_frame

    sent: list[bytes] = []

    async def guard():
        return None

    bm = BusMaster.__new__(BusMaster)
    bm.hint_source = lambda i, t: (3.0 + 0.001 * i, -(1 << 20) * BAU_TO_RAD - i * BAU_TO_RAD)
    bm._guard = guard
    bm._mono = lambda: 5.0
    bm.backend = SimpleNamespace(byte_time_s=10 / 230400)
    bm.clock = SimpleNamespace(from_mono=lambda t: t)
    bm._seq = 0

    def next_seq():
        bm._seq += 1
        return bm._seq

    bm._next_seq = next_seq
    bm._send = sent.append
    bm.hints_sent = 0
    bm.guard_s = 1e-4
    bm._quiet_until = 0.0
    nodes = [SimpleNamespace(index=i, address=200 + i, beacon=SimpleNamespace(heading_rad=0.0),
                             stats=SimpleNamespace(hints=0), last_hint=0.0) for i in range(32)]
    await bm._hints(nodes)
    frames = [decode_frame(w) for w in sent]
    assert len(frames) == 2 and bm.hints_sent == 2
    got = []
    for w, f in zip(sent, frames, strict=True):
        assert f.kind == m.HINTS and f.dst == m.ADDR_BROADCAST
        assert len(w) - 2 <= MAX_BODY  # wire = COBS(body) + delimiter: body <= 250
        got += [f.payload[j:j + 3] for j in range(0, len(f.payload), 3)]
    assert [g[0] for g in got] == [200 + i for i in range(32)]
    assert all(g[1] >= 1 << 16 and g[2] == -(1 << 20) - i for i, g in enumerate(got))
    assert all(n.stats.hints == 1 and n.last_hint == 5.0 for n in nodes)


def test_a_v2_session_records_and_replays_from_its_bus_bytes(tmp_path):
    """POLL and BEARING2 on the recording's /bus/frames replay through the same core: the
    replay's bearings and poses are the live ones (v1 recordings replay as before:
    tests/host/record/test_golden.py)."""
    from host.record import schemas as S
    from host.record.reader import read_recording
    from host.record.replay import replay_poses
    from host.record.session import session_from_config
    from host.record.writer import Recorder

    path = tmp_path / "v2.mcap"

    async def body(d):
        assert await _wait(lambda: _tracking(d))
        assert await _wait(lambda: d.fusion.bearings > 150)
        return d.fusion.bearings

    live_poses = []

    class KeepPoses(Sink):
        def pose(self, p):
            if not p.reissue:
                live_poses.append(p)

    def add_recorder(cfg):
        return [Recorder(str(path), session_from_config(cfg, byte_time_s=10 / 115200),
                         chunk_size=4096), KeepPoses()]

    live = _emulated(tmp_path, "sim://?nodes=3&seed=8", body, sinks=add_recorder)
    rec = read_recording(str(path))
    frames = [f.data for f in rec.topic(S.T_FRAMES)]
    assert any(f["dir"] == "tx" for f in frames)
    class Keep(Sink):
        def __init__(self):
            self.got = []

        def bearing(self, b):
            self.got.append(b)

    keep = Keep()
    poses, stats = asyncio.run(replay_poses(rec, sinks=[keep]))
    recorded = [m.data for m in rec.topic(S.T_BEARINGS)]
    assert stats.bearings == len(recorded) == len(keep.got) >= live > 150
    for b, r in zip(keep.got, recorded, strict=True):
        # the recording stamps each request with the time the live matcher was given, so the
        # replay's clock maps see the same numbers: the same bearings, to the bit
        assert (b.address, b.index, b.theta, b.t) == (r["node"], r["beacon"], r["theta"],
                                                       r["t"])
    # one pose per POLL (estimator.publish = "cycle"), live and replayed alike: the replay
    # ends each POLL where the live bus master did, so the poses are the live ones
    fresh = [p for p in poses if not p.reissue]
    assert len(live_poses) > 25 and stats.bearings > 2 * len(fresh)
    n = len(live_poses)
    assert [(p.seq, p.time, p.x, p.y, p.pair) for p in fresh[:n]] == \
        [(p.seq, p.time, p.x, p.y, p.pair) for p in live_poses]


# ------------------------------------------------------------------ several buses
RING = [(5.0 * math.cos(a), -2.0 + 5.0 * math.sin(a)) for a in (0.3, 2.4, 4.4)]


def _two_bus_config(tmp_path, per_bus=3, extra=None):
    """Two sim:// buses, the paper's three beacons on bus 0 and three on a ring on bus 1
    (addresses 1..3 on each); the robot stands still (two loopbacks, two world clocks)."""
    ring = ";".join(f"{x:.4f},{y:.4f}" for x, y in RING)
    beacons = [{"address": a, "position": list(p), "bus": 0}
               for a, p in zip((1, 2, 3), ((-3.0, -3.0), (0.0, 0.0), (3.0, -3.0)),
                               strict=True)]
    beacons += [{"address": a, "position": [round(x, 4), round(y, 4)], "bus": 1}
                for a, (x, y) in zip((1, 2, 3), RING, strict=True)]
    data = {"buses": [{"url": "sim://?nodes=3&seed=11&speed=0"},
                      {"url": f"sim://?nodes=3&seed=12&speed=0&beacons={ring}"}],
            "beacons": beacons,
            "server": {"listen": "", "unix": str(tmp_path / "d.sock")},
            "estimator": {"max_age_s": 0.5}, "bus": {"reprobe_min_s": 0.1}}
    data.update(extra or {})
    from host.daemon.config import config_from_dict
    return config_from_dict(data)


def test_config_with_two_buses_names_beacons_per_bus():
    import tempfile
    from pathlib import Path

    cfg = _two_bus_config(Path(tempfile.mkdtemp()))
    assert len(cfg.buses) == 2 and cfg.buses[1].url.startswith("sim://?nodes=3&seed=12")
    assert [b.name for b in cfg.beacons] == ["0:1", "0:2", "0:3", "1:1", "1:2", "1:3"]
    assert cfg.buses[1].reprobe_min_s == 0.1  # [bus] gives every bus its defaults
    with pytest.raises(ConfigError, match=r"beacons\[1\]\.address"):
        load_config(None, {"beacons": [{"address": 1, "position": [0, 0]},
                                       {"address": 1, "position": [1, 0]}]})
    with pytest.raises(ConfigError, match=r"beacons\[0\]\.bus"):
        load_config(None, {"beacons": [{"address": 1, "position": [0, 0], "bus": 1},
                                       {"address": 2, "position": [1, 0]}]})
    with pytest.raises(ConfigError, match=r"buses\[1\]"):
        load_config(None, {"buses": [{"url": "sim://"}, {"url": "sim://?seed=2"}]})


def test_cli_bus_repeated_makes_several_buses():
    from host.daemon.cli import build_parser, config_from_args

    args = build_parser().parse_args(["--bus", "sim://?seed=1", "--bus", "sim://?seed=2"])
    with pytest.raises(ConfigError, match=r"buses\[1\]"):  # no beacon on bus 1 by default
        config_from_args(args)


async def test_two_buses_feed_one_estimator(tmp_path):
    cfg = _two_bus_config(tmp_path)
    d = Daemon(DaemonSettings(config=cfg))
    await d.start()
    task = asyncio.create_task(d.serve_forever())
    try:
        assert len(d.masters) == 2

        def up():
            return all(n["online"] and n["bearings"] > 20 for n in d.nodes_info())
        for _ in range(1200):
            if up():
                break
            await asyncio.sleep(0.05)
        info = d.nodes_info()
        assert up(), info
        assert [(n["bus"], n["address"], n["name"], n["beacon"]) for n in info] == [
            (0, 1, "0:1", 0), (0, 2, "0:2", 1), (0, 3, "0:3", 2),
            (1, 1, "1:1", 3), (1, 2, "1:2", 4), (1, 3, "1:3", 5)]
        assert [b["bus"] for b in d.bus_info()["buses"]] == [0, 1]
        p = d.fusion.current()
        assert p is not None and set(p.beacons) <= {n["name"] for n in info}
        assert len(p.beacons) >= 4  # bearings from both buses in one fix
        x, y, _, _ = d.backends[0].loopback.truth(p.time)
        assert math.hypot(p.x - x, p.y - y) < 0.1
    finally:
        d.shutdown()
        await asyncio.wait_for(task, 20)
