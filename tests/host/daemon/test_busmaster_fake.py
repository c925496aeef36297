"""The bus master against fake nodes on a real pty: discovery, polling, hints, health,
timeouts, offline/online, reboots, the port vanishing, corruption."""

from __future__ import annotations

import asyncio
import itertools
import math
import os

import pytest

from host.daemon.app import Daemon, DaemonSettings
from host.daemon.config import load_config
from tests.host.daemon.fakenode import FakeBus, FakeNode

BEACONS = [(1, (-3.0, -3.0)), (2, (0.0, 0.0)), (3, (3.0, -3.0))]


class Collect:
    """A sink that keeps every pose."""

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
        self.events.append((name, info))


@pytest.fixture
async def rig(tmp_path):
    nodes = [FakeNode(a, p, seed=1, sigma=0.002) for a, p in BEACONS]
    bus = FakeBus(nodes, str(tmp_path / "bus"))
    bus.start()
    made = []

    async def make(**over):
        ov = {"bus.url": bus.port, "server.listen": "127.0.0.1:0",
              "server.unix": str(tmp_path / "d.sock"), "bus.timeout_ms": 20.0,
              "bus.reprobe_min_s": 0.05, "bus.reprobe_max_s": 0.2,
              "bus.reopen_min_s": 0.05, "bus.reopen_max_s": 0.2,
              "estimator.stale_after_s": 0.5, "estimator.max_age_s": 0.3}
        ov.update(over)
        sink = Collect()
        d = Daemon(DaemonSettings(config=load_config(None, ov), sinks=[sink]))
        await d.start()
        task = asyncio.create_task(d.serve_forever())
        made.append((d, task))
        return d, sink

    yield bus, make
    for d, task in made:
        d.shutdown()
        await asyncio.wait_for(task, 5)
    bus.close()


async def wait_for(cond, timeout=5.0, step=0.02):
    for _ in range(int(timeout / step)):
        if cond():
            return True
        await asyncio.sleep(step)
    return cond()


def err(d, bus, p) -> float:
    x, y, _, _ = bus.truth(d.clock.to_mono(p.time))
    return math.hypot(p.x - x, p.y - y)


async def test_discovers_homes_polls_and_tracks(rig):
    bus, make = rig
    d, sink = await make()
    assert await wait_for(lambda: len(sink.poses) > 150)
    for n in bus.nodes.values():
        # (a retry repeats a request: a loaded machine can be slower than the 20 ms timeout)
        steps = [k for k, _run in itertools.groupby(n.requests)]
        assert steps[:4] == [bus_kind("PING"), bus_kind("STATUS"), bus_kind("HOME"),
                             bus_kind("STATUS")]
        assert bus_kind("SCAN") in n.requests
        assert n.hints, "the bus master sends HINTs to tracking nodes"
    late = sink.poses[-50:]
    assert all(p.status == "ok" for p in late)
    errors = [err(d, bus, p) for p in late]
    assert max(errors) < 0.05, errors
    info = {n["address"]: n for n in d.nodes_info()}
    assert all(info[a]["online"] and info[a]["state"] == "TRACKING" for a in (1, 2, 3))
    assert all(info[a]["bearings"] > 30 for a in (1, 2, 3))


async def test_hint_is_the_predicted_bearing(rig):
    bus, make = rig
    d, sink = await make()
    assert await wait_for(lambda: all(len(n.hints) > 5 for n in bus.nodes.values()))
    for n in bus.nodes.values():
        a, r = n.hints[-1]
        p = sink.poses[-1]
        expect = math.atan2(p.y - n.pos[1], p.x - n.pos[0])
        got = a / (1 << 24) * 2 * math.pi
        assert abs(math.remainder(got - expect, 2 * math.pi)) < 0.05
        assert abs(r) < (1 << 24)  # BAU/s: a slow robot turns far less than a turn a second


