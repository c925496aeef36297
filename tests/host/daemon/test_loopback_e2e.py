"""End to end through the loopback's pty: the real firmware on simulated boards, the daemon's
real code path (pyserial-asyncio-fast on a pseudo-terminal), poses checked against the
loopback's ground truth; faults injected on the emulated bus."""

from __future__ import annotations

import asyncio
import json
import math

import pytest

from host.daemon.app import Daemon, DaemonSettings
from host.daemon.config import load_config

pytestmark = pytest.mark.timeout(120)


class Collect:
    def __init__(self) -> None:
        self.poses = []
        self.events = []

    async def start(self) -> None: ...

    async def close(self) -> None: ...

    def pose(self, p) -> None:
        self.poses.append(p)

    def bearing(self, b) -> None: ...

    def wire(self, t, d, data) -> None: ...

    def event(self, t, name, info) -> None:
        self.events.append(name)


async def wait_for(cond, timeout=10.0, step=0.05):
    for _ in range(int(timeout / step)):
        if cond():
            return True
        await asyncio.sleep(step)
    return cond()


@pytest.fixture
async def live(tmp_path):
    made = []

    async def make(url="sim://?nodes=3&seed=3", **over):
        ov = {"bus.url": url, "server.listen": "127.0.0.1:0",
              "server.unix": str(tmp_path / "d.sock"), "estimator.stale_after_s": 0.6,
              "estimator.max_age_s": 0.4, "bus.reprobe_min_s": 0.1, "bus.reprobe_max_s": 0.5,
              "bus.reopen_min_s": 0.1, "bus.reopen_max_s": 0.5}
        ov.update(over)
        sink = Collect()
        d = Daemon(DaemonSettings(config=load_config(None, ov), sinks=[sink]))
        await d.start()
        task = asyncio.create_task(d.serve_forever())
        made.append((d, task))
        return d, d.backend.loopback, sink

    yield make
    for d, task in made:
        d.shutdown()
        await asyncio.wait_for(task, 10)


def errors(lb, poses):
    out = []
    for p in poses:
        x, y, _, _ = lb.truth(p.time)
        out.append(math.hypot(p.x - x, p.y - y))
    return out


def mean(v):
    return sum(v) / len(v)


async def settle(sink, n=100, timeout=20.0):
    """Wait until tracking has converged: n poses after the first one."""
    assert await wait_for(lambda: len(sink.poses) > 0, timeout), "no pose at all"
    n0 = len(sink.poses)
    assert await wait_for(lambda: len(sink.poses) >= n0 + n, timeout)


async def test_poses_arrive_over_the_socket_and_track_truth(live):
    d, lb, sink = await live()
    await settle(sink, 150)
    # the last 0.7 s of poses (a pose per POLL, ~50/s; 100 poses when a pose came per bearing)
    late = [p for p in sink.poses if p.time >= sink.poses[-1].time - 0.7]
    assert len(late) >= 25
    assert all(p.status == "ok" for p in late)
    assert mean(errors(lb, late)) < 0.15
    host, port = d.server.tcp_address
    r, w = await asyncio.open_connection(host, port)
    assert json.loads(await r.readline())["class"] == "VERSION"
    w.write(b'?WATCH={"enable":true}\n')
    await r.readline()
    got = [json.loads(await asyncio.wait_for(r.readline(), 5)) for _ in range(20)]
    assert all(g["class"] == "POSE" for g in got)
    x, y, _, _ = lb.truth(got[-1]["time"])
    assert math.hypot(got[-1]["x"] - x, got[-1]["y"] - y) < 0.3
    w.write(b"?NODES;\n")
    while True:
        obj = json.loads(await asyncio.wait_for(r.readline(), 5))
        if obj["class"] == "NODES":
            break
    assert [n["address"] for n in obj["nodes"]] == [1, 2, 3]
    assert all(n["online"] and n["bearings"] > 0 for n in obj["nodes"])
    w.close()


async def test_kill_one_degraded_all_stale_restore_ok(live):
    d, lb, sink = await live()
    await settle(sink, 100)
    lb.kill_node(3)
    assert await wait_for(lambda: sink.poses[-1].status == "degraded")
    n0 = len(sink.poses)
    assert await wait_for(lambda: len(sink.poses) > n0 + 80)
    two = [p for p in sink.poses[n0:] if p.status == "degraded"][-60:]
    assert all(set(p.beacons) == {1, 2} for p in two)
    assert mean(errors(lb, two)) < 0.3  # still tracking with two beacons
    lb.kill_node(1)
    lb.kill_node(2)
    assert await wait_for(lambda: sink.poses[-1].status == "stale")
    assert d.fusion.current().status == "stale"
    for a in (1, 2, 3):
        lb.restore_node(a)
    assert await wait_for(lambda: sink.poses[-1].status == "ok", timeout=15)
    n1 = len(sink.poses)
    assert await wait_for(lambda: len(sink.poses) > n1 + 60)
    assert mean(errors(lb, sink.poses[-40:])) < 0.2


async def test_port_vanishes_and_returns_without_restart(live):
    d, lb, sink = await live()
    await settle(sink, 60)
    lb.vanish_port(1.0)
    assert await wait_for(lambda: not d.bus.link_up, timeout=5)
    assert await wait_for(lambda: sink.poses[-1].status == "stale", timeout=5)
    n0 = len(sink.poses)
    assert await wait_for(lambda: len(sink.poses) > n0 + 60 and sink.poses[-1].status == "ok",
                          timeout=15)
    assert "link_lost" in sink.events
    assert d.status()["bus"]["losses"] == 1
    assert mean(errors(lb, sink.poses[-30:])) < 0.2


async def test_one_percent_byte_corruption(live):
    d, lb, sink = await live("sim://?nodes=3&seed=4&faults=corrupt=0.01")
    await settle(sink, 150, timeout=30)
    late = sink.poses[-80:]
    assert mean(errors(lb, late)) < 0.2
    bus = d.status()["bus"]
    assert sum(bus["rejected"].values()) > 0, bus
    nodes = d.nodes_info()
    assert sum(n["bad_frames"] + n["timeouts"] for n in nodes) > 0


def test_micropython_nodes(tmp_path):
    """The same daemon against the firmware running in the MicroPython WebAssembly port.

    Those nodes can run slower than real time on a loaded machine, so the loopback publishes
    its clock (time_scale: never ahead of 0.5 x wall time) and the daemon's event loop runs on
    it: the run is judged in emulated time, however slow the machine is."""
    from tests.host.daemon.emurun import run_on_clock
    from tests.host.daemon.emurun import wait_for as wait_emulated

    async def body(d, sink, loop):
        assert await wait_emulated(lambda: sink.poses, 20.0), "no pose at all"
        n0 = len(sink.poses)
        assert await wait_emulated(lambda: len(sink.poses) >= n0 + 60, 20.0)
        return [p for p, _ in sink.poses if not p.reissue], d.nodes_info()

    (poses, nodes), lb, _sel = run_on_clock(
        "sim://?nodes=3&seed=5&micropython=1&time_scale=0.5", body,
        {"server.unix": str(tmp_path / "d.sock")})
    late = poses[-40:]
    assert mean(errors(lb, late)) < 0.2
    assert all(n["online"] for n in nodes)
