"""The pose server: gpsd-style newline-delimited JSON on TCP and a unix socket.

On connect a client gets ``VERSION``. Requests (one or more per line, each ending in ``;`` or
the newline): ``?WATCH={"enable":true}`` streams ``POSE`` objects, ``?WATCH={"enable":false}``
stops them, ``?POLL;`` returns the latest ``POSE``, ``?NODES;`` node health, ``?VERSION;``.
The robot's own sensors come in as ``?ODOM={"time":T,"v":V,"w":W}`` (or ``"left"``/``"right"``
wheel speeds) and ``?IMU={"time":T,"wz":WZ}`` when the config enables them
(host.daemon.inputs; no reply when taken, an ERROR when malformed or off); ``?INPUTS;`` reports
their counters. Anything else gets ``{"class":"ERROR","message":...}`` and the connection stays up.

No client can make the daemon wait, starve the bus or hold unbounded memory:

- output: writes go straight to the socket while the client keeps up (the poses of one
  event-loop turn, or with ``server.coalesce_s`` of one window after a write, in one write
  per client: the socket send is most of the fan-out's cost). When its transport
  buffer passes a small high-water mark the client is paused: new POSE lines wait in a queue
  bounded in bytes (per client and over all clients; oldest dropped, counted), and if it stays
  paused for ``drop_after_s`` it is disconnected;
- input: a client whose replies back up is not read until it reads them (its requests wait in
  its own socket, nothing is dropped). Reads are at most ``READ_CHUNK`` bytes and at most
  ``REQUESTS_PER_TURN`` requests are handled per event-loop turn, so the bus master runs
  between them. Requests spend a token bucket per client (``request_rate``/``request_burst``)
  and one shared by all (``total_request_rate``); a client over its own budget gets one ERROR
  and is then read at that rate;
- logs: each kind of warning is said once, then at most once a minute with a count
  (``RateLimitedLog``), so no client behaviour can grow the log.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import logging
import math
import os
import socket
import stat
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from host.daemon.config import ServerConfig, parse_hostport
from host.daemon.inputs import DISABLED, InputError, Inputs
from host.daemon.sinks import Pose, Sink

log = logging.getLogger(__name__)

PROTO_MAJOR = 1  # pose-server JSON protocol
PROTO_MINOR = 2  # 2: ?ODOM, ?IMU, ?INPUTS; POSE heading
WRITE_HIGH_WATER = 16 * 1024  # transport bytes before a client counts as not reading
WRITE_LOW_WATER = 4 * 1024
# Kernel send buffer per client. Linux would autotune it up to 4 MB (minutes of poses) before
# a stuck client is noticed; fixed, it bounds what one client can hold.
SOCKET_SNDBUF = 64 * 1024
READ_CHUNK = 8 * 1024  # bytes per read from a client (what one read can make us hold)
REQUESTS_PER_TURN = 16  # requests handled per event-loop turn, per client
NODES_COST = 5.0  # a ?NODES request's share of the shared request budget
#: An ?ODOM / ?IMU costs this share of a request (per client and shared): a robot sending
#: odometry and gyro at 100 Hz each stays well inside the default 100 requests/s.
INPUT_COST = 0.2
LISTEN_BACKLOG = 4096  # pending connects the kernel holds (capped by net.core.somaxconn)
_DECODER = json.JSONDecoder()


def _line(obj: dict[str, Any]) -> bytes:
    return (json.dumps(obj, separators=(",", ":")) + "\n").encode()


def error_line(message: str) -> bytes:
    return _line({"class": "ERROR", "message": message})


class RateLimitedLog:
    """Warnings by kind: the first one of a kind is logged, repeats within ``window_s`` are
    counted and said in one line when the window has passed (at the next report of that kind,
    or at ``flush()``)."""

    def __init__(self, logger: logging.Logger, clock: Callable[[], float],
                 window_s: float = 60.0) -> None:
        self.logger = logger
        self.clock = clock
        self.window_s = window_s
        self._kinds: dict[str, list[Any]] = {}  # kind -> [window start, repeats, last message]

    def warning(self, kind: str, msg: str, *args: Any) -> None:
        now = self.clock()
        st = self._kinds.get(kind)
        if st is not None and now - st[0] < self.window_s:
            st[1] += 1
            st[2] = (msg, args)
            return
        if st is not None and st[1]:
            self._summary(kind, st, now)
        self._kinds[kind] = [now, 0, None]
        self.logger.warning(msg, *args)

    def flush(self) -> None:
        """Say the counts of every window that has passed."""
        now = self.clock()
        for kind, st in list(self._kinds.items()):
            if st[1] and now - st[0] >= self.window_s:
                self._summary(kind, st, now)
                self._kinds[kind] = [now, 0, None]

    def _summary(self, kind: str, st: list[Any], now: float) -> None:
        msg, args = st[2]
        self.logger.warning("%d more like this in the last %.0f s (%s), the last: " + msg,
                            st[1], now - st[0], kind, *args)


class _Bucket:
    """A token bucket on the server's clock: ``rate`` tokens per second, at most ``burst``."""

    __slots__ = ("rate", "burst", "tokens", "t")

    def __init__(self, rate: float, burst: float, now: float) -> None:
        self.rate = rate
        self.burst = burst
        self.tokens = burst
        self.t = now

    def refill(self, now: float) -> float:
        if now > self.t:
            self.tokens = min(self.burst, self.tokens + (now - self.t) * self.rate)
        self.t = now
        return self.tokens

    def wait_s(self, cost: float = 1.0) -> float:
        """Seconds until ``cost`` tokens are there (after a refill)."""
        return max(0.0, (cost - self.tokens) / self.rate)


