"""The whole daemon on the emulated clock: today's CPython loopback deliberately throttled to
0.3x real time (``sim://?time_scale=0.3``), the daemon's event loop on the clock it publishes.
The same bus master, estimator and server as on hardware track the robot: poses in order,
stamped with emulated time, the error the wall-clock loopback test accepts, and no spinning.
This proves the mechanism the emulated Picos (``rp2040=1``) use; it needs no emulator."""

from __future__ import annotations

import asyncio
import json
import math
import time

import pytest

from tests.host.daemon.emurun import run_on_clock, wait_for

pytestmark = pytest.mark.timeout(180)

SCALE = 0.3


def truth_error(lb, p) -> float:
    x, y, _, _ = lb.truth(p.time)
    return math.hypot(p.x - x, p.y - y)


def test_daemon_tracks_the_robot_on_a_throttled_emulated_clock(tmp_path):
    async def body(d, sink, loop):
        w0, t0 = time.monotonic(), loop.time()
        assert await wait_for(lambda: sink.poses, 10.0), "no pose at all"
        n0 = len(sink.poses)
        assert await wait_for(lambda: len(sink.poses) >= n0 + 150, 10.0)
        # a client on the TCP socket gets the same poses, stamped with emulated time
        host, port = d.server.tcp_address
        r, w = await asyncio.open_connection(host, port)
        assert json.loads(await r.readline())["class"] == "VERSION"
        w.write(b'?WATCH={"enable":true}\n')
        await r.readline()
        got = []
        while len(got) < 10:
            obj = json.loads(await asyncio.wait_for(r.readline(), 5))
            if obj["class"] == "POSE":
                got.append((obj, loop.time()))
        w.close()
        return sink, got, d.nodes_info(), time.monotonic() - w0, loop.time() - t0

    (sink, got, nodes, wall, emu), lb, sel = run_on_clock(
        f"sim://?nodes=3&seed=3&time_scale={SCALE}", body,
        {"server.unix": str(tmp_path / "d.sock")})
    t0_unix = lb._t0
    poses = [p for p, _ in sink.poses if not p.reissue]
    # in order: sequence numbers rise, times never go back
    pairs = zip(poses[:-1], poses[1:], strict=True)
    assert all(b.seq > a.seq and b.time >= a.time for a, b in pairs)
    # the accuracy the wall-clock loopback test asks for (test_loopback_e2e: < 0.15)
    late = poses[-100:]
    assert all(p.status == "ok" for p in late)
    assert sum(truth_error(lb, p) for p in late) / len(late) < 0.15
    # pose times are emulated time: each was measured shortly before the loop published it
    for p, lt in sink.poses[-100:]:
        assert 0.0 <= t0_unix + lt - p.time < 0.25
    for obj, lt in got:
        assert 0.0 <= t0_unix + lt - obj["time"] < 0.25
        x, y, _, _ = lb.truth(obj["time"])
        assert math.hypot(obj["x"] - x, obj["y"] - y) < 0.3
    assert all(n["online"] and n["bearings"] > 0 and n["late"] == 0 for n in nodes)
    # the clock never ran ahead of SCALE x wall time (one quantum of slack): this bound holds
    # however slow the machine is
    assert emu <= SCALE * wall + 0.002
    stats = lb.final_stats
    assert stats["collisions"] == 0 and stats["host_collisions"] == 0
    assert stats["clock"] == lb.clock and stats["time_scale"] == SCALE
    # no spinning: the loop slept between wake-ups; every bearing costs a request, a reply
    # and a timer, so a few waits per bus frame at most
    frames = stats["frames_from_host"] + stats["frames_from_nodes"]
    assert sel.waits < 3 * frames, (sel.waits, frames)
