"""The bus core: replies matched to requests, BEARING replies turned into Bearings. No I/O.

Two parts, in the spirit of pymodbus' transaction / framer split; neither holds a port, a timer
or a task, and the live bus master (``host.daemon.busmaster``) and the replay
(``host.record.replay``) drive them through the same public methods::

    request sent ──▶ ReplyMatcher.expect(addr, seq, kind, t_tx, tx_len)
    POLL sent    ──▶ ReplyMatcher.expect_poll(addrs, seq, t_tx, tx_len, first_s, slot_s, rounds)
    bytes read   ──▶ ReplyMatcher.feed_all(data, t_rx) ──▶ [Reply]      (echo, late,
                     ReplyMatcher.settle() ──▶ bad frames while waiting   unsolicited counted)
    Reply        ──▶ BusCore.bearing(reply) ──▶ Bearing | the reason it is not one
    PONG         ──▶ BusCore.pong(addr, payload) ──▶ rebooted?           (the reboot rule)

Times are the caller's "monotonic" seconds (the event loop's ``time()`` live, the recorded host
time in a replay); ``clock.from_mono`` maps them to host Unix time. A reply's node ``now`` was
read between the end of the request on the wire (``lo``) and the arrival of the reply's last
byte less the reply's own wire time (``hi``); that window feeds the node's clock map
(``host.daemon.clock.NodeClock``), which maps the bearing's lobe-centre ``t`` to host time.

Every timestamp from the bus is checked against that clock map: ``now`` by the map itself (a
contradiction resets it and is counted as a clock reset), ``t`` against ``now``: a lobe centre
after the reply was built, or more than one sweep (``max_age_s``) before it, is not a
measurement this node can have made; it is dropped and counted per node (``bad_time``), so one
forged or glitched frame cannot move a beacon's newest time into the future.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Protocol

from host.daemon.clock import DEFAULT_WRAP_BITS, NodeClock
from protocol import messages as m
from protocol.frames import Frame, FrameDecoder
from protocol.ticks import ticks_diff

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi
BAU_TO_RAD = TWO_PI / m.BAU_PER_TURN
REJECT_Q = m.Q_NONE | m.Q_MULTIPLE  # bearings with these flags never reach the estimator
#: States in which a polled node has lost its scan (reboot, reset): it must be re-initialised.
LOST_SCAN_STATES = (m.ST_BOOT, m.ST_IDLE, m.ST_HOMING, m.ST_FAULT)
#: The longest a new bearing's lobe centre may lie before the reply carrying it: one sweep. The
#: reference firmware's longest is a full turn plus its margins (1600 + 2 * 24 steps) at its
#: 1000 steps/s start speed, 1.65 s; tracking sweeps take ~30 ms.
MAX_SWEEP_S = 2.0
WIRE_TEXT_MAX = 80  # characters of a bus string kept for a log line


def wire_text(value: Any, limit: int = WIRE_TEXT_MAX) -> str:
    """``value`` (something that came off the wire) made safe for one log line: control
    characters, escapes and non-ASCII shown as Python escapes, at most ``limit`` characters."""
    text = value if isinstance(value, str) else repr(value)
    safe = text.encode("unicode_escape").decode("ascii")  # \n, \x1b, \u202e, \\ ...
    return safe if len(safe) <= limit else safe[:limit] + "..."


class MonoClock(Protocol):
    """What the core needs of a host clock: monotonic seconds -> host Unix seconds."""

    def from_mono(self, mono: float) -> float: ...


@dataclass(frozen=True)
class Bearing:
    """One measured bearing, already in the world frame and in host time."""

    address: int
    index: int  # position of the beacon in the config (estimator's beacon index)
    t: float  # host Unix time of the measurement (lobe centre)
    theta: float  # global azimuth, rad, CCW from +x
    rx_mono: float = 0.0  # host monotonic time its frame arrived
    quality: int = 0
    amplitude: int = 0


@dataclass(frozen=True)
class Reply:
    """A reply matched to the request in flight, with the times the clock map needs."""

    frame: Frame
    kind: int  # the request's kind
    t_tx: float  # when the request was handed to the port (monotonic s)
    tx_len: int  # the request's wire length, bytes
    t_rx: float  # when the chunk ending the reply arrived (monotonic s)
    rx_len: int  # wire length of the newest complete frame in that chunk, bytes
    #: POLL: seconds from the POLL's last byte to the start of this reply's slot (the node
    #: built it no earlier: a tighter lower bound for its clock map); 0 for other requests
    offset_s: float = 0.0
    #: POLL: the POLL's late_us (s): by the timing contract (SPEC 1.1) the node's ``now`` is
    #: its slot's start and it sends no later than this after it, so ``now`` is at most this
    #: after the slot's start as the host reckons it (an upper bound for the clock map that
    #: does not depend on when the host read the reply); inf for other requests
    late_s: float = float("inf")


@dataclass
class _Expected:
    addr: int
    seq: int
    kind: int
    t_tx: float
    tx_len: int
    bad_before: int
    answered: bool = False
    # a POLL: its addresses in slot order, slot timing, and replies matched per address
    addrs: tuple[int, ...] = ()
    first_s: float = 0.0
    slot_s: float = 0.0
    rounds: int = 0
    got: Counter[int] | None = None
    last: int = -1  # the slot of the newest reply matched (slots run 0 .. rounds * N - 1)
    late_s: float = float("inf")  # the POLL's late_us

    def poll_match(self, src: int) -> float | None:
        """The slot offset of ``src``'s next reply to this POLL, None if none is owed.

        Bytes arrive in the order they were on the line, so the reply is in ``src``'s first
        slot after the newest one matched: a node that left a slot empty and answers in the
        next round gets that round's offset, not the one it missed."""
        got = self.got
        if got is None or src not in self.addrs:
            return None
        n = len(self.addrs)
        j = self.last + 1
        j += (self.addrs.index(src) - j) % n
        if j >= self.rounds * n:
            return None
        self.last = j
        got[src] += 1
        return self.first_s + j * self.slot_s


