"""A stock-ROS-configured DDS subscriber in another process gets every pose of a 30 s loopback
run, in order, none lost, equal to the socket's POSE; a late joiner gets the latched beacons.

The subscriber is ``host.ros2.echo`` (Cyclone with the configuration rmw_cyclonedds generates
for Humble with ROS_LOCALHOST_ONLY=1, or Jazzy's LOCALHOST, and rmw's default QoS: reliable,
keep-last 10). The loopback cannot run faster than real time (``time_scale`` <= 1), so the
30 s run takes 30 s of wall clock. Each test uses its own DDS domain so parallel runs and
other tests on this host never cross.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys

import pytest

pytest.importorskip("cyclonedds")

from host.daemon.app import Daemon, DaemonSettings  # noqa: E402
from host.daemon.config import load_config  # noqa: E402
from host.ros2.dds import Ros2Sink  # noqa: E402

RUN_S = float(os.environ.get("OPTILOC_ROS2_RUN_S", "30"))


def _domain(salt: int) -> int:
    return 100 + (os.getpid() * 7 + salt) % 100


async def _echo(topics: list[str], domain: int, profile: str, out) -> asyncio.subprocess.Process:
    # stdout to a file: a pipe nobody reads until the end would fill and stall the subscriber
    return await asyncio.create_subprocess_exec(
        sys.executable, "-m", "host.ros2.echo", *topics, "--domain", str(domain),
        "--profile", profile, "--timeout", "300",
        stdout=out, stderr=asyncio.subprocess.PIPE)


async def _wait_line(stream: asyncio.StreamReader, key: str, timeout: float) -> dict:
    async def go() -> dict:
        while True:
            line = await stream.readline()
            if not line:
                raise AssertionError(f"subscriber ended before {key!r}")
            obj = json.loads(line)
            if key in obj:
                return obj
    return await asyncio.wait_for(go(), timeout)


async def _stop(proc: asyncio.subprocess.Process, out) -> list[dict]:
    proc.send_signal(signal.SIGINT)
    await asyncio.wait_for(proc.communicate(), 30)
    out.seek(0)
    return [json.loads(line) for line in out.read().decode().splitlines() if line.strip()]


class _Watch:
    """The socket's POSE lines, as a client on the TCP port gets them."""

    def __init__(self) -> None:
        self.poses: list[dict] = []
        self.task: asyncio.Task | None = None

    async def run(self, host: str, port: int) -> None:
        r, w = await asyncio.open_connection(host, port)
        w.write(b'?WATCH={"enable":true}\n')
        await w.drain()
        try:
            while line := await r.readline():
                obj = json.loads(line)
                if obj.get("class") == "POSE":
                    self.poses.append(obj)
        finally:
            w.close()


def _cfg(domain: int, ns: str = ""):
    return load_config(None, {"bus.url": "sim://?nodes=3&seed=5", "server.unix": "",
                              "server.listen": "127.0.0.1:0", "ros2.enabled": True,
                              "ros2.domain_id": domain, "ros2.namespace": ns or None})


