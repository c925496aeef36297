"""The bus master: the only talker on the half-duplex bus, one request in flight at a time.

It opens the link (``host.daemon.link``), then for every configured node: PING (protocol
version, boot id), HOME, wait for homing, SCAN; then polls the online nodes round-robin at the
configured rate with GET_BEARING, and every ``hint_interval_s`` sends HINT with the estimator's
predicted bearing so the beacon keeps tracking. Each request has a timeout and bounded
retries; a node that misses ``offline_after`` polls in a row is marked offline and re-probed
with exponential backoff; a node whose boot id changed (or that reports BOOT/IDLE while it
should be scanning) is re-initialised. SYNC is broadcast periodically; every reply's ``now``
feeds the node's clock map so bearings reach the estimator at their measurement time.

The port vanishing is not fatal: the session ends with LinkError, nodes go offline, the port is
reopened with backoff and the nodes are re-probed (a node still tracking with the same boot id
resumes at once). Everything runs on the event loop: no threads, no busy waiting.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from host.daemon.clock import DEFAULT_WRAP_BITS, HostClock, NodeClock
from host.daemon.config import BeaconConfig, BusConfig
from host.daemon.fusion import Bearing
from host.daemon.link import Backend
from host.daemon.sinks import RX, TX, Sink
from host.errors import LinkError, NodeError, NodeTimeout
from protocol import messages as m
from protocol.frames import FrameDecoder, encode_frame

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi
BAU_TO_RAD = TWO_PI / m.BAU_PER_TURN
REJECT_Q = m.Q_NONE | m.Q_MULTIPLE  # bearings with these flags never reach the estimator
TRACKING_STATES = (m.ST_SCANNING, m.ST_TRACKING, m.ST_LOST)
REPLY_ALLOWANCE = 64  # bytes of reply assumed when sizing a request's timeout
HOMING_CHECK_S = 0.05
SEARCH_HINT_S = 0.05  # HINT period for a node that is SCANNING or LOST
HINT_BYTES = 24  # about the wire length of a HINT request

# Node phases as the bus master sees them.
OFFLINE = "offline"
HOMING = "homing"
ONLINE = "online"


def _mono() -> float:
    """The running event loop's clock: monotonic seconds, or emulated ones on an emulated
    clock (host.daemon.emuloop). Every schedule, timeout and receive time here uses it."""
    return asyncio.get_running_loop().time()


def wrap_pi(a: float) -> float:
    return (a + math.pi) % TWO_PI - math.pi


def rad_to_bau(a: float) -> int:
    return int(round(a / BAU_TO_RAD)) & m.BAU_MASK


def state_name(st: Any) -> str:
    if isinstance(st, int) and 0 <= st < len(m.STATE_NAMES):
        return m.STATE_NAMES[st]
    return "UNKNOWN"


@dataclass
class NodeStats:
    frames: int = 0  # good frames from this node
    bearings: int = 0  # new bearings passed on
    repeats: int = 0  # polls that returned an already-seen measurement
    rejected: int = 0  # bearings dropped for their quality flags
    timeouts: int = 0  # request attempts that got no reply
    retries: int = 0
    bad_frames: int = 0  # frames rejected by the decoder while waiting for this node
    late: int = 0  # replies that came after their request timed out
    errors: int = 0  # ERROR replies
    reboots: int = 0
    offline_count: int = 0
    hints: int = 0


@dataclass
class NodeLink:
    """What the bus master knows about one node."""

    beacon: BeaconConfig
    index: int
    wrap_bits: int = DEFAULT_WRAP_BITS
    phase: str = OFFLINE
    state: int | None = None  # last state the node reported
    fw: str | None = None
    proto: int | None = None
    boot: int | None = None
    spt: int | None = None
    missed: int = 0
    next_due: float = 0.0  # loop time: next poll / probe / homing check
    backoff: float = 0.0
    homing_since: float = 0.0
    last_hint: float = -math.inf
    last_mseq: int | None = None
    last_bearing_mono: float | None = None
    last_error: str | None = None
    stats: NodeStats = field(default_factory=NodeStats)
    clock: NodeClock = field(init=False)

    def __post_init__(self) -> None:
        self.clock = NodeClock(self.wrap_bits)

    @property
    def address(self) -> int:
        return self.beacon.address

    def info(self, now_mono: float) -> dict[str, Any]:
        age = None if self.last_bearing_mono is None else round(now_mono - self.last_bearing_mono,
                                                               4)
        s = self.stats
        return {
            "address": self.address, "online": self.phase == ONLINE, "phase": self.phase,
            "state": state_name(self.state) if self.state is not None else None,
            "bearing_age": age, "fw": self.fw, "boot": self.boot,
            "frames": s.frames, "bad_frames": s.bad_frames, "timeouts": s.timeouts,
            "retries": s.retries, "late": s.late, "errors": s.errors, "bearings": s.bearings,
            "repeats": s.repeats, "rejected": s.rejected, "reboots": s.reboots,
            "offline_count": s.offline_count, "hints": s.hints,
            "clock_drift_ppm": round(-self.clock.skew * 1e6, 2), "clock_resets": self.clock.resets,
            "last_error": self.last_error,
        }


class _Pending:
    __slots__ = ("addr", "seq", "fut", "bad_before")

    def __init__(self, addr: int, seq: int, fut: asyncio.Future, bad_before: int) -> None:
        self.addr = addr
        self.seq = seq
        self.fut = fut
        self.bad_before = bad_before


class _BusProtocol(asyncio.Protocol):
    """Bytes in from the port -> frames -> the bus master. Knows nothing else."""

    def __init__(self, master: BusMaster) -> None:
        self.master = master
        self.lost: asyncio.Future[None] = asyncio.get_running_loop().create_future()

    def data_received(self, data: bytes) -> None:
        self.master._on_bytes(data, _mono())

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.lost.done():
            self.lost.set_result(None)
        self.master._on_lost(exc)


class BusMaster:
    """Discovers, initialises and polls the configured nodes over one link."""

    def __init__(self, bus: BusConfig, beacons: tuple[BeaconConfig, ...], backend: Backend, *,
                 on_bearing: Callable[[Bearing], Any],
                 hint: Callable[[int, float], tuple[float, float] | None] | None = None,
                 sink: Sink | None = None, clock: HostClock | None = None,
                 wrap_bits: int | None = None) -> None:
        self.cfg = bus
        self.backend = backend
        self.on_bearing = on_bearing
        self.hint_source = hint
        self.sink = sink or Sink()
        self.clock = clock or HostClock()
        bits = wrap_bits or (getattr(m, "TICKS_PERIOD", 1 << DEFAULT_WRAP_BITS).bit_length() - 1)
        self.nodes = [NodeLink(b, i, bits) for i, b in enumerate(beacons)]
        self.by_addr = {n.address: n for n in self.nodes}
        self.decoder = FrameDecoder()
        self.transport: asyncio.Transport | None = None
        self.protocol: _BusProtocol | None = None
        self.link_up = False
        self.link_opens = 0
        self.link_losses = 0
        self.echoes = 0
        self.unsolicited = 0
        self._pending: _Pending | None = None
        self._seq = 0
        self._stopping = False
        self._wake: asyncio.Future[None] | None = None
        self._last_rx_len = 0
        self._last_tx_len = 0
        self._since_delim = 0
        self._next_sync = 0.0
        self._old_frames = 0
        self._old_discarded = 0
        self._old_rejected: dict[str, int] = {}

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
        self.link_up = True
        self.link_opens += 1
        self._retire_decoder()
        self._event("link_open", {"url": self.backend.url, "opens": self.link_opens})

    def _retire_decoder(self) -> None:
        """A fresh decoder for a fresh link; its counters carry over into the totals."""
        st = self.decoder.stats()
        self._old_frames += st["frames"]
        self._old_discarded += st["discarded"]
        for k, v in st["rejected"].items():
            self._old_rejected[k] = self._old_rejected.get(k, 0) + v
        self.decoder = FrameDecoder()
        self._since_delim = 0

    async def run(self, *, opened: bool = False) -> None:
        """Serve the bus until stop(): sessions, and reopen with backoff when the port vanishes.

        With ``opened`` the link is already open (``open()`` was awaited by the caller, so a
        port that does not exist is a startup error rather than a retry).
        """
        delay = self.cfg.reopen_min_s
        while not self._stopping:
            if not opened:
                try:
                    await self.open()
                except LinkError as err:
                    log.warning("%s; retrying in %.1f s", err, delay)
                    await self._sleep(delay)
                    delay = min(delay * 2, self.cfg.reopen_max_s)
                    continue
            opened = False
            delay = self.cfg.reopen_min_s
            try:
                await self._session()
            except LinkError as err:
                if not self._stopping:
                    log.warning("bus link lost: %s", err)
            finally:
                self._close_link()
            if not self._stopping:
                await self._sleep(delay)

    def _close_link(self) -> None:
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
        now = _mono()
        for n in self.nodes:
            n.phase = OFFLINE
            n.next_due = now
            n.backoff = 0.0
        self._next_sync = now
        period = 1.0 / self.cfg.rate_hz
        while not self._stopping:
            if self.protocol.lost.done():
                raise LinkError("port closed")
            now = _mono()
            if self.cfg.sync_interval_s > 0 and now >= self._next_sync:
                self._sync()
                self._next_sync = now + self.cfg.sync_interval_s
            node = min(self.nodes, key=lambda n: n.next_due)
            if node.next_due > now:
                wake = node.next_due
                if self.cfg.sync_interval_s > 0:
                    wake = min(wake, self._next_sync)
                await self._sleep(wake - now)
                continue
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
        n.next_due = _mono() + n.backoff
        n.last_error = why
        if was == ONLINE:
            n.stats.offline_count += 1
            log.warning("node %d offline: %s", n.address, why)
            self._event("node_offline", {"address": n.address, "why": why})

    def _online(self, n: NodeLink) -> None:
        n.phase = ONLINE
        n.missed = 0
        n.backoff = 0.0
        n.next_due = _mono()
        n.last_error = None
        log.info("node %d online (fw %s, boot %s)", n.address, n.fw, n.boot)
        self._event("node_online", {"address": n.address, "boot": n.boot})

    async def _probe(self, n: NodeLink) -> None:
        """PING; then either resume (same boot, still scanning) or HOME."""
        try:
            frame, _t0, _t1 = await self.request(n, m.PING, {}, m.PONG, retries=0)
        except NodeTimeout:
            self._offline(n, "no answer to PING")
            return
        except NodeError as err:
            self._offline(n, f"PING: {err}")
            return
        p = frame.payload if isinstance(frame.payload, dict) else {}
        proto = p.get(m.F_PROTO)
        n.fw, n.spt = p.get(m.F_FW), p.get(m.F_SPT)
        if proto != m.PROTOCOL_VERSION:
            n.proto = proto
            n.backoff = self.cfg.reprobe_max_s / 2  # re-check rarely: it needs new firmware
            self._offline(n, f"protocol version {proto}, this host speaks {m.PROTOCOL_VERSION}")
            log.error("node %d speaks protocol %r, host speaks %d: not used", n.address, proto,
                      m.PROTOCOL_VERSION)
            return
        n.proto = proto
        boot = p.get(m.F_BOOT)
        rebooted = n.boot is not None and boot != n.boot
        if rebooted:
            n.stats.reboots += 1
            n.clock.reset()
            n.last_mseq = None
            log.warning("node %d rebooted (boot id %s -> %s)", n.address, n.boot, boot)
            self._event("node_rebooted", {"address": n.address, "boot": boot})
        n.boot = boot
        try:
            frame, _t0, _t1 = await self.request(n, m.STATUS, {}, m.STATUS_REPLY)
        except (NodeTimeout, NodeError) as err:
            self._offline(n, f"STATUS: {err}")
            return
        st = frame.payload.get(m.F_STATE) if isinstance(frame.payload, dict) else None
        n.state = st
        n.homing_since = _mono()
        await self._advance_init(n, st, sent_home=False)

    async def _check_homing(self, n: NodeLink) -> None:
        try:
            frame, _t0, _t1 = await self.request(n, m.STATUS, {}, m.STATUS_REPLY)
        except (NodeTimeout, NodeError) as err:
            self._offline(n, f"STATUS while starting: {err}")
            return
        st = frame.payload.get(m.F_STATE) if isinstance(frame.payload, dict) else None
        n.state = st
        await self._advance_init(n, st, sent_home=True)

    async def _advance_init(self, n: NodeLink, st: Any, sent_home: bool) -> None:
        """One step of bringing a node up, from the state it reported."""
        now = _mono()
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
        n.next_due = _mono() + HOMING_CHECK_S

    async def _poll(self, n: NodeLink, period: float) -> None:
        now = _mono()
        n.next_due = max(n.next_due + period, now - period)
        try:
            frame, t_tx, t_rx = await self.request(n, m.GET_BEARING, {}, m.BEARING)
        except NodeTimeout:
            n.missed += 1
            if n.missed >= self.cfg.offline_after:
                self._offline(n, f"missed {n.missed} polls")
            return
        except NodeError as err:
            if err.code == m.E_BAD_STATE:  # not homed / not scanning: re-initialise it
                n.phase = OFFLINE
                n.next_due = _mono()
            return
        n.missed = 0
        self._bearing(n, frame, t_tx, t_rx)
        if self.hint_source is not None and n.state in TRACKING_STATES:
            # tracking: the hint only refreshes the node's rate; searching: it shows where
            interval = self.cfg.hint_interval_s
            if n.state != m.ST_TRACKING:
                interval = min(interval, SEARCH_HINT_S)
            if t_rx - n.last_hint >= interval:
                await self._hint(n)

    def _bearing(self, n: NodeLink, frame: Any, t_tx: float, t_rx: float) -> None:
        p = frame.payload
        if not isinstance(p, dict):
            return
        st = p.get(m.F_STATE)
        n.state = st
        if st in (m.ST_BOOT, m.ST_IDLE, m.ST_HOMING, m.ST_FAULT):
            # it lost its scan (reboot, reset): re-probe now, the boot id will tell
            log.warning("node %d reports %s while polled: re-initialising", n.address,
                        state_name(st))
            n.phase = OFFLINE
            n.next_due = _mono()
            return
        now_ticks = p.get(m.F_NOW)
        t_ticks = p.get(m.F_TIME)
        if not isinstance(now_ticks, int):
            return
        bt = self.backend.byte_time_s
        lo = self.clock.from_mono(t_tx) + self._last_tx_len * bt
        hi = self.clock.from_mono(t_rx) - self._last_rx_len * bt
        resets = n.clock.resets
        h_now = n.clock.observe(now_ticks, lo, hi)
        if n.clock.resets != resets:
            log.info("node %d: clock model reset (counter jumped)", n.address)
        mseq = p.get(m.F_MSEQ)
        q = p.get(m.F_QUAL, 0)
        a = p.get(m.F_ANGLE)
        if mseq == n.last_mseq or not isinstance(a, int) or not isinstance(t_ticks, int):
            n.stats.repeats += 1
            return
        n.last_mseq = mseq
        if q & REJECT_Q:
            n.stats.rejected += 1
            return
        t_meas = n.clock.to_host(h_now, now_ticks, t_ticks)
        theta = wrap_pi(a * BAU_TO_RAD + n.beacon.heading_rad)
        n.stats.bearings += 1
        n.last_bearing_mono = t_rx
        self.on_bearing(Bearing(address=n.address, index=n.index, t=t_meas, theta=theta,
                                rx_mono=t_rx, quality=q, amplitude=p.get(m.F_AMP, 0)))

    async def _hint(self, n: NodeLink) -> None:
        assert self.hint_source is not None
        now_mono = _mono()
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

    def _send(self, data: bytes) -> None:
        if self.transport is None or self.transport.is_closing():
            raise LinkError("port closed")
        self.transport.write(data)
        self.sink.wire(self.clock.now(), TX, data)

    async def request(self, n: NodeLink, kind: int, payload: Any, expect: int,
                      retries: int | None = None) -> tuple[Any, float, float]:
        """Send ``kind`` to node ``n`` and return (reply frame, t_sent, t_received) (monotonic).

        Retries on silence; NodeTimeout after the last attempt; NodeError for an ERROR reply.
        """
        loop = asyncio.get_running_loop()
        attempts = 1 + (self.cfg.retries if retries is None else retries)
        for attempt in range(attempts):
            if attempt:
                n.stats.retries += 1
            seq = self._next_seq()
            data = encode_frame(n.address, m.ADDR_HOST, seq, kind, payload)
            fut: asyncio.Future[tuple[Any, float]] = loop.create_future()
            self._pending = _Pending(n.address, seq, fut, self._bad_count())
            timeout = self.cfg.timeout_s + (len(data) + REPLY_ALLOWANCE) * self.backend.byte_time_s
            timer = loop.call_later(timeout, _expire, fut)
            t_tx = _mono()
            self._last_tx_len = len(data)
            try:
                self._send(data)
                frame, t_rx = await fut
            except TimeoutError:
                n.stats.timeouts += 1
                continue
            finally:
                timer.cancel()
                pend, self._pending = self._pending, None
                if pend is not None:
                    n.stats.bad_frames += self._bad_count() - pend.bad_before
            n.stats.frames += 1
            if frame.kind == m.ERROR:
                n.stats.errors += 1
                pl = frame.payload if isinstance(frame.payload, dict) else {}
                raise NodeError(pl.get(m.F_CODE, 0), str(pl.get(m.F_TEXT, "")), n.address)
            if frame.kind != expect:
                n.stats.errors += 1
                raise NodeError(0, f"answered {m.KIND_NAMES.get(frame.kind, frame.kind)} to "
                                   f"{m.KIND_NAMES.get(kind, kind)}", n.address)
            return frame, t_tx, t_rx
        raise NodeTimeout(f"node {n.address} did not answer {m.KIND_NAMES.get(kind, kind)} "
                          f"({attempts} attempts)")

    def _bad_count(self) -> int:
        return sum(self.decoder.rejected.values())

    # ------------------------------------------------------------------ input path
    def _on_bytes(self, data: bytes, t_rx: float) -> None:
        self.sink.wire(self.clock.from_mono(t_rx), RX, data)
        # wire length of the newest complete frame (the clock's bound subtracts its duration)
        start = 0
        while True:
            z = data.find(0, start)
            if z < 0:
                break
            self._last_rx_len = self._since_delim + z - start + 1
            self._since_delim = 0
            start = z + 1
        self._since_delim += len(data) - start
        for f in self.decoder.feed(data):
            self._on_frame(f, t_rx)

    def _on_frame(self, f: Any, t_rx: float) -> None:
        if f.src == m.ADDR_HOST:
            self.echoes += 1  # our own frame heard back on a half-duplex line
            return
        if f.dst != m.ADDR_HOST:
            self.unsolicited += 1
            return
        p = self._pending
        if p is not None and f.src == p.addr and f.seq == p.seq and not p.fut.done():
            p.fut.set_result((f, t_rx))
            return
        n = self.by_addr.get(f.src)
        if n is not None:
            n.stats.late += 1
        else:
            self.unsolicited += 1

    def _on_lost(self, exc: Exception | None) -> None:
        p = self._pending
        if p is not None and not p.fut.done():
            p.fut.set_exception(LinkError(f"port lost: {exc}" if exc else "port closed"))
        self._wake_now()

    def _event(self, name: str, info: dict[str, Any]) -> None:
        self.sink.event(self.clock.now(), name, info)

    # ------------------------------------------------------------------ health
    def nodes_info(self) -> list[dict[str, Any]]:
        now = _mono()
        return [n.info(now) for n in self.nodes]

    def bus_info(self) -> dict[str, Any]:
        d: dict[str, Any] = {"link_up": self.link_up, "opens": self.link_opens,
                             "losses": self.link_losses, "echoes": self.echoes,
                             "unsolicited": self.unsolicited}
        st = self.decoder.stats()
        d["frames"] = st["frames"] + self._old_frames
        d["discarded_bytes"] = st["discarded"] + self._old_discarded
        rej = dict(self._old_rejected)
        for k, v in st["rejected"].items():
            rej[k] = rej.get(k, 0) + v
        d["rejected"] = rej
        d.update(self.backend.describe())
        return d


def _wake_up(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_result(None)


def _expire(fut: asyncio.Future) -> None:
    if not fut.done():
        fut.set_exception(TimeoutError())
