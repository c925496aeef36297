"""MicroPython mode: the nodes run inside the MicroPython WebAssembly port (Node.js).

MicroPythonGroup is the NodeGroup the engine drives; it starts ``node mpbridge.mjs`` once per
loopback, which runs every node of the bus in one MicroPython interpreter (mp_driver.py). Each
``advance`` is one JSON round trip: per node, the bytes that arrived, the slice of node time to
run, and the target's (angle, range) at both ends of the slice (linear in between; the slices
are a few ms, the robot's bearing rate at most ~1 rad/s, so the error is ~1e-7 rad). Ground
truth stays on the Python side (host.scene via World): the bridge never re-implements it.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import random
import select
import shutil
import subprocess
from pathlib import Path

from host.loopback.nodes import NodeClock, NodeGroup, Tx, node_seed
from host.loopback.world import World
from protocol.ticks import ticks_diff

__all__ = ["MicroPythonGroup", "BridgeError"]

_REPO = Path(__file__).resolve().parents[2]
_MJS = Path(__file__).resolve().with_name("mpbridge.mjs")
_PORT = _REPO / "tests" / "node_modules" / "@micropython" / "micropython-webassembly-pyscript"
_START_TIMEOUT = 30.0
_CALL_TIMEOUT = 30.0


class BridgeError(RuntimeError):
    """The MicroPython bridge failed (not installed, crashed, or a node raised)."""


class _Slot:
    def __init__(self, addr: int, index: int, clock: NodeClock) -> None:
        self.addr = addr
        self.index = index
        self.clock = clock
        self.t = 0.0
        self.now = clock.node_us(0)
        self.rx = bytearray()
        self.due: float | None = 0.0  # world µs of its next work
        self.tx_free = 0
        self.boots = 0
        self.on = False


class MicroPythonGroup(NodeGroup):
    """All nodes in one MicroPython WebAssembly interpreter, over a JSON-lines pipe."""

    quantum_us = 1000

    def __init__(self, world: World, seed: int, max_ppm: float, noise: float | None = None,
                 optics: dict | None = None, byte_us: float = 0.0,
                 node_factory: str | None = None) -> None:
        self.world = world
        self.seed = seed
        self.byte_us = byte_us
        self.board_kw = dict(optics or {})
        if noise is not None:
            self.board_kw["noise"] = noise
        self.addresses = list(world.cfg.addresses or [])
        self.polls = 0
        self._buf = b""
        modules, self.factory = self._factory_modules(node_factory)
        self._proc = self._spawn(modules)
        rng = random.Random(seed ^ 0x5EED)
        self.slots = {}
        for i, a in enumerate(self.addresses):
            self.slots[a] = _Slot(a, i, NodeClock.random(rng, max_ppm))
        try:
            for s in self.slots.values():
                self._boot(s, 0)
        except BaseException:
            self.close()
            raise

    # ----- the bridge process
    @staticmethod
    def _factory_modules(node_factory: str | None) -> tuple[list[str], str]:
        if not node_factory:
            return [], "firmware"
        mod, _, fn = node_factory.partition(":")
        spec = importlib.util.find_spec(mod)
        if spec is None or not spec.origin:
            raise BridgeError(f"node factory module {mod!r} not found")
        flat = mod.replace(".", "_")
        return [f"{flat}={spec.origin}"], f"{flat}:{fn}"

    def _spawn(self, modules: list[str]) -> subprocess.Popen:
        node = shutil.which("node")
        if node is None:
            raise BridgeError("MicroPython mode needs Node.js: `node` is not on PATH")
        if not _PORT.is_dir():
            raise BridgeError(f"MicroPython port not installed in {_PORT.parent.parent} "
                              "(run `make test` or `cd tests && npm ci`)")
        cmd = [node, str(_MJS), "--root", str(_REPO)]
        for m in modules:
            cmd += ["--module", m]
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                cwd=str(_REPO))
        try:
            first = self._read(proc, _START_TIMEOUT)
        except BaseException:
            _stop(proc)
            raise
        if "error" in first:
            _stop(proc)
            raise BridgeError(first["error"])
        self.version = first.get("micropython", "")
        return proc

    def _read(self, proc: subprocess.Popen, timeout: float) -> dict:
        assert proc.stdout is not None
        fd = proc.stdout.fileno()
        while b"\n" not in self._buf:
            r, _, _ = select.select([fd], [], [], timeout)
            if not r:
                raise BridgeError("MicroPython bridge did not answer in time")
            chunk = os.read(fd, 1 << 20)
            if not chunk:
                raise BridgeError(f"MicroPython bridge exited (code {proc.poll()})")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return json.loads(line)

    def _call(self, req: dict) -> dict:
        proc = self._proc
        assert proc.stdin is not None
        try:
            proc.stdin.write(json.dumps(req).encode() + b"\n")
            proc.stdin.flush()
        except (BrokenPipeError, OSError) as err:
            raise BridgeError("MicroPython bridge is gone") from err
        res = self._read(proc, _CALL_TIMEOUT)
        if "error" in res:
            raise BridgeError(f"MicroPython node: {res['error']}")
        return res

    def close(self) -> None:
        proc = getattr(self, "_proc", None)
        if proc is not None:
            self._proc = None
            _stop(proc)

    # ----- NodeGroup
    def _boot(self, s: _Slot, t_us: float, fresh_clock: bool = False) -> None:
        if fresh_clock:
            s.clock = NodeClock.booting_at(t_us, (s.clock.rate - 1.0) * 1e6)
        s.t = float(t_us)
        s.now = s.clock.node_us(t_us)
        s.rx = bytearray()
        s.due = s.t
        self._call({"op": "boot", "addr": s.addr, "seed": node_seed(self.seed, s.addr, s.boots),
                    "now": s.now, "factory": self.factory, "kw": self.board_kw})
        s.on = True

    def set_light(self, kw: dict[str, float]) -> None:
        self.board_kw.update(kw)
        self._call({"op": "light", "kw": kw})

    def power(self, addr: int, on: bool, t_us: int) -> None:
        s = self.slots[addr]
        if on and not s.on:
            s.boots += 1
            self._boot(s, t_us, fresh_clock=True)
        elif not on and s.on:
            s.on = False
            self._call({"op": "off", "addr": addr})

    def clock(self, addr: int) -> NodeClock:
        return self.slots[addr].clock

    def motor_angle(self, addr: int) -> float:
        if not self.slots[addr].on:
            return float("nan")
        return float(self._call({"op": "motor", "addr": addr})["angle"])

    def feed(self, addr: int, data: bytes) -> list[Tx]:
        s = self.slots[addr]
        if s.on:
            s.rx += data  # delivered at the start of the next slice, which starts now
        return []

    def next_due(self) -> float | None:
        best = None
        for s in self.slots.values():
            if not s.on:
                continue
            d = s.t if s.rx else s.due
            if d is not None and (best is None or d < best):
                best = d
        return best

    def advance(self, t_end: int) -> list[Tx]:
        work = []
        view = self.world.stepper_view
        live = [s for s in self.slots.values() if s.on and t_end > s.t]
        if not any(s.rx or (s.due is not None and s.due <= t_end) for s in live):
            for s in live:  # nothing to run: time passes, that is all
                s.t, s.now = float(t_end), s.clock.node_us(t_end)
            return []
        for s in live:
            n1 = s.clock.node_us(t_end)
            v0, v1 = view(s.index, s.t * 1e-6), view(s.index, t_end * 1e-6)
            vis = v0 is not None and v1 is not None
            a0, r0 = v0 if v0 is not None else (0.0, 0.0)
            a1, r1 = v1 if v1 is not None else (a0, r0)
            a1 = a0 + math.remainder(a1 - a0, 2 * math.pi)
            work.append([s.addr, s.now, n1, s.rx.hex(), a0, r0, a1, r1, vis])
        res = self._call({"op": "run", "nodes": work})
        start = {s.addr: (s, s.t, w[1]) for s, w in zip(live, work, strict=True)}
        for s, w in zip(live, work, strict=True):
            s.rx = bytearray()
            s.t, s.now = float(t_end), w[2]
        out: list[Tx] = []
        for addr, t_node, hexdata in res["tx"]:
            s, t0, n0 = start[addr]
            tw = t0 + ticks_diff(t_node, n0) / s.clock.rate
            data = bytes.fromhex(hexdata)
            begin = max(int(tw), s.tx_free)
            s.tx_free = end = begin + int(round(len(data) * self.byte_us))
            out.append(Tx(addr, begin, end, data))
        for key, d in res["due"].items():
            s = self.slots[int(key)]
            s.due = None if d is None else t_end + d / s.clock.rate
        return out


def _stop(proc: subprocess.Popen) -> None:
    try:
        if proc.stdin is not None:
            proc.stdin.close()
    except OSError:
        pass
    try:
        proc.wait(timeout=3)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()
