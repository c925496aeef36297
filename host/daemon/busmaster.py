"""The bus master: the only talker on the half-duplex bus, one request in flight at a time.

It opens the link (``host.daemon.link``), then for every configured node: PING (protocol
version, boot id), HOME, wait for homing, SCAN; then polls the online nodes at the configured
rate, and every ``hint_interval_s`` sends HINT with the estimator's predicted bearing so the
beacon keeps tracking. Nodes whose PONG says they speak protocol version 2 (``pmax``) are
polled together: one POLL broadcast, each node answering with BEARING2 in its own reply slot
(``host.daemon.wirelimit.poll_schedule`` sizes the slots from the baud rate; a slot with no
reply is counted per node as ``slot_misses``), and their HINTs go out together in one HINTS
broadcast after a POLL (not acknowledged); version-1 nodes on the same bus are polled one by
one with GET_BEARING (and HINT), between the POLLs. Each request has a timeout and bounded
retries; a node that misses ``offline_after`` polls in a row is marked offline and re-probed
with exponential backoff; a node whose boot id changed (or that reports BOOT/IDLE while it
should be scanning) is re-initialised. SYNC is broadcast periodically; every reply's ``now``
feeds the node's clock map so bearings reach the estimator at their measurement time.

The port vanishing is not fatal: the session ends with LinkError, nodes go offline, the port is
reopened with backoff and the nodes are re-probed (a node still tracking with the same boot id
resumes at once). Everything runs on the event loop: no threads, no busy waiting, and every
time is the running loop's ``loop.time()`` (an emulated board's loop may run slower than real
time).

Matching replies to requests and turning a BEARING into a ``Bearing`` (with the clock map, the
timestamp checks and the reboot rule) is ``host.daemon.buscore``, which holds no I/O; this
module keeps the transport, the timers, retries, bring-up and the schedule.

Bus timing (protocol/SPEC.md): after a reply's last byte, or a reply timeout, the host keeps the
line quiet for ``guard_s`` (T_guard: ``GUARD_BYTES`` byte times, at least ``GUARD_MIN_S``)
before its next request, so a node's transceiver has released the line. A port that fails the
same way again and again (a dead socket, a bridge that hangs up) is reopened with exponential
backoff and each failure logged once, not per attempt; ``loop://``, which the event loop cannot
watch, is refused when opened (``host.daemon.link``). Bytes arriving faster than any bus can
deliver them (an unpaced network bridge) are discarded beyond ``RX_BYTES_PER_S`` and counted.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from host.daemon.buscore import (
    BAD_TIME,
    BAU_TO_RAD,
    LOST_SCAN,
    MALFORMED,
    REJECTED,
    REPEAT,
    Bearing,
    BusCore,
    NodeTrack,
    Reply,
    reported_state,
    wire_text,
)
from host.daemon.clock import DEFAULT_WRAP_BITS, HostClock
from host.daemon.config import BeaconConfig, BusConfig
from host.daemon.link import Backend
from host.daemon.sinks import RX, TX, Sink
from host.daemon.wirelimit import PollSchedule, poll_schedule
from host.errors import LinkError, NodeError, NodeTimeout
from protocol import messages as m
from protocol.frames import CRC_LEN, HEADER_LEN, MAX_BODY, encode_frame, packb

log = logging.getLogger(__name__)

__all__ = ["Bearing", "BusMaster", "NodeLink", "NodeStats", "GUARD_BYTES", "GUARD_MIN_S"]

TRACKING_STATES = (m.ST_SCANNING, m.ST_TRACKING, m.ST_LOST)
REPLY_ALLOWANCE = 64  # bytes of reply assumed when sizing a request's timeout
HOMING_CHECK_S = 0.05
SEARCH_HINT_S = 0.05  # HINT period for a node that is SCANNING or LOST
HINT_BYTES = 24  # about the wire length of a HINT request
# HINTS: the room a frame's body has for the ints (the array's header takes at most 3 bytes)
# and how many nodes a frame usually carries (its time on the wire, for the hints' time)
HINTS_ROOM = MAX_BODY - HEADER_LEN - CRC_LEN - 3
HINTS_PER_FRAME_TYPICAL = 24
#: T_guard (protocol/SPEC.md): the host's quiet time before its next request, after a reply's
#: last byte or a reply timeout: at least GUARD_BYTES byte times and at least GUARD_MIN_S.
GUARD_BYTES = 2
GUARD_MIN_S = 100e-6
#: Received bytes processed per second at most (a 1 Mbaud bus delivers 100 kB/s); the excess
#: in a burst beyond RX_BURST_BYTES is discarded and counted (``rx_flood_discarded``).
RX_BYTES_PER_S = 200_000
RX_BURST_BYTES = 16_384

# Node phases as the bus master sees them.
OFFLINE = "offline"
HOMING = "homing"
ONLINE = "online"


def rad_to_bau(a: float) -> int:
    return int(round(a / BAU_TO_RAD)) & m.BAU_MASK


def state_name(st: Any) -> str:
    if isinstance(st, int) and 0 <= st < len(m.STATE_NAMES):
        return m.STATE_NAMES[st]
    return "UNKNOWN"


@dataclass
class NodeStats:
    """The link-level counters of one node (the bearing counters are its NodeTrack's)."""

    frames: int = 0  # good frames from this node
    timeouts: int = 0  # request attempts that got no reply
    retries: int = 0
    bad_frames: int = 0  # frames rejected by the decoder while waiting for this node
    errors: int = 0  # ERROR replies
    offline_count: int = 0
    hints: int = 0
    slot_misses: int = 0  # v2: POLL reply slots this node left empty
    reports: int = 0  # bearing replies (BEARING or BEARING2; new or repeated measurements)


_SLOT_US_MAX = 100_000  # PONG tfirst/tlate beyond this (0.1 s) are not believed: ignored


def _slot_us(v: Any) -> int:
    """A PONG's tfirst/tlate (µs): an int 0..0.1 s, else 0 (absent, or not believable)."""
    return v if isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= _SLOT_US_MAX else 0


@dataclass
class NodeLink:
    """What the bus master knows about one node."""

    beacon: BeaconConfig
    track: NodeTrack  # the bus core's view: clock map, boot id, bearing counters
    phase: str = OFFLINE
    state: int | None = None  # last state the node reported
    fw: str | None = None
    proto: int | None = None
    use_proto: int = 1  # the version it is polled with (min of its pmax and bus.protocol)
    t_first_s: float = 0.0  # PONG tfirst: the shortest POLL first_us the node keeps
    t_late_s: float = 0.0  # PONG tlate: the POLL late_us the node needs
    spt: int | None = None
    missed: int = 0
    last_ok: float = -math.inf  # loop time of its last answer (a reply, or coming online)
    next_due: float = 0.0  # loop time: next poll / probe / homing check
    backoff: float = 0.0
    homing_since: float = 0.0
    last_hint: float = -math.inf
    last_error: str | None = None
    stats: NodeStats = field(default_factory=NodeStats)

    @property
    def address(self) -> int:
        return self.beacon.address

    @property
    def index(self) -> int:
        return self.track.index

    def info(self, now_mono: float, late: int = 0) -> dict[str, Any]:
        s = self.stats
        d: dict[str, Any] = {
            "address": self.address, "bus": self.beacon.bus, "name": self.beacon.name,
            "beacon": self.track.index, "online": self.phase == ONLINE, "phase": self.phase,
            "state": state_name(self.state) if self.state is not None else None,
            "fw": None if self.fw is None else wire_text(self.fw),
            "frames": s.frames, "bad_frames": s.bad_frames, "timeouts": s.timeouts,
            "retries": s.retries, "late": late, "errors": s.errors,
            "offline_count": s.offline_count, "hints": s.hints,
            "protocol": self.use_proto, "slot_misses": s.slot_misses, "reports": s.reports,
        }
        d.update(self.track.info(now_mono))
        d["last_error"] = self.last_error
        return d


class _BusProtocol(asyncio.Protocol):
    """Bytes in from the port -> the bus master, at most RX_BYTES_PER_S of them."""

    def __init__(self, master: BusMaster) -> None:
        self.master = master
        self.loop = asyncio.get_running_loop()
        self.lost: asyncio.Future[None] = self.loop.create_future()
        self.budget = float(RX_BURST_BYTES)  # token bucket, bytes
        self.budget_t = self.loop.time()

    def data_received(self, data: bytes) -> None:
        now = self.loop.time()
        self.budget = min(RX_BURST_BYTES, self.budget + (now - self.budget_t) * RX_BYTES_PER_S)
        self.budget_t = now
        if len(data) > self.budget:
            keep = max(int(self.budget), 0)
            self.master._rx_flood(len(data) - keep)
            data = data[:keep]
            if not data:
                return
        self.budget -= len(data)
        self.master._on_bytes(data, now)

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.lost.done():
            self.lost.set_result(None)
        self.master._on_lost(self, exc)


class BusMaster:
    """Discovers, initialises and polls the configured nodes over one link."""

    def __init__(self, bus: BusConfig, beacons: tuple[BeaconConfig, ...], backend: Backend, *,
                 on_bearing: Callable[[Bearing], Any],
                 hint: Callable[[int, float], tuple[float, float] | None] | None = None,
                 sink: Sink | None = None, clock: HostClock | None = None,
                 wrap_bits: int | None = None, bus_index: int = 0,
                 indices: tuple[int, ...] | None = None) -> None:
        """``beacons``: the ones on this bus; ``indices``: their estimator indices (default
        0, 1, ...); ``bus_index``: this bus's place in Config.buses (in ?NODES and events)."""
        self.cfg = bus
        self.bus_index = bus_index
        self.tag_bus = False
        self.backend = backend
        self.on_bearing = on_bearing
        self.hint_source = hint
        #: told when a POLL begins (True) and is over (False): Fusion.cycle
        self.on_cycle: Callable[[bool], Any] | None = None
        self.sink = sink or Sink()
        self.clock = clock or HostClock()
        self.core = BusCore(beacons, self.clock, backend.byte_time_s,
                            wrap_bits or DEFAULT_WRAP_BITS, indices)
        self.nodes = [NodeLink(b, self.core.tracks[b.address]) for b in beacons]
        self.by_addr = {n.address: n for n in self.nodes}
        self.transport: asyncio.Transport | None = None
        self.protocol: _BusProtocol | None = None
        self.link_up = False
        self.link_opens = 0
        self.link_losses = 0
        self.rx_flood_discarded = 0  # bytes dropped beyond RX_BYTES_PER_S
        #: quiet time before the next request (protocol/SPEC.md's guard time)
        self.guard_s = max(GUARD_BYTES * backend.byte_time_s, GUARD_MIN_S)
        self._quiet_until = -math.inf
        self._reply: asyncio.Future[Reply] | None = None
        self._paused = False  # reading stopped while a POLL's slots run (bus.batch_reads)
        self._unread = False  # reading resumed and nothing read since
        self._seq = 0
        self._stopping = False
        self._wake: asyncio.Future[None] | None = None
        self._next_sync = 0.0
        self._said: set[str] = set()  # link failures logged already (said once, not per retry)
        self._said_errors: set[str] = set()  # transport error reports said already
        self._previous_handler: Any = None
        self.transport_errors = 0  # error reports from the port's transport
        self.guard_waits = 0  # requests that waited for the guard time
        # protocol v2: the POLL in flight (its future, nodes by address, replies still owed)
        self._cycle_due = 0.0
        self._cycle_fut: asyncio.Future[None] | None = None
        self._cycle_left = 0
        self.polls = 0  # POLLs sent
        self.hints_sent = 0  # HINTS broadcasts sent
        self.poll_bad_frames = 0  # frames rejected while a POLL's slots ran
        self.poll_timeouts = 0  # POLLs that waited out schedule + bus.timeout_ms (last slot empty)
        bt = backend.byte_time_s
        #: the line's baud rate for slot timing (an unpaced link: the configured one)
        self.line_baud = int(round(10.0 / bt)) if bt > 0 else bus.baud
        self._schedules: dict[tuple[Any, ...], PollSchedule] = {}  # schedule()'s memo

    @staticmethod
    def _mono() -> float:
        """Now, on the running event loop's clock (the one every time here is on)."""
        return asyncio.get_running_loop().time()

    # ------------------------------------------------------------------ lifecycle
    def stop(self) -> None:
        self._stopping = True
        self._wake_now()
        self._abort_transport()

    async def wait_closed(self, timeout: float = 2.0) -> None:
        """Wait until the port is really closed (pyserial closes it in an executor)."""
        proto = self.protocol
        if proto is not None and not proto.lost.done():
            try:
                await asyncio.wait_for(asyncio.shield(proto.lost), timeout)
            except TimeoutError:
                log.warning("bus port did not close within %.1f s", timeout)

    def _abort_transport(self) -> None:
        t = self.transport
        # pyserial-asyncio-fast schedules connection_lost on every abort(): only once
        if t is not None and not t.is_closing():
            t.abort()

    async def open(self) -> None:
        """Open the link once; LinkError if it cannot be opened."""
        self.transport, self.protocol = await self.backend.open(lambda: _BusProtocol(self))
        self._paused = False  # a fresh transport reads
        self.link_up = True
        self.link_opens += 1
        self.core.matcher.new_link()
        self._event("link_open", {"url": self.backend.url, "opens": self.link_opens})

    async def run(self, *, opened: bool = False) -> None:
        """Serve the bus until stop(): sessions, and reopen with backoff when the port vanishes.

        With ``opened`` the link is already open (``open()`` was awaited by the caller, so a
        port that does not exist is a startup error rather than a retry). A session that ends
        before any node answered counts as a failure like a failed open: the delay doubles up to
        ``reopen_max_s``, and a failure that repeats the last one is not logged again.
        """
        loop = asyncio.get_running_loop()
        previous = loop.get_exception_handler()
        loop.set_exception_handler(self._transport_error)
        try:
            await self._serve(opened, previous)
        finally:
            if loop.get_exception_handler() == self._transport_error:
                loop.set_exception_handler(previous)

    def _transport_error(self, loop: asyncio.AbstractEventLoop, ctx: dict[str, Any]) -> None:
        """The event loop's exception handler while run() runs: the port transport's own
        error reports ("Fatal write error ...", with a traceback each time) are said once per
        kind, without the traceback; everything else goes to the handler before."""
        if not isinstance(ctx.get("protocol"), _BusProtocol):
            if self._previous_handler is not None:
                self._previous_handler(loop, ctx)
            else:
                loop.default_exception_handler(ctx)
            return
        self.transport_errors += 1
        exc = ctx.get("exception")
        what = f"{ctx.get('message', 'transport error')}: {type(exc).__name__}: {exc}"
        if what not in self._said_errors and len(self._said_errors) < 16:
            self._said_errors.add(what)
            log.warning("bus %s: %s (said once; counted as bus transport_errors)",
                        self.backend.url, wire_text(what, 200))

    async def _serve(self, opened: bool, previous: Any) -> None:
        self._previous_handler = previous
        delay = self.cfg.reopen_min_s
        while not self._stopping:
            if not opened:
                try:
                    await self.open()
                except LinkError as err:
                    self._say(str(err), delay)
                    await self._sleep(delay)
                    delay = min(delay * 2, self.cfg.reopen_max_s)
                    continue
            opened = False
            frames = sum(n.stats.frames for n in self.nodes)
            why = "port closed"
            try:
                await self._session()
            except LinkError as err:
                why = f"bus link lost: {err}"
            finally:
                self.close_link()
            if self._stopping:
                break
            if sum(n.stats.frames for n in self.nodes) > frames:  # it worked for a while
                delay = self.cfg.reopen_min_s
                self._said.clear()
            self._say(why, delay)
            await self._sleep(delay)
            delay = min(delay * 2, self.cfg.reopen_max_s)

    def _say(self, why: str, delay: float) -> None:
        """Log each kind of link failure once (again only after the link has worked)."""
        if why in self._said or len(self._said) >= 16:
            return
        self._said.add(why)
        log.warning("%s; retrying in %.1f s (backing off up to %.1f s; the same failure is not "
                    "logged again)", why, delay, self.cfg.reopen_max_s)

    def close_link(self) -> None:
        """Close the port (if open) and mark every node offline; run() reopens it."""
        was_up = self.link_up
        self.link_up = False
        self._abort_transport()
        self.transport = None
        for n in self.nodes:
            if n.phase != OFFLINE:
                n.phase = OFFLINE
            n.next_due = 0.0
            n.backoff = 0.0
            n.missed = 0
        if was_up and not self._stopping:
            self.link_losses += 1
            self._event("link_lost", {"url": self.backend.url, "losses": self.link_losses})

    async def _sleep(self, seconds: float) -> None:
        """Sleep up to ``seconds``; stop() or a lost port wakes it early. (A bare future and
        a timer: asyncio.wait_for would create a task per call, at 200 calls a second.)"""
        if seconds <= 0:
            await asyncio.sleep(0)
            return
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        self._wake = fut
        timer = loop.call_later(seconds, _wake_up, fut)
        try:
            await fut
        finally:
            timer.cancel()
            self._wake = None

    def _wake_now(self) -> None:
        w = self._wake
        if w is not None and not w.done():
            w.set_result(None)

    # ------------------------------------------------------------------ the schedule
    async def _session(self) -> None:
        assert self.protocol is not None
        now = self._mono()
        for n in self.nodes:
            n.phase = OFFLINE
            n.next_due = now
            n.backoff = 0.0
        self._next_sync = now
        self._cycle_due = now
        period = 1.0 / self.cfg.rate_hz
        while not self._stopping:
            if self.protocol.lost.done():
                raise LinkError("port closed")
            now = self._mono()
            if self.cfg.sync_interval_s > 0 and now >= self._next_sync:
                self._sync()
                self._next_sync = now + self.cfg.sync_interval_s
            cycle = [n for n in self.nodes if n.phase == ONLINE and n.use_proto >= 2]
            node = min((n for n in self.nodes if n.phase != ONLINE or n.use_proto < 2),
                       key=lambda n: n.next_due, default=None)
            t_node = node.next_due if node is not None else math.inf
            t_cycle = self._cycle_due if cycle else math.inf
            if min(t_node, t_cycle) > now:
                wake = min(t_node, t_cycle)
                if self.cfg.sync_interval_s > 0:
                    wake = min(wake, self._next_sync)
                await self._sleep(wake - now)
                continue
            if t_cycle <= t_node:
                await self._poll_cycle(cycle)
                continue
            assert node is not None
            if node.phase == ONLINE:
                await self._poll(node, period)
            elif node.phase == HOMING:
                await self._check_homing(node)
            else:
                await self._probe(node)

    def _sync(self) -> None:
        payload = {m.F_HOST_TIME: int(self.clock.now() * 1e6)}
        self._send(encode_frame(m.ADDR_BROADCAST, m.ADDR_HOST, self._next_seq(), m.SYNC,
                                payload))

    # ------------------------------------------------------------------ per node
    def _offline(self, n: NodeLink, why: str) -> None:
        was = n.phase
        n.phase = OFFLINE
        n.missed = 0
        n.backoff = min(max(n.backoff * 2, self.cfg.reprobe_min_s), self.cfg.reprobe_max_s)
        n.next_due = self._mono() + n.backoff
        n.last_error = why
        if was == ONLINE:
            n.stats.offline_count += 1
            log.warning("node %d offline: %s", n.address, why)
            self._event("node_offline", {"address": n.address, "why": why})

    def _gone(self, n: NodeLink) -> bool:
        """Offline: ``bus.offline_after`` polls in a row missed, and none answered for
        ``bus.offline_after_s`` (a sweeping node on a slow loop can miss a few POLL slots in
        a row -- an emulated Pico takes ~20-60% of them -- and still be answering)."""
        return (n.missed >= self.cfg.offline_after
                and self._mono() - n.last_ok >= self.cfg.offline_after_s)

    def _online(self, n: NodeLink) -> None:
        n.phase = ONLINE
        n.missed = 0
        n.last_ok = self._mono()
        n.backoff = 0.0
        n.next_due = self._mono()
        n.last_error = None
        log.info("node %d online (fw %s, boot %s)", n.address, wire_text(n.fw),
                 wire_text(n.track.boot))
        self._event("node_online", {"address": n.address, "boot": n.track.boot})

    async def _probe(self, n: NodeLink) -> None:
        """PING; then either resume (same boot, still scanning) or HOME."""
        try:
            reply = await self.request(n, m.PING, {}, m.PONG, retries=0)
        except NodeTimeout:
            self._offline(n, "no answer to PING")
            return
        except NodeError as err:
            self._offline(n, f"PING: {err}")
            return
        p = reply.frame.payload if isinstance(reply.frame.payload, dict) else {}
        proto = p.get(m.F_PROTO)
        n.fw, n.spt = p.get(m.F_FW), p.get(m.F_SPT)
        if proto != m.PROTOCOL_VERSION:
            n.proto = proto
            n.backoff = self.cfg.reprobe_max_s / 2  # re-check rarely: it needs new firmware
            self._offline(n, f"protocol version {wire_text(proto)}, this host speaks "
                             f"{m.PROTOCOL_VERSION}")
            log.error("node %d speaks protocol %s, host speaks %d: not used", n.address,
                      wire_text(proto), m.PROTOCOL_VERSION)
            return
        n.proto = proto
        pmax = p.get(m.F_PMAX, m.PROTOCOL_VERSION)
        if not isinstance(pmax, int) or pmax < m.PROTOCOL_VERSION:
            pmax = m.PROTOCOL_VERSION
        n.use_proto = min(pmax, self.cfg.protocol, m.PROTOCOL_MAX)
        n.t_first_s = _slot_us(p.get(m.F_TFIRST)) * 1e-6
        n.t_late_s = _slot_us(p.get(m.F_TLATE)) * 1e-6
        old_boot = n.track.boot
        if self.core.pong(n.address, p):
            log.warning("node %d rebooted (boot id %s -> %s)", n.address, wire_text(old_boot),
                        wire_text(n.track.boot))
            self._event("node_rebooted", {"address": n.address, "boot": n.track.boot})
        if await self._status(n, "STATUS"):
            n.homing_since = self._mono()
            await self._advance_init(n, n.state, sent_home=False)

    async def _check_homing(self, n: NodeLink) -> None:
        if await self._status(n, "STATUS while starting"):
            await self._advance_init(n, n.state, sent_home=True)

    async def _status(self, n: NodeLink, what: str) -> bool:
        """STATUS into ``n.state``; False (and the node offline) when it failed."""
        try:
            reply = await self.request(n, m.STATUS, {}, m.STATUS_REPLY)
        except (NodeTimeout, NodeError) as err:
            self._offline(n, f"{what}: {err}")
            return False
        pl = reply.frame.payload
        n.state = pl.get(m.F_STATE) if isinstance(pl, dict) else None
        return True

    async def _advance_init(self, n: NodeLink, st: Any, sent_home: bool) -> None:
        """One step of bringing a node up, from the state it reported."""
        now = self._mono()
        if st in TRACKING_STATES:  # scanning already (resumed after a port loss, or auto_scan)
            self._online(n)
            return
        if st == m.ST_FAULT:
            self._offline(n, "node reports FAULT (homing failed?)")
            return
        if now - n.homing_since > self.cfg.home_timeout_s:
            self._offline(n, f"not homed after {self.cfg.home_timeout_s:g} s")
            return
        if st == m.ST_IDLE:  # homed: start the sweep
            try:
                await self.request(n, m.SCAN, {}, m.SCAN_ACK)
            except NodeTimeout as err:
                self._offline(n, f"SCAN: {err}")
                return
            except NodeError as err:
                n.last_error = f"SCAN: {err}"
                self._homing_check_later(n)
                return
            n.state = m.ST_SCANNING
            self._online(n)
            return
        if st == m.ST_HOMING:  # homing by itself (auto_home) or on our HOME: wait
            self._homing_check_later(n)
            return
        # BOOT or unknown: ask it to home (a node still booting may refuse: ask again later)
        try:
            await self.request(n, m.HOME, {}, m.HOME_ACK)
        except NodeTimeout as err:
            self._offline(n, f"HOME: {err}")
            return
        except NodeError as err:
            n.last_error = f"HOME: {err}"
        self._homing_check_later(n)

    def _homing_check_later(self, n: NodeLink) -> None:
        n.phase = HOMING
        n.next_due = self._mono() + HOMING_CHECK_S

    async def _poll(self, n: NodeLink, period: float) -> None:
        now = self._mono()
        n.next_due = max(n.next_due + period, now - period)
        try:
            reply = await self.request(n, m.GET_BEARING, {}, m.BEARING)
        except NodeTimeout:
            n.missed += 1
            if self._gone(n):
                self._offline(n, f"missed {n.missed} polls")
            return
        except NodeError as err:
            if err.code == m.E_BAD_STATE:  # not homed / not scanning: re-initialise it
                n.phase = OFFLINE
                n.next_due = self._mono()
            return
        n.missed = 0
        n.last_ok = self._mono()
        n.stats.reports += 1
        self._bearing(n, reply)
        if self.hint_source is not None and n.state in TRACKING_STATES:
            # tracking: the hint only refreshes the node's rate; searching: it shows where
            interval = self.cfg.hint_interval_s
            if n.state != m.ST_TRACKING:
                interval = min(interval, SEARCH_HINT_S)
            if reply.t_rx - n.last_hint >= interval:
                await self._hint(n)

    #: Called with a node's index when it reports it lost the robot (TRACKING -> LOST or
    #: SCANNING): the daemon points it at Fusion.lost, so that node's last bearing is void.
    on_lost: Callable[[int], Any] | None = None

    # ------------------------------------------------------------------ protocol v2
    def schedule(self, nodes: list[NodeLink]) -> PollSchedule:
        """The POLL for ``nodes`` (slots from the line's baud rate and bus.slot_margin_us)."""
        # slots the slowest named node can keep (its PONG tfirst/tlate), never tighter than
        # the configured margin and T_guard
        margin = max([self.cfg.slot_margin_s, *(n.t_late_s for n in nodes)])
        first = max([0.0, *(n.t_first_s for n in nodes)])
        # the same POLL cycle after cycle: sized once (it encodes a frame to measure it)
        key = (self.line_baud, tuple(n.address for n in nodes), self.cfg.poll_rounds, margin,
               first)
        sched = self._schedules.get(key)
        if sched is None:
            if len(self._schedules) >= 64:  # nodes coming and going: a bounded memo
                self._schedules.clear()
            sched = self._schedules[key] = poll_schedule(
                self.line_baud, list(key[1]), self.cfg.poll_rounds, margin, first_s=first)
        return sched

    async def _poll_cycle(self, nodes: list[NodeLink]) -> None:
        """One POLL for every online v2 node; each reply is taken as it arrives (_on_bytes).
        The POLL is over when the last slot's reply is in (bytes come in line order: an
        empty slot before it stays empty), else when the schedule + bus.timeout_ms is (a
        POLL with an empty slot waited that out in full: 0.81 of the wire limit at 32 nodes
        and 1 Mbaud, 0.95 without); the empty slots are counted, then the HINTs that are due
        go out together."""
        loop = asyncio.get_running_loop()
        period = self.cfg.poll_rounds / self.cfg.rate_hz
        now = self._mono()
        self._cycle_due = max(self._cycle_due + period, now - period)
        sched = self.schedule(nodes)
        seq = self._next_seq()
        data = encode_frame(m.ADDR_BROADCAST, m.ADDR_HOST, seq, m.POLL, sched.payload)
        await self._guard()
        fut: asyncio.Future[None] = loop.create_future()
        self._cycle_fut = fut
        self._cycle_left = sched.replies
        timer = loop.call_later(sched.cycle_s + self.cfg.timeout_s, self._poll_timer, fut)
        matcher = self.core.matcher
        t_tx = loop.time()
        matcher.expect_poll(sched.addresses, seq, t_tx, len(data),
                            sched.first_us * 1e-6, sched.slot_us * 1e-6, sched.rounds,
                            sched.late_us * 1e-6)
        on_cycle = self.on_cycle
        if on_cycle is not None:
            on_cycle(True)
        resume = None
        try:
            self._send(data, t_tx)
            self.polls += 1
            if self.cfg.batch_reads:
                # read again when the last slot begins: its reply ends the POLL when it
                # arrives, as it would reply by reply
                resume = self._read_after(t_tx + len(data) * 10.0 / self.line_baud
                                          + sched.slot_offset_s(sched.replies - 1))
            await fut
        except TimeoutError:
            self.poll_timeouts += 1
            self._quiet_until = loop.time() + self.guard_s
        finally:
            timer.cancel()
            if resume is not None:
                resume.cancel()
                self._resume_reading()
            self._cycle_fut = None
            counts = matcher.poll_counts()
            self.poll_bad_frames += matcher.settle()
            if on_cycle is not None:
                on_cycle(False)
        for n in nodes:
            got = counts[n.address]
            n.stats.frames += got
            n.stats.reports += got
            n.stats.slot_misses += sched.rounds - got
            if got:
                n.missed = 0
                n.last_ok = self._mono()
            elif n.phase == ONLINE:
                n.missed += 1
                if self._gone(n):
                    self._offline(n, f"missed {n.missed} POLLs")
        if self.hint_source is None:
            return
        due = []
        for n in nodes:
            if n.phase != ONLINE or n.state not in TRACKING_STATES:
                continue
            interval = self.cfg.hint_interval_s
            if n.state != m.ST_TRACKING:
                interval = min(interval, SEARCH_HINT_S)
            if self._mono() - n.last_hint >= interval:
                due.append(n)
        for k in range(0, len(due), m.HINTS_MAX_NODES):
            await self._hints(due[k:k + m.HINTS_MAX_NODES])

    def _read_after(self, t_mono: float) -> asyncio.TimerHandle | None:
        """Stop reading the port until ``t_mono`` (bus.batch_reads: the POLL's last slot
        begins then, every earlier slot's reply waiting in the port's buffer, read in one
        go: two wake-ups per POLL, not one per reply). Each reply's arrival is still bounded by the
        bytes after it (ReplyMatcher.feed_all) and its clock map by the timing contract
        (Reply.late_s). Returns the timer that resumes reading (None: cannot pause)."""
        tr = self.transport
        if tr is None or tr.is_closing():
            return None
        try:
            tr.pause_reading()
        except (NotImplementedError, AttributeError, RuntimeError):
            return None  # a transport that cannot pause: read as the bytes come
        self._paused = True
        return asyncio.get_running_loop().call_at(t_mono, self._resume_reading)

    def _resume_reading(self) -> None:
        if not self._paused:
            return
        self._paused = False
        self._unread = True
        tr = self.transport
        if tr is not None and not tr.is_closing():
            tr.resume_reading()

    def _poll_timer(self, fut: asyncio.Future[None]) -> None:
        """The POLL's time is up. With bus.batch_reads its replies may still be unread in the
        port's buffer: a daemon starved of CPU for longer than bus.timeout_ms runs the timer
        that resumes reading and this one in the same loop pass. Then the loop reads first
        (its next pass takes the port's bytes before its timers) and the POLL expires after."""
        if self._paused or self._unread:
            self._resume_reading()
            self._unread = False
            loop = asyncio.get_running_loop()
            loop.call_at(loop.time(), _expire, fut)
            return
        _expire(fut)

    async def _hints(self, nodes: list[NodeLink]) -> None:
        """HINTS broadcasts (v2, never answered) for ``nodes``, as many frames as their
        encoded size needs: a node's three ints take 3 to 12 bytes (MessagePack's shortest
        form: a fast-turning or far-round hint takes 5-byte ints), so 40 nodes can need 2
        frames of the 250-byte body. The line is quiet for each frame's own time plus the
        guard."""
        i = 0
        while i < len(nodes):
            i = await self._hints_frame(nodes, i)

    async def _hints_frame(self, nodes: list[NodeLink], i: int) -> int:
        """One HINTS frame for ``nodes[i:]``, as many as fit in its body; returns the index
        of the first node left for the next frame."""
        assert self.hint_source is not None
        await self._guard()
        now_mono = self._mono()
        bt = self.backend.byte_time_s
        # each node takes its hint when the frame's last byte arrives (~10 bytes per node)
        k = min(len(nodes) - i, HINTS_PER_FRAME_TYPICAL)
        t = self.clock.from_mono(now_mono) + (8 + 10 * k) * bt
        payload: list[int] = []
        room = HINTS_ROOM
        while i < len(nodes) and len(payload) < m.H_STRIDE * m.HINTS_MAX_NODES:
            n = nodes[i]
            h = self.hint_source(n.index, t)
            if h is not None:
                theta, rate = h
                three = [n.address, rad_to_bau(theta - n.beacon.heading_rad),
                         int(round(rate / BAU_TO_RAD))]
                size = sum(len(packb(v)) for v in three)
                if size > room:
                    break  # the next frame's first
                room -= size
                payload += three
                n.stats.hints += 1
            n.last_hint = now_mono
            i += 1
        if payload:
            data = encode_frame(m.ADDR_BROADCAST, m.ADDR_HOST, self._next_seq(), m.HINTS,
                                payload)
            self._send(data)
            self.hints_sent += 1
            self._quiet_until = now_mono + len(data) * bt + self.guard_s
        return i

    def _cycle_reply(self, reply: Reply) -> None:
        """A BEARING2 in its slot: to the estimator now, not at the POLL's end."""
        n = self.by_addr.get(reply.frame.src)
        if n is not None:
            self._bearing(n, reply)
        self._cycle_left -= 1
        # every reply in, or the last slot's: an empty slot before it will stay empty, no
        # need to wait out bus.timeout_ms after the schedule
        if self._cycle_left <= 0 or self.core.matcher.poll_over():
            self._quiet_until = reply.t_rx + self.guard_s
            fut = self._cycle_fut
            if fut is not None and not fut.done():
                fut.set_result(None)

    def _bearing(self, n: NodeLink, reply: Reply) -> None:
        prev = n.state
        n.state = reported_state(reply.frame.payload, prev)
        if prev == m.ST_TRACKING and n.state != m.ST_TRACKING and self.on_lost is not None:
            self.on_lost(n.index)
        b = self.core.bearing(reply)
        if isinstance(b, Bearing):
            self.on_bearing(b)
        elif b == LOST_SCAN:
            # it lost its scan (reboot, reset): re-probe now, the boot id will tell
            log.warning("node %d reports %s while polled: re-initialising", n.address,
                        state_name(n.state))
            n.phase = OFFLINE
            n.next_due = self._mono()
        else:
            assert b in (MALFORMED, REPEAT, REJECTED, BAD_TIME), b  # counted by the core

    async def _hint(self, n: NodeLink) -> None:
        assert self.hint_source is not None
        now_mono = self._mono()
        n.last_hint = now_mono
        # the node takes the hint as "now" when its last byte arrives
        t = self.clock.from_mono(now_mono) + HINT_BYTES * self.backend.byte_time_s
        h = self.hint_source(n.index, t)
        if h is None:
            return
        theta, rate = h
        a = rad_to_bau(theta - n.beacon.heading_rad)
        r = int(round(rate / BAU_TO_RAD))
        try:
            await self.request(n, m.HINT, {m.F_ANGLE: a, m.F_RATE: r}, m.HINT_ACK, retries=0)
            n.stats.hints += 1
        except (NodeTimeout, NodeError) as err:
            n.last_error = f"HINT: {err}"

    # ------------------------------------------------------------------ requests
    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _send(self, data: bytes, t_mono: float | None = None) -> None:
        """Write a frame; the recorder gets it stamped ``t_mono`` (the time the matcher was
        told), so a replay feeds the clock maps the very times the live core had."""
        if self.transport is None or self.transport.is_closing():
            raise LinkError("port closed")
        self.transport.write(data)
        t = self.clock.now() if t_mono is None else self.clock.from_mono(t_mono)
        self.sink.wire(t, TX, data)

    async def _guard(self) -> None:
        """Keep the line quiet for the guard time after the last reply or timeout."""
        wait = self._quiet_until - self._mono()
        if wait > 0:
            self.guard_waits += 1
            await asyncio.sleep(wait)

    async def request(self, n: NodeLink, kind: int, payload: Any, expect: int,
                      retries: int | None = None) -> Reply:
        """Send ``kind`` to node ``n`` and return its reply (with send and receive times).

        Retries on silence; NodeTimeout after the last attempt; NodeError for an ERROR reply.
        """
        loop = asyncio.get_running_loop()
        attempts = 1 + (self.cfg.retries if retries is None else retries)
        matcher = self.core.matcher
        for attempt in range(attempts):
            if attempt:
                n.stats.retries += 1
            seq = self._next_seq()
            data = encode_frame(n.address, m.ADDR_HOST, seq, kind, payload)
            await self._guard()
            fut: asyncio.Future[Reply] = loop.create_future()
            self._reply = fut
            timeout = self.cfg.timeout_s + (len(data) + REPLY_ALLOWANCE) * self.backend.byte_time_s
            timer = loop.call_later(timeout, _expire, fut)
            t_tx = loop.time()
            matcher.expect(n.address, seq, kind, t_tx, len(data))
            try:
                self._send(data, t_tx)
                reply = await fut
            except TimeoutError:
                n.stats.timeouts += 1
                self._quiet_until = loop.time() + self.guard_s
                continue
            finally:
                timer.cancel()
                self._reply = None
                n.stats.bad_frames += matcher.settle()
            n.stats.frames += 1
            self.core.reply_timing(reply)  # T_reply, counted per node (SPEC 1.1)
            frame = reply.frame
            if frame.kind == m.ERROR:
                n.stats.errors += 1
                pl = frame.payload if isinstance(frame.payload, dict) else {}
                raise NodeError(pl.get(m.F_CODE, 0), wire_text(pl.get(m.F_TEXT, "")), n.address)
            if frame.kind != expect:
                n.stats.errors += 1
                raise NodeError(0, f"answered {m.KIND_NAMES.get(frame.kind, frame.kind)} to "
                                   f"{m.KIND_NAMES.get(kind, kind)}", n.address)
            return reply
        raise NodeTimeout(f"node {n.address} did not answer {m.KIND_NAMES.get(kind, kind)} "
                          f"({attempts} attempts)")

    # ------------------------------------------------------------------ input path
    def _on_bytes(self, data: bytes, t_rx: float) -> None:
        self._unread = False
        self.sink.wire(self.clock.from_mono(t_rx), RX, data)
        for reply in self.core.matcher.feed_all(data, t_rx):
            if reply.kind == m.POLL:
                self._cycle_reply(reply)
                continue
            self._quiet_until = t_rx + self.guard_s
            fut = self._reply
            if fut is not None and not fut.done():
                fut.set_result(reply)

    def _rx_flood(self, nbytes: int) -> None:
        if not self.rx_flood_discarded:
            log.warning("bus %s delivers more than %d bytes/s: the excess is discarded and "
                        "counted (bus rx_flood_discarded)", self.backend.url, RX_BYTES_PER_S)
        self.rx_flood_discarded += nbytes

    def _on_lost(self, proto: _BusProtocol, exc: Exception | None) -> None:
        if proto is not self.protocol or not self.link_up:
            return  # an earlier link's late callback: it must not cut the backoff short
        for fut in (self._reply, self._cycle_fut):
            if fut is not None and not fut.done():
                fut.set_exception(LinkError(f"port lost: {exc}" if exc else "port closed"))
        self._wake_now()

    def _event(self, name: str, info: dict[str, Any]) -> None:
        if self.tag_bus:  # a daemon with several buses says which each event is from
            info = {**info, "bus": self.bus_index}
        self.sink.event(self.clock.now(), name, info)

    # ------------------------------------------------------------------ health
    def nodes_info(self) -> list[dict[str, Any]]:
        now = self._mono()
        late = self.core.matcher.late
        return [n.info(now, late[n.address]) for n in self.nodes]

    def bus_info(self) -> dict[str, Any]:
        st = self.core.matcher.stats()
        d: dict[str, Any] = {"bus": self.bus_index, "link_up": self.link_up,
                             "opens": self.link_opens,
                             "losses": self.link_losses, "echoes": st["echoes"],
                             "unsolicited": st["unsolicited"], "frames": st["frames"],
                             "discarded_bytes": st["discarded_bytes"],
                             "rejected": st["rejected"],
                             "rx_flood_discarded": self.rx_flood_discarded,
                             "transport_errors": self.transport_errors,
                             "guard_waits": self.guard_waits, "polls": self.polls,
                             "hints_broadcast": self.hints_sent,
                             "poll_bad_frames": self.poll_bad_frames,
                             "poll_timeouts": self.poll_timeouts}
        d.update(self.backend.describe())
        return d


def _wake_up(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


def _expire(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_exception(TimeoutError())
