"""A replay serves its poses on the daemon's pose server like a live run, paced or flat out."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

from host.daemon.config import ServerConfig
from host.daemon.server import PoseServer
from host.record import schemas as S
from host.record.reader import read_recording
from host.record.replay import replay_poses

GOLDEN = Path(__file__).with_name("golden")


async def _watch(port: int, into: list[dict], ready: asyncio.Event) -> None:
    r, w = await asyncio.open_connection("127.0.0.1", port)
    try:
        await r.readline()  # VERSION
        w.write(b'?WATCH={"enable":true}\n')
        await w.drain()
        await r.readline()  # WATCH ack
        ready.set()
        while True:
            line = await r.readline()
            if not line:
                return
            into.append(json.loads(line))
    finally:
        w.close()
        await w.wait_closed()


async def _serve_replay(speed: float | None, tmp_path: Path) -> tuple[list[dict], list, float]:
    srv = PoseServer(ServerConfig(listen="127.0.0.1:0", unix=str(tmp_path / "r.sock")))
    await srv.start()
    got: list[dict] = []
    ready = asyncio.Event()
    assert srv.tcp_address is not None
    watcher = asyncio.create_task(_watch(srv.tcp_address[1], got, ready))
    await asyncio.wait_for(ready.wait(), 5)
    rec = read_recording(GOLDEN / "clean.mcap")
    t0 = time.monotonic()
    poses, _ = await replay_poses(rec, speed=speed, sinks=[srv])
    wall = time.monotonic() - t0
    for _ in range(3000):  # the watcher drains its socket (ends early; margin for a loaded box)
        if len(got) >= len(poses):
            break
        await asyncio.sleep(0.01)
    await srv.close()
    watcher.cancel()
    try:
        await watcher
    except (asyncio.CancelledError, ConnectionError):
        pass
    return got, poses, wall


async def test_max_speed_serves_every_pose(tmp_path: Path) -> None:
    got, poses, wall = await _serve_replay(None, tmp_path)
    assert [g["seq"] for g in got] == [p.seq for p in poses]
    assert [g["x"] for g in got] == [p.x for p in poses]
    assert wall < 2.0


async def test_speed_4_takes_a_quarter_of_the_recorded_time(tmp_path: Path) -> None:
    rec = read_recording(GOLDEN / "clean.mcap")
    frames = rec.topic(S.T_FRAMES)
    span = frames[-1].data["t"] - frames[0].data["t"]
    got, poses, wall = await _serve_replay(4.0, tmp_path)
    assert len(got) == len(poses)
    assert span / 4 * 0.9 <= wall <= span / 4 + 1.0, (wall, span)
