"""ROS 2 and Foxglove benchmark: pose -> DDS sample latency, and the daemon's extra CPU.

- latency (A: synthetic poses into the sinks; B: the daemon on the 3-node loopback, sim://, wall
  clock) with the ROS 2 sink: a subscriber in another process (Cyclone, the Humble
  ROS_LOCALHOST_ONLY=1 configuration, rmw's default QoS) notes CLOCK_MONOTONIC when each sample
  reaches its listener; the daemon notes it when the pose reaches the sink. Same host, one
  system-wide clock: the difference is the latency (serialise, write, loopback UDP, receive,
  deserialise, listener). p50/p99 over the run.
- CPU: process CPU time of the daemon's process (all its threads: asyncio, Cyclone's, the
  Foxglove SDK's) per wall second, without and with ROS 2 + the live view (a DDS subscriber and
  a WebSocket client subscribed to every channel, both in other processes), alternated
  base/full/base/full; the extra is the difference of the medians, in points of one core.
  The loopback's node emulation runs in its own process and is not counted.

The daemon run (B) depends on the loopback reaching real time; the synthetic run (A) feeds
the sinks alone at the 3-node full rate (150 poses and 150 bearings a second) and is the
figure held against the targets. Targets (issue 16): p99 <= 2 ms; extra CPU <= 3 points of
a core at 3 nodes.

    python -m tests.bench.ros2_bench [--seconds 15]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any

SUBSCRIBER = r"""
import json, sys, threading, time
from cyclonedds.core import Listener
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.internal import InvalidSample
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from host.ros2 import msgs
from host.ros2.dds import dds_topic, delete, ros_qos
from host.ros2.echo import PROFILES
domain = int(sys.argv[1]); seconds = float(sys.argv[2]); out = open(sys.argv[3], "w")
rows = []
def cb(r):
    now = time.monotonic_ns()
    for s in r.take(N=256):
        if not isinstance(s, InvalidSample):
            rows.append((s.header.stamp.sec, s.header.stamp.nanosec, now))
d = Domain(domain, PROFILES["humble-localhost"]); dp = DomainParticipant(domain)
t = Topic(dp, dds_topic("/optiloc/pose"), msgs.PoseWithCovarianceStamped)
rd = DataReader(dp, t, qos=ros_qos("geometry_msgs/msg/PoseWithCovarianceStamped"),
                listener=Listener(on_data_available=cb))
print("ready", flush=True)
sys.stdin.readline()  # until the bench says stop (or closes our stdin)
rd = None; delete(dp); delete(d)
json.dump(rows, out); out.close()
"""

WS_CLIENT = r"""
import asyncio, json, sys, websockets
async def main(port, seconds):
    n = 0
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
        await ws.recv()
        adv = json.loads(await ws.recv())
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": c["id"]} for i, c in enumerate(adv["channels"])]}))
        loop = asyncio.get_running_loop(); end = loop.time() + seconds
        while loop.time() < end:
            try:
                await asyncio.wait_for(ws.recv(), 0.5); n += 1
            except TimeoutError:
                pass
            except websockets.ConnectionClosed:
                break
    print(n)