class ReplyMatcher:
    """Frames from received bytes, matched to the one request in flight.

    ``expect()`` names the request just sent; ``feed()`` takes every received chunk and returns
    the reply to it (at most once); ``settle()`` ends the wait (answered or timed out). Frames
    the host sent itself (heard back on a half-duplex line) are ``echoes``; frames for another
    destination or from an unknown node are ``unsolicited``; a known node's frame that matches
    nothing in flight is ``late[address]`` (its request had timed out, or it answered twice).
    """

    def __init__(self, addresses: Iterable[int], byte_time_s: float = 0.0) -> None:
        self.known = frozenset(addresses)
        self.byte_time_s = byte_time_s  # wire time of one byte (0: unknown / not paced)
        self.decoder = FrameDecoder()
        self.echoes = 0
        self.unsolicited = 0
        self.late: Counter[int] = Counter()
        self._expected: _Expected | None = None
        self._since_delim = 0  # bytes since the last 0x00 (the frame being received)
        self._old_frames = 0
        self._old_discarded = 0
        self._old_rejected: Counter[str] = Counter()

    def bad_frames(self) -> int:
        """Frames the decoders have rejected so far (CRC, truncation, garbage...)."""
        return sum(self.decoder.rejected.values()) + sum(self._old_rejected.values())

    def expect(self, addr: int, seq: int, kind: int, t_tx: float, tx_len: int) -> None:
        """A request (``kind``, ``tx_len`` bytes) went to ``addr`` with ``seq`` at ``t_tx``."""
        self._expected = _Expected(addr, seq, kind, t_tx, tx_len, self.bad_frames())

    def expect_poll(self, addrs: Iterable[int], seq: int, t_tx: float, tx_len: int,
                    first_s: float, slot_s: float, rounds: int,
                    late_s: float = float("inf")) -> None:
        """A POLL (``tx_len`` bytes, sent at ``t_tx``) asks ``addrs`` for ``rounds`` replies
        each, in slots ``slot_s`` apart from ``first_s`` after its last byte, each begun at
        most ``late_s`` (its late_us) after its slot's start."""
        a = tuple(addrs)
        self._expected = _Expected(m.ADDR_BROADCAST, seq, m.POLL, t_tx, tx_len,
                                   self.bad_frames(), addrs=a, first_s=first_s,
                                   slot_s=slot_s, rounds=rounds, got=Counter(), late_s=late_s)

    def poll_counts(self) -> Counter[int]:
        """Replies matched so far to the POLL in flight, per address."""
        e = self._expected
        return Counter() if e is None or e.got is None else Counter(e.got)

    def poll_over(self) -> bool:
        """The POLL in flight has had its last slot's reply: every slot is over (the bytes
        arrive in the order they were on the line, so an empty earlier slot stays empty)."""
        e = self._expected
        if e is None or e.got is None or not e.addrs:
            return False
        return e.last >= e.rounds * len(e.addrs) - 1

    def settle(self) -> int:
        """Stop waiting for the request in flight; returns the frames rejected meanwhile."""
        e, self._expected = self._expected, None
        return 0 if e is None else self.bad_frames() - e.bad_before

    def feed(self, data: bytes, t_rx: float) -> Reply | None:
        """Take one received chunk; the (newest) reply to the request in flight in it."""
        replies = self.feed_all(data, t_rx)
        return replies[-1] if replies else None

    def feed_all(self, data: bytes, t_rx: float) -> list[Reply]:
        """Take one received chunk; every reply to the request in flight it completed (one,
        or for a POLL as many as the slots whose frames ended in it).

        Each reply's ``t_rx`` is when its own last byte can have arrived at the latest: the
        chunk's time less the wire time of the bytes after it (they came over the line after
        it, one byte time each, ``byte_time_s``), so a chunk holding a whole POLL's replies
        still bounds each one's arrival; its ``rx_len`` is its own wire length."""
        bt = self.byte_time_s
        out: list[Reply] = []
        start = 0
        end = len(data)
        while start < end:
            z = data.find(0, start)
            if z < 0:  # the tail: a frame still being received
                self.decoder.feed(data[start:] if start else data)
                self._since_delim += end - start
                break
            # one delimiter at a time: the frame (if any) it completes is known by position
            seg = data[start:z + 1] if start or z + 1 < end else data
            rx_len = self._since_delim + z - start + 1
            self._since_delim = 0
            start = z + 1
            for f in self.decoder.feed(seg):
                off = self._match(f)
                if off is not None:
                    e = self._expected
                    assert e is not None
                    out.append(Reply(frame=f, kind=e.kind, t_tx=e.t_tx, tx_len=e.tx_len,
                                     t_rx=t_rx - (end - start) * bt, rx_len=rx_len,
                                     offset_s=off, late_s=e.late_s))
        return out

    def _match(self, f: Frame) -> float | None:
        """The reply's slot offset (0.0 for a plain reply) if ``f`` answers what is in
        flight, else None (and the frame is counted as what it is)."""
        if f.src == m.ADDR_HOST:
            self.echoes += 1  # our own frame heard back on a half-duplex line
            return None
        if f.dst != m.ADDR_HOST:
            self.unsolicited += 1
            return None
        e = self._expected
        if e is not None and f.seq == e.seq:
            if e.got is not None:
                if f.kind == m.BEARING2:
                    off = e.poll_match(f.src)
                    if off is not None:
                        return off
            elif not e.answered and f.src == e.addr:
                e.answered = True
                return 0.0
        if f.src in self.known:
            self.late[f.src] += 1
        else:
            self.unsolicited += 1
        return None

    def new_link(self) -> None:
        """A fresh decoder for a fresh link; its counters carry over into the totals."""
        st = self.decoder.stats()
        self._old_frames += st["frames"]
        self._old_discarded += st["discarded"]
        self._old_rejected.update(st["rejected"])
        self.decoder = FrameDecoder()
        self._since_delim = 0
        self._expected = None

    def stats(self) -> dict[str, Any]:
        """Totals over every link: frames, discarded bytes, rejected frames by reason, echoes,
        unsolicited and late frames."""
        st = self.decoder.stats()
        rej = Counter(self._old_rejected)
        rej.update(st["rejected"])
        return {"frames": st["frames"] + self._old_frames,
                "discarded_bytes": st["discarded"] + self._old_discarded,
                "rejected": {k: v for k, v in rej.items() if v},
                "echoes": self.echoes, "unsolicited": self.unsolicited,
                "late": sum(self.late.values())}


