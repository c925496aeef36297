"""Pose server against hostile clients (issue 12): floods, amplification, nesting, resets,
connect storms, repeated warnings. Budgets run on an injected clock, so counts are exact."""

from __future__ import annotations

import asyncio
import json
import logging
import socket
import struct

import pytest

from host.daemon.config import ServerConfig
from host.daemon.server import NODES_COST, REQUESTS_PER_TURN, WRITE_HIGH_WATER, PoseServer
from tests.host.daemon.helpers import make_pose


class FakeClock:
    """The server's monotonic clock, moved by the test."""

    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
async def make_server(tmp_path):
    made: list[PoseServer] = []

    async def make(nodes=None, clock=None, **kw) -> PoseServer:
        cfg = ServerConfig(**{"listen": "127.0.0.1:0", "unix": "", "drop_after_s": 5.0, **kw})
        extra = {} if clock is None else {"clock": clock}
        srv = PoseServer(cfg, release="test",
                         nodes_provider=nodes or (lambda: [{"address": 1, "online": True}]),
                         **extra)
        await srv.start()
        made.append(srv)
        return srv

    yield make
    for srv in made:
        await srv.close()
    pending = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
    assert not pending, f"tasks left behind: {pending}"


async def _open(srv: PoseServer):
    r, w = await asyncio.open_connection(*srv.tcp_address, limit=1 << 22)
    assert json.loads(await asyncio.wait_for(r.readline(), 5))["class"] == "VERSION"
    return r, w


async def _objs(r: asyncio.StreamReader, idle: float = 0.3) -> list[dict]:
    """Every line that arrives until the server has been quiet for ``idle`` seconds."""
    out = []
    while True:
        try:
            line = await asyncio.wait_for(r.readline(), idle)
        except TimeoutError:
            return out
        if not line:
            return out
        out.append(json.loads(line))


async def _until(cond, what: str, timeout: float = 10.0) -> None:
    for _ in range(int(timeout / 0.01)):
        if cond():
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


async def _close(w: asyncio.StreamWriter) -> None:
    w.close()
    try:
        await w.wait_closed()
    except OSError:
        pass


def _rst(w: asyncio.StreamWriter) -> None:
    """Close with a TCP reset (SO_LINGER 0), as a killed flooder does."""
    sock = w.get_extra_info("socket")
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    w.transport.abort()


# ---------------------------------------------------------------- #4 nested JSON

async def test_deeply_nested_json_is_an_error_and_the_connection_stays(make_server, caplog):
    srv = await make_server()
    r, w = await _open(srv)
    for _ in range(3):
        w.write(b"?WATCH=" + b"[" * 4000 + b"\n")  # within max_line (4096)
        w.write(b'?WATCH=' + b'[{"a":' * 580 + b"\n")
    w.write(b"?VERSION;\n")
    got = await _objs(r)
    assert [g["class"] for g in got] == ["ERROR"] * 6 + ["VERSION"]
    assert all("nested" in g["message"] for g in got[:6])
    assert "Traceback" not in caplog.text and "RecursionError" not in caplog.text
    assert not [rec for rec in caplog.records if rec.levelno >= logging.ERROR]
    await _close(w)


# ---------------------------------------------------------------- #2 request budget

async def test_a_flood_gets_one_error_and_is_read_at_the_budgeted_rate(make_server):
    clock = FakeClock()
    srv = await make_server(clock=clock, request_rate=100.0, request_burst=50)
    r, w = await _open(srv)
    line = b"?NODES;" * 585 + b"\n"  # one 4 KB line of ?NODES
    for _ in range(4):
        w.write(line)
    got = await _objs(r)
    assert [g["class"] for g in got] == ["NODES"] * 50 + ["ERROR"]
    assert "budget" in got[-1]["message"]
    clock.t += 1.0  # one second later: 100 more, no second ERROR for the same flood
    got = await _objs(r)
    assert [g["class"] for g in got] == ["NODES"] * 50  # the bucket holds at most the burst
    clock.t += 0.2
    assert [g["class"] for g in await _objs(r)] == ["NODES"] * 20
    # a good client beside it is served at once
    r2, w2 = await _open(srv)
    w2.write(b"?POLL;?NODES;\n")
    assert [g["class"] for g in await _objs(r2)] == ["ERROR", "NODES"]  # (no pose yet)
    assert srv.stats()["over_budget"] == 1
    await _close(w)
    await _close(w2)


