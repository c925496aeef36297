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
        return sink, got, d.nodes_info(), time.time(), loop.time()

    (sink, got, nodes, unix_end, emu_end), lb, sel = run_on_clock(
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
        assert 0.0 <= t0_unix + lt - p.time < 0.5
    for obj, lt in got:
        assert 0.0 <= t0_unix + lt - obj["time"] < 0.5
        x, y, _, _ = lb.truth(obj["time"])
        assert math.hypot(obj["x"] - x, obj["y"] - y) < 0.3
    assert all(n["online"] and n["bearings"] > 0 and n["late"] == 0 for n in nodes), \
        [(n["address"], n["online"], n["bearings"], n["late"]) for n in nodes]
    # the clock never ran ahead of SCALE x wall time since the loopback started (one quantum
    # of slack): this bound holds however slow the machine is
    assert emu_end <= SCALE * (unix_end - t0_unix) + 0.002
    stats = lb.final_stats
    assert stats["collisions"] == 0 and stats["host_collisions"] == 0
    assert stats["clock"] == lb.clock and stats["time_scale"] == SCALE
    # no spinning: the loop slept between wake-ups; every bearing costs a request, a reply
    # and a timer, so a few waits per bus frame at most
    frames = stats["frames_from_host"] + stats["frames_from_nodes"]
    assert sel.waits < 3 * frames, (sel.waits, frames)


def test_separate_loopback_and_daemon_commands_share_the_clock(tmp_path):
    """`host-loopback --time-scale 0.5` prints its port and clock; `host-daemon --bus PORT
    --clock PATH` runs on that clock: poses carry the loopback's emulated time."""
    import os
    import signal
    import socket
    import subprocess
    import sys

    from host.emuclock import EmulatedClock
    from host.loopback.config import LoopbackConfig
    from host.loopback.world import World

    lp = subprocess.Popen([sys.executable, "-m", "host.loopback.cli", "--time-scale", "0.5",
                           "--seed", "3", "--link", str(tmp_path / "bus")],
                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    dp = None
    try:
        assert lp.stdout is not None
        port, clock_path = lp.stdout.readline().strip(), lp.stdout.readline().strip()
        assert port == str(tmp_path / "bus") and clock_path == port + ".clock"
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            tcp = s.getsockname()[1]
        dp = subprocess.Popen([sys.executable, "-m", "host.daemon.cli", "--bus", port,
                               "--clock", clock_path, "--listen", f"127.0.0.1:{tcp}",
                               "--unix", "", "--log-level", "warning"],
                              stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while True:
            try:
                conn = socket.create_connection(("127.0.0.1", tcp), timeout=5)
                break
            except OSError:
                assert time.monotonic() < deadline and dp.poll() is None, "daemon not serving"
                time.sleep(0.1)
        clock = EmulatedClock(clock_path)
        world = World(LoopbackConfig(seed=3))
        with conn:
            f = conn.makefile("rwb")
            f.write(b'?WATCH={"enable":true}\n')
            f.flush()
            got = []
            while len(got) < 40 and time.monotonic() < deadline:
                obj = json.loads(f.readline())
                if obj.get("class") == "POSE" and obj.get("status") == "ok":
                    got.append((obj, clock.t0_unix + clock.seconds()))
        clock.close()
        assert len(got) == 40
        for obj, now in got[-20:]:
            assert 0.0 <= now - obj["time"] < 0.5  # emulated time, not the wall's
            x, y, _, _ = world.pose(obj["time"] - clock.t0_unix)
            assert math.hypot(obj["x"] - x, obj["y"] - y) < 0.3
        dp.send_signal(signal.SIGTERM)
        assert dp.wait(20) == 0
        assert dp.stderr is not None and "Traceback" not in dp.stderr.read()
        dp = None
    finally:
        for p in (dp, lp):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        if lp.stdout is not None:
            lp.stdout.close()
    assert lp.returncode == 0
    assert not os.path.exists(clock_path)  # the loopback removed its clock
