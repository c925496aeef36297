"""The host's guard time (protocol/SPEC.md): after a reply's last byte, or a reply timeout, the
line stays quiet for GUARD_BYTES byte times (at least GUARD_MIN_S) before the next request."""

from __future__ import annotations

import asyncio

import pytest

from host.daemon import busmaster
from host.daemon.busmaster import GUARD_BYTES, GUARD_MIN_S, BusMaster
from host.daemon.config import load_config
from host.errors import NodeTimeout
from protocol import messages as m
from protocol.frames import FrameDecoder, encode_frame

BYTE_S = 0.004  # a slow line, so the guard (8 ms) stands far above the loop's own latency


class Backend:
    url = "test://"
    byte_time_s = BYTE_S

    def describe(self) -> dict:
        return {"url": self.url}


class Line:
    """A transport whose node 1 answers PING at once, unless told to stay silent."""

    def __init__(self, proto: busmaster._BusProtocol) -> None:
        self.proto = proto
        self.loop = asyncio.get_running_loop()
        self.writes: list[float] = []
        self.replies: list[float] = []
        self.silent = False
        self.dec = FrameDecoder()

    def is_closing(self) -> bool:
        return False

    def write(self, data: bytes) -> None:
        self.writes.append(self.loop.time())
        for f in self.dec.feed(data):
            if not self.silent:
                reply = encode_frame(m.ADDR_HOST, f.dst, f.seq, m.PONG, {
                    m.F_FW: "t", m.F_PROTO: m.PROTOCOL_VERSION, m.F_SPT: 1600,
                    m.F_ADDR: f.dst, m.F_BOOT: 1})
                self.loop.call_soon(self._answer, reply)

    def _answer(self, reply: bytes) -> None:
        self.replies.append(self.loop.time())
        self.proto.data_received(reply)


async def test_the_next_request_waits_the_guard_time_after_a_reply_and_a_timeout() -> None:
    cfg = load_config(None, {"bus.url": "/dev/null", "bus.timeout_ms": 5.0})
    master = BusMaster(cfg.bus, cfg.beacons, Backend(), on_bearing=lambda b: None)  # type: ignore[arg-type]
    guard = master.guard_s
    assert guard == pytest.approx(max(GUARD_BYTES * BYTE_S, GUARD_MIN_S))
    proto = busmaster._BusProtocol(master)
    line = Line(proto)
    master.transport, master.protocol, master.link_up = line, proto, True  # type: ignore[assignment]
    node = master.nodes[0]
    for _ in range(3):
        await master.request(node, m.PING, {}, m.PONG, retries=0)
    line.silent = True
    with pytest.raises(NodeTimeout):
        await master.request(node, m.PING, {}, m.PONG, retries=0)
    t_timeout = asyncio.get_running_loop().time()
    line.silent = False
    await master.request(node, m.PING, {}, m.PONG, retries=0)
    assert len(line.writes) == 5 and len(line.replies) == 4
    for k in range(1, 3):  # after each reply, the next request waits for the guard
        assert line.writes[k] - line.replies[k - 1] >= guard - 1e-6
    assert line.writes[4] - t_timeout >= guard - 1e-3  # the timeout, then the guard
