"""Emulated beacon nodes: the real firmware.node.Node on firmware.simboard.SimBoard, one per
address, each with its own crystal (clock offset and drift), advanced in world time.

A NodeGroup runs all nodes of a loopback; the engine calls ``advance(t_end)`` and gets back what
the nodes transmitted, each transmission stamped with its start and end in world µs. The CPython
group calls the firmware directly; host.loopback.mpbridge runs the same in MicroPython.
"""

from __future__ import annotations

import math
import random
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from host.loopback.world import World
from protocol.ticks import TICKS_MASK, TICKS_PERIOD, ticks_add, ticks_diff

__all__ = ["NodeClock", "NodeGroup", "CPythonGroup", "Tx", "node_seed", "TICKS_PERIOD"]

TARGET_GRID_US = 2000  # the SimBoard samples the robot's view this often (node µs)
_VIEW_BLOCK = 500  # grid points of views computed at once (a second of node time)


def node_seed(seed: int, addr: int, boot: int) -> int:
    """The SimBoard seed of node ``addr`` after ``boot`` reboots (distinct, reproducible)."""
    return (seed * 1_000_003 + addr * 7919 + boot * 104_729) & 0x7FFFFFFF


@dataclass
class Tx:
    """One transmission by a node: bytes on the line from ``start`` to ``end`` (world µs).
    ``de``: the node's transceiver DE pin was high when it wrote them (None: no DE pin)."""

    addr: int
    start: int
    end: int
    data: bytes
    de: bool | None = None


class NodeClock:
    """A node's µs counter: node = offset + world * rate (wrapped to 2**30 by the board)."""

    def __init__(self, offset_us: int, ppm: float) -> None:
        self.offset = offset_us
        self.rate = 1.0 + ppm * 1e-6

    def node_us(self, world_us: float) -> int:
        return int(self.offset + world_us * self.rate) & TICKS_MASK

    def world_us(self, node_us: int, near_world_us: float) -> float:
        """World µs of a node reading, taken within 2**29 µs of ``near_world_us``."""
        return near_world_us + ticks_diff(node_us, self.node_us(near_world_us)) / self.rate

    @classmethod
    def random(cls, rng: random.Random, max_ppm: float) -> NodeClock:
        return cls(rng.randrange(TICKS_PERIOD), rng.uniform(-max_ppm, max_ppm))

    @classmethod
    def booting_at(cls, world_us: float, ppm: float) -> NodeClock:
        """A clock that reads 0 at ``world_us`` (a node that just reset)."""
        c = cls(0, ppm)
        c.offset = -int(world_us * c.rate)
        return c


class NodeGroup(ABC):
    """The nodes of one loopback. Subclasses: CPythonGroup, mpbridge.MicroPythonGroup."""

    addresses: list[int]
    quantum_us = 100  # how finely a virtual-time host should step while awaiting a reply

    @abstractmethod
    def advance(self, t_end: int) -> list[Tx]:
        """Run every powered node up to world µs ``t_end``; return what they transmitted."""

    @abstractmethod
    def feed(self, addr: int, data: bytes) -> list[Tx]:
        """Bytes arriving at node ``addr`` now (the group's current time); it polls at once and
        what it transmits in that poll is returned."""

    @abstractmethod
    def next_due(self) -> float | None:
        """Earliest world µs at which some node has work (None: only when bytes arrive)."""

    @abstractmethod
    def power(self, addr: int, on: bool, t_us: int) -> None:
        """Power node ``addr`` off (it stops) or on (it boots afresh: state lost, clock 0)."""

    @abstractmethod
    def clock(self, addr: int) -> NodeClock:
        """The clock of node ``addr`` (its offset and drift against world time)."""

    @abstractmethod
    def motor_angle(self, addr: int) -> float:
        """Ground truth of the node's stepper angle, radians, stepper frame."""

    def close(self) -> None:  # noqa: B027 - optional: groups without processes hold nothing
        """Release what the group holds (child processes)."""

    def set_light(self, kw: dict[str, float]) -> None:
        """Change the lighting every node's photodiode sees (SimBoard.set_light keywords),
        now and after any reboot."""
        raise ValueError("faults: flicker/pwm need nodes on SimBoard")


