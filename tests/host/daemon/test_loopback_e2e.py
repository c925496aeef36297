"""End to end through the loopback's pty: the real firmware on simulated boards, the daemon's
real code path (pyserial-asyncio-fast on a pseudo-terminal, the TCP server socket), poses
checked against the loopback's ground truth; faults injected on the emulated bus.

Every timing judgement here is in emulated time. The loopback runs on its published clock
(``time_scale=SCALE``: never ahead of SCALE x wall time, slower when the machine is too loaded
to keep up) and the daemon's event loop runs on that clock (host.daemon.emuloop,
tests.host.daemon.emurun): the bus master's reply timeouts, the estimator's bearing ages and
staleness, the port's reopen backoff, a vanished port's return and every ``wait_for`` below
count the nodes' time. A loaded machine that delays the nodes then slows the run down instead
of making the daemon see late replies and degraded poses (on the wall clock it did).

What the clock cannot take back is the daemon itself being descheduled while the nodes run on
(beside two CPU hogs on 2 cores its loop woke up to 78 ms of emulated time late at SCALE 0.5).
A stall while the daemon waits does not turn a reply into a timeout: a reply already in the
pty when it wakes is read before the timers that fell due meanwhile (asyncio runs I/O
callbacks first). A stall between arming a request's timer and writing the request can, if it
outlasts bus.timeout_ms (30 ms emulated: 60 ms of wall time at SCALE 0.5); that costs one POLL.
A pose turns degraded only when a beacon's bearing is older than estimator.max_age_s (0.4 s
emulated here: 0.8 s of wall time at SCALE 0.5); SCALE = 0.5 is the margin for that, the same
as the MicroPython nodes' test below. The first test stops the
loopback's process for a second (SIGSTOP) to show the clock's side of this: its nodes' time
stands still, then catches up faster than SCALE, and every pose stays ok.

The TCP client is on the daemon's loop, so its timeouts are emulated too; the only wall-clock
waits are the loopback's control requests (kill, restore, vanish: a round trip to its
process, run in a thread so the daemon keeps serving meanwhile) and the pytest timeout (a hang
guard, not a judgement)."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import time

import pytest
import serial_asyncio_fast

from tests.host.daemon.emurun import run_on_clock
from tests.host.daemon.emurun import wait_for as wait_emulated

pytestmark = pytest.mark.timeout(300)

SCALE = 0.5  # emulated s per wall s at most (see the module docstring)
OVERRIDES = {"estimator.stale_after_s": 0.6, "estimator.max_age_s": 0.4,
             "bus.reprobe_min_s": 0.1, "bus.reprobe_max_s": 0.5,
             "bus.reopen_min_s": 0.1, "bus.reopen_max_s": 0.5}


def run(tmp_path, body, url="sim://?nodes=3&seed=3"):
    """``body(d, lb, sink)`` against a daemon on ``url``'s emulated clock; (its result, lb)."""

    async def main(d, sink, loop):
        return await body(d, d.backend.loopback, sink)

    out, lb, _sel = run_on_clock(f"{url}&time_scale={SCALE}", main,
                                 {**OVERRIDES, "server.unix": str(tmp_path / "d.sock")})
    return out, lb


async def control(fn, *args):
    """A loopback control request (a blocking round trip to its process) off the loop."""
    await asyncio.to_thread(fn, *args)


def poses(sink):
    return [p for p, _ in sink.poses]


def last(sink):
    return sink.poses[-1][0]


def errors(lb, poses):
    out = []
    for p in poses:
        x, y, _, _ = lb.truth(p.time)
        out.append(math.hypot(p.x - x, p.y - y))
    return out


def mean(v):
    return sum(v) / len(v)


async def wait_for(cond, timeout=10.0):
    """``cond()`` within ``timeout`` emulated seconds."""
    return await wait_emulated(cond, timeout)


async def settle(sink, n=100, timeout=20.0):
    """Wait until tracking has converged: n poses after the first one (emulated time)."""
    assert await wait_for(lambda: len(sink.poses) > 0, timeout), "no pose at all"
    n0 = len(sink.poses)
    assert await wait_for(lambda: len(sink.poses) >= n0 + n, timeout)