#: SPEC 1.1: a node's reply starts at most this long after the request's last stop bit
T_REPLY_MAX_S = 0.010


@dataclass
class TrackStats:
    bearings: int = 0  # new bearings passed on
    late_replies: int = 0  # replies that started more than T_REPLY_MAX_S after the request
    t_reply_max_s: float = 0.0  # the longest T_reply seen (the host's upper bound)
    repeats: int = 0  # polls that returned an already-seen measurement
    rejected: int = 0  # bearings dropped for their quality flags
    bad_time: int = 0  # bearings dropped: lobe centre after the reply or > one sweep before it
    reboots: int = 0


class NodeTrack:
    """What the core knows of one node: its clock map, boot id and newest measurement."""

    def __init__(self, address: int, index: int, heading_rad: float,
                 wrap_bits: int = DEFAULT_WRAP_BITS, max_age_s: float = MAX_SWEEP_S) -> None:
        self.address = address
        self.index = index
        self.heading_rad = heading_rad
        self.max_age_s = max_age_s
        self.clock = NodeClock(wrap_bits)
        self.boot: int | None = None
        self.last_mseq: int | None = None
        self.last_bearing_mono: float | None = None
        self.stats = TrackStats()

    def info(self, now_mono: float) -> dict[str, Any]:
        age = None if self.last_bearing_mono is None else round(now_mono - self.last_bearing_mono,
                                                               4)
        s = self.stats
        return {"address": self.address, "boot": self.boot, "bearing_age": age,
                "bearings": s.bearings, "repeats": s.repeats, "rejected": s.rejected,
                "bad_time": s.bad_time, "reboots": s.reboots,
                "late_replies": s.late_replies, "t_reply_max_ms": round(s.t_reply_max_s * 1e3, 3),
                "clock_drift_ppm": round(-self.clock.skew * 1e6, 2),
                "clock_resets": self.clock.resets}