async def test_node_killed_degraded_then_restored_ok(rig):
    bus, make = rig
    d, sink = await make()
    assert await wait_for(lambda: len(sink.poses) > 50 and sink.poses[-1].status == "ok")
    bus.nodes[3].silent = True
    assert await wait_for(lambda: not d.nodes_info()[2]["online"])
    n0 = len(sink.poses)
    assert await wait_for(lambda: len(sink.poses) > n0 + 60)
    late = sink.poses[-30:]
    assert all(p.status == "degraded" for p in late)
    assert all(p.beacons == (1, 2) for p in late)
    assert max(err(d, bus, p) for p in late) < 0.08
    offline = [info for name, info in sink.events if name == "node_offline"]
    assert [i["address"] for i in offline] == [3]
    # offline_after (3) polls missed and bus.offline_after_s since its last answer: how many
    # polls that takes depends on how long each waited
    why = offline[0]["why"]
    assert why.startswith("missed ") and why.endswith(" polls") and int(why.split()[1]) >= 3
    bus.nodes[3].silent = False
    assert await wait_for(lambda: sink.poses[-1].status == "ok", timeout=5)
    info = d.nodes_info()[2]
    assert info["online"] and info["timeouts"] >= 3 and info["offline_count"] == 1


async def test_all_silent_stale_then_back(rig):
    bus, make = rig
    d, sink = await make()
    assert await wait_for(lambda: len(sink.poses) > 30)
    for n in bus.nodes.values():
        n.silent = True
    assert await wait_for(lambda: sink.poses[-1].status == "stale", timeout=3)
    assert sink.poses[-1].reissue
    assert d.fusion.current().status == "stale"
    for n in bus.nodes.values():
        n.silent = False
    assert await wait_for(lambda: sink.poses[-1].status == "ok", timeout=5)


async def test_reboot_is_detected_and_node_reinitialised(rig):
    bus, make = rig
    d, sink = await make()
    assert await wait_for(lambda: len(sink.poses) > 30)
    node = bus.nodes[2]
    homes = node.requests.count(bus_kind("HOME"))
    node.boot(7)  # a reset: state BOOT, new boot id, new clock
    assert await wait_for(lambda: node.requests.count(bus_kind("HOME")) == homes + 1)
    assert await wait_for(lambda: d.nodes_info()[1]["state"] == "TRACKING")
    assert d.nodes_info()[1]["reboots"] == 1
    n0 = len(sink.poses)
    assert await wait_for(lambda: len(sink.poses) > n0 + 50)
    assert sink.poses[-1].status == "ok"
    assert max(err(d, bus, p) for p in sink.poses[-20:]) < 0.05


async def test_port_vanishes_and_returns(rig):
    bus, make = rig
    d, sink = await make()
    assert await wait_for(lambda: len(sink.poses) > 30)
    bus.vanish()
    assert await wait_for(lambda: not d.bus.link_up)
    assert await wait_for(lambda: sink.poses[-1].status == "stale", timeout=3)
    await asyncio.sleep(0.3)  # reopen attempts fail meanwhile
    bus.back()
    n0 = len(sink.poses)
    assert await wait_for(lambda: len(sink.poses) > n0 + 30 and sink.poses[-1].status == "ok",
                          timeout=5)
    st = d.status()["bus"]
    assert st["losses"] == 1 and st["opens"] >= 2
    names = [e[0] for e in sink.events]
    assert "link_lost" in names and names.count("link_open") >= 2
    # resumed without re-homing: the nodes kept tracking with the same boot id
    assert all(n.requests.count(bus_kind("HOME")) == 1 for n in bus.nodes.values())


async def test_byte_corruption_costs_only_frames(rig):
    bus, make = rig
    bus.corrupt = 0.01  # per byte
    d, sink = await make()
    assert await wait_for(lambda: len(sink.poses) > 150, timeout=8)
    assert bus.corrupted > 5
    late = sink.poses[-50:]
    errors = sorted(err(d, bus, p) for p in late)
    assert errors[len(errors) // 2] < 0.05, errors
    rej = d.status()["bus"]["rejected"]
    assert sum(rej.values()) > 0
    assert sum(n["bad_frames"] for n in d.nodes_info()) > 0


def bus_kind(name: str) -> int:
    from protocol import messages as m

    return getattr(m, name)


async def test_port_that_does_not_exist_is_a_start_error(tmp_path):
    from host.errors import LinkError

    cfg = load_config(None, {"bus.url": str(tmp_path / "nope"), "server.listen": "",
                             "server.unix": str(tmp_path / "d.sock")})
    d = Daemon(DaemonSettings(config=cfg))
    with pytest.raises(LinkError, match="no such device"):
        await d.start()
    assert not os.path.exists(tmp_path / "d.sock")