asyncio.run(main(int(sys.argv[1]), float(sys.argv[2])))
"""


async def _synthetic(seconds: float, full: bool, domain: int, tmp: str,
                     rate: float = 150.0) -> dict[str, Any]:
    """The sinks alone, fed the 3-node loopback's full rate: 50 polls/s per node = 150
    bearings and 150 poses a second, with node health as ?NODES gives it. Nothing else runs
    in this process, so its CPU time is the sinks' (minus the feeding loop: the base run)."""
    import math

    from host.daemon.buscore import Bearing
    from host.daemon.config import load_config
    from host.daemon.sinks import Pose, SinkSet

    cfg = load_config(None, {"ros2.enabled": True, "ros2.domain_id": domain})
    nodes = [{"address": a, "online": True, "phase": "online", "state": "TRACKING",
              "frames": 100, "timeouts": 0, "retries": 0, "errors": 0, "offline_count": 0}
             for a in (1, 2, 3)]
    sinks = SinkSet()
    t_pose: dict[tuple[int, int], int] = {}
    procs: list[subprocess.Popen] = []
    sub_out = os.path.join(tmp, f"syn-{full}-{time.monotonic_ns()}.json")
    latest: list[Any] = [None]
    t_write: list[float] = []
    if full:
        from host.live.scene import SCHEMAS, SceneSink
        from host.live.server import LiveServer
        from host.ros2 import msgs
        from host.ros2.dds import Ros2Sink

        class Timed(Ros2Sink):
            def pose(self, pose: Any) -> None:
                st = msgs.stamp(pose.time)
                t0 = time.monotonic_ns()
                t_pose[(st.sec, st.nanosec)] = t0
                super().pose(pose)
                t_write.append((time.monotonic_ns() - t0) / 1e6)

        ros = Timed(cfg.ros2, cfg, nodes=lambda: nodes, current=lambda: latest[0])
        live = LiveServer("127.0.0.1", 0, schemas=SCHEMAS)
        scene = SceneSink(cfg, [live], nodes=lambda: nodes, current=lambda: latest[0])
        live.on_subscribe = scene.redraw
        for x in (live, scene, ros):
            sinks.add(x)
        sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, str(domain), str(seconds),
                                sub_out], stdout=subprocess.PIPE, stdin=subprocess.PIPE,
                               text=True)
        procs.append(sub)
        sub.stdout.readline()
    await sinks.start()
    if full:
        procs.append(subprocess.Popen([sys.executable, "-c", WS_CLIENT, str(live.port),
                                       str(seconds + 60)], stdout=subprocess.PIPE, text=True))
        t_end = time.monotonic() + 30
        while ros.matched() == 0 and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)
    loop = asyncio.get_running_loop()
    period = 1.0 / rate
    cov = [[0.001, 0.0002, 0, 0], [0.0002, 0.0015, 0, 0], [0, 0, 0.01, 0], [0, 0, 0, 0.01]]
    n = 0
    cpu0, wall0 = time.process_time(), time.monotonic()
    t_next = loop.time()
    while time.monotonic() - wall0 < seconds:
        t = time.time()
        k = n % 3
        x, y = 1.5 * math.cos(0.3 * t), -2 + 1.5 * math.sin(0.3 * t)
        bx, by = cfg.beacons[k].position
        sinks.bearing(Bearing(address=k + 1, index=k, t=t, theta=math.atan2(y - by, x - bx)))
        p = Pose(seq=n + 1, time=t, x=x, y=y, vx=0.0, vy=0.0, cov=cov, method="mins-fixed",
                 status="ok", age=0.001, beacons=(1, 2, 3))
        latest[0] = p
        sinks.pose(p)
        n += 1
        t_next += period
        await asyncio.sleep(max(0.0, t_next - loop.time()))
    cpu1, wall1 = time.process_time(), time.monotonic()
    await asyncio.sleep(0.5)
    await sinks.close()
    res: dict[str, Any] = {"cpu": (cpu1 - cpu0) / (wall1 - wall0), "rate": n / (wall1 - wall0)}
    if full:
        procs[0].stdin.close()
        for pr in procs:
            pr.wait(60)
        with open(sub_out) as f:
            rows = json.load(f)
        res["lat_ms"] = [(now - t_pose[(s_, ns)]) / 1e6 for s_, ns, now in rows
                         if (s_, ns) in t_pose]
        res["received"] = len(rows)
        res["write_ms"] = t_write
        res["published"] = ros.published
        res["ws_frames"] = int(procs[1].stdout.read().strip() or 0)
    return res


def _pct(v: list[float], q: float) -> float:
    s = sorted(v)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


async def _run(seconds: float, full: bool, domain: int, tmp: str) -> dict[str, Any]:
    from host.daemon.app import Daemon, DaemonSettings
    from host.daemon.config import load_config

    cfg = load_config(None, {"bus.url": "sim://?nodes=3&seed=4", "server.unix": "",
                             "server.listen": "127.0.0.1:0", "ros2.enabled": full,
                             "ros2.domain_id": domain})
    daemon = Daemon(DaemonSettings(config=cfg))
    t_pose: dict[tuple[int, int], int] = {}
    procs: list[subprocess.Popen] = []
    sub_out = os.path.join(tmp, f"sub-{full}-{time.monotonic_ns()}.json")
    sink = live = None
    if full:
        from host.live.scene import SCHEMAS, SceneSink
        from host.live.server import LiveServer
        from host.ros2 import msgs
        from host.ros2.dds import Ros2Sink

        class Timed(Ros2Sink):
            def pose(self, pose: Any) -> None:
                if not pose.reissue:
                    st = msgs.stamp(pose.time)
                    t_pose[(st.sec, st.nanosec)] = time.monotonic_ns()
                super().pose(pose)

        sink = Timed(cfg.ros2, cfg, nodes=daemon.nodes_info)
        live = LiveServer("127.0.0.1", 0, schemas=SCHEMAS)
        scene = SceneSink(cfg, [live], nodes=daemon.nodes_info,
                          current=lambda: daemon.fusion.current(), now=daemon.clock.now)
        live.on_subscribe = scene.redraw
        for s in (live, scene, sink):
            daemon.sinks.add(s)
        sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, str(domain),
                                str(seconds), sub_out], stdout=subprocess.PIPE,
                               stdin=subprocess.PIPE, text=True)
        procs.append(sub)
        sub.stdout.readline()
    poses = []

    class Count:
        async def start(self): ...
        async def close(self): ...
        def pose(self, p): poses.append(p)
        def bearing(self, b): ...
        def wire(self, *a): ...
        def event(self, *a): ...

    daemon.sinks.add(Count())
    await daemon.start()
    if live is not None:
        procs.append(subprocess.Popen([sys.executable, "-c", WS_CLIENT, str(live.port),
                                       str(seconds + 60)], stdout=subprocess.PIPE, text=True))
    t_warm = time.monotonic() + 60
    while not poses and time.monotonic() < t_warm:  # nodes online and tracking
        await asyncio.sleep(0.2)
    await asyncio.sleep(2.0)  # subscribers matched, the rate settled
    n0 = len(poses)
    cpu0, wall0 = time.process_time(), time.monotonic()
    await asyncio.sleep(seconds)
    cpu1, wall1 = time.process_time(), time.monotonic()
    n1 = len(poses)
    await daemon.aclose()
    res: dict[str, Any] = {"cpu": (cpu1 - cpu0) / (wall1 - wall0),
                           "rate": (n1 - n0) / (wall1 - wall0)}
    await asyncio.sleep(0.5)  # the last samples in flight
    if full:
        procs[0].stdin.close()
    for p in procs:
        p.wait(60)
    if full:
        with open(sub_out) as f:
            rows = json.load(f)
        lat = [(now - t_pose[(s, ns)]) / 1e6 for s, ns, now in rows if (s, ns) in t_pose]
        res["lat_ms"] = lat
        res["received"] = len(rows)
        res["published"] = sink.published
        res["ws_frames"] = int(procs[1].stdout.read().strip() or 0)
    return res