class _Slot:
    __slots__ = ("addr", "index", "node", "board", "uart", "clock", "t", "now", "boots", "on",
                 "tx_free", "due", "due_in")

    def __init__(self, addr: int, index: int) -> None:
        self.addr = addr
        self.index = index
        self.node = None
        self.board = None
        self.uart = None
        self.clock: NodeClock | None = None
        self.t = 0.0  # world µs the node has been run to
        self.now = 0  # its node µs at self.t
        self.boots = 0
        self.on = False
        self.tx_free = 0  # world µs when its UART has sent everything
        self.due: float | None = None  # world µs of its next work (None: only on input)
        self.due_in: Callable[[], int] | None = None  # the firmware's due_in_us, if it has one


class CPythonGroup(NodeGroup):
    """Real firmware on CPython: ``Node(SimBoard(...), addr)`` per address."""

    def __init__(self, world: World, seed: int, max_ppm: float, noise: float | None = None,
                 optics: dict | None = None,
                 node_factory: Callable[..., tuple[object, object]] | None = None,
                 byte_us: float = 0.0) -> None:
        self.world = world
        self.byte_us = byte_us
        self.seed = seed
        self.max_ppm = max_ppm
        self.board_kw = dict(optics or {})
        if noise is not None:
            self.board_kw["noise"] = noise
        self.factory = node_factory or _firmware_node
        cfg = world.cfg
        self.addresses = list(cfg.addresses or [])
        rng = random.Random(seed ^ 0x5EED)
        self.slots = {a: _Slot(a, i) for i, a in enumerate(self.addresses)}
        self._order = list(self.slots.values())
        for s in self.slots.values():
            s.clock = NodeClock.random(rng, max_ppm)
            self._boot(s, 0, fresh_clock=False)

    def _boot(self, s: _Slot, t_us: int, fresh_clock: bool = True) -> None:
        if fresh_clock:
            assert s.clock is not None
            ppm = (s.clock.rate - 1.0) * 1e6
            s.clock = NodeClock.booting_at(t_us, ppm)
        clock = s.clock
        assert clock is not None
        s.t = float(t_us)
        s.now = clock.node_us(t_us)
        target = _target_fn(self.world, s, clock.rate)

        s.board, s.node = self.factory(
            addr=s.addr, seed=node_seed(self.seed, s.addr, s.boots), target=target,
            now_us=s.now, **self.board_kw)
        s.uart = s.board.uart
        s.due_in = getattr(s.node, "due_in_us", None)  # µs after the last poll
        s.on = True
        self._update_due(s)

    def set_light(self, kw: dict[str, float]) -> None:
        self.board_kw.update(kw)
        for s in self.slots.values():
            fn = getattr(s.board, "set_light", None)
            if fn is not None:
                fn(**kw)

    def power(self, addr: int, on: bool, t_us: int) -> None:
        s = self.slots[addr]
        if on and not s.on:
            s.boots += 1
            self._boot(s, t_us)
        elif not on:
            s.on = False
            s.node = s.board = s.uart = s.due_in = None

    def clock(self, addr: int) -> NodeClock:
        c = self.slots[addr].clock
        assert c is not None
        return c

    def motor_angle(self, addr: int) -> float:
        b = self.slots[addr].board
        return float(b.motor_angle_rad()) if b is not None else float("nan")

    def board(self, addr: int):  # for tests: the SimBoard of a node
        return self.slots[addr].board

    def node(self, addr: int):  # for tests: the firmware Node
        return self.slots[addr].node

    def feed(self, addr: int, data: bytes) -> list[Tx]:
        s = self.slots[addr]
        out: list[Tx] = []
        if not s.on:
            return out
        s.uart.feed(data)
        s.board.now_us = s.now
        s.node.poll(s.now)
        if s.uart.tx_pending():
            self._drain(s, out)
        self._update_due(s)
        return out

    def _drain(self, s: _Slot, out: list[Tx], t: float | None = None) -> None:
        """What node s wrote, as a transmission starting at world µs t (default: s.t)."""
        data = s.uart.drain()
        if data:  # the line's baud rate, not the board's, times the bytes
            start = max(int(s.t if t is None else t), s.tx_free)
            s.tx_free = end = start + int(round(len(data) * self.byte_us))
            de = getattr(s.board, "de", None)
            if not isinstance(data, bytes):
                data = bytes(data)
            out.append(Tx(s.addr, start, end, data, None if de is None else de.value() == 1))

    def advance(self, t_end: int) -> list[Tx]:
        out: list[Tx] = []
        for s in self._order:
            if not s.on:
                continue
            tw = s.due
            if tw is not None and tw <= t_end:
                self._run(s, tw, t_end, out)
            s.t = float(t_end)
            s.now = s.clock.node_us(t_end)
        return out

    def _run(self, s: _Slot, tw: float, t_end: int, out: list[Tx]) -> None:
        """Poll node s at each of its due times from tw to t_end. The node's clock runs at
        ``rate``: a due time d node µs ahead is d / rate world µs ahead. (s.t, s.now) stay
        the pair the loop started from, which the target function converts times with.

        This loop runs once per node poll (~10^5 times per virtual second for three nodes), the
        loopback's hottest: the bound methods are looked up once, outside it."""
        board, rate = s.board, s.clock.rate
        poll, tx_pending = s.node.poll, s.uart.tx_pending
        now = ticks_add(s.now, int(round((tw - s.t) * rate)))
        while True:
            board.now_us = now
            poll(now)
            if tx_pending():
                self._drain(s, out, tw)
            d = self._due_in(s, now)
            if d is None:
                s.due = None
                return
            d = max(d, 1)  # a due poll makes progress
            tw += d / rate
            if tw > t_end:
                s.due = tw
                return
            now = ticks_add(now, d)

    @staticmethod
    def _due_in(s: _Slot, now: int) -> int | None:
        """Node µs from ``now`` to node s's next due poll (None: nothing due)."""
        if s.due_in is not None:
            return s.due_in()
        due = s.node.next_due_us()
        return None if due is None else ticks_diff(due, now)

    def _update_due(self, s: _Slot) -> None:
        d = self._due_in(s, s.now)
        s.due = None if d is None else s.t + max(d, 1) / s.clock.rate

    def next_due(self) -> float | None:
        best = None
        for s in self._order:
            if s.on and s.due is not None and (best is None or s.due < best):
                best = s.due
        return best