@pytest.mark.timeout(300)
async def test_every_pose_of_a_30s_run_reaches_a_humble_subscriber_in_order(tmp_path):
    domain = _domain(1)
    cfg = _cfg(domain)
    out = open(tmp_path / "echo.jsonl", "w+b")  # noqa: SIM115 - closed below
    sub = await _echo(["/optiloc/pose"], domain, "humble-localhost", out)
    await _wait_line(sub.stderr, "ready", 60)
    sink = Ros2Sink(cfg.ros2, cfg)
    daemon = Daemon(DaemonSettings(config=cfg, sinks=[sink]))
    watch = _Watch()
    try:
        await daemon.start()
        host, port = daemon.server.tcp_address
        watch.task = asyncio.create_task(watch.run(host, port))
        await _wait_line(sub.stderr, "matched", 30)
        # every pose from the first one on: the subscriber matched before any pose existed.
        # 30 s of fresh poses take 30 s of wall clock; on a 2-core machine running 4 other
        # emulation jobs the loopback fell 9.5 s behind real time, its nodes went offline
        # and fresh poses stopped for a while (26 s of them in 90 s, session 13): 200 s
        loop = asyncio.get_running_loop()
        t_end = loop.time() + 200
        while loop.time() < t_end:
            fresh = [p for p in watch.poses if p["status"] != "stale"]
            if fresh and fresh[-1]["time"] - fresh[0]["time"] >= RUN_S:
                break
            await asyncio.sleep(0.2)
    finally:
        await daemon.aclose()
        if watch.task is not None:
            watch.task.cancel()
            await asyncio.gather(watch.task, return_exceptions=True)
    await asyncio.sleep(1.0)  # reliable delivery of the last samples
    got = await _stop(sub, out)
    out.close()
    socket_poses = [p for p in watch.poses if p["seq"] <= sink.published + sink.skipped_reissues]
    fresh = [p for p in socket_poses if p["status"] != "stale"]
    assert fresh and fresh[-1]["time"] - fresh[0]["time"] >= RUN_S, "the run was shorter"
    assert fresh[0]["seq"] == 1, "the socket missed the first pose: cannot prove none lost"
    assert sink.published == len(fresh) and sink.write_errors == 0
    # stamps in integer microseconds (the socket's "time" is rounded to the microsecond; a
    # float of sec + nanosec would lose a few hundred ns at today's Unix time)
    dds_us = [(s["sec"] * 10**9 + s["nanosec"] + 500) // 1000 for s in got]
    sock_us = [round(p["time"] * 1e6) for p in fresh]
    have = set(dds_us) | {u + 1 for u in dds_us} | {u - 1 for u in dds_us}
    missing = [i for i, u in enumerate(sock_us) if u not in have]
    assert not missing, f"{len(missing)} of {len(fresh)} poses lost on DDS, at {missing[:20]}"
    assert len(got) == len(fresh)
    g = cfg.grid_unit_m
    for s, p in zip(got, fresh, strict=True):  # in order, every field as served
        # the socket's "time" is rounded to the microsecond, the DDS stamp to the nanosecond
        assert abs((s["sec"] * 10**9 + s["nanosec"]) / 1000 - p["time"] * 1e6) <= 0.51
        assert s["frame_id"] == "map"
        assert s["x"] == p["x"] * g and s["y"] == p["y"] * g and s["z"] == 0.0
        cov = p["cov"]
        assert s["cov"][0] == cov[0][0] * g * g and s["cov"][1] == cov[0][1] * g * g
        assert s["cov"][6] == cov[1][0] * g * g and s["cov"][7] == cov[1][1] * g * g
    # at whatever rate the daemon made them (no wall-clock assertion: the machine may be busy)
    print(f"{len(fresh)} poses in {fresh[-1]['time'] - fresh[0]['time']:.1f} s, all received")


@pytest.mark.timeout(120)
async def test_a_late_jazzy_subscriber_gets_the_latched_beacons_poses_and_diagnostics(tmp_path):
    domain = _domain(2)
    cfg = _cfg(domain, ns="site_x")
    daemon = Daemon(DaemonSettings(config=cfg))
    daemon.sinks.add(Ros2Sink(cfg.ros2, cfg, nodes=daemon.nodes_info,
                              current=lambda: daemon.fusion.current()))
    await daemon.start()
    sub = None
    out = open(tmp_path / "echo.jsonl", "w+b")  # noqa: SIM115 - closed below
    got: list[dict] = []
    try:
        # joins long after the beacons were published (once, at start)
        await asyncio.sleep(3.0)
        sub = await _echo(["/site_x/optiloc/beacons", "/site_x/optiloc/pose", "/diagnostics"],
                          domain, "jazzy-localhost", out)
        for _ in range(3):
            await _wait_line(sub.stderr, "matched", 60)
        await asyncio.sleep(3.0)  # a few diagnostics (1 Hz) and poses
    finally:
        await daemon.aclose()
        if sub is not None:
            got = await _stop(sub, out)
        out.close()
    beacons = [m for m in got if m["topic"] == "/site_x/optiloc/beacons"]
    assert len(beacons) == 1
    g = cfg.grid_unit_m
    assert [p[:2] for p in beacons[0]["poses"]] == [[b.position[0] * g, b.position[1] * g]
                                                    for b in cfg.beacons]
    assert any(m["topic"] == "/site_x/optiloc/pose" for m in got)
    diags = [m for m in got if m["topic"] == "/diagnostics"]
    assert diags, "no diagnostics"
    names = {s["name"] for s in diags[-1]["status"]}
    assert names == {"site_x/node 1", "site_x/node 2", "site_x/node 3", "site_x/estimator"}
