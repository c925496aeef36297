"""Small fake beacon nodes on a real pty, speaking protocol/ — to test the bus master alone.

``FakeBus`` owns a pty pair and serves its master side on the running event loop; the daemon
opens ``bus.port`` (a stable symlink to the slave) like any serial port. Each ``FakeNode``
answers PING/STATUS/HOME/SCAN/HINT/GET_BEARING the way DESIGN.md describes a node, measuring
the bearing to a target moving on a circle, with its own clock offset and seeded noise.
``vanish()``/``back()`` close the pty and open a new one under the same link path.
"""

from __future__ import annotations

import asyncio
import math
import os
import random
import time
import tty

from protocol import messages as m
from protocol.frames import FrameDecoder, encode_frame

TICKS = 1 << 30
BAU = 1 << 24


def circle(t: float, cx: float = 0.0, cy: float = -2.0, r: float = 1.5,
           speed: float = 0.5) -> tuple[float, float, float, float]:
    w = speed / r
    a = w * t
    return (cx + r * math.cos(a), cy + r * math.sin(a), -r * w * math.sin(a), r * w * math.cos(a))


class FakeNode:
    """One node: state machine, clock, bearings to ``target(t_host)``."""

    def __init__(self, addr: int, pos: tuple[float, float], *, heading: float = 0.0,
                 seed: int = 0, sigma: float = 0.0, sweep_hz: float = 60.0,
                 homing_s: float = 0.1) -> None:
        self.addr = addr
        self.pos = pos
        self.heading = heading
        self.rng = random.Random(seed * 1000 + addr)
        self.sigma = sigma
        self.sweep_s = 1.0 / sweep_hz
        self.homing_s = homing_s
        self.silent = False
        self.fw = "fake-1"
        self.forge_next: int | None = None  # µs added to the next bearing's lobe time (forged)
        self.requests: list[int] = []
        self.hints: list[tuple[int, int]] = []
        self.t0 = 0.0
        self.boot(0)

    def boot(self, boot_id: int) -> None:
        self.boot_id = boot_id
        self.state = m.ST_BOOT
        self.home_done = 0.0
        self.offset_us = self.rng.randrange(TICKS)
        self.mseq = 0

    def ticks(self, t: float) -> int:
        return (int(t * 1e6) + self.offset_us) % TICKS

    def handle(self, kind: int, payload: dict, now: float, target) -> tuple[int, dict] | None:
        self.requests.append(kind)
        if self.state == m.ST_HOMING and now >= self.home_done:
            self.state = m.ST_IDLE
        if kind == m.PING:
            return m.PONG, {m.F_FW: self.fw, m.F_PROTO: m.PROTOCOL_VERSION, m.F_SPT: 3200,
                            m.F_ADDR: self.addr, m.F_BOOT: self.boot_id}
        if kind == m.STATUS:
            return m.STATUS_REPLY, {m.F_STATE: self.state, m.F_UPTIME: 0, m.F_ERRORS: {},
                                    m.F_LAST_ERROR: 0}
        if kind == m.HOME:
            self.state = m.ST_HOMING
            self.home_done = now + self.homing_s
            return m.HOME_ACK, {m.F_STATE: self.state}
        if kind == m.SCAN:
            if self.state != m.ST_IDLE:
                return m.ERROR, {m.F_CODE: m.E_BAD_STATE, m.F_TEXT: "not homed"}
            self.state = m.ST_TRACKING
            self.t0 = now
            return m.SCAN_ACK, {m.F_STATE: self.state}
        if kind == m.HINT:
            self.hints.append((payload[m.F_ANGLE], payload[m.F_RATE]))
            return m.HINT_ACK, {m.F_STATE: self.state}
        if kind == m.GET_BEARING:
            if self.state not in (m.ST_SCANNING, m.ST_TRACKING):
                return m.BEARING, {m.F_ANGLE: 0, m.F_TIME: self.ticks(now),
                                   m.F_NOW: self.ticks(now), m.F_AMP: 0, m.F_WIDTH: 0,
                                   m.F_QUAL: m.Q_NONE, m.F_MSEQ: self.mseq,
                                   m.F_STATE: self.state}
            k = int((now - self.t0) / self.sweep_s)
            t_meas = self.t0 + k * self.sweep_s
            x, y, _, _ = target(t_meas)
            theta = math.atan2(y - self.pos[1], x - self.pos[0]) - self.heading
            theta += self.rng.gauss(0.0, self.sigma) if self.sigma else 0.0
            t_ticks = self.ticks(t_meas)
            if self.forge_next is not None:
                t_ticks = (self.ticks(now) + self.forge_next) % TICKS
                self.forge_next = None
            return m.BEARING, {m.F_ANGLE: int(round(theta / (2 * math.pi) * BAU)) % BAU,
                               m.F_TIME: t_ticks, m.F_NOW: self.ticks(now),
                               m.F_AMP: 900, m.F_WIDTH: 4000, m.F_QUAL: 0, m.F_MSEQ: k,
                               m.F_STATE: self.state}
        if kind == m.SYNC:
            return None
        return m.ERROR, {m.F_CODE: m.E_UNKNOWN_KIND, m.F_TEXT: "?"}