class ClientConnection(asyncio.BufferedProtocol):
    """One connected client: budgeted request parsing, watch flag, byte-bounded queue,
    slow-client drop."""

    def __init__(self, server: PoseServer) -> None:
        self.server = server
        self.transport: asyncio.Transport | None = None
        self.watching = False
        self.paused_since: float | None = None  # output paused (the client is not reading)
        self.queue: deque[bytes] = deque()
        self.queued_bytes = 0
        self.dropped = 0  # lines dropped from the queue for this client
        self.sent = 0
        self.requests = 0
        self.reading_paused = False
        self.over_budget = False  # the budget ERROR was sent for the current flood
        self._rbuf = bytearray(READ_CHUNK)
        self._pending = bytearray()  # received, not yet split into lines
        self._line: str | None = None  # the line whose requests are being handled
        self._pos = 0
        self._discarding = False  # inside an overlong line, skipping to its newline
        self._eof = False  # the client has shut down its side
        self._drop_timer: asyncio.TimerHandle | None = None
        self._wake: asyncio.Handle | None = None  # the next turn of request handling
        self.bucket = _Bucket(server.cfg.request_rate, server.cfg.request_burst, server.clock())
        self.peer = "?"

    # -- asyncio.Protocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        peer = transport.get_extra_info("peername")
        self.peer = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else "unix"
        transport.set_write_buffer_limits(high=WRITE_HIGH_WATER, low=WRITE_LOW_WATER)
        sock = transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_SNDBUF)
        if not self.server._admit(self):
            transport.write(error_line("too many clients"))
            transport.close()
            self.transport = None
            return
        self.send(self.server.version_line())

    def connection_lost(self, exc: Exception | None) -> None:
        if self._drop_timer is not None:
            self._drop_timer.cancel()
            self._drop_timer = None
        if self._wake is not None:
            self._wake.cancel()
            self._wake = None
        self._clear_queue()
        self._pending.clear()
        self._line = None
        self.server._forget(self)
        self.transport = None

    def pause_writing(self) -> None:
        if self.paused_since is not None:
            return
        self.paused_since = asyncio.get_running_loop().time()
        loop = asyncio.get_running_loop()
        self._drop_timer = loop.call_later(self.server.cfg.drop_after_s, self._drop_if_stuck)

    def resume_writing(self) -> None:
        self.paused_since = None
        if self._drop_timer is not None:
            self._drop_timer.cancel()
            self._drop_timer = None
        while self.queue and self.paused_since is None and self._writable():
            line = self.queue.popleft()
            self._unqueued(len(line))
            self.transport.write(line)  # type: ignore[union-attr]
            self.sent += 1
        if self.paused_since is None:
            self._schedule(0.0)

    # -- asyncio.BufferedProtocol: reads of at most READ_CHUNK bytes into one buffer
    def get_buffer(self, sizehint: int) -> memoryview:
        return memoryview(self._rbuf)

    def buffer_updated(self, nbytes: int) -> None:
        if self.transport is None:
            return
        self._pending += self._rbuf[:nbytes]
        self._work()

    def eof_received(self) -> bool | None:
        # The client will send no more (``printf '?POLL;\n' | nc``): answer what it sent,
        # then close. Keeping the transport half-open until then.
        self._eof = True
        self._work()
        return True

    # -- output
    def _writable(self) -> bool:
        t = self.transport
        return t is not None and not t.is_closing()

    def send(self, line: bytes) -> None:
        """Write one line, or queue it while the client is not reading; never blocks, never
        raises, never writes to a closing transport."""
        if not self._writable():
            return
        if self.server._out and self.watching:
            self.server._fan_out()  # poses published earlier in this turn go first
        if self.paused_since is None:
            self.transport.write(line)  # type: ignore[union-attr]
            self.sent += 1
            return
        cfg = self.server.cfg
        n = len(line)
        while self.queue and (len(self.queue) >= cfg.queue_max
                              or self.queued_bytes + n > cfg.queue_bytes):
            self._unqueued(len(self.queue.popleft()))
            self._dropped()
        if n > cfg.queue_bytes or self.server.queued_bytes + n > cfg.total_queue_bytes:
            self._dropped()
            return
        self.queue.append(line)
        self.queued_bytes += n
        self.server.queued_bytes += n

    def _unqueued(self, n: int) -> None:
        self.queued_bytes -= n
        self.server.queued_bytes -= n

    def _dropped(self) -> None:
        self.dropped += 1
        self.server.dropped_lines += 1

    def _clear_queue(self) -> None:
        self.server.queued_bytes -= self.queued_bytes
        self.queued_bytes = 0
        self.queue.clear()

    def _drop_if_stuck(self) -> None:
        self._drop_timer = None
        if self.paused_since is not None and self.transport is not None:
            self.server.warn("not-reading", "client %s has not read for %.1f s: disconnected",
                             self.peer, asyncio.get_running_loop().time() - self.paused_since)
            self.server.dropped_clients += 1
            self._clear_queue()
            # forgotten now, not when connection_lost runs a loop turn later: the stats (and
            # the next pose's fan-out) never count a client that has already been dropped
            self.server._forget(self)
            self.transport.abort()

    # -- input: a bounded amount of work per loop turn
    def _pause_reading(self) -> None:
        if not self.reading_paused and self._writable():
            self.reading_paused = True
            self.transport.pause_reading()  # type: ignore[union-attr]

    def _resume_reading(self) -> None:
        if self.reading_paused and self._writable():
            self.reading_paused = False
            self.transport.resume_reading()  # type: ignore[union-attr]

    def _schedule(self, delay: float) -> None:
        if self._wake is not None or self.transport is None:
            return
        loop = asyncio.get_running_loop()
        self._wake = (loop.call_soon(self._turn) if delay <= 0.0
                      else loop.call_later(delay, self._turn))

    def _turn(self) -> None:
        self._wake = None
        self._work()

    def _work(self) -> None:
        """Handle up to REQUESTS_PER_TURN requests; pause reading while more are waiting, the
        budget is spent or the replies are backing up."""
        srv = self.server
        steps = 0
        while self._writable():
            if self.paused_since is not None:  # replies back up: resume_writing continues
                self._pause_reading()
                return
            if self._line is None and not self._next_line():
                self.over_budget = False  # caught up: a new flood gets a new ERROR
                if self._eof:
                    self.transport.close()  # type: ignore[union-attr]  # after the replies
                else:
                    self._resume_reading()  # everything received is handled: read more
                return
            if not self._skip_separators():  # the line's trailing ";": no request, no charge
                self._line = None
                continue
            if steps >= REQUESTS_PER_TURN:
                self._pause_reading()
                self._schedule(0.0)
                return
            steps += 1
            now = srv.clock()
            mine = self.bucket.refill(now)
            shared = srv.bucket.refill(now)
            cost = self._shared_cost()
            own = INPUT_COST if cost == INPUT_COST else 1.0
            if mine < own or shared < cost:
                if mine < own and not self.over_budget:
                    self.over_budget = True
                    srv.over_budget += 1
                    self.send(error_line(
                        f"request budget exceeded ({srv.cfg.request_rate:g} requests/s, burst "
                        f"{srv.cfg.request_burst}): the rest is read at that rate"))
                self._pause_reading()
                self._schedule(max(self.bucket.wait_s(own) if mine < own else 0.0,
                                   srv.bucket.wait_s(cost) if shared < cost else 0.0, 0.001))
                return
            self.bucket.tokens -= own
            srv.bucket.tokens -= cost
            self.requests += 1
            try:
                self._next_request()
            except Exception:  # a bug, not the client's fault: say so once, keep serving
                srv.warn("internal", "request from %s failed", self.peer, exc_info=True)
                self._line = None
                self.send(error_line("internal error"))

    def _skip_separators(self) -> bool:
        """Move ``_pos`` past separators; False if nothing but separators is left."""
        text, pos = self._line, self._pos
        assert text is not None
        while pos < len(text) and text[pos] in " \t\r;":
            pos += 1
        self._pos = pos
        return pos < len(text)

    def _shared_cost(self) -> float:
        """What the next request takes from the shared budget: ?NODES builds a ~1 KB reply
        from every node's counters (~0.1 ms), NODES_COST times a ?POLL."""
        assert self._line is not None
        head = self._line[self._pos:self._pos + 6].upper()
        if head == "?NODES":
            return NODES_COST
        if head.startswith(("?ODOM=", "?IMU=")):
            return INPUT_COST
        return 1.0

    def _next_line(self) -> bool:
        """Take the next whole line from what was received into ``_line``; False if none."""
        max_line = self.server.cfg.max_line
        while True:
            nl = self._pending.find(b"\n")
            if nl < 0:
                if self._discarding:
                    self._pending.clear()
                elif len(self._pending) > max_line:
                    self._pending.clear()
                    self._discarding = True
                    self.send(error_line(f"request line longer than {max_line} bytes"))
                return False
            raw = bytes(self._pending[:nl])
            del self._pending[:nl + 1]
            if self._discarding:
                self._discarding = False
                continue
            if len(raw) > max_line:
                self.send(error_line(f"request line longer than {max_line} bytes"))
                continue
            try:
                text = raw.decode("utf-8").strip()
            except UnicodeDecodeError:
                self.send(error_line("request is not UTF-8"))
                continue
            if text:
                self._line = text
                self._pos = 0
                return True

    def _next_request(self) -> None:
        """Parse and answer the request at ``_pos`` in ``_line``."""
        text = self._line
        assert text is not None
        n = len(text)
        pos = self._pos  # at a non-separator (_skip_separators)
        self._line = None  # an error ends the line; a good request puts the rest back
        if text[pos] != "?":
            self.send(error_line(f"unrecognised request: {_clip(text[pos:])}"))
            return
        end = pos + 1
        while end < n and (text[end].isalnum() or text[end] == "_"):
            end += 1
        name = text[pos + 1:end].upper()
        arg: Any = None
        if end < n and text[end] == "=":
            try:
                arg, end = _DECODER.raw_decode(text, end + 1)
            except json.JSONDecodeError as err:
                self.send(error_line(f"?{name}: bad JSON argument: {err.msg}"))
                return
            except RecursionError:
                self.send(error_line(f"?{name}: JSON argument nested too deeply"))
                return
        if end < n and text[end] not in ";\r \t":
            self.send(error_line(f"unrecognised request: {_clip(text[pos:])}"))
            return
        if end < n:
            self._line, self._pos = text, end
        self._command(name, arg)

    def _command(self, name: str, arg: Any) -> None:
        srv = self.server
        if name == "VERSION":
            self.send(srv.version_line())
        elif name == "WATCH":
            if arg is None:
                arg = {"enable": True}
            if not isinstance(arg, dict):
                self.send(error_line("?WATCH wants a JSON object, e.g. ?WATCH={\"enable\":true}"))
                return
            enable = arg.get("enable", True)
            if not isinstance(enable, bool):
                self.send(error_line("?WATCH: \"enable\" must be true or false"))
                return
            self.watching = enable
            if enable:
                srv.watchers.add(self)
            else:
                srv.watchers.discard(self)
            self.send(_line({"class": "WATCH", "enable": enable, "json": True}))
        elif name == "POLL":
            pose = srv.current_pose()
            if pose is None:
                self.send(error_line("no pose yet"))
            else:
                self.send(pose.line())
        elif name == "NODES":
            obj: dict[str, Any] = {"class": "NODES", "time": round(srv.unix_clock(), 6),
                                   "nodes": srv.nodes_provider()}
            if srv.bus_provider is not None:
                obj["bus"] = srv.bus_provider()
            self.send(_line(obj))
        elif name in ("ODOM", "IMU"):
            self._robot_input(name, arg)
        elif name == "INPUTS":
            info = srv.inputs.info() if srv.inputs is not None else {"enabled": False}
            self.send(_line({"class": "INPUTS", **info}))
        elif name == "":
            self.send(error_line("empty request name after '?'"))
        else:
            self.send(error_line(f"unknown request ?{name}"))

    def _robot_input(self, name: str, arg: Any) -> None:
        """?ODOM / ?IMU: into host.daemon.inputs; silent when taken (counted in ?INPUTS)."""
        inputs = self.server.inputs
        if inputs is None or not inputs.cfg.enabled:
            if inputs is not None:
                inputs.counts[DISABLED] += 1
            self.send(error_line(f"?{name}: robot inputs are off (set inputs.enabled = true "
                                 "in the daemon's config)"))
            return
        try:
            inputs.submit_json(name, arg, source=f"socket {self.peer}")
        except InputError as err:
            self.send(error_line(f"?{name}: {err}" if not str(err).startswith("?")
                                 else str(err)))