async def pause_nodes(lb, seconds):
    """Stop the loopback's process (the nodes) for ``seconds`` of wall time, as a machine too
    loaded to run it would; the emulated time that passed meanwhile."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    os.kill(lb.server_pid, signal.SIGSTOP)
    try:
        await asyncio.to_thread(time.sleep, seconds)
        return loop.time() - t0
    finally:
        os.kill(lb.server_pid, signal.SIGCONT)


def test_poses_arrive_over_the_socket_and_track_truth(tmp_path):
    """... and a stalled loopback changes nothing: its process stopped for 1 s of wall time
    (on the wall clock, in one run, 0.5 s gave 6 reply timeouts and degraded, then stale
    poses), then catching up, every pose stays ok.

    Not checked: that no request timed out across the stop. The loopback catches up with
    SCALE x wall time as fast as it can, so for 0.5 emulated s its clock runs faster than
    SCALE and a daemon descheduled meanwhile (beside two CPU hogs) can lose the margin SCALE
    gives it: one run in five there had 2 POLL timeouts (every pose still ok)."""

    async def body(d, lb, sink):
        await settle(sink, 150)
        n0 = len(sink.poses)
        frozen = await pause_nodes(lb, 1.0)
        assert await wait_for(lambda: len(sink.poses) > n0 + 60)
        across = (poses(sink)[n0:], frozen)
        got_poses = poses(sink)
        # the bus is the loopback's pty, opened by pyserial-asyncio-fast
        assert isinstance(d.bus.transport, serial_asyncio_fast.SerialTransport)
        assert d.bus.transport.get_extra_info("serial").port == lb.port
        host, port = d.server.tcp_address
        r, w = await asyncio.open_connection(host, port)
        assert json.loads(await r.readline())["class"] == "VERSION"
        w.write(b'?WATCH={"enable":true}\n')
        await r.readline()
        got = [json.loads(await asyncio.wait_for(r.readline(), 5)) for _ in range(20)]
        w.write(b"?NODES;\n")
        while True:
            obj = json.loads(await asyncio.wait_for(r.readline(), 5))
            if obj["class"] == "NODES":
                break
        w.close()
        return got_poses, got, obj, across

    (ps, got, obj, (paused, frozen)), lb = run(tmp_path, body)
    # the last 0.7 s of poses (a pose per POLL, ~50/s; 100 poses when a pose came per bearing)
    late = [p for p in ps if p.time >= ps[-1].time - 0.7]
    assert len(late) >= 25
    assert all(p.status == "ok" for p in late)
    assert mean(errors(lb, late)) < 0.15
    assert all(g["class"] == "POSE" for g in got)
    x, y, _, _ = lb.truth(got[-1]["time"])
    assert math.hypot(got[-1]["x"] - x, got[-1]["y"] - y) < 0.3
    assert [n["address"] for n in obj["nodes"]] == [1, 2, 3]
    assert all(n["online"] and n["bearings"] > 0 for n in obj["nodes"])
    # the stalled loopback: its clock stood still (a quantum or two: the stop is not instant;
    # running, it would have moved on 0.5 s), and the poses never showed it
    assert frozen < 0.01, frozen
    assert all(p.status == "ok" for p in paused), sorted({p.status for p in paused})


def test_kill_one_degraded_all_stale_restore_ok(tmp_path):
    async def body(d, lb, sink):
        await settle(sink, 100)
        await control(lb.kill_node, 3)
        assert await wait_for(lambda: last(sink).status == "degraded")
        n0 = len(sink.poses)
        assert await wait_for(lambda: len(sink.poses) > n0 + 80)
        two = [p for p in poses(sink)[n0:] if p.status == "degraded"][-60:]
        await control(lb.kill_node, 1)
        await control(lb.kill_node, 2)
        assert await wait_for(lambda: last(sink).status == "stale")
        fused = d.fusion.current().status
        for a in (1, 2, 3):
            await control(lb.restore_node, a)
        assert await wait_for(lambda: last(sink).status == "ok", timeout=15)
        n1 = len(sink.poses)
        assert await wait_for(lambda: len(sink.poses) > n1 + 60)
        return two, fused, poses(sink)[-40:]

    (two, fused, back), lb = run(tmp_path, body)
    assert all(set(p.beacons) == {1, 2} for p in two)
    assert mean(errors(lb, two)) < 0.3  # still tracking with two beacons
    assert fused == "stale"
    assert mean(errors(lb, back)) < 0.2


def test_port_vanishes_and_returns_without_restart(tmp_path):
    async def body(d, lb, sink):
        await settle(sink, 60)
        await control(lb.vanish_port, 1.0)
        assert await wait_for(lambda: not d.bus.link_up, timeout=5)
        assert await wait_for(lambda: last(sink).status == "stale", timeout=5)
        n0 = len(sink.poses)
        assert await wait_for(lambda: len(sink.poses) > n0 + 60 and last(sink).status == "ok",
                              timeout=15)
        return list(sink.events), d.status()["bus"]["losses"], poses(sink)[-30:]

    (events, losses, back), lb = run(tmp_path, body)
    assert "link_lost" in events
    assert losses == 1
    assert mean(errors(lb, back)) < 0.2


def test_one_percent_byte_corruption(tmp_path):
    async def body(d, lb, sink):
        await settle(sink, 150, timeout=30)
        return poses(sink)[-80:], d.status()["bus"], d.nodes_info()

    (late, bus, nodes), lb = run(tmp_path, body, "sim://?nodes=3&seed=4&faults=corrupt=0.01")
    assert mean(errors(lb, late)) < 0.2
    assert sum(bus["rejected"].values()) > 0, bus
    assert sum(n["bad_frames"] + n["timeouts"] for n in nodes) > 0


def test_micropython_nodes(tmp_path):
    """The same daemon against the firmware running in the MicroPython WebAssembly port.

    Those nodes can run slower than real time on a loaded machine, so the loopback publishes
    its clock (time_scale: never ahead of 0.5 x wall time) and the daemon's event loop runs on
    it: the run is judged in emulated time, however slow the machine is."""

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
