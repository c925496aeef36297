"""Loopback: start, drive, fault and stop an emulated bus, from Python (sync or async).

Wall-clock mode (the default) runs the engine in a child process (host.loopback.server) behind
a pty; this object is its remote control. A child process rather than a thread because the
engine is CPU work in Python: in-process it would hold the GIL in bursts and delay the daemon's
event loop (the GIL switch interval is 5 ms), and the daemon's CPU figures would include node
emulation. The child dies with its parent (stdin EOF).

On the emulated clock (``rp2040=True`` or a ``time_scale``: host.loopback.server) the child
publishes emulated time at ``self.clock`` (host.emuclock); ``truth(t)`` then takes Unix times
of that clock (its t0 + emulated seconds), which is what a daemon on it stamps poses with.

Virtual-time mode (``virtual_time=True``) runs the engine in-process, with no pty and no clock:
the test is the host, writing bytes and advancing time (``write``, ``read``, ``advance``,
``transact``), so a minute of bus traffic runs in seconds.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from host.loopback.config import LoopbackConfig, config_from_url
from host.loopback.engine import Engine
from host.loopback.world import World

__all__ = ["Loopback", "LoopbackError"]

_REPO = Path(__file__).resolve().parents[2]
_START_TIMEOUT = 30.0
_START_TIMEOUT_RP2040 = 900.0  # s: a first run flashes each node (~1 min each), then cached
_JUMP = 5000  # µs: the most a waiting virtual host skips at once


class LoopbackError(RuntimeError):
    """The loopback could not start, or its server process failed."""


class Loopback:
    """An emulated bus of beacon nodes. Use as a (async) context manager.

    ``Loopback(cfg)``, ``Loopback("sim://?nodes=3")`` or ``Loopback(nodes=2, seed=1)``.
    """

    def __init__(self, cfg: LoopbackConfig | str | None = None, **kw: Any) -> None:
        if isinstance(cfg, str):
            cfg = config_from_url(cfg, **kw)
        elif cfg is None:
            cfg = LoopbackConfig(**kw)
        elif kw:
            raise TypeError("give either a LoopbackConfig or keyword settings, not both")
        self.cfg = cfg
        self.world = World(cfg)
        self.engine: Engine | None = None
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Lock()
        self._rid = 0
        self._buf = b""
        self._t0 = 0.0
        self.port: str | None = None
        self.slave: str | None = None
        self.final_stats: dict | None = None
        self.server_pid: int | None = None  # the server process
        self.clock: str | None = None  # its emulated clock file (host.emuclock), if it has one
        self._clock_reader: Any = None

    # ----- lifecycle
    def start(self) -> Loopback:
        if self.engine is not None or self._proc is not None:
            return self
        if self.cfg.virtual_time:
            self.engine = Engine(self.cfg)
            return self
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(_REPO), env.get("PYTHONPATH", "")) if p)
        cmd = [sys.executable, "-m", "host.loopback.server", "--control",
               json.dumps(self.cfg.to_dict())]
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      env=env, cwd=str(_REPO), start_new_session=True)
        try:
            first = self._read_line(_START_TIMEOUT_RP2040 if self.cfg.rp2040 else _START_TIMEOUT)
        except LoopbackError:
            self._kill()
            raise
        if "error" in first:
            self._kill()
            raise LoopbackError(first["error"])
        self.port, self.slave, self._t0 = first["port"], first["slave"], first["t0"]
        self.server_pid = int(first["pid"])
        self.clock = first.get("clock")
        return self

    def stop(self) -> None:
        """Stop the nodes and remove the pty (idempotent)."""
        if self.engine is not None:
            self.final_stats = self.engine.stats
            self.engine.close()
            self.engine = None
        if self._clock_reader is not None:
            self._clock_reader.close()
            self._clock_reader = None
        proc, self._proc = self._proc, None
        if proc is None:
            return
        try:
            with self._lock:
                assert proc.stdin is not None
                proc.stdin.close()  # the server stops on EOF and prints its final stats
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                try:
                    msg = self._read_line(deadline - time.monotonic(), proc)
                except LoopbackError:
                    break
                if "final" in msg:
                    self.final_stats = _int_nodes(msg["final"])
                    break
            proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except (subprocess.TimeoutExpired, OSError):
            pass
        finally:
            self._proc = proc
            self._kill()
            self._proc = None

    def _kill(self) -> None:
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for f in (proc.stdin, proc.stdout):
            if f is not None:
                try:
                    f.close()
                except OSError:
                    pass

    def __enter__(self) -> Loopback:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    async def __aenter__(self) -> Loopback:
        import asyncio

        await asyncio.to_thread(self.start)
        return self

    async def __aexit__(self, *exc: object) -> None:
        import asyncio

        await asyncio.to_thread(self.stop)

    # ----- remote control of the server process
    def _read_line(self, timeout: float, proc: subprocess.Popen | None = None) -> dict:
        proc = proc or self._proc
        assert proc is not None and proc.stdout is not None
        fd = proc.stdout.fileno()
        deadline = time.monotonic() + timeout
        while b"\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LoopbackError("loopback server did not answer in time")
            r, _, _ = select.select([fd], [], [], left)
            if r:
                chunk = os.read(fd, 65536)
                if not chunk:
                    code = proc.poll()
                    raise LoopbackError(f"loopback server exited (code {code})")
                self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return json.loads(line)

    def _call(self, op: str, **args: Any) -> Any:
        if self._proc is None:
            raise LoopbackError("loopback is not running")
        with self._lock:
            self._rid += 1
            msg = dict(args, op=op, id=self._rid)
            assert self._proc.stdin is not None
            try:
                self._proc.stdin.write((json.dumps(msg) + "\n").encode())
                self._proc.stdin.flush()
            except (BrokenPipeError, OSError) as err:
                raise LoopbackError("loopback server is gone") from err
            while True:
                reply = self._read_line(10.0)
                if reply.get("id") == self._rid:
                    break
        if not reply.get("ok"):
            raise ValueError(reply.get("error", "loopback request failed"))
        return reply.get("result")

    # ----- the API both modes share
    @property
    def running(self) -> bool:
        return self.engine is not None or self._proc is not None

    def world_time(self, t: float | None = None) -> float:
        """World seconds at host Unix time t (default now), or now (virtual time). On the
        emulated clock, host Unix time is the clock's t0 + emulated seconds, and now is the
        clock's."""
        if self.engine is not None:
            return self.engine.t / 1e6 if t is None else t
        if t is None and self.clock is not None:
            if self._clock_reader is None:
                from host.emuclock import EmulatedClock

                self._clock_reader = EmulatedClock(self.clock)
            return self._clock_reader.seconds()
        return (time.time() if t is None else t) - self._t0

    def truth(self, t: float | None = None) -> tuple[float, float, float, float]:
        """Ground-truth robot (x, y, vx, vy) at host time t (Unix s; default now). In virtual
        time, t is world seconds."""
        return self.world.pose(self.world_time(t))

    def set_faults(self, spec: str) -> None:
        """Replace the fault spec (host.loopback.faults grammar); its times count from now."""
        from host.loopback.faults import parse_faults

        parse_faults(spec)  # a bad spec fails here, with its message
        self._op("set_faults", spec=spec)

    def kill_node(self, addr: int) -> None:
        """Node ``addr`` goes silent (hears and says nothing) until restore_node."""
        self._op("kill", addr=addr)

    def restore_node(self, addr: int) -> None:
        self._op("restore", addr=addr)

    def reboot_node(self, addr: int) -> None:
        """Node ``addr`` resets: ~0.2 s off the bus, then boots with its state lost."""
        self._op("reboot", addr=addr)

    def vanish_port(self, seconds: float) -> None:
        """Close the pty now and reopen a new one under the same link ``seconds`` later."""
        self._op("vanish", seconds=float(seconds))

    @property
    def stats(self) -> dict:
        """Counters: frames each way, collisions, out-of-turn replies, faults by kind, nodes."""
        if self.engine is None and self._proc is None and self.final_stats is not None:
            return self.final_stats
        return self._op("stats")

    def _op(self, op: str, **args: Any) -> Any:
        eng = self.engine
        if eng is None:
            result = self._call(op, **args)
            if op == "stats":
                result = _int_nodes(result)
            return result
        if op == "stats":
            return eng.stats
        if op == "set_faults":
            eng.set_faults(args["spec"])
        elif op == "kill":
            eng.kill_node(args["addr"])
        elif op == "restore":
            eng.restore_node(args["addr"])
        elif op == "reboot":
            eng.reboot_node(args["addr"])
        elif op == "vanish":
            eng._vanish(args["seconds"])
        return None

    # ----- virtual time: the caller is the host
    def _eng(self) -> Engine:
        if self.engine is None:
            raise LoopbackError("virtual-time API: start a Loopback with virtual_time=True")
        return self.engine

    @property
    def now(self) -> float:
        """World time, seconds."""
        return self._eng().t / 1e6

    def write(self, data: bytes) -> None:
        """The host sends bytes now."""
        self._eng().host_write(bytes(data))

    def read(self) -> bytes:
        """Bytes that reached the host so far (each byte returned once)."""
        return self._eng().take_host_bytes()

    def advance(self, seconds: float) -> None:
        eng = self._eng()
        eng.advance_to(eng.t + int(round(seconds * 1e6)))

    def run_until(self, t: float) -> None:
        self._eng().advance_to(int(round(t * 1e6)))

    def transact(self, data: bytes, timeout: float = 0.05) -> bytes:
        """Send ``data``, then run until a complete frame (ending in 0x00) reached the host or
        ``timeout`` s passed. Returns the bytes received: any not read before the call, then
        what came after the write (b"" when nothing came)."""
        eng = self._eng()
        got = bytearray(eng.take_host_bytes())
        eng.host_write(bytes(data))
        skip = len(got) + (len(data) if self.cfg.echo else 0)  # stale bytes, our own echo
        end = eng.t + int(timeout * 1e6)
        step = eng.group.quantum_us
        while eng.t < end:
            # jump to the next thing on the line (our request reaching the nodes, a reply
            # reaching us); with nothing scheduled, creep: a node may answer at a later poll
            nxt = eng.next_io()
            t = eng.t + step if nxt is None else min(max(int(nxt), eng.t + 1), eng.t + _JUMP)
            eng.advance_to(min(t, end))
            chunk = eng.take_host_bytes()
            if chunk:
                got += chunk
                z = got.find(0, skip + 1)
                if z > skip:
                    break
        return bytes(got)


def _int_nodes(stats: dict) -> dict:
    """JSON made the node addresses strings; make them ints again."""
    if isinstance(stats, dict) and isinstance(stats.get("nodes"), dict):
        stats["nodes"] = {int(k): v for k, v in stats["nodes"].items()}
    return stats