def main(argv: list[str] | None = None) -> int:
    try:
        import cyclonedds  # noqa: F401
        import websockets  # noqa: F401

        import foxglove  # noqa: F401
    except ImportError as err:
        print(f"ros2_bench: skipped ({err}; install the ros2 and live extras)")
        return 0
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--part", choices=("A", "B", "all"), default="all",
                    help="A: the sinks fed synthetically; B: the whole daemon")
    args = ap.parse_args(argv)
    import tempfile

    domain = 100 + os.getpid() % 100
    if args.part != "B":
        with tempfile.TemporaryDirectory() as tmp:
            sb, sf = [], []
            for _ in range(2):
                sb.append(asyncio.run(_synthetic(args.seconds, False, domain, tmp)))
                sf.append(asyncio.run(_synthetic(args.seconds, True, domain, tmp)))
        lat = [x for r in sf for x in r["lat_ms"]]
        extra = statistics.median(r["cpu"] for r in sf) - statistics.median(r["cpu"] for r in sb)
        rate = statistics.median(r["rate"] for r in sf)
        print(f"A. the sinks at the 3-node full rate ({rate:.0f}"
              f" poses/s + 150 bearings/s, synthetic):")
        print(f"   pose -> DDS sample latency: p50 {_pct(lat, 0.5):.3f} ms, p99 "
              f"{_pct(lat, 0.99):.3f} ms, max {max(lat):.3f} ms over {len(lat)} samples "
              f"(target p99 <= 2 ms)")
        wr = [x for r in sf for x in r["write_ms"]]
        print(f"   of which the daemon's side (pose in -> sample handed to DDS): p50 "
              f"{_pct(wr, 0.5):.3f} ms, p99 {_pct(wr, 0.99):.3f} ms")
        print(f"   received {sum(r['received'] for r in sf)} of {sum(r['published'] for r in sf)} "
              f"published; WebSocket client frames {sum(r['ws_frames'] for r in sf)}")
        print(f"   CPU: feeding loop alone {100 * statistics.median(r['cpu'] for r in sb):.1f}%, "
              f"with ROS 2 + live {100 * statistics.median(r['cpu'] for r in sf):.1f}%: extra "
              f"{100 * extra:.1f} points of one core (target <= 3)")
    if args.part == "A":
        return 0
    print("B. the whole daemon on the 3-node loopback (its pose rate is what this machine "
          "let the loopback reach):")
    base, full = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(2):
            base.append(asyncio.run(_run(args.seconds, False, domain, tmp)))
            full.append(asyncio.run(_run(args.seconds, True, domain, tmp)))
            print(f"   round {k + 1}: base {100 * base[-1]['cpu']:.1f}% at "
                  f"{base[-1]['rate']:.0f} poses/s; ROS 2 + live {100 * full[-1]['cpu']:.1f}% "
                  f"at {full[-1]['rate']:.0f} poses/s", flush=True)
    lat = [x for r in full for x in r["lat_ms"]]
    recv = sum(r["received"] for r in full)
    pub = sum(r["published"] for r in full)
    extra = statistics.median(r["cpu"] for r in full) - statistics.median(r["cpu"] for r in base)
    print(f"   pose -> DDS sample latency: p50 {_pct(lat, 0.5):.3f} ms, p99 "
          f"{_pct(lat, 0.99):.3f} ms, max {max(lat):.3f} ms over {len(lat)} samples")
    print(f"   received {recv} of {pub} published poses; WebSocket client frames: "
          f"{sum(r['ws_frames'] for r in full)}")
    print(f"   daemon CPU: base {100 * statistics.median(r['cpu'] for r in base):.1f}%, "
          f"with ROS 2 + live {100 * statistics.median(r['cpu'] for r in full):.1f}%: extra "
          f"{100 * extra:.1f} points of one core at 3 nodes (target <= 3)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