_INF = math.inf


def _target_fn(world: World, s: _Slot, rate: float) -> Callable:
    """SimBoard target of slot s: (stepper angle, range) of the robot at node µs t_node, None
    while it is hidden. The board asks on its TARGET_GRID_US grid: those views come in
    blocks of _VIEW_BLOCK grid points from one vectorised World.views call; a time off the
    grid is computed on its own (World.stepper_view, inlined)."""
    i = s.index
    bx, by = world.beacons[i]
    heading = world.headings[i]
    hidden = world.hidden
    position = world.position
    site = world.site
    inv = 1e-6 / rate
    grid = TARGET_GRID_US
    first = 0  # node µs of the block's first point
    count = 0
    angles: list[float] = []
    ranges: list[float] = []

    def world_s(t_node: int) -> float:
        return s.t * 1e-6 + ticks_diff(t_node, s.now) * inv

    def target(t_node: int) -> tuple[float, float] | None:
        nonlocal first, count, angles, ranges
        if hidden and i in hidden:
            return None
        j, off = divmod(ticks_diff(t_node, first), grid)
        if off == 0 and 0 <= j < count:
            r = ranges[j]
            return None if r == _INF else (angles[j], r)  # inf: the site hides the robot
        if t_node % grid == 0:  # a grid point past the block: the next block starts here
            ts = world_s(t_node) + np.arange(_VIEW_BLOCK) * (grid * 1e-6 / rate)
            angles, ranges = world.views(i, ts)
            first, count = t_node, _VIEW_BLOCK
            r = ranges[0]
            return None if r == _INF else (angles[0], r)
        x, y = position(world_s(t_node))
        if site is not None and not site.sees(i, x, y):
            return None
        dx, dy = x - bx, y - by
        return math.atan2(dy, dx) - heading, math.hypot(dx, dy)  # the board wraps the angle

    return target


def _firmware_node(*, addr: int, seed: int, target: Callable, now_us: int, **board_kw):
    """The real thing: firmware.node.Node on firmware.simboard.SimBoard."""
    from firmware.node import Node
    from firmware.simboard import SimBoard

    kw = dict(board_kw)
    # the robot moves smoothly: sample its view on a 2 ms grid and interpolate, not once per
    # photodiode reading (the largest bearing acceleration of the default scenario, 0.9
    # rad/s^2, makes that at most 0.9 * 0.002**2 / 8 = 5e-7 rad off the arc)
    kw.setdefault("target_lerp", True)
    kw.setdefault("target_dt_us", TARGET_GRID_US)
    board = SimBoard(seed=seed, target=target, **kw)
    board.now_us = now_us
    return board, Node(board, addr)