def _clip(text: str, n: int = 40) -> str:
    return text if len(text) <= n else text[:n] + "..."


class PoseServer(Sink):
    """Serves poses to many clients; a ``Sink`` so it gets every pose from the glue."""

    def __init__(self, cfg: ServerConfig, *, release: str = "0",
                 nodes_provider: Callable[[], list[dict[str, Any]]] = list,
                 pose_provider: Callable[[], Pose | None] | None = None,
                 bus_provider: Callable[[], dict[str, Any]] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 unix_clock: Callable[[], float] = time.time,
                 inputs: Inputs | None = None) -> None:
        self.cfg = cfg
        self.inputs = inputs  # robot odometry / gyro (?ODOM, ?IMU); None: refused
        self.clock = clock  # budgets and log windows (tests move it by hand)
        self.unix_clock = unix_clock  # Unix time of NODES reports: the daemon's host clock
        self.release = release
        self.nodes_provider = nodes_provider
        self._pose_provider = pose_provider
        self.bus_provider = bus_provider
        self.latest: Pose | None = None
        self.clients: set[ClientConnection] = set()
        self.watchers: set[ClientConnection] = set()
        self.dropped_lines = 0
        self.dropped_clients = 0
        self.refused_clients = 0
        self.over_budget = 0  # floods answered by the budget ERROR
        self.queued_bytes = 0  # over all clients' queues
        self.bucket = _Bucket(cfg.total_request_rate, cfg.total_request_rate, clock())
        self._log = RateLimitedLog(log, clock)
        self._flush_timer: asyncio.TimerHandle | None = None
        self._out: list[bytes] = []  # pose lines of this loop turn, not yet written
        self._out_handle: asyncio.Handle | None = None
        self._next_write = -math.inf  # loop time before which poses wait (coalesce_s)
        self._servers: list[asyncio.base_events.Server] = []
        self._unix_path: str | None = None
        self._version = _line({"class": "VERSION", "release": release,
                               "proto_major": PROTO_MAJOR, "proto_minor": PROTO_MINOR})
        self.tcp_address: tuple[str, int] | None = None

    def version_line(self) -> bytes:
        return self._version

    def current_pose(self) -> Pose | None:
        if self._pose_provider is not None:
            return self._pose_provider()
        return self.latest

    # -- Sink
    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            if self.cfg.listen:
                host, port = parse_hostport(self.cfg.listen, "server.listen")
                srv = await loop.create_server(lambda: ClientConnection(self), host, port,
                                               reuse_address=True, backlog=LISTEN_BACKLOG)
                self._servers.append(srv)
                sock = srv.sockets[0].getsockname()
                self.tcp_address = (sock[0], sock[1])
                if _reaches_the_network(host):
                    log.warning("serving poses to the network on tcp %s:%d: anyone who can "
                                "reach this host can read the robot's position (listen on "
                                "127.0.0.1 for local clients only)", sock[0], sock[1])
                else:
                    log.info("serving poses on tcp %s:%d", sock[0], sock[1])
            if self.cfg.unix:
                await self._start_unix(loop, self.cfg.unix)
            self._flush_timer = loop.call_later(self._log.window_s, self._flush_tick)
        except BaseException:
            await self.close()
            raise

    async def _start_unix(self, loop: asyncio.AbstractEventLoop, path: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            st = os.lstat(path)
            if not stat.S_ISSOCK(st.st_mode):
                raise OSError(f"{path} exists and is not a socket")
            # A socket file left by a daemon that died: remove it if nobody answers there.
            try:
                _r, w = await asyncio.wait_for(asyncio.open_unix_connection(path), 0.5)
            except (TimeoutError, OSError):
                os.unlink(path)
            else:
                w.close()
                raise OSError(f"another daemon is serving on {path}")
        parent = os.path.dirname(path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        old = os.umask(0o777 & ~self.cfg.unix_mode)
        try:
            srv = await loop.create_unix_server(lambda: ClientConnection(self), path,
                                                backlog=LISTEN_BACKLOG)
        finally:
            os.umask(old)
        os.chmod(path, self.cfg.unix_mode)
        self._servers.append(srv)
        self._unix_path = path
        log.info("serving poses on unix %s (mode %04o)", path, self.cfg.unix_mode)

    def pose(self, pose: Pose) -> None:
        """Stream ``pose`` to every watcher. The line (encoded once) goes out at the end of
        this loop turn, with any other pose of the turn in the same write: several replies
        read in one chunk make several poses, and one write per client instead of one per pose
        and client is the fan-out's main cost (a socket send is ~12 µs; 50 clients). With
        ``coalesce_s`` a pose made within that long after the last write waits for the
        window's end and goes with the others made meanwhile (none is dropped: a timer
        writes them)."""
        self.latest = pose
        if not self.watchers:
            return
        self._out.append(pose.line())
        if self._out_handle is None:
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:  # no loop (a test calling in from outside): at once
                self._fan_out()
                return
            wait = self._next_write - loop.time()
            self._out_handle = (loop.call_later(wait, self._fan_out) if wait > 0
                                else loop.call_soon(self._fan_out))

    def _fan_out(self) -> None:
        """Write the poses of this turn to every watcher: one write each while it reads,
        line by line into its bounded queue while it does not."""
        if self._out_handle is not None:
            self._out_handle.cancel()
            self._out_handle = None
        lines, self._out = self._out, []
        if not lines:
            return
        if self.cfg.coalesce_s > 0:
            with contextlib.suppress(RuntimeError):  # no loop: nothing waits anyway
                self._next_write = asyncio.get_running_loop().time() + self.cfg.coalesce_s
        blob = lines[0] if len(lines) == 1 else b"".join(lines)
        n = len(lines)
        for c in self.watchers:
            if c.paused_since is None:
                # one write of the joined lines (_writable() and the write inlined: this
                # runs once per pose per watcher, the daemon's hottest Python loop)
                t = c.transport
                if t is not None and not t.is_closing():
                    t.write(blob)
                    c.sent += n
            else:
                for line in lines:
                    c.send(line)

    def warn(self, kind: str, msg: str, *args: Any, exc_info: bool = False) -> None:
        """A warning said once per kind and minute (then with a count): no client behaviour
        can grow the log by more than a few lines a minute."""
        if exc_info and kind not in self._log._kinds:
            log.warning(msg, *args, exc_info=True)  # the first one with its traceback
            self._log._kinds[kind] = [self.clock(), 0, None]
            return
        self._log.warning(kind, msg, *args)

    def flush_log(self) -> None:
        """Say the counts of repeated warnings whose minute has passed."""
        self._log.flush()

    def _flush_tick(self) -> None:
        self.flush_log()
        loop = asyncio.get_running_loop()
        self._flush_timer = loop.call_later(self._log.window_s, self._flush_tick)

    async def close(self) -> None:
        if self._out_handle is not None:
            self._out_handle.cancel()
            self._out_handle = None
        self._out = []
        if self._flush_timer is not None:
            self._flush_timer.cancel()
            self._flush_timer = None
        self.flush_log()
        for srv in self._servers:
            srv.close()
        for c in list(self.clients):
            if c.transport is not None:
                c.transport.abort()
        for srv in self._servers:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(srv.wait_closed(), 1.0)
        self._servers.clear()
        if self._unix_path is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._unix_path)
            self._unix_path = None
        # let connection_lost callbacks run so no transport outlives the server
        await asyncio.sleep(0)

    # -- bookkeeping
    def _admit(self, c: ClientConnection) -> bool:
        if len(self.clients) >= self.cfg.max_clients:
            self.refused_clients += 1
            self.warn("refused", "client %s refused: %d clients already", c.peer,
                      len(self.clients))
            return False
        self.clients.add(c)
        return True

    def _forget(self, c: ClientConnection) -> None:
        self.clients.discard(c)
        self.watchers.discard(c)

    def stats(self) -> dict[str, int]:
        return {"clients": len(self.clients), "watchers": len(self.watchers),
                "dropped_lines": self.dropped_lines, "dropped_clients": self.dropped_clients,
                "refused_clients": self.refused_clients, "over_budget": self.over_budget,
                "queued_bytes": self.queued_bytes}


def _reaches_the_network(host: str) -> bool:
    """True unless ``host`` is a loopback address (or a name that resolves only there)."""
    if host == "localhost":
        return False
    try:
        return not ipaddress.ip_address(host.split("%")[0]).is_loopback
    except ValueError:  # a host name: whatever it resolves to, assume the network
        return True
