"""A hostile or broken bus (issue 12, the bus side): a forged BEARING time, a PONG that tries to
forge log lines, a URL whose port cannot work, a port that fails again and again, and an
unpaced flood. Each was reproduced against the daemon before it was fixed."""

from __future__ import annotations

import asyncio
import logging

import pytest

from host.daemon import busmaster
from host.daemon.app import Daemon, DaemonSettings
from host.daemon.config import load_config
from host.errors import LinkError
from tests.host.daemon.test_busmaster_fake import rig, wait_for  # noqa: F401 (fixture)


async def test_a_forged_bearing_time_is_dropped_counted_and_poses_go_on(rig):  # noqa: F811
    bus, make = rig
    d, sink = await make()
    assert await wait_for(lambda: len(sink.poses) > 60, timeout=20)
    bus.nodes[2].forge_next = (1 << 29) - 1000  # ~2**29 µs after its own now (the report)
    assert await wait_for(lambda: d.nodes_info()[1]["bad_time"] == 1, timeout=20)
    n = len(sink.poses)
    assert await wait_for(lambda: len(sink.poses) > n + 60, timeout=20), "poses stopped"
    late = sink.poses[-30:]
    now = d.clock.now()
    assert all(p.time <= now + 0.1 for p in late), "a pose time in the future"
    assert all(p.status == "ok" and p.beacons == (1, 2, 3) for p in late)
    info = {i["address"]: i for i in d.nodes_info()}
    assert info[2]["bad_time"] == 1 and info[1]["bad_time"] == info[3]["bad_time"] == 0


async def test_a_pong_cannot_forge_log_lines(rig, caplog):  # noqa: F811
    bus, make = rig
    bus.nodes[1].fw = "1.0\n2026-12-16 CRITICAL host.daemon: forged\x1b[2J"
    caplog.set_level(logging.INFO, logger="host.daemon")
    d, sink = await make()
    assert await wait_for(lambda: d.nodes_info()[0]["online"], timeout=20)
    lines = [r.getMessage() for r in caplog.records]
    assert any("node 1 online" in t for t in lines)
    assert not any("\n" in t or "\x1b" in t for t in lines), lines
    assert "\\n" in d.nodes_info()[0]["fw"] and "\x1b" not in d.nodes_info()[0]["fw"]


async def test_loop_url_is_one_clear_error_at_start(tmp_path):
    cfg = load_config(None, {"bus.url": "loop://", "server.listen": "127.0.0.1:0",
                             "server.unix": str(tmp_path / "d.sock")})
    d = Daemon(DaemonSettings(config=cfg))
    with pytest.raises(LinkError, match="no file descriptor"):
        await d.start()
    await d.aclose()


async def test_a_port_that_keeps_failing_backs_off_and_says_so_once(tmp_path, caplog):
    async def slam(reader, writer):  # accept, and hang up at once: every session fails
        writer.close()

    srv = await asyncio.start_server(slam, "127.0.0.1", 0)
    port = srv.sockets[0].getsockname()[1]
    cfg = load_config(None, {"bus.url": f"socket://127.0.0.1:{port}",
                             "server.listen": "127.0.0.1:0",
                             "server.unix": str(tmp_path / "d.sock"),
                             "bus.reopen_min_s": 0.05, "bus.reopen_max_s": 0.4})
    caplog.set_level(logging.INFO)
    d = Daemon(DaemonSettings(config=cfg))
    await d.start()
    task = asyncio.create_task(d.serve_forever())
    await asyncio.sleep(3.0)  # a window to count in (upper bounds only: a slow machine does less)
    d.shutdown()
    await asyncio.wait_for(task, 5)
    srv.close()
    await srv.wait_closed()
    assert d.bus is not None
    # backoff 0.05, 0.1, 0.2, 0.4, 0.4 ...: about 9 opens in 3 s; a retry loop without it: ~60
    assert 2 <= d.bus.link_opens <= 15, d.bus.link_opens
    said = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(said) <= 4, [r.getMessage() for r in said]
    assert not any(r.exc_info for r in caplog.records)  # no tracebacks


class _Master:
    def __init__(self) -> None:
        self.got = 0
        self.flood = 0

    def _on_bytes(self, data: bytes, t: float) -> None:
        self.got += len(data)

    def _rx_flood(self, n: int) -> None:
        self.flood += n


class _Time:
    def __init__(self) -> None:
        self.t = 0.0

    def time(self) -> float:
        return self.t


async def test_an_unpaced_flood_is_bounded_per_second_and_counted():
    m = _Master()
    proto = busmaster._BusProtocol(m)  # type: ignore[arg-type]
    clock = _Time()
    proto.loop = clock  # type: ignore[assignment]
    proto.budget_t = 0.0
    chunk = bytes(range(1, 256)) * 4
    for _ in range(10_000):  # 10 MB at one instant
        proto.data_received(chunk)
    assert m.got <= busmaster.RX_BURST_BYTES
    assert m.got + m.flood == 10_000 * len(chunk)
    for k in range(1, 11):  # then 10 s of 10 MB/s
        clock.t = float(k)
        for _ in range(10_000):
            proto.data_received(chunk)
    assert m.got <= busmaster.RX_BURST_BYTES + 10 * busmaster.RX_BYTES_PER_S
    assert m.got + m.flood == 110_000 * len(chunk)
    # a real bus's rate passes untouched
    m2 = _Master()
    p2 = busmaster._BusProtocol(m2)  # type: ignore[arg-type]
    c2 = _Time()
    p2.loop = c2  # type: ignore[assignment]
    p2.budget_t = 0.0
    for k in range(11_520):  # a 1.152 Mbaud line for 1 s (115 kB) in 10-byte reads
        c2.t = k / 11_520
        p2.data_received(b"0123456789")
    assert m2.flood == 0 and m2.got == 115_200