async def test_the_global_budget_bounds_many_flooders(make_server):
    clock = FakeClock()
    srv = await make_server(clock=clock, request_rate=1000.0, request_burst=1000,
                            total_request_rate=100.0)
    conns = [await _open(srv) for _ in range(5)]
    for _r, w in conns:
        w.write(b"?VERSION;" * 400 + b"\n")
    answered = 0
    for r, _w in conns:
        answered += sum(g["class"] == "VERSION" for g in await _objs(r, idle=0.2))
    assert answered == 100  # the shared bucket's burst (one second of total_request_rate)
    for _r, w in conns:
        await _close(w)


async def test_a_nodes_request_takes_more_of_the_shared_budget(make_server):
    clock = FakeClock()
    srv = await make_server(clock=clock, request_rate=1000.0, request_burst=1000,
                            total_request_rate=100.0)
    r, w = await _open(srv)
    w.write(b"?NODES;" * 100 + b"\n")
    got = await _objs(r)
    assert [g["class"] for g in got] == ["NODES"] * int(100 / NODES_COST)
    await _close(w)


async def test_requests_per_loop_turn_are_bounded(make_server):
    turns = [0]
    seen: list[int] = []
    loop = asyncio.get_running_loop()
    stop = False

    def tick() -> None:
        turns[0] += 1
        if not stop:
            loop.call_soon(tick)

    def nodes():
        seen.append(turns[0])
        return [{"address": 1, "online": True}]

    srv = await make_server(nodes=nodes, request_rate=1e6, request_burst=10_000)
    r, w = await _open(srv)
    tick()
    w.write((b"?NODES;" * 100 + b"\n") * 5)
    got = await _objs(r)
    stop = True
    assert len(got) == 500
    per_turn = max(seen.count(t) for t in set(seen))
    assert per_turn <= REQUESTS_PER_TURN
    await _close(w)


async def test_pipelined_requests_are_never_dropped_while_the_client_does_not_read(make_server):
    big = [{"address": a, "online": True, "pad": "x" * 200} for a in range(1, 6)]  # ~1.2 KB
    srv = await make_server(nodes=lambda: big, request_rate=1e6, request_burst=100_000)
    r, w = await _open(srv)
    w.transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    w.transport.pause_reading()  # not reading: the server's output backs up
    w.write((b"?NODES;" * 100 + b"\n") * 2)  # ~240 KB of replies: more than the buffers
    conn = next(iter(srv.clients))
    await _until(lambda: conn.reading_paused, "the server to stop reading that client")
    await asyncio.sleep(0.2)
    held = conn.transport.get_write_buffer_size() + conn.queued_bytes
    assert held <= WRITE_HIGH_WATER + 2048  # the replies wait in the client, not in the server
    w.transport.resume_reading()
    got = await _objs(r, idle=1.0)
    assert [g["class"] for g in got] == ["NODES"] * 200  # every request answered
    await _close(w)


# ---------------------------------------------------------------- #3 bytes, not lines

async def test_memory_is_bounded_by_bytes_per_client_and_overall(make_server):
    srv = await make_server(queue_max=1_000_000, queue_bytes=32 * 1024,
                            total_queue_bytes=128 * 1024, drop_after_s=60.0)
    stuck = []
    for _ in range(12):
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect(srv.tcp_address)
        s.send(b'?WATCH={"enable":true}\n')
        stuck.append(s)
    await _until(lambda: srv.stats()["watchers"] == 12, "12 watchers")
    pad = "y" * 3000
    for k in range(1, 400):
        p = make_pose(k)
        p.method = pad  # a 3 KB line
        srv.pose(p)
        if k % 20 == 0:
            await asyncio.sleep(0.01)
    for c in srv.clients:
        assert c.queued_bytes <= 32 * 1024
    assert srv.stats()["queued_bytes"] <= 128 * 1024
    assert srv.stats()["dropped_lines"] > 0
    for s in stuck:
        s.close()