class FakeBus:
    """Fake nodes behind a pty; ``port`` is a symlink that survives vanish()/back()."""

    def __init__(self, nodes: list[FakeNode], link: str, target=circle,
                 corrupt: float = 0.0, seed: int = 0) -> None:
        self.nodes = {n.addr: n for n in nodes}
        self.port = link
        self.target = target
        self.corrupt = corrupt
        self.rng = random.Random(seed)
        self.t0 = time.monotonic()
        self.master: int | None = None
        self.slave: int | None = None
        self.decoder = FrameDecoder()
        self.frames_in = 0
        self.corrupted = 0

    def now(self) -> float:
        return time.monotonic() - self.t0

    def truth(self, t_mono: float) -> tuple[float, float, float, float]:
        return self.target(t_mono - self.t0)

    def start(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tty.setraw(self.master)
        os.set_blocking(self.master, False)
        tmp = self.port + ".tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.port)
        asyncio.get_running_loop().add_reader(self.master, self._readable)
        self.decoder = FrameDecoder()

    def vanish(self) -> None:
        """Close the pty (a USB unplug): the daemon's reads fail."""
        if self.master is None:
            return
        asyncio.get_running_loop().remove_reader(self.master)
        os.close(self.master)
        assert self.slave is not None
        os.close(self.slave)
        self.master = self.slave = None
        if os.path.lexists(self.port):
            os.unlink(self.port)

    def back(self) -> None:
        self.start()

    def close(self) -> None:
        self.vanish()

    def _readable(self) -> None:
        assert self.master is not None
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # EIO: nobody has the slave open right now
        now = self.now()
        for f in self.decoder.feed(data):
            self.frames_in += 1
            node = self.nodes.get(f.dst)
            if node is None or node.silent:
                continue
            reply = node.handle(f.kind, f.payload, now, self.target)
            if reply is None:
                continue
            kind, payload = reply
            wire = bytearray(encode_frame(m.ADDR_HOST, node.addr, f.seq, kind, payload))
            for i in range(len(wire)):
                if self.corrupt and self.rng.random() < self.corrupt:
                    wire[i] ^= 1 << self.rng.randrange(8)
                    self.corrupted += 1
            try:
                os.write(self.master, bytes(wire))
            except OSError:
                pass


async def _serve(link: str, seconds: float) -> None:
    bus = FakeBus([FakeNode(a, p, seed=1, sigma=0.005, sweep_hz=100.0)
                   for a, p in ((1, (-3.0, -3.0)), (2, (0.0, 0.0)), (3, (3.0, -3.0)))], link)
    bus.start()
    print(link, flush=True)
    try:
        await asyncio.sleep(seconds)
    finally:
        bus.close()


if __name__ == "__main__":  # a fake bus in its own process: python -m ... LINK [SECONDS]
    import sys

    asyncio.run(_serve(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 3600.0))
