"""nav_msgs/Odometry from ROS 2 reaches the daemon's odometry input on the event loop, in
grid units (m/s / grid_unit_m) and rad/s, stamped with the message's own time."""

from __future__ import annotations

import asyncio
import threading

import pytest

pytest.importorskip("cyclonedds")

from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

from host.daemon.cli import _odometry_input  # noqa: E402
from host.daemon.config import load_config  # noqa: E402
from host.ros2 import msgs  # noqa: E402
from host.ros2.dds import Ros2Sink, dds_topic, ros_qos  # noqa: E402


class _Inputs:
    def __init__(self) -> None:
        self.got: list[tuple] = []
        self.threads: set[int] = set()

    def submit_odom(self, t, v=None, w=None, *, source="python"):
        self.threads.add(threading.get_ident())
        if v != v:  # NaN: the real inputs raise InputError (a ValueError)
            raise ValueError('"v" must be finite')
        self.got.append((t, v, w, source))
        return "fused"


class _Daemon:
    def __init__(self) -> None:
        self.inputs = _Inputs()


@pytest.mark.timeout(60)
async def test_ros_odometry_reaches_the_inputs_on_the_loop():
    domain = 150 + (id(object()) >> 4) % 50
    cfg = load_config(None, {"ros2.enabled": True, "ros2.domain_id": domain,
                             "ros2.namespace": "robot1", "ros2.odom_topic": "odom"})
    daemon = _Daemon()
    sink = Ros2Sink(cfg.ros2, cfg, odom=_odometry_input(daemon))
    await sink.start()
    try:
        assert sink.odom_topic == "/robot1/odom"
        topic = Topic(sink.participant, dds_topic(sink.odom_topic), msgs.Odometry)
        w = DataWriter(sink.participant, topic, qos=ros_qos("nav_msgs/msg/Odometry"))
        loop = asyncio.get_running_loop()
        t_end = loop.time() + 20
        while not w.get_matched_subscriptions() and loop.time() < t_end:
            await asyncio.sleep(0.05)
        for k in range(5):
            m = msgs.Odometry(header=msgs.Header(stamp=msgs.stamp(100.0 + k * 0.02),
                                                 frame_id="odom"), child_frame_id="base_link")
            m.twist.twist.linear.x = 0.23 * (k + 1)  # m/s
            m.twist.twist.angular.z = -0.1 * k
            w.write(m)
        bad = msgs.Odometry()
        bad.twist.twist.linear.x = float("nan")
        w.write(bad)
        while sink.odom_received < 6 and loop.time() < t_end:
            await asyncio.sleep(0.05)
    finally:
        await sink.close()
    got = daemon.inputs.got
    assert [(round(t, 6), round(v, 9), w, src) for t, v, w, src in got] == [
        (round(100.0 + k * 0.02, 6), float(k + 1), -0.1 * k, "ros2") for k in range(5)]
    assert daemon.inputs.threads == {threading.get_ident()}  # on the event loop's thread
    assert sink.odom_received == 6  # the NaN one too: refused by the inputs, not by DDS


@pytest.mark.timeout(90)
async def test_ros_odometry_is_fused_by_a_running_daemon():
    """The real path: a DDS Odometry writer -> the daemon's Ros2Sink -> Inputs.submit_odom."""
    import time

    from host.daemon.app import Daemon, DaemonSettings

    domain = 150 + (id(object()) >> 5) % 50
    cfg = load_config(None, {"bus.url": "sim://?nodes=3&seed=6", "server.unix": "",
                             "server.listen": "127.0.0.1:0", "ros2.enabled": True,
                             "ros2.domain_id": domain, "ros2.odom_topic": "/odom",
                             "inputs.enabled": True})
    daemon = Daemon(DaemonSettings(config=cfg))
    sink = Ros2Sink(cfg.ros2, cfg, odom=_odometry_input(daemon))
    daemon.sinks.add(sink)
    try:
        await daemon.start()
        topic = Topic(sink.participant, dds_topic("/odom"), msgs.Odometry)
        w = DataWriter(sink.participant, topic, qos=ros_qos("nav_msgs/msg/Odometry"))
        loop = asyncio.get_running_loop()
        t_end = loop.time() + 30
        while not w.get_matched_subscriptions() and loop.time() < t_end:
            await asyncio.sleep(0.05)
        for _ in range(10):
            m = msgs.Odometry(header=msgs.Header(stamp=msgs.stamp(time.time())))
            m.twist.twist.linear.x = 0.1
            w.write(m)
            await asyncio.sleep(0.02)
        while sink.odom_received < 10 and loop.time() < t_end:
            await asyncio.sleep(0.05)
        counts = dict(daemon.inputs.counts)
    finally:
        await daemon.aclose()
    assert sink.odom_received == 10
    assert counts["odom"] == 10, counts  # fused (not future, too old, malformed or disabled)
