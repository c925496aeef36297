"""Client of the optiloc pose server: a library (async and blocking) and the host-client CLI.

    async with PoseClient(connect="127.0.0.1:4747") as c:
        async for pose in c.watch():
            print(pose.x, pose.y, pose.status)

    for pose in PoseClient(unix="/run/optiloc/optiloc.sock").watch_sync(count=10):
        ...

``host-client [--connect HOST:PORT | --unix PATH] [--poll | --watch | --nodes] [--json]
[--count N]`` prints poses as a table, one row per pose, or as the raw JSON lines.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import socket
import sys
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass, field
from typing import Any

from host.errors import LinkError, OptilocError

DEFAULT_CONNECT = "127.0.0.1:4747"
MAX_LINE = 1 << 20


@dataclass(frozen=True)
class PoseReport:
    """One POSE object as received (grid units, seconds). ``raw`` keeps every field."""

    seq: int
    time: float
    x: float
    y: float
    vx: float
    vy: float
    status: str
    age: float
    method: str
    cov: list[list[float]] = field(default_factory=list)
    pair: tuple[int, int] | None = None
    S: float | None = None
    heading: float | None = None  # rad, CCW from +x (only with the robot's odometry)
    heading_sigma: float | None = None
    raw: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PoseReport:
        def f(key: str) -> float:
            v = d.get(key)
            return float(v) if isinstance(v, int | float) else math.nan

        pair = d.get("pair")
        return cls(seq=int(d.get("seq", -1)), time=f("time"), x=f("x"), y=f("y"),
                   vx=f("vx"), vy=f("vy"), status=str(d.get("status", "")), age=f("age"),
                   method=str(d.get("method", "")), cov=d.get("cov") or [],
                   pair=tuple(pair) if isinstance(pair, list) and len(pair) == 2 else None,
                   S=d.get("S") if isinstance(d.get("S"), int | float) else None,
                   heading=_opt(d.get("heading")), heading_sigma=_opt(d.get("heading_sigma")),
                   raw=d)


def _opt(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _num(v: Any, name: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    return float(v)


def _parse(line: bytes, where: str) -> dict[str, Any]:
    """One JSON object from a server line; LinkError for anything else (nesting too)."""
    try:
        obj = json.loads(line)
    except (ValueError, RecursionError) as err:
        raise LinkError(f"{where}: not a JSON line: {line[:60]!r}") from err
    if not isinstance(obj, dict):
        raise LinkError(f"{where}: not a JSON object: {line[:60]!r}")
    return obj


class ServerError(OptilocError):
    """The server answered a request with an ERROR object."""


def _split_hostport(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--connect wants HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port)


class PoseClient:
    """A connection to host-daemon's pose server (TCP or unix socket)."""

    def __init__(self, connect: str | None = None, unix: str | None = None,
                 timeout: float = 5.0) -> None:
        if connect and unix:
            raise ValueError("give either connect or unix, not both")
        self.connect_to = connect if connect or unix else DEFAULT_CONNECT
        self.unix = unix
        self.timeout = timeout
        self.version: dict[str, Any] | None = None
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None

    @property
    def address(self) -> str:
        return self.unix if self.unix else str(self.connect_to)

    # ------------------------------------------------------------------ async API
    async def connect(self) -> dict[str, Any]:
        """Open the connection and read the VERSION greeting."""
        try:
            if self.unix:
                r, w = await asyncio.wait_for(
                    asyncio.open_unix_connection(self.unix, limit=MAX_LINE), self.timeout)
            else:
                host, port = _split_hostport(str(self.connect_to))
                r, w = await asyncio.wait_for(
                    asyncio.open_connection(host, port, limit=MAX_LINE), self.timeout)
        except (TimeoutError, OSError) as err:
            why = getattr(err, "strerror", None) or type(err).__name__
            raise LinkError(f"cannot connect to {self.address}: {why}") from err
        self._reader, self._writer = r, w
        greeting = await self._read_obj()
        if greeting.get("class") != "VERSION":
            raise LinkError(f"{self.address} did not greet with VERSION: {greeting}")
        self.version = greeting
        return greeting

    async def close(self) -> None:
        w, self._writer, self._reader = self._writer, None, None
        if w is not None:
            w.close()
            try:
                await w.wait_closed()
            except OSError:
                pass

    async def __aenter__(self) -> PoseClient:
        await self.connect()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _ensure(self) -> None:
        if self._reader is None:
            await self.connect()

    async def _read_obj(self) -> dict[str, Any]:
        assert self._reader is not None
        try:
            line = await self._reader.readline()
        except (OSError, ValueError) as err:
            raise LinkError(f"{self.address}: {err}") from err
        if not line:
            raise LinkError(f"{self.address}: server closed the connection")
        return _parse(line, self.address)

    async def request(self, text: str, want: str) -> dict[str, Any]:
        """Send one request and return the first reply of class ``want`` (POSEs skipped)."""
        await self._ensure()
        assert self._writer is not None
        self._writer.write(text.encode() + b"\n")
        await self._writer.drain()
        while True:
            obj = await asyncio.wait_for(self._read_obj(), self.timeout)
            cls = obj.get("class")
            if cls == want:
                return obj
            if cls == "ERROR":
                raise ServerError(str(obj.get("message")))

    async def poll(self) -> PoseReport:
        """The latest pose (``?POLL;``)."""
        return PoseReport.from_dict(await self.request("?POLL;", "POSE"))

    async def nodes(self) -> list[dict[str, Any]]:
        """Node health (``?NODES;``)."""
        return list((await self.request("?NODES;", "NODES")).get("nodes", []))

    async def inputs(self) -> dict[str, Any]:
        """The robot-input counters (``?INPUTS;``): enabled, odom, imu, future, too_old..."""
        return await self.request("?INPUTS;", "INPUTS")

    async def send_odom(self, t: float, v: float | None = None, w: float | None = None, *,
                        left: float | None = None, right: float | None = None) -> None:
        """Send one odometry sample (``?ODOM=``): time ``t`` is when it was measured, in the
        host's clock (Unix s; keep the robot's clock on the host's, e.g. with chrony); ``v``
        grid units/s and ``w`` rad/s, or ``left``/``right`` wheel speeds (grid units/s, the
        daemon needs ``inputs.track``). Nothing is awaited but the write: a malformed sample
        comes back as an ERROR line, raised by the next ``request`` (or seen by ``watch``)."""
        arg: dict[str, float] = {"time": float(t)}
        if left is not None or right is not None:
            arg.update(left=_num(left, "left"), right=_num(right, "right"))
        else:
            arg.update(v=_num(v, "v"), w=_num(w, "w"))
        await self._send("?ODOM=" + json.dumps(arg, separators=(",", ":")))

    async def send_imu(self, t: float, wz: float) -> None:
        """Send one gyro yaw rate (``?IMU=``), rad/s CCW, measured at host time ``t``."""
        arg = {"time": float(t), "wz": _num(wz, "wz")}
        await self._send("?IMU=" + json.dumps(arg, separators=(",", ":")))

    async def _send(self, text: str) -> None:
        await self._ensure()
        assert self._writer is not None
        self._writer.write(text.encode() + b"\n")
        await self._writer.drain()

    async def watch_raw(self) -> AsyncIterator[dict[str, Any]]:
        """Every POSE object as a dict, from ``?WATCH={"enable":true}`` on."""
        await self.request('?WATCH={"enable":true}', "WATCH")
        while True:
            obj = await self._read_obj()
            if obj.get("class") == "POSE":
                yield obj

    async def watch(self) -> AsyncIterator[PoseReport]:
        """Every pose as a ``PoseReport``; ``async for pose in client.watch()``."""
        async for obj in self.watch_raw():
            yield PoseReport.from_dict(obj)

    # ------------------------------------------------------------------ blocking API
    def _sync_socket(self) -> socket.socket:
        try:
            if self.unix:
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                s.settimeout(self.timeout)
                s.connect(self.unix)
            else:
                s = socket.create_connection(_split_hostport(str(self.connect_to)),
                                             timeout=self.timeout)
        except OSError as err:
            why = err.strerror or type(err).__name__
            raise LinkError(f"cannot connect to {self.address}: {why}") from err
        return s

    def watch_sync(self, count: int | None = None) -> Iterator[PoseReport]:
        """Blocking iterator over poses (stops after ``count`` if given)."""
        for obj in self._sync_lines('?WATCH={"enable":true}\n', count):
            yield PoseReport.from_dict(obj)

    def __iter__(self) -> Iterator[PoseReport]:
        return self.watch_sync()

    def poll_sync(self) -> PoseReport:
        for obj in self._sync_lines("?POLL;\n", 1):
            return PoseReport.from_dict(obj)
        raise LinkError(f"{self.address}: no reply")

    def _sync_lines(self, request: str, count: int | None) -> Iterator[dict[str, Any]]:
        s = self._sync_socket()
        try:
            f = s.makefile("rb")
            s.sendall(request.encode())
            n = 0
            while count is None or n < count:
                try:
                    line = f.readline(MAX_LINE)
                except OSError as err:
                    raise LinkError(f"{self.address}: {err}") from err
                if not line:
                    raise LinkError(f"{self.address}: server closed the connection")
                obj = _parse(line, self.address)
                if obj.get("class") == "ERROR":
                    raise ServerError(str(obj.get("message")))
                if obj.get("class") == "POSE":
                    n += 1
                    yield obj
        finally:
            s.close()


