"""ROS 2 and Foxglove benchmark: pose -> DDS sample latency by stage, and the daemon's extra CPU.

Latency (A: synthetic poses into the sinks, at the 3-node full rate of 150 poses and 150
bearings a second; B: the whole daemon on the 3-node loopback). A subscriber in another
process (Cyclone, the Humble ROS_LOCALHOST_ONLY=1 configuration, rmw's default QoS, a listener:
on_data_available) notes CLOCK_MONOTONIC when each sample reaches its listener and when its
``take`` returned; the daemon's process notes it when the pose was made (A: just before the
sinks get it; B: when the estimator hands it to the sinks), when it reached the ROS 2 sink,
when its bytes were ready, and when Cyclone's ``write`` returned. One host, one system-wide
clock: each stage is a difference, p50/p99 over the run:

    made -> sink       the sinks ahead of the ROS 2 sink (the socket, the recorder, the scene)
    sink -> bytes      the XCDR1 bytes packed (msgs.pose_bytes)
    write              DataWriter.write: Cyclone serialises nothing (pre-encoded), queues the
                       sample in the writer history and sends it (sendto) on this thread
    written -> listener  the UDP loopback, Cyclone's receive thread, the listener's GIL
    listener -> taken  take() and the binding's deserialiser

Scheduler delay, measured in the same seconds as the poses: (1) a DDS ping pair, a trivial
writer process sending its CLOCK_MONOTONIC 150 times a second to the same subscriber process
(its latency is the floor of any process-to-process DDS sample on this machine at that
moment); (2) the involuntary context switches of the daemon's thread during each ``write``
(``getrusage(RUSAGE_THREAD).ru_nivcsw``: the kernel took the CPU away) and the thread's CPU
time in it; (3) how late the feeding loop's timer fired. The load average is printed beside
each figure.

CPU (B): process CPU time of the daemon's process (all its threads: asyncio, Cyclone's, the
Foxglove SDK's) over the same stretch of emulated time on the loopback's emulated clock
(``sim://?time_scale=0.25``: the engine at most a quarter as fast as the wall clock, so even
a busy daemon keeps its poll schedule and a run makes the same poses whatever the load),
without and with ROS 2 + the live view (a DDS subscriber and a WebSocket client subscribed
to every channel, both in other processes), alternated base/full ``--rounds`` times; the
extra is the difference of the medians, in points of one core per emulated second. The
loopback's node emulation runs in its own process and is not counted. A reports the same
for the synthetic feed.

Targets (issue 16): p99 <= 2 ms; extra CPU <= 3 points of a core at 3 nodes.

    python -m tests.bench.ros2_bench [--seconds 10] [--rounds 3] [--part A|B|all]   # ~12 min
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

#: The ROS-side process: poses and pings, (key, t_listener, t_taken) per sample, as JSON.
SUBSCRIBER = r"""
import json, sys, time
from dataclasses import dataclass
from cyclonedds.core import Listener
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import int64
from cyclonedds.internal import InvalidSample
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from host.ros2 import msgs
from host.ros2.dds import dds_topic, delete, ros_qos
from host.ros2.echo import PROFILES
@dataclass
class Ping(IdlStruct, typename="optiloc_bench::msg::dds_::Ping_"):
    t_ns: int64 = 0
domain = int(sys.argv[1]); out = open(sys.argv[2], "w")
poses, pings = [], []
def on_pose(r):
    now = time.monotonic_ns()
    got = r.take(N=256)
    done = time.monotonic_ns()
    for s in got:
        if not isinstance(s, InvalidSample):
            poses.append((s.header.stamp.sec, s.header.stamp.nanosec, now, done))
def on_ping(r):
    now = time.monotonic_ns()
    for s in r.take(N=256):
        if not isinstance(s, InvalidSample):
            pings.append((now - s.t_ns) / 1e6)
d = Domain(domain, PROFILES["humble-localhost"]); dp = DomainParticipant(domain)
qos = ros_qos("geometry_msgs/msg/PoseWithCovarianceStamped")
rp = DataReader(dp, Topic(dp, dds_topic("/optiloc/pose"), msgs.PoseWithCovarianceStamped),
                qos=qos, listener=Listener(on_data_available=on_pose))
rq = DataReader(dp, Topic(dp, "rt/optiloc_bench/ping", Ping), qos=qos,
                listener=Listener(on_data_available=on_ping))
