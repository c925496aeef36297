"""Pose server: gpsd-style requests, watchers, bad input, many clients and a stuck one."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import stat

import pytest

from host.daemon.config import ServerConfig
from host.daemon.server import PoseServer
from tests.host.daemon.helpers import make_pose


async def _open(server: PoseServer, unix: bool = False):
    if unix:
        r, w = await asyncio.open_unix_connection(server.cfg.unix, limit=1 << 20)
    else:
        host, port = server.tcp_address
        r, w = await asyncio.open_connection(host, port, limit=1 << 20)
    return r, w


async def _obj(r: asyncio.StreamReader) -> dict:
    line = await asyncio.wait_for(r.readline(), 5)
    assert line.endswith(b"\n"), line
    return json.loads(line)


async def _close(w: asyncio.StreamWriter) -> None:
    w.close()
    try:
        await w.wait_closed()
    except OSError:
        pass


@pytest.mark.parametrize("unix", [False, True])
async def test_version_on_connect(server, unix):
    r, w = await _open(server, unix)
    v = await _obj(r)
    assert v == {"class": "VERSION", "release": "test", "proto_major": 1,
                 "proto_minor": v["proto_minor"]}
    assert isinstance(v["proto_minor"], int)
    w.write(b"?VERSION;\n")
    assert (await _obj(r))["class"] == "VERSION"
    await _close(w)


async def test_unix_socket_mode_and_removal(tmp_path):
    path = str(tmp_path / "s.sock")
    srv = PoseServer(ServerConfig(listen="", unix=path), release="t")
    await srv.start()
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o660
    await srv.close()
    assert not os.path.exists(path)


async def test_stale_socket_file_is_replaced_but_live_one_refused(tmp_path):
    path = str(tmp_path / "s.sock")
    dead = socket.socket(socket.AF_UNIX)
    dead.bind(path)
    dead.close()  # leaves the file, nobody listening
    srv = PoseServer(ServerConfig(listen="", unix=path), release="t")
    await srv.start()
    other = PoseServer(ServerConfig(listen="", unix=path), release="t")
    with pytest.raises(OSError, match="another daemon"):
        await other.start()
    await srv.close()


async def test_watch_streams_every_pose_and_stops(server):
    r, w = await _open(server)
    await _obj(r)
    w.write(b'?WATCH={"enable":true};\n')
    echo = await _obj(r)
    assert echo["class"] == "WATCH" and echo["enable"] is True
    for k in range(1, 6):
        server.pose(make_pose(k))
    got = [await _obj(r) for _ in range(5)]
    assert [g["seq"] for g in got] == [1, 2, 3, 4, 5]
    g = got[0]
    assert g["class"] == "POSE" and g["status"] == "ok" and g["method"] == "mins-fixed"
    assert g["pair"] == [1, 2] and g["S"] == pytest.approx(4.3)
    assert len(g["cov"]) == 4 and all(len(row) == 4 for row in g["cov"])
    for key in ("time", "x", "y", "vx", "vy", "age"):
        assert isinstance(g[key], float), key
    w.write(b'?WATCH={"enable":false}\n')
    assert (await _obj(r))["enable"] is False
    server.pose(make_pose(6))
    w.write(b"?POLL;\n")
    polled = await _obj(r)  # the next line is the POLL answer, not a streamed POSE
    assert polled["class"] == "POSE" and polled["seq"] == 6
    await _close(w)


async def test_poses_of_one_loop_turn_go_out_in_one_write_in_order(server):
    """Three poses published in one turn (three replies read in one chunk): each watcher gets
    them in one write, in order, and a reply the client asks for later comes after them."""
    r, w = await _open(server)
    await _obj(r)
    w.write(b'?WATCH={"enable":true}\n')
    await _obj(r)
    (conn,) = server.watchers
    writes = []
    real = conn.transport.write
    conn.transport.write = lambda data: (writes.append(data), real(data))[1]
    for k in range(1, 4):
        server.pose(make_pose(k))
    assert writes == []  # not yet: at the end of the turn
    conn.send(b'{"class":"ERROR","message":"probe"}\n')  # a reply written in the same turn
    got = [await _obj(r) for _ in range(4)]
    assert [g.get("seq") for g in got] == [1, 2, 3, None] and got[3]["class"] == "ERROR"
    assert len(writes) == 2 and writes[0].count(b"\n") == 3
    assert conn.sent >= 4
    server.pose(make_pose(4))
    assert (await _obj(r))["seq"] == 4 and len(writes) == 3
    await _close(w)


async def test_coalesce_window_sends_every_pose_fewer_writes(tmp_path):
    """With server.coalesce_s a pose right after a write waits for the window's end and goes
    out with the others made meanwhile: every pose, in order, one write per window (the window
    is 1 s so a loaded machine cannot end it between two statements); a reply to the client
    still comes after the poses made before it."""
    cfg = ServerConfig(listen="127.0.0.1:0", unix="", coalesce_s=1.0)
    srv = PoseServer(cfg, release="test")
    await srv.start()
    r, w = await _open(srv)
    await _obj(r)
    w.write(b'?WATCH={"enable":true}\n')
    await _obj(r)
    (conn,) = srv.watchers
    writes = []
    real = conn.transport.write
    conn.transport.write = lambda data: (writes.append(data), real(data))[1]
    srv.pose(make_pose(1))  # nothing written for a while: out at the end of this turn
    await asyncio.sleep(0)
    assert len(writes) == 1 and (await _obj(r))["seq"] == 1
    for k in (2, 3, 4):  # within the window: they wait for its end, on a timer
        srv.pose(make_pose(k))
        await asyncio.sleep(0)
    assert len(writes) == 1 and isinstance(srv._out_handle, asyncio.TimerHandle)
    assert [(await _obj(r))["seq"] for _ in range(3)] == [2, 3, 4]  # the timer wrote them
    assert len(writes) == 2 and writes[1].count(b"\n") == 3
    srv.pose(make_pose(5))  # inside the next window: waits...
    conn.send(b'{"class":"ERROR","message":"probe"}\n')  # ...but a reply goes after it
    got = [await _obj(r) for _ in range(2)]
    assert got[0]["seq"] == 5 and got[1]["class"] == "ERROR"
    srv.pose(make_pose(6))  # pending at close: the timer is cancelled, no task left behind
    await _close(w)
    await srv.close()
    assert srv._out_handle is None


async def test_poll_before_any_pose_is_an_error(server):
    r, w = await _open(server)
    await _obj(r)
    w.write(b"?POLL;\n")
    e = await _obj(r)
    assert e["class"] == "ERROR" and "no pose" in e["message"]
    await _close(w)


async def test_nodes(server):
    r, w = await _open(server)
    await _obj(r)
    w.write(b"?NODES;\n")
    n = await _obj(r)
    assert n["class"] == "NODES" and n["nodes"] == [{"address": 1, "online": True}]
    await _close(w)


async def test_several_requests_on_one_line(server):
    r, w = await _open(server)
    await _obj(r)
    w.write(b"?VERSION;?NODES;?WATCH={\"enable\": true};\n")
    assert [(await _obj(r))["class"] for _ in range(3)] == ["VERSION", "NODES", "WATCH"]
    await _close(w)


@pytest.mark.parametrize("line", [
    b"hello", b"?", b"?FOO;", b"?WATCH={bad json}", b'?WATCH=[1,2]', b'?WATCH={"enable":1}',
    b"\xff\xfe\xfd", b"?VERSION=3x", b"{}",
])
async def test_malformed_requests_get_an_error_and_the_connection_stays(server, line):
    r, w = await _open(server)
    await _obj(r)
    w.write(line + b"\n")
    e = await _obj(r)
    assert e["class"] == "ERROR" and e["message"]
    w.write(b"?VERSION;\n")
    assert (await _obj(r))["class"] == "VERSION"
    await _close(w)


async def test_a_good_request_then_garbage_answers_both(server):
    r, w = await _open(server)
    await _obj(r)
    w.write(b"?VERSION;garbage\n")
    assert (await _obj(r))["class"] == "VERSION"
    assert (await _obj(r))["class"] == "ERROR"
    await _close(w)


async def test_one_megabyte_line(server):
    r, w = await _open(server)
    await _obj(r)
    w.write(b"?" + b"A" * (1 << 20) + b"\n?VERSION;\n")
    e = await _obj(r)
    assert e["class"] == "ERROR" and "longer than" in e["message"]
    assert (await _obj(r))["class"] == "VERSION"  # exactly one error, then back to normal
    await _close(w)


async def test_open_and_close_at_once(server):
    for _ in range(20):
        _r, w = await _open(server)
        w.transport.abort()
    s = socket.create_connection(server.tcp_address)
    s.close()
    await asyncio.sleep(0.05)
    r, w = await _open(server)
    assert (await _obj(r))["class"] == "VERSION"
    await _close(w)
    await asyncio.sleep(0.05)
    assert server.stats()["clients"] == 0


async def test_max_clients(tmp_path):
    srv = PoseServer(ServerConfig(listen="127.0.0.1:0", unix="", max_clients=2), release="t")
    await srv.start()
    conns = [await _open(srv) for _ in range(2)]
    for r, _w in conns:
        await _obj(r)
    r3, w3 = await _open(srv)
    e = await _obj(r3)
    assert e["class"] == "ERROR" and "too many" in e["message"]
    assert await asyncio.wait_for(r3.read(), 5) == b""
    for _r, w in conns + [(r3, w3)]:
        await _close(w)
    await srv.close()


class _Counter(asyncio.Protocol):
    """A quick reader: counts POSE lines and remembers their seqs."""

    def __init__(self) -> None:
        self.buf = b""
        self.seqs: list[int] = []
        self.closed = asyncio.get_running_loop().create_future()

    def data_received(self, data: bytes) -> None:
        self.buf += data
        *lines, self.buf = self.buf.split(b"\n")
        for line in lines:
            if line.startswith(b'{"class":"POSE"'):
                self.seqs.append(json.loads(line)["seq"])

    def connection_lost(self, exc) -> None:
        if not self.closed.done():
            self.closed.set_result(None)


async def test_200_clients_one_stalls_the_others_get_every_pose(server):
    loop = asyncio.get_running_loop()
    host, port = server.tcp_address
    readers = []
    for _ in range(199):
        t, p = await loop.create_connection(_Counter, host, port)
        t.write(b'?WATCH={"enable":true}\n')
        readers.append((t, p))
    # the stuck client: a tiny receive buffer, it never reads, and it keeps asking for more
    raw = socket.socket()
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    raw.connect((host, port))
    raw.setblocking(False)
    raw.send(b'?WATCH={"enable":true}\n')
    for _ in range(250):  # every WATCH taken (a loaded machine may need more than 0.2 s)
        if server.stats()["watchers"] == 200:
            break
        await asyncio.sleep(0.02)
    assert server.stats()["watchers"] == 200
    flood = b"?NODES;" * 500 + b"\n"
    n_poses = 300
    for k in range(1, n_poses + 1):
        server.pose(make_pose(k))
        if k % 10 == 0:
            try:
                raw.send(flood)
            except (BlockingIOError, ConnectionResetError, BrokenPipeError):
                pass  # its buffers are full, or it has been dropped already
            await asyncio.sleep(0.005)
    for _ in range(1500):
        if all(len(p.seqs) >= n_poses for _t, p in readers):
            break
        await asyncio.sleep(0.02)
    for _t, p in readers:
        assert p.seqs == list(range(1, n_poses + 1))
    for _ in range(1500):  # the stuck one is disconnected after drop_after_s (0.5 s)
        if server.stats()["dropped_clients"]:
            break
        await asyncio.sleep(0.02)
    st = server.stats()
    assert st["dropped_clients"] == 1
    assert st["watchers"] == 199
    raw.close()
    for t, _p in readers:
        t.close()
    await asyncio.sleep(0.05)