# ---------------------------------------------------------------------- CLI

HEADER = (f"{'seq':>7} {'time':>12} {'x':>8} {'y':>8} {'vx':>7} {'vy':>7} {'sx':>6} "
          f"{'sy':>6} {'status':<8} {'age_ms':>7} {'pair':>5} {'S':>6} method")


def format_row(p: PoseReport) -> str:
    """One table row for a pose."""
    lt = time.localtime(p.time) if math.isfinite(p.time) else None
    ts = (time.strftime("%H:%M:%S", lt) + f".{int((p.time % 1) * 1000):03d}") if lt else "-"
    sx = sy = math.nan
    if len(p.cov) >= 2 and len(p.cov[0]) >= 1 and len(p.cov[1]) >= 2:
        c0, c1 = p.cov[0][0], p.cov[1][1]
        sx = math.sqrt(c0) if isinstance(c0, int | float) and c0 >= 0 else math.nan
        sy = math.sqrt(c1) if isinstance(c1, int | float) and c1 >= 0 else math.nan
    pair = f"{p.pair[0]}-{p.pair[1]}" if p.pair else "-"
    s = f"{p.S:6.2f}" if p.S is not None else f"{'-':>6}"
    return (f"{p.seq:>7} {ts:>12} {p.x:8.3f} {p.y:8.3f} {p.vx:7.3f} {p.vy:7.3f} {sx:6.3f} "
            f"{sy:6.3f} {p.status:<8} {p.age * 1e3:7.1f} {pair:>5} {s} {p.method}")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="host-client",
                                 description="Print poses from host-daemon's pose server.")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--connect", metavar="HOST:PORT",
                       help=f"TCP address of the daemon (default {DEFAULT_CONNECT})")
    where.add_argument("--unix", metavar="PATH", help="unix socket of the daemon")
    what = ap.add_mutually_exclusive_group()
    what.add_argument("--watch", action="store_true", help="stream every pose (default)")
    what.add_argument("--poll", action="store_true", help="print the latest pose and exit")
    what.add_argument("--nodes", action="store_true", help="print node health and exit")
    ap.add_argument("--json", action="store_true", help="print the raw JSON lines")
    ap.add_argument("--count", type=int, metavar="N", help="exit after N poses")
    ap.add_argument("--timeout", type=float, default=5.0, metavar="S",
                    help="connect/reply timeout in seconds (default 5)")
    return ap