# Why a BEARING reply gave no Bearing (BusCore.bearing returns one of these instead).
LOST_SCAN = "lost_scan"  # the node reports a state without a scan: re-initialise it
MALFORMED = "malformed"  # no usable ``now``
REPEAT = "repeat"  # the measurement seen before (or no angle / time in it)
REJECTED = "rejected"  # quality flags say no bearing
BAD_TIME = "bad_time"  # lobe centre outside [now - max_age_s, now]


class BusCore:
    """Reply matching plus the per-node mapping of replies to bearings, for one bus."""

    def __init__(self, beacons: Iterable[Any], clock: MonoClock, byte_time_s: float = 0.0,
                 wrap_bits: int = DEFAULT_WRAP_BITS,
                 indices: Iterable[int] | None = None) -> None:
        """``beacons``: objects with ``address`` and ``heading_rad`` (this bus's beacons);
        ``indices``: their indices in the estimator (default 0, 1, ...: one bus)."""
        beacons = list(beacons)
        idx = list(indices) if indices is not None else list(range(len(beacons)))
        self.tracks = {b.address: NodeTrack(b.address, i, b.heading_rad, wrap_bits)
                       for i, b in zip(idx, beacons, strict=True)}
        self.matcher = ReplyMatcher(self.tracks, byte_time_s)
        self.clock = clock
        self.byte_time_s = byte_time_s

    def pong(self, address: int, payload: Any) -> bool:
        """The reboot rule: a PONG whose boot id differs from the one known means the node
        restarted: its clock map and newest measurement are forgotten. Returns True then."""
        tr = self.tracks[address]
        boot = payload.get(m.F_BOOT) if isinstance(payload, dict) else None
        if boot is None:
            return False  # no boot id (the decoder's shape check should not let this by)
        rebooted = tr.boot is not None and boot != tr.boot
        if rebooted:
            tr.stats.reboots += 1
            tr.clock.reset()
            tr.last_mseq = None
        tr.boot = boot
        return rebooted

    def reply_timing(self, reply: Reply) -> float:
        """T_reply of a matched reply as the host sees it (protocol/SPEC.md 1.1): from the
        request's last stop bit (handed to the port + its frame time) to the reply's first
        start bit (its chunk's arrival - its frame time), seconds. The host's stamps come
        after the events, not before, so this is an upper bound (a USB adapter's latency is
        in it). Above T_REPLY_MAX_S it counts as the node's ``late_replies`` (?NODES;)."""
        bt = self.byte_time_s
        t = (reply.t_rx - reply.rx_len * bt) - (reply.t_tx + reply.tx_len * bt)
        tr = self.tracks.get(reply.frame.src)
        if tr is not None:
            st = tr.stats
            if t > st.t_reply_max_s:
                st.t_reply_max_s = t
            if t > T_REPLY_MAX_S:
                st.late_replies += 1
                if st.late_replies == 1:
                    log.warning("node %d: a reply started %.1f ms after its request (SPEC 1.1: "
                                "at most %.0f ms; counted as late_replies)", tr.address,
                                t * 1e3, T_REPLY_MAX_S * 1e3)
        return t

    def bearing(self, reply: Reply) -> Bearing | str:
        """The Bearing in a BEARING (or BEARING2) reply, or why there is none (LOST_SCAN,
        MALFORMED, ...)."""
        tr = self.tracks[reply.frame.src]
        p = reply.frame.payload
        if reply.frame.kind == m.BEARING2:
            p = bearing2_fields(p)
        if not isinstance(p, dict):
            return MALFORMED
        if p.get(m.F_STATE) in LOST_SCAN_STATES:
            return LOST_SCAN
        now_ticks = p.get(m.F_NOW)
        t_ticks = p.get(m.F_TIME)
        if not isinstance(now_ticks, int):
            return MALFORMED
        bt = self.byte_time_s
        lo = self.clock.from_mono(reply.t_tx) + reply.tx_len * bt + reply.offset_s
        hi = self.clock.from_mono(reply.t_rx) - reply.rx_len * bt
        if hi > lo + reply.late_s:  # the timing contract bounds it tighter (a POLL's slot)
            hi = lo + reply.late_s
        resets = tr.clock.resets
        h_now = tr.clock.observe(now_ticks, lo, hi)
        if tr.clock.resets != resets:
            log.info("node %d: clock model reset (counter jumped)", tr.address)
        mseq = p.get(m.F_MSEQ)
        a = p.get(m.F_ANGLE)
        if mseq == tr.last_mseq or not isinstance(a, int) or not isinstance(t_ticks, int):
            tr.stats.repeats += 1
            return REPEAT
        tr.last_mseq = mseq
        q = p.get(m.F_QUAL, 0)
        if q & REJECT_Q:  # no lobe: its time is not a measurement's, do not judge it
            tr.stats.rejected += 1
            return REJECTED
        age_us = ticks_diff(now_ticks, t_ticks)
        if not 0 <= age_us <= tr.max_age_s * 1e6:
            tr.stats.bad_time += 1
            if tr.stats.bad_time == 1:
                log.warning("node %d: a bearing %.6f s %s its reply dropped (forged or glitched "
                            "timestamp; counted as bad_time)", tr.address, abs(age_us) * 1e-6,
                            "after" if age_us < 0 else "before")
            return BAD_TIME
        t_meas = tr.clock.to_host(h_now, now_ticks, t_ticks)
        theta = wrap_pi(a * BAU_TO_RAD + tr.heading_rad)
        tr.stats.bearings += 1
        tr.last_bearing_mono = reply.t_rx
        return Bearing(address=tr.address, index=tr.index, t=t_meas, theta=theta,
                       rx_mono=reply.t_rx, quality=q, amplitude=p.get(m.F_AMP, 0))

    def nodes_info(self, now_mono: float) -> list[dict[str, Any]]:
        return [tr.info(now_mono) for tr in self.tracks.values()]


def reported_state(p: Any, prev: Any) -> Any:
    """The state a BEARING (dict) or BEARING2 (list) payload reports; ``prev`` if it is
    neither (the bus master and the replay keep a node's state by this one rule)."""
    if isinstance(p, dict):
        return p.get(m.F_STATE)
    if isinstance(p, list) and len(p) == m.B2_LEN:
        return p[m.B2_STATE]
    return prev


def bearing2_fields(p: Any) -> dict[str, Any] | None:
    """A BEARING2 payload (SPEC 4.11) as BEARING's fields (``t`` from ``now`` - ``age``;
    ``n`` modulo 256), or None if it is not one."""
    if not isinstance(p, list) or len(p) != m.B2_LEN:
        return None
    now = p[m.B2_NOW]
    return {m.F_ANGLE: p[m.B2_ANGLE], m.F_NOW: now,
            m.F_TIME: (now - p[m.B2_AGE]) & m.TICKS_MASK, m.F_AMP: p[m.B2_AMP],
            m.F_QUAL: p[m.B2_QUAL], m.F_STATE: p[m.B2_STATE], m.F_MSEQ: p[m.B2_MSEQ]}


def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % TWO_PI - math.pi
