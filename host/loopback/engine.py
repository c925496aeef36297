"""The loopback engine: emulated nodes on one half-duplex bus, with faults, in world time.

Pure simulation, no I/O and no threads: the owner calls ``host_write(data)`` when the host sends
bytes, ``advance_to(t_us)`` to move world time on, and takes what reached the host with
``take_host_bytes()``. Virtual-time tests drive it directly (through Loopback); the wall-clock
server (host.loopback.server) drives it from a pty and the real clock.

The bus (RS-485 style): bytes take ``10 / baud`` s each; what the host sends reaches every
listening node when its last byte is on the line; what a node sends reaches the host when its
transmission ends. Two transmissions on the line at once (node and node, or node and host)
garble each other and are counted as collisions: a correct firmware never causes one.
A bus monitor decodes both directions and counts frames, and replies nobody asked for
(``out_of_turn``).
"""

from __future__ import annotations

import heapq
import itertools
import random
from collections import Counter, deque
from collections.abc import Callable

from host.loopback.bus import BusMonitor, frames_in
from host.loopback.config import LoopbackConfig
from host.loopback.faults import FaultInjector, FaultPlan, parse_faults
from host.loopback.nodes import CPythonGroup, NodeGroup, Tx
from host.loopback.world import World

__all__ = ["Engine", "BOOT_US"]

BOOT_US = 200_000  # a rebooting node is off the bus this long
_NOISE = -1  # the "address" of line noise on the line