async def _run(args: argparse.Namespace) -> int:
    client = PoseClient(connect=args.connect, unix=args.unix, timeout=args.timeout)
    out = sys.stdout
    async with client:
        if args.nodes:
            nodes = await client.nodes()
            if args.json:
                print(json.dumps({"class": "NODES", "nodes": nodes}), file=out)
            else:
                for n in nodes:
                    print("  ".join(f"{k}={v}" for k, v in n.items()), file=out)
            return 0
        if args.poll:
            raw = await client.request("?POLL;", "POSE")
            print(json.dumps(raw) if args.json else HEADER + "\n"
                  + format_row(PoseReport.from_dict(raw)), file=out, flush=True)
            return 0
        n = 0
        if not args.json:
            print(HEADER, file=out, flush=True)
        async for raw in client.watch_raw():
            if args.json:
                out.write(json.dumps(raw, separators=(",", ":")) + "\n")
            else:
                out.write(format_row(PoseReport.from_dict(raw)) + "\n")
            out.flush()
            n += 1
            if args.count is not None and n >= args.count:
                break
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.count is not None and args.count < 1:
        print("host-client: --count must be >= 1", file=sys.stderr)
        return 2
    if args.connect:
        try:
            _split_hostport(args.connect)
        except ValueError as err:
            print(f"host-client: {err}", file=sys.stderr)
            return 2
    try:
        return asyncio.run(_run(args))
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:
        return 0
    except ServerError as err:
        print(f"host-client: server error: {err}", file=sys.stderr)
        return 1
    except (TimeoutError, LinkError) as err:
        msg = str(err) or "timed out waiting for the daemon"
        print(f"host-client: {msg}", file=sys.stderr)
        return 2 if "cannot connect" in msg else 1


if __name__ == "__main__":
    sys.exit(main())
