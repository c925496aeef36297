"""The pose server: gpsd-style newline-delimited JSON on TCP and a unix socket.

On connect a client gets ``VERSION``. Requests (one or more per line, each ending in ``;`` or
the newline): ``?WATCH={"enable":true}`` streams ``POSE`` objects, ``?WATCH={"enable":false}``
stops them, ``?POLL;`` returns the latest ``POSE``, ``?NODES;`` node health, ``?VERSION;``.
Anything else gets ``{"class":"ERROR","message":...}`` and the connection stays up.

Flow control: writes go straight to the socket while the client keeps up. When its transport
buffer passes a small high-water mark the client is paused: new lines wait in a bounded queue
(oldest dropped, counted), and if it stays paused for ``drop_after_s`` it is disconnected. No
client is ever awaited, so one stuck reader cannot slow the others or the estimator.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import socket
import stat
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from host.daemon.config import ServerConfig, parse_hostport
from host.daemon.sinks import Pose, Sink

log = logging.getLogger(__name__)

PROTO_MAJOR = 1  # pose-server JSON protocol
PROTO_MINOR = 1
WRITE_HIGH_WATER = 16 * 1024  # transport bytes before a client counts as not reading
WRITE_LOW_WATER = 4 * 1024
# Kernel send buffer per client. Linux would autotune it up to 4 MB (minutes of poses) before
# a stuck client is noticed; fixed, it bounds what one client can hold.
SOCKET_SNDBUF = 64 * 1024


def _line(obj: dict[str, Any]) -> bytes:
    return (json.dumps(obj, separators=(",", ":")) + "\n").encode()


def error_line(message: str) -> bytes:
    return _line({"class": "ERROR", "message": message})


class ClientConnection(asyncio.Protocol):
    """One connected client: request parsing, watch flag, bounded queue, slow-client drop."""

    def __init__(self, server: PoseServer) -> None:
        self.server = server
        self.transport: asyncio.Transport | None = None
        self.watching = False
        self.paused_since: float | None = None
        self.queue: deque[bytes] = deque()
        self.dropped = 0  # lines dropped from the queue for this client
        self.sent = 0
        self._buf = bytearray()
        self._discarding = False  # inside an overlong line, skipping to its newline
        self._drop_timer: asyncio.TimerHandle | None = None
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
            return
        self.send(self.server.version_line())

    def connection_lost(self, exc: Exception | None) -> None:
        if self._drop_timer is not None:
            self._drop_timer.cancel()
            self._drop_timer = None
        self.server._forget(self)
        self.transport = None

    def pause_writing(self) -> None:
        self.paused_since = asyncio.get_running_loop().time()
        loop = asyncio.get_running_loop()
        self._drop_timer = loop.call_later(self.server.cfg.drop_after_s, self._drop_if_stuck)

    def resume_writing(self) -> None:
        self.paused_since = None
        if self._drop_timer is not None:
            self._drop_timer.cancel()
            self._drop_timer = None
        t = self.transport
        while self.queue and t is not None and self.paused_since is None:
            t.write(self.queue.popleft())
            self.sent += 1

    def data_received(self, data: bytes) -> None:
        max_line = self.server.cfg.max_line
        start = 0
        while True:
            nl = data.find(b"\n", start)
            if nl < 0:
                break
            chunk = data[start:nl]
            start = nl + 1
            if self._discarding:
                self._discarding = False
                self._buf.clear()
                continue
            if len(self._buf) + len(chunk) > max_line:
                self._buf.clear()
                self.send(error_line(f"request line longer than {max_line} bytes"))
                continue
            self._buf += chunk
            line = bytes(self._buf)
            self._buf.clear()
            self._handle_line(line)
            if self.transport is None:
                return
        rest = data[start:]
        if self._discarding:
            return
        if len(self._buf) + len(rest) > max_line:
            self._buf.clear()
            self._discarding = True
            self.send(error_line(f"request line longer than {max_line} bytes"))
            return
        self._buf += rest

    # -- output
    def send(self, line: bytes) -> None:
        """Queue or write one line; never blocks, never raises."""
        t = self.transport
        if t is None or t.is_closing():
            return
        if self.paused_since is None:
            t.write(line)
            self.sent += 1
            return
        if len(self.queue) >= self.server.cfg.queue_max:
            self.queue.popleft()
            self.dropped += 1
            self.server.dropped_lines += 1
        self.queue.append(line)

    def _drop_if_stuck(self) -> None:
        self._drop_timer = None
        if self.paused_since is not None and self.transport is not None:
            log.warning("client %s has not read for %.1f s: disconnected",
                        self.peer, asyncio.get_running_loop().time() - self.paused_since)
            self.server.dropped_clients += 1
            self.transport.abort()

    # -- requests
    def _handle_line(self, raw: bytes) -> None:
        try:
            text = raw.decode("utf-8").strip()
        except UnicodeDecodeError:
            self.send(error_line("request is not UTF-8"))
            return
        if not text:
            return
        pos = 0
        n = len(text)
        decoder = json.JSONDecoder()
        while pos < n:
            while pos < n and text[pos] in " \t\r;":
                pos += 1
            if pos >= n:
                break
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
                    arg, end = decoder.raw_decode(text, end + 1)
                except json.JSONDecodeError as err:
                    self.send(error_line(f"?{name}: bad JSON argument: {err.msg}"))
                    return
            if end < n and text[end] not in ";\r \t":
                self.send(error_line(f"unrecognised request: {_clip(text[pos:])}"))
                return
            self._command(name, arg)
            if self.transport is None:
                return
            pos = end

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
            obj: dict[str, Any] = {"class": "NODES", "time": round(srv.clock(), 6),
                                   "nodes": srv.nodes_provider()}
            if srv.bus_provider is not None:
                obj["bus"] = srv.bus_provider()
            self.send(_line(obj))
        elif name == "":
            self.send(error_line("empty request name after '?'"))
        else:
            self.send(error_line(f"unknown request ?{name}"))


def _clip(text: str, n: int = 40) -> str:
    return text if len(text) <= n else text[:n] + "..."


class PoseServer(Sink):
    """Serves poses to many clients; a ``Sink`` so it gets every pose from the glue."""

    def __init__(self, cfg: ServerConfig, *, release: str = "0",
                 nodes_provider: Callable[[], list[dict[str, Any]]] = list,
                 pose_provider: Callable[[], Pose | None] | None = None,
                 bus_provider: Callable[[], dict[str, Any]] | None = None,
                 clock: Callable[[], float] = time.time) -> None:
        self.cfg = cfg
        self.clock = clock  # Unix time of NODES reports: the daemon's host clock
        self.release = release
        self.nodes_provider = nodes_provider
        self._pose_provider = pose_provider
        self.bus_provider = bus_provider
        self.latest: Pose | None = None
        self.clients: set[ClientConnection] = set()
        self.watchers: set[ClientConnection] = set()
        self.dropped_lines = 0
        self.dropped_clients = 0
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
                                               reuse_address=True)
                self._servers.append(srv)
                sock = srv.sockets[0].getsockname()
                self.tcp_address = (sock[0], sock[1])
                log.info("serving poses on tcp %s:%d", sock[0], sock[1])
            if self.cfg.unix:
                await self._start_unix(loop, self.cfg.unix)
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
            srv = await loop.create_unix_server(lambda: ClientConnection(self), path)
        finally:
            os.umask(old)
        os.chmod(path, self.cfg.unix_mode)
        self._servers.append(srv)
        self._unix_path = path
        log.info("serving poses on unix %s (mode %04o)", path, self.cfg.unix_mode)

    def pose(self, pose: Pose) -> None:
        self.latest = pose
        if not self.watchers:
            return
        line = pose.line()
        for c in self.watchers:
            c.send(line)

    async def close(self) -> None:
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
            log.warning("client %s refused: %d clients already", c.peer, len(self.clients))
            return False
        self.clients.add(c)
        return True

    def _forget(self, c: ClientConnection) -> None:
        self.clients.discard(c)
        self.watchers.discard(c)

    def stats(self) -> dict[str, int]:
        return {"clients": len(self.clients), "watchers": len(self.watchers),
                "dropped_lines": self.dropped_lines, "dropped_clients": self.dropped_clients}