class Engine:
    """Nodes + bus + faults, advanced by its owner in integer world µs (``self.t``)."""

    def __init__(self, cfg: LoopbackConfig, group: NodeGroup | None = None) -> None:
        self.cfg = cfg
        self.world = World(cfg)
        self.byte_us = 1e7 / cfg.baud if cfg.baud else 0.0
        self.group = group if group is not None else self._make_group()
        self._all_addresses = sorted(self.group.addresses)
        self.t = 0
        self.counters: Counter[str] = Counter()
        self.host_rx = bytearray()
        self.on_vanish: list[Callable[[float], None]] = []
        self._events: list[tuple[int, int, int | None, Callable, tuple]] = []
        self._to_host: list[tuple[float, int, bytes]] = []
        self._seq = itertools.count()
        self._line: list[Tx] = []  # node transmissions not yet finished (collision window)
        self._recent_host: deque[tuple[int, int]] = deque()  # host transmissions (start, end)
        self._host_free = 0  # when the host's last byte leaves
        self._host_last = 0  # last byte the host sent (frame counting across writes)
        self._node_last: dict[int, int] = {}
        self._rng = random.Random(cfg.seed ^ 0xB05)
        self.killed: set[int] = set()
        self.off: set[int] = set()
        self._silent: Counter[int] = Counter()
        self._hidden: Counter[int] = Counter()
        self._lit: list = []  # the current plan's LightFaults
        self.port_gone = 0
        self.monitor = BusMonitor()
        self._gen = 0
        self.injector = FaultInjector(FaultPlan(), cfg.seed ^ 0xFA17)
        self.set_faults(cfg.faults)

    def _make_group(self) -> NodeGroup:
        cfg = self.cfg
        optics = dict(cfg.optics)
        if cfg.node_factory is None:  # the board's UART times its own bytes at the line's rate
            optics.setdefault("baud", cfg.baud or 10_000_000)
        if cfg.micropython:
            from host.loopback.mpbridge import MicroPythonGroup

            return MicroPythonGroup(self.world, cfg.seed, cfg.clock_ppm, cfg.noise, optics,
                                    byte_us=self.byte_us, node_factory=cfg.node_factory)
        factory = None
        if cfg.node_factory:
            import importlib

            mod, _, fn = cfg.node_factory.partition(":")
            factory = getattr(importlib.import_module(mod), fn)
        return CPythonGroup(self.world, cfg.seed, cfg.clock_ppm, cfg.noise, optics,
                            node_factory=factory, byte_us=self.byte_us)

    # ----- who is on the bus
    def muted(self, addr: int) -> bool:
        return addr in self.killed or addr in self.off or self._silent.get(addr, 0) > 0

    def listeners(self) -> set[int]:
        return {a for a in self.group.addresses if not self.muted(a)}

    def _listening(self) -> list[int]:
        """The listeners in address order (the usual case, nobody muted, without a set)."""
        if not self.killed and not self.off and not any(self._silent.values()):
            return self._all_addresses
        return sorted(self.listeners())

    # ----- faults
    def set_faults(self, spec: str | FaultPlan) -> None:
        """Replace the fault plan; its times count from now. Manual kills are kept."""
        plan = parse_faults(spec) if isinstance(spec, str) else spec
        unknown = plan.addresses - set(self.group.addresses)
        if unknown:
            raise ValueError(f"faults: no node at address {min(unknown)}")
        self._gen += 1
        self.injector.plan = plan
        self._silent.clear()
        for i in list(self._hidden):
            self.world.hidden.discard(i)
        self._hidden.clear()
        now = self.t
        for f in plan.timed:
            start = now + int(f.start * 1e6)
            end = None if f.duration is None else start + int(f.duration * 1e6)
            if f.kind == "silent":
                self._at(start, self._silence, (f.addr, 1), plan=True)
                if end is not None:
                    self._at(end, self._silence, (f.addr, -1), plan=True)
            elif f.kind == "hide":
                self._at(start, self._hide, (f.addr, 1), plan=True)
                if end is not None:
                    self._at(end, self._hide, (f.addr, -1), plan=True)
            elif f.kind == "reboot":
                self._at(start, self.reboot_node, (f.addr,), plan=True)
            elif f.kind == "vanish":
                self._at(start, self._vanish, (f.duration or 1.0,), plan=True)
        if self._lit:  # the last plan's lights go out
            self._set_light([lf.board_kw(on=False) for lf in self._lit])
        self._lit = list(plan.light)
        for lf in plan.light:
            start = now + int(lf.start * 1e6)
            self._at(start, self._set_light, ([lf.board_kw()], lf.kind), plan=True)
            if lf.duration is not None:
                end = start + int(lf.duration * 1e6)
                self._at(end, self._set_light, ([lf.board_kw(on=False)],), plan=True)
        gap = self.injector.next_noise_gap()
        if gap is not None:
            self._at(now + int(gap * 1e6), self._noise, (), plan=True)

    def _at(self, t: int, fn: Callable, args: tuple, plan: bool = False) -> None:
        heapq.heappush(self._events, (t, next(self._seq), self._gen if plan else None, fn, args))

    def _silence(self, addr: int, d: int) -> None:
        if d > 0:
            self.injector.count("silent")
        self._silent[addr] += d

    def _hide(self, addr: int, d: int) -> None:
        i = self.group.addresses.index(addr)
        if d > 0:
            self.injector.count("hide")
        self._hidden[i] += d
        if self._hidden[i] > 0:
            self.world.hidden.add(i)
        else:
            self.world.hidden.discard(i)

    def _set_light(self, changes: list[dict], kind: str | None = None) -> None:
        if kind is not None:
            self.injector.count(kind)
        for kw in changes:
            self.group.set_light(kw)

    def _vanish(self, seconds: float) -> None:
        self.injector.count("vanish")
        self.port_gone += 1
        self._at(self.t + int(seconds * 1e6), self._port_back, ())
        for hook in self.on_vanish:
            hook(seconds)

    def _port_back(self) -> None:
        self.port_gone -= 1

    def _noise(self) -> None:
        t = self.t
        idle = not any(tx.end > t for tx in self._line) and self._host_free <= t
        if idle:  # noise is a transmission too: what it overlaps is garbled
            burst = self.injector.noise_burst()
            end = t + int(round(len(burst) * self.byte_us))
            self._on_line(Tx(_NOISE, t, end, burst))
            self._at(end, self._line_to_nodes, (burst, False))
        gap = self.injector.next_noise_gap()
        if gap is not None:
            self._at(t + max(1, int(gap * 1e6)), self._noise, (), plan=True)

    # ----- node control
    def kill_node(self, addr: int) -> None:
        self._check(addr)
        self.killed.add(addr)

    def restore_node(self, addr: int) -> None:
        self._check(addr)
        self.killed.discard(addr)

    def reboot_node(self, addr: int) -> None:
        """Power-cycle node ``addr``: off the bus for BOOT_US, then a fresh firmware start."""
        self._check(addr)
        if addr in self.off:
            return
        self.injector.count("reboot")
        self.group.power(addr, False, self.t)
        self.off.add(addr)
        self.monitor.forget(addr)
        self._at(self.t + BOOT_US, self._power_on, (addr,))

    def _power_on(self, addr: int) -> None:
        self.off.discard(addr)
        self.group.power(addr, True, self.t)

    def _check(self, addr: int) -> None:
        if addr not in self.group.addresses:
            raise ValueError(f"no node at address {addr}")

    # ----- host side
    def host_write(self, data: bytes) -> None:
        """The host sends ``data`` now (after whatever it sent before has left)."""
        if not data:
            return
        if self.port_gone:
            self.counters["lost_port_gone"] += len(data)
            return
        self.counters["bytes_from_host"] += len(data)
        self.counters["frames_from_host"] += frames_in(data, self._host_last)
        self._host_last = data[-1]
        start = max(self.t, self._host_free)
        end = start + int(round(len(data) * self.byte_us))
        self._host_free = end
        self._recent_host.append((start, end))
        self._at(end, self._line_to_nodes, (bytes(data), True, start))
        if self.cfg.echo:
            self._deliver_to_host(end, bytes(data))

    def _line_to_nodes(self, data: bytes, from_host: bool, start: int | None = None) -> None:
        if from_host and start is not None and self._line:
            hit = [tx for tx in self._line if tx.start < self.t and tx.end > start]
            if hit:  # counted once, when the node's transmission is finished
                data = self._scramble(data)
        data = self.injector.garble(data)
        listeners = self._listening()
        if from_host:
            self.monitor.host_frames(self.t, data, listeners, self.counters)
        for addr in listeners:
            for tx in self.group.feed(addr, data):
                self._node_tx(tx)

    def _deliver_to_host(self, t: float, data: bytes) -> None:
        heapq.heappush(self._to_host, (t, next(self._seq), data))

    def take_host_bytes(self) -> bytes:
        """Everything that reached the host up to now (and forget it)."""
        if not self.host_rx:
            return b""
        out = bytes(self.host_rx)
        self.host_rx.clear()
        return out

    # ----- time
    def advance_to(self, t_us: int) -> None:
        """Run the world up to ``t_us`` (never backwards)."""
        t_us = int(t_us)
        ev = self._events
        while ev and ev[0][0] <= t_us:
            te, _, gen, fn, args = heapq.heappop(ev)
            if gen is not None and gen != self._gen:
                continue  # from a fault plan that was replaced
            self._run_nodes(te)
            fn(*args)
        if not self._run_nodes(t_us):
            self._settle()

    def _run_nodes(self, t: int) -> bool:
        """Run the nodes up to t and settle the line; False (nothing done) if t is not ahead."""
        if t <= self.t:
            return False
        txs = self.group.advance(t)
        self.t = t
        if txs:
            txs.sort(key=lambda tx: tx.start)
            for tx in txs:
                self._node_tx(tx)
        self._settle()
        return True

    def _node_tx(self, tx: Tx) -> None:
        if self.muted(tx.addr):
            self.counters["muted_bytes"] += len(tx.data)
            return
        if tx.de is False:  # a real transceiver would not have put these on the line
            self.counters["tx_without_de"] += 1
        self.counters["frames_from_nodes"] += frames_in(tx.data, self._node_last.get(tx.addr, 0))
        self._node_last[tx.addr] = tx.data[-1]
        self.monitor.node_frames(tx, self.counters)
        self._on_line(tx)

    def _on_line(self, tx: Tx) -> None:
        for other in self._line:
            if other.addr != tx.addr and other.end > tx.start and other.start < tx.end:
                noise = _NOISE in (other.addr, tx.addr)
                self.counters["noise_hits" if noise else "collisions"] += 1
                other.data = self._scramble(other.data)
                tx.data = self._scramble(tx.data)
        self._line.append(tx)

    def _scramble(self, data: bytes) -> bytes:
        r = self._rng
        return bytes(b ^ (r.randrange(255) + 1) if r.random() < 0.5 else b for b in data)

    def _settle(self) -> None:
        """Finish node transmissions that have ended; move due bytes to the host."""
        t = self.t
        if self._line:
            keep = []
            for tx in self._line:
                if tx.end > t:
                    keep.append(tx)
                    continue
                for hs, he in reversed(self._recent_host):
                    if he <= tx.start:
                        break  # the host's transmissions are in order: no earlier one overlaps
                    if hs < tx.end and he > tx.start:
                        self.counters["host_collisions" if tx.addr != _NOISE else "noise_hits"] += 1
                        tx.data = self._scramble(tx.data)
                        break
                self._finish(tx)
            self._line = keep
        rh = self._recent_host
        if rh and rh[0][1] < t - 1_000_000:
            horizon = t - 1_000_000
            while rh and rh[0][1] < horizon:
                rh.popleft()
        q = self._to_host
        while q and q[0][0] <= t:
            _, _, data = heapq.heappop(q)
            if self.port_gone:
                self.counters["lost_port_gone"] += len(data)
                continue
            self.host_rx += data
            self.counters["bytes_to_host"] += len(data)

    def _finish(self, tx: Tx) -> None:
        data = self.injector.garble(tx.data)
        k = self.injector.split_point(data)
        if k is None:
            self._deliver_to_host(tx.end, data)
        else:
            self._deliver_to_host(tx.start + k * self.byte_us, data[:k])
            self._deliver_to_host(tx.end + self.injector.plan.split_delay * 1e6, data[k:])

    def next_io(self) -> float | None:
        """Earliest world µs of a scheduled event or a delivery to the host (None: none)."""
        best = self._events[0][0] if self._events else None
        if self._to_host:
            t = self._to_host[0][0]
            if best is None or t < best:
                best = t
        for tx in self._line:
            if best is None or tx.end < best:
                best = tx.end
        return best

    def next_wakeup(self) -> float | None:
        """Earliest world µs at which anything happens, node work included."""
        cands = [c for c in (self.next_io(), self.group.next_due()) if c is not None]
        return min(cands) if cands else None

    def pending_host_bytes(self) -> bool:
        return bool(self._to_host) or bool(self._line)

    @property
    def stats(self) -> dict:
        """Counters: bus traffic, collisions, faults injected by kind, per-node state."""
        c = dict(self.counters)
        for k in ("frames_from_host", "frames_from_nodes", "bytes_from_host", "bytes_to_host",
                  "collisions", "host_collisions", "out_of_turn", "noise_hits", "tx_without_de"):
            c.setdefault(k, 0)
        c["time"] = self.t / 1e6
        c["faults"] = dict(self.injector.counts)
        c["nodes"] = {
            a: ("off" if a in self.off else "killed" if a in self.killed
                else "silent" if self._silent[a] > 0 else "up")
            for a in self.group.addresses
        }
        return c

    def close(self) -> None:
        self.group.close()