# ---------------------------------------------------------------- #11 a flooder's reset

async def test_a_flooders_reset_is_quiet(make_server, caplog):
    caplog.set_level(logging.DEBUG)
    srv = await make_server(request_rate=1e6, request_burst=100_000)
    for _ in range(3):
        r, w = await _open(srv)
        w.transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF,
                                                        4096)
        w.transport.pause_reading()
        w.write(b"?NODES;" * 580 + b"\n")
        await asyncio.sleep(0.1)
        w2 = (await _open(srv))[1]
        w2.write(b'?WATCH={"enable":true}\n')
        for k in range(300):
            srv.pose(make_pose(k))
        _rst(w)
        for k in range(300):
            srv.pose(make_pose(k))
            await asyncio.sleep(0)
        await _close(w2)
    await _until(lambda: not srv.clients, "every client to go")
    assert "socket.send() raised exception" not in caplog.text
    assert "Traceback" not in caplog.text and "AttributeError" not in caplog.text
    assert not [rec for rec in caplog.records if rec.levelno >= logging.WARNING], caplog.text


# ---------------------------------------------------------------- #12 connect storm

async def test_1000_connects_while_the_loop_is_busy_all_get_in(make_server):
    srv = await make_server(max_clients=1100)
    socks = []
    try:
        for _ in range(1000):  # the loop does not run meanwhile: only the backlog holds them
            s = socket.socket()
            s.settimeout(5.0)
            s.connect(srv.tcp_address)
            socks.append(s)
        await _until(lambda: len(srv.clients) == 1000, "1000 clients accepted")
    finally:
        for s in socks:
            s.close()
    await _until(lambda: not srv.clients, "every client to go")


# ---------------------------------------------------------------- log growth

async def test_repeated_warnings_are_said_once_with_a_count(make_server, caplog):
    clock = FakeClock()
    srv = await make_server(clock=clock, max_clients=1)
    r, w = await _open(srv)
    for _ in range(50):
        r3, w3 = await asyncio.open_connection(*srv.tcp_address)
        assert json.loads(await r3.readline())["class"] == "ERROR"
        await _close(w3)
    refused = [rec for rec in caplog.records if "refused" in rec.getMessage()]
    assert len(refused) == 1
    clock.t += 61.0
    srv.flush_log()
    summary = [rec for rec in caplog.records if "refused" in rec.getMessage()]
    assert len(summary) == 2 and "49 more" in summary[1].getMessage()
    await _close(w)


# ---------------------------------------------------------------- #10 the network

async def test_listening_on_all_interfaces_warns(make_server, caplog):
    srv = await make_server(listen="0.0.0.0:0")
    warn = [rec for rec in caplog.records if rec.levelno == logging.WARNING]
    assert len(warn) == 1 and "network" in warn[0].getMessage()
    await srv.close()
    caplog.clear()
    await make_server(listen="127.0.0.1:0")
    assert not [rec for rec in caplog.records if rec.levelno >= logging.WARNING]


async def test_a_half_closed_client_gets_every_answer_then_the_end(make_server):
    srv = await make_server(request_rate=1e6, request_burst=10_000)
    r, w = await _open(srv)
    w.write((b"?VERSION;" * 100 + b"\n") * 3)  # more than one loop turn's worth
    w.write_eof()  # printf '...' | nc: nothing more will come
    got = await asyncio.wait_for(r.read(), 10)  # until the server closes
    assert got.count(b'"class":"VERSION"') == 300
    await _close(w)


async def test_the_budget_counts_requests_not_separators(make_server):
    clock = FakeClock()
    srv = await make_server(clock=clock, request_rate=100.0, request_burst=200)
    r, w = await _open(srv)
    w.write(b"?VERSION;\n" * 150 + b";;; ;\n\n" * 100 + b"?VERSION;;?VERSION;\n" * 25)
    got = await _objs(r)
    assert [g["class"] for g in got] == ["VERSION"] * 200  # the whole burst, no ERROR
    assert srv.stats()["over_budget"] == 0
    await _close(w)