print("ready", flush=True)
sys.stdin.readline()  # until the bench says stop (or closes our stdin)
rp = rq = None; delete(dp); delete(d)
json.dump({"poses": poses, "pings": pings}, out); out.close()
"""

#: The floor: a trivial process writing its CLOCK_MONOTONIC 150 times a second (until its
#: stdin closes).
PINGER = r"""
import sys, threading, time
from dataclasses import dataclass
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import int64
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic
from host.ros2.dds import LOOPBACK_XML, delete, ros_qos
@dataclass
class Ping(IdlStruct, typename="optiloc_bench::msg::dds_::Ping_"):
    t_ns: int64 = 0
domain = int(sys.argv[1])
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
d = Domain(domain, LOOPBACK_XML); dp = DomainParticipant(domain)
w = DataWriter(dp, Topic(dp, "rt/optiloc_bench/ping", Ping),
               qos=ros_qos("geometry_msgs/msg/PoseWithCovarianceStamped"))
nxt = time.monotonic()
while not stop.is_set():
    w.write(Ping(t_ns=time.monotonic_ns()))
    nxt += 1 / 150
    time.sleep(max(0.0, nxt - time.monotonic()))
w = None; delete(dp); delete(d)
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


def _load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def thread_cpu() -> dict[str, float]:
    """CPU seconds of each of this process's threads by name (/proc/self/task/*/stat;
    threads of one name summed)."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                st = f.read()
        except OSError:  # the thread ended
            continue
        name = st[st.index("(") + 1:st.rindex(")")]
        fields = st[st.rindex(")") + 2:].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def thread_delta(a: dict[str, float], b: dict[str, float], span: float) -> dict[str, float]:
    """Per thread name: share of one core between two thread_cpu() snapshots ``span`` apart."""
    return {k: (b.get(k, 0.0) - a.get(k, 0.0)) / span for k in b}


def _threads_line(runs: list[dict[str, Any]]) -> str:
    names = sorted({k for r in runs for k in r["threads"]})
    med = {k: statistics.median(r["threads"].get(k, 0.0) for r in runs) for k in names}
    top = sorted(med.items(), key=lambda kv: -kv[1])[:8]
    return ", ".join(f"{k} {100 * v:.1f}" for k, v in top if v > 0)


def _pct(v: list[float], q: float) -> float:
    if not v:
        return math.nan
    s = sorted(v)
    return s[min(len(s) - 1, int(round(q * (len(s) - 1))))]


class Stages:
    """The daemon-side marks of each pose, keyed by its ROS stamp (sec, nanosec)."""

    def __init__(self) -> None:
        self.made: dict[tuple[int, int], int] = {}
        self.sink: dict[tuple[int, int], int] = {}
        self.bytes: dict[tuple[int, int], int] = {}
        self.written: dict[tuple[int, int], int] = {}
        #: the event loop thread's CPU time (ns) when the pose was made / its write returned
        self.made_cpu: dict[tuple[int, int], int] = {}
        self.written_cpu: dict[tuple[int, int], int] = {}
        self.gc_ms: list[float] = []  # each garbage collection's pause in this process
        self._gc_t0 = 0
        self.nivcsw: list[int] = []  # per write: involuntary context switches during it
        self.nvcsw: list[int] = []  # per write: voluntary ones (it waited: a lock, a full queue)
        self.write_cpu_ms: list[float] = []  # per write: the thread's CPU time in it
        self.write_wall_ms: list[float] = []
        self.current: tuple[int, int] | None = None

    def key(self, pose: Any) -> tuple[int, int]:
        from host.ros2 import msgs

        return msgs.stamp_ints(pose.time)

    def mark_made(self, pose: Any) -> None:
        k = self.key(pose)
        self.made_cpu[k] = time.thread_time_ns()
        self.made[k] = time.monotonic_ns()

    def gc(self, phase: str, _info: dict[str, Any]) -> None:  # a gc.callbacks entry
        if phase == "start":
            self._gc_t0 = time.monotonic_ns()
        else:
            self.gc_ms.append((time.monotonic_ns() - self._gc_t0) / 1e6)


def instrument(ros: Any, stages: Stages) -> None:
    """Wrap a started Ros2Sink's pose() and its pose writer's write() to mark each stage."""
    inner_pose = ros.pose
    writer = ros._pose_w

    def pose(p: Any) -> None:
        if not p.reissue:
            k = stages.key(p)
            stages.current = k
            stages.sink[k] = time.monotonic_ns()
        inner_pose(p)

    class TimedWriter:
        def write(self, sample: Any) -> None:
            k = stages.current
            r0 = resource.getrusage(resource.RUSAGE_THREAD)
            c0 = time.thread_time_ns()
            t0 = time.monotonic_ns()
            writer.write(sample)
            t1 = time.monotonic_ns()
            c1 = time.thread_time_ns()
            r1 = resource.getrusage(resource.RUSAGE_THREAD)
            if k is not None:
                stages.bytes[k] = t0
                stages.written[k] = t1
                stages.written_cpu[k] = c1
            stages.write_wall_ms.append((t1 - t0) / 1e6)
            stages.write_cpu_ms.append((c1 - c0) / 1e6)
            stages.nivcsw.append(r1.ru_nivcsw - r0.ru_nivcsw)
            stages.nvcsw.append(r1.ru_nvcsw - r0.ru_nvcsw)

        def __getattr__(self, name: str) -> Any:
            return getattr(writer, name)

    ros.pose = pose
    ros._pose_w = TimedWriter()


def latency_report(stages: Stages, rows: list[list[int]], pings: list[float],
                   lateness_ms: list[float] | None = None) -> dict[str, Any]:
    """Per-stage lists (ms) for every sample the subscriber got."""
    out: dict[str, list[float]] = {k: [] for k in (
        "made->sink", "sink->bytes", "write", "written->listener", "listener->taken",
        "made->listener", "made->taken", "made->written", "cpu made->written")}
    for sec, ns, t_l, t_t in rows:
        k = (sec, ns)
        if k not in stages.written:
            continue
        m = stages.made.get(k, stages.sink[k])
        out["made->sink"].append((stages.sink[k] - m) / 1e6)
        out["sink->bytes"].append((stages.bytes[k] - stages.sink[k]) / 1e6)
        out["write"].append((stages.written[k] - stages.bytes[k]) / 1e6)
        out["written->listener"].append((t_l - stages.written[k]) / 1e6)
        out["listener->taken"].append((t_t - t_l) / 1e6)
        out["made->listener"].append((t_l - m) / 1e6)
        out["made->taken"].append((t_t - m) / 1e6)
        out["made->written"].append((stages.written[k] - m) / 1e6)
        if k in stages.made_cpu:
            out["cpu made->written"].append((stages.written_cpu[k] - stages.made_cpu[k]) / 1e6)
    res: dict[str, Any] = dict(out)
    res["ping"] = pings
    res["nivcsw"] = stages.nivcsw
    res["nvcsw"] = stages.nvcsw
    res["write_cpu"] = stages.write_cpu_ms
    res["write_wall"] = stages.write_wall_ms
    res["lateness"] = lateness_ms or []
    res["gc"] = stages.gc_ms
    return res


def print_latency(lat: dict[str, Any], received: int, published: int) -> None:
    for name in ("made->sink", "sink->bytes", "write", "written->listener", "listener->taken",
                 "made->listener", "made->taken", "made->written", "cpu made->written"):
        v = lat[name]
        print(f"     {name:18s} p50 {_pct(v, 0.5):7.3f} ms  p99 {_pct(v, 0.99):7.3f} ms  "
              f"max {max(v, default=math.nan):7.3f} ms")
    p = lat["ping"]
    print(f"     {'floor: DDS ping':18s} p50 {_pct(p, 0.5):7.3f} ms  p99 {_pct(p, 0.99):7.3f} ms  "
          f"max {max(p, default=math.nan):7.3f} ms  ({len(p)} pings, a trivial writer "
          "process -> the same subscriber, same seconds)")
    if lat["lateness"]:
        la = lat["lateness"]
        print(f"     {'timer lateness':18s} p50 {_pct(la, 0.5):7.3f} ms  p99 {_pct(la, 0.99):7.3f}"
              f" ms  (the feeding loop's asyncio timer: scheduler delay in this process)")
    ww, wc, nv = lat["write_wall"], lat["write_cpu"], lat["nivcsw"]
    slow = [i for i, w in enumerate(ww) if w > 1.0]
    pre = sum(1 for i in slow if nv[i] > 0)
    waited = sum(1 for x in lat["nvcsw"] if x > 0)
    print(f"     writes: {len(ww)}, thread CPU in write p50 {_pct(wc, 0.5):.3f} ms p99 "
          f"{_pct(wc, 0.99):.3f} ms; {len(slow)} writes took > 1 ms wall, {pre} of them with "
          f"an involuntary context switch (the kernel ran another process), their CPU "
          f"{sum(wc[i] for i in slow):.1f} ms of {sum(ww[i] for i in slow):.1f} ms wall; "
          f"{waited} writes waited (a voluntary switch: a lock or a full writer history)")
    g = lat["gc"]
    print(f"     garbage collections in the daemon's process: {len(g)}, "
          f"{sum(1 for x in g if x > 1.0)} over 1 ms, longest {max(g, default=0.0):.2f} ms")
    print(f"     received {received} of {published} published")


def _spawn_ros_side(domain: int, tmp: str, ping: bool = True
                    ) -> tuple[subprocess.Popen, subprocess.Popen | None, str]:
    out = os.path.join(tmp, f"sub-{time.monotonic_ns()}.json")
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, str(domain), out],
                           stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
    sub.stdout.readline()
    pinger = None
    if ping:
        pinger = subprocess.Popen([sys.executable, "-c", PINGER, str(domain)],
                                  stdin=subprocess.PIPE)
    return sub, pinger, out


def _collect(sub: subprocess.Popen, ping: subprocess.Popen | None, out: str) -> dict[str, Any]:
    if ping is not None:
        ping.stdin.close()
        ping.wait(120)
    time.sleep(0.2)  # the last samples in flight
    sub.stdin.close()
    sub.wait(120)
    with open(out) as f:
        return json.load(f)


async def _synthetic(seconds: float, views: str, domain: int, tmp: str, timed: bool = False,
                     rate: float = 150.0) -> dict[str, Any]:
    """The sinks alone, fed the 3-node loopback's full rate: 50 polls/s per node = 150
    bearings and 150 poses a second, with node health as ?NODES gives it. Nothing else runs
    in this process, so its CPU time is the sinks' (minus the feeding loop: the base run).
    views: "" (the base run), "ros2", "live" or "both"; timed: mark the latency stages."""
    from host.daemon.buscore import Bearing
    from host.daemon.config import load_config
    from host.daemon.sinks import Pose, SinkSet

    cfg = load_config(None, {"ros2.enabled": True, "ros2.domain_id": domain})
    nodes = [{"address": a, "online": True, "phase": "online", "state": "TRACKING",
              "frames": 100, "timeouts": 0, "retries": 0, "errors": 0, "offline_count": 0}
             for a in (1, 2, 3)]
    sinks = SinkSet()
    stages = Stages()
    latest: list[Any] = [None]
    ros = live = None
    side = None
    if views in ("ros2", "both"):
        from host.ros2.dds import Ros2Sink

        ros = Ros2Sink(cfg.ros2, cfg, nodes=lambda: nodes, current=lambda: latest[0])
        sinks.add(ros)  # first: the daemon's order (host.daemon.cli._all_sinks)
        side = _spawn_ros_side(domain, tmp, ping=timed)
    if views in ("live", "both"):
        from host.live.scene import SCHEMAS, SceneSink
        from host.live.server import LiveServer

        live = LiveServer("127.0.0.1", 0, schemas=SCHEMAS)
        scene = SceneSink(cfg, [live], nodes=lambda: nodes, current=lambda: latest[0])
        live.on_subscribe = scene.redraw
        sinks.add(live)
        sinks.add(scene)
    await sinks.start()
    ws = None
    if live is not None:
        ws = subprocess.Popen([sys.executable, "-c", WS_CLIENT, str(live.port),
                               str(seconds + 60)], stdout=subprocess.PIPE, text=True)
    if ros is not None:
        if timed:
            instrument(ros, stages)
            gc.callbacks.append(stages.gc)
        t_end = time.monotonic() + 30
        while ros.matched() == 0 and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
    if views:
        await asyncio.sleep(1.0)
    loop = asyncio.get_running_loop()
    period = 1.0 / rate
    cov = [[0.001, 0.0002, 0, 0], [0.0002, 0.0015, 0, 0], [0, 0, 0.01, 0], [0, 0, 0, 0.01]]
    n = 0
    late: list[float] = []
    cpu0, wall0, th0 = time.process_time(), time.monotonic(), thread_cpu()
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
        if timed:
            stages.mark_made(p)
        sinks.pose(p)
        n += 1
        t_next += period
        await asyncio.sleep(max(0.0, t_next - loop.time()))
        late.append(max(0.0, loop.time() - t_next) * 1e3)
    cpu1, wall1, th1 = time.process_time(), time.monotonic(), thread_cpu()
    if stages.gc in gc.callbacks:
        gc.callbacks.remove(stages.gc)
    await asyncio.sleep(0.5)
    await sinks.close()
    res: dict[str, Any] = {"cpu": (cpu1 - cpu0) / (wall1 - wall0), "rate": n / (wall1 - wall0),
                           "load": os.getloadavg()[0],
                           "threads": thread_delta(th0, th1, wall1 - wall0)}
    if ws is not None:
        ws.wait(120)
        res["ws_frames"] = int(ws.stdout.read().strip() or 0)
    if side is not None:
        got = _collect(*side)
        res["lat"] = latency_report(stages, got["poses"], got["pings"], late)
        res["received"] = len(got["poses"])
        res["published"] = ros.published
    return res


#: B's loopback speed: at most this many emulated seconds per wall second, slow enough that
#: the daemon on this loaded machine keeps its poll schedule (the same poses with and without
#: the views; the run prints its pose rate to show it)
TIME_SCALE = 0.25


def _daemon_run(seconds: float, full: bool, domain: int, tmp: str, timed: bool = False,
                warm: float = 3.0) -> dict[str, Any]:
    """The whole daemon (its sinks as host-daemon builds them) on the 3-node loopback's
    emulated clock; CPU time over ``seconds`` emulated seconds after ``warm``."""
    from host.daemon.app import Daemon, DaemonSettings
    from host.daemon.cli import _view_sinks
    from host.daemon.config import load_config
    from host.daemon.emuloop import EmulatedClockLoop
    from host.daemon.link import open_backend
    from host.emuclock import EmulatedClock

    url = f"sim://?nodes=3&seed=4&time_scale={TIME_SCALE}"
    cfg = load_config(None, {"bus.url": url, "server.unix": "", "server.listen": "127.0.0.1:0",
                             "log_level": "warning", "ros2.enabled": full,
                             "ros2.domain_id": domain,
                             "live.listen": "127.0.0.1:0" if full else ""})
    backend = open_backend(url, cfg.bus.baud)
    backend.start_now()
    lb = backend.loopback
    stages = Stages()
    res: dict[str, Any] = {}
    side = None
    if full:
        side = _spawn_ros_side(domain, tmp, ping=timed)
    try:
        loop = EmulatedClockLoop(EmulatedClock(backend.clock_path))

        async def main() -> None:
            daemon = Daemon(DaemonSettings(config=cfg, backend=backend))
            views = _view_sinks(cfg, daemon, [])
            for s in views:
                daemon.sinks.add(s)
            poses: list[int] = []

            class Mark:  # first of all sinks: the moment the estimator hands the pose out
                async def start(self) -> None: ...
                async def close(self) -> None: ...

                def pose(self, p: Any) -> None:
                    poses.append(1)
                    if timed and not p.reissue:
                        stages.mark_made(p)

                def bearing(self, b: Any) -> None: ...
                def wire(self, *a: Any) -> None: ...
                def event(self, *a: Any) -> None: ...

            await daemon.start()
            daemon.sinks.sinks.insert(0, Mark())
            task = asyncio.create_task(daemon.serve_forever())
            ws = None
            try:
                if full:
                    ros = next(s for s in views if type(s).__name__ == "Ros2Sink")
                    if timed:
                        instrument(ros, stages)
                        gc.callbacks.append(stages.gc)
                    live = next(s for s in views if type(s).__name__ == "LiveServer")
                    ws = subprocess.Popen([sys.executable, "-c", WS_CLIENT, str(live.port),
                                           str(10 * (seconds + warm) + 30)],
                                          stdout=subprocess.PIPE, text=True)
                await asyncio.sleep(warm)
                n0 = len(poses)
                cpu0, e0, w0 = time.process_time(), loop.time(), time.monotonic()
                th0 = thread_cpu()
                await asyncio.sleep(seconds)
                cpu1, e1, w1 = time.process_time(), loop.time(), time.monotonic()
                th1 = thread_cpu()
                res.update(cpu=(cpu1 - cpu0) / (e1 - e0), rate=(len(poses) - n0) / (e1 - e0),
                           scale=(e1 - e0) / (w1 - w0), load=os.getloadavg()[0],
                           threads=thread_delta(th0, th1, e1 - e0))
                if full:
                    res["published"] = ros.published
            finally:
                if stages.gc in gc.callbacks:
                    gc.callbacks.remove(stages.gc)
                daemon.shutdown()
                await asyncio.wait_for(task, 60)
                if ws is not None:
                    ws.terminate()
                    ws.wait(30)

        with asyncio.Runner(loop_factory=lambda: loop) as runner:
            runner.run(main())
    finally:
        lb.stop()
    if full:
        got = _collect(*side)
        res["lat"] = latency_report(stages, got["poses"], got["pings"])
        res["received"] = len(got["poses"])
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
    ap.add_argument("--seconds", type=float, default=10.0,
                    help="A: wall seconds per run; B: emulated seconds measured per run")
    ap.add_argument("--rounds", type=int, default=3, help="base/full alternations (default 3)")
    ap.add_argument("--part", choices=("A", "B", "all"), default="all",
                    help="A: the sinks fed synthetically; B: the whole daemon")
    args = ap.parse_args(argv)
    domain = 100 + os.getpid() % 100
    if args.part != "B":
        print(f"A. the sinks at the 3-node full rate (150 poses/s + 150 bearings/s, synthetic; "
              f"{_load()}):", flush=True)
        runs: dict[str, list[dict[str, Any]]] = {v: [] for v in ("", "ros2", "live", "both")}
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(args.rounds):
                for v in runs:
                    runs[v].append(asyncio.run(_synthetic(args.seconds, v, domain, tmp)))
                print(f"   round {k + 1}: base {100 * runs[''][-1]['cpu']:.1f}%, ROS 2 "
                      f"{100 * runs['ros2'][-1]['cpu']:.1f}%, live "
                      f"{100 * runs['live'][-1]['cpu']:.1f}%, both "
                      f"{100 * runs['both'][-1]['cpu']:.1f}% ({_load()})", flush=True)
            timed = asyncio.run(_synthetic(args.seconds, "both", domain, tmp, timed=True))
        med = {v: statistics.median(r["cpu"] for r in rs) for v, rs in runs.items()}
        print(f"   CPU (median of {args.rounds}): feeding loop alone {100 * med['']:.1f}%; extra "
              f"with ROS 2 {100 * (med['ros2'] - med['']):.1f}, with live "
              f"{100 * (med['live'] - med['']):.1f}, with both {100 * (med['both'] - med['']):.1f}"
              " points of one core (target <= 3)")
        print(f"   by thread, % of a core (medians): base: {_threads_line(runs[''])}")
        print(f"     both: {_threads_line(runs['both'])}")
        print(f"   WebSocket client frames (both, timed run) {timed['ws_frames']}")
        print(f"   pose -> DDS sample latency by stage, one timed run ({_load()}; target "
              "made->listener p99 <= 2 ms):")
        print_latency(timed["lat"], timed["received"], timed["published"])
    if args.part == "A":
        return 0
    print(f"B. the whole daemon on the 3-node loopback's emulated clock "
          f"(sim://?time_scale={TIME_SCALE}), {args.seconds:g} emulated s per run ({_load()}):",
          flush=True)
    base, full = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            base.append(_daemon_run(args.seconds, False, domain, tmp))
            full.append(_daemon_run(args.seconds, True, domain, tmp))
            print(f"   round {k + 1}: base {100 * base[-1]['cpu']:.1f}% at "
                  f"{base[-1]['rate']:.0f} poses/s; ROS 2 + live {100 * full[-1]['cpu']:.1f}% "
                  f"at {full[-1]['rate']:.0f} poses/s (emulated/wall {full[-1]['scale']:.2f}, "
                  f"load {full[-1]['load']:.2f})", flush=True)
        timed = _daemon_run(args.seconds, True, domain, tmp, timed=True)
    b = statistics.median(r["cpu"] for r in base)
    f = statistics.median(r["cpu"] for r in full)
    print(f"   daemon CPU per emulated s (median of {args.rounds}): base {100 * b:.1f}%, with "
          f"ROS 2 + live {100 * f:.1f}%: extra {100 * (f - b):.1f} points of one core at 3 "
          "nodes (target <= 3)")
    print(f"   by thread, % of a core per emulated s (medians): base: {_threads_line(base)}")
    print(f"     ROS 2 + live: {_threads_line(full)}")
    print(f"   pose -> DDS sample latency by stage, one timed run at {timed['rate']:.0f} poses/s "
          f"({_load()}):")
    print_latency(timed["lat"], timed["received"], timed["published"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
