"""Wall-clock mode: the server process behind a real pty, opened with pyserial, with the
stand-in node (so these hold whatever the firmware does)."""

from __future__ import annotations

import asyncio
import os
import time

import pytest
import serial

from host.loopback import Loopback, LoopbackConfig
from host.loopback.leakcheck import assert_nothing_left_behind

FAKE = "tests.host.loopback.fakes:echo_node"


#: A reply is waited for this long: it comes at once, but on a loaded machine a short wait
#: gave up early and the late reply was read as the answer to the next request.
REPLY_WAIT_S = 5.0
SILENCE_S = 0.3  # a node that must not answer: silence for this long (only ever passes late)


def ask(port: serial.Serial, req: bytes) -> bytes:
    port.timeout = REPLY_WAIT_S
    port.write(req)
    return port.read_until(b"\0")


def silent(port: serial.Serial, req: bytes) -> bool:
    port.timeout = SILENCE_S
    port.write(req)
    return port.read_until(b"\0") == b""


@pytest.fixture
def lb():
    with assert_nothing_left_behind(), Loopback(LoopbackConfig(node_factory=FAKE)) as lb:
        yield lb


def test_serves_a_serial_port_with_a_stable_link(lb):
    assert os.path.islink(lb.port) and os.readlink(lb.port) == lb.slave
    with serial.Serial(lb.port, 115200, timeout=1) as s:
        assert ask(s, b"1:hi\0") == b"R1:hi\0"
        assert ask(s, b"3:there\0") == b"R3:there\0"
    st = lb.stats
    assert st["frames_from_host"] == 2 and st["frames_from_nodes"] == 2
    assert st["nodes"] == {1: "up", 2: "up", 3: "up"}


def test_truth_follows_the_wall_clock(lb):
    t = time.time()
    a, b = lb.truth(t), lb.truth(t + 1.0)
    moved = ((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2) ** 0.5
    assert moved == pytest.approx(lb.cfg.speed, rel=0.05)  # 1 s along a circle of radius 1.5
    with serial.Serial(lb.port, 115200, timeout=1) as s:
        reply = ask(s, b"2:view\0")
    x, y, _, _ = lb.truth()
    ang, rng = (float(v) for v in reply[3:-1].split(b","))
    assert rng == pytest.approx((x * x + y * y) ** 0.5, abs=0.01)


def test_garbage_and_reopening_do_not_stop_it(lb):
    for _ in range(20):
        serial.Serial(lb.port, 115200, timeout=0.2).close()
    with serial.Serial(lb.port, 115200, timeout=1) as s:
        s.write(os.urandom(5000))
        s.write(b"\0")
        time.sleep(0.1)
        s.reset_input_buffer()
        assert ask(s, b"2:ok\0") == b"R2:ok\0"
    with serial.Serial(lb.port, 115200, timeout=1) as s:  # the next open is served
        assert ask(s, b"1:again\0") == b"R1:again\0"


def test_vanish_closes_the_port_and_returns_under_the_same_link(lb):
    link = lb.port
    s = serial.Serial(link, 115200, timeout=0.5)
    lb.vanish_port(0.5)
    time.sleep(0.1)
    assert not os.path.exists(link)
    with pytest.raises(serial.SerialException):
        s.write(b"1:x\0")
        s.read(1)
    s.close()
    deadline = time.monotonic() + 3
    while not os.path.exists(link) and time.monotonic() < deadline:
        time.sleep(0.05)
    with serial.Serial(link, 115200, timeout=1) as s:
        assert ask(s, b"1:back\0") == b"R1:back\0"
    assert lb.stats["faults"]["vanish"] == 1


def test_node_control_and_faults_while_running(lb):
    with serial.Serial(lb.port, 115200, timeout=0.3) as s:
        lb.kill_node(2)
        assert silent(s, b"2:a\0")
        assert lb.stats["nodes"][2] == "killed"
        lb.restore_node(2)
        assert ask(s, b"2:a\0") == b"R2:a\0"
        time.sleep(0.3)
        before = int(ask(s, b"3:ticks\0")[3:-1])
        assert before > 0
        lb.reboot_node(3)
        time.sleep(0.4)
        # node 3 counts from zero again while node 1 kept counting (no wall-clock bound: a
        # loaded machine ticks the fake nodes late, but both alike)
        after = int(ask(s, b"3:ticks\0")[3:-1])
        assert after < int(ask(s, b"1:ticks\0")[3:-1]) - before
        lb.set_faults("drop=1")
        assert silent(s, b"1:a\0")
        lb.set_faults("")
        assert ask(s, b"1:a\0") == b"R1:a\0"
        with pytest.raises(ValueError, match="unknown fault"):
            lb.set_faults("melt=1")
        with pytest.raises(ValueError, match="no node"):
            lb.kill_node(42)
    assert lb.stats["faults"]["reboot"] == 1


def test_stop_removes_everything_and_keeps_final_stats():
    with assert_nothing_left_behind():
        lb = Loopback(LoopbackConfig(node_factory=FAKE, nodes=1)).start()
        link, tmpdir = lb.port, os.path.dirname(lb.port)
        with serial.Serial(link, 115200, timeout=1) as s:
            ask(s, b"1:x\0")
        lb.stop()
        lb.stop()  # idempotent
        assert not os.path.exists(link) and not os.path.exists(tmpdir)
        assert lb.final_stats["frames_from_host"] == 1 and lb.stats["frames_from_nodes"] == 1


def test_a_chosen_link_path(tmp_path):
    link = str(tmp_path / "ttyBEACONS")
    with Loopback(LoopbackConfig(node_factory=FAKE, link=link)) as lb:
        assert lb.port == link and os.path.islink(link)
    assert not os.path.lexists(link)


async def test_async_context_manager():
    async with Loopback(LoopbackConfig(node_factory=FAKE, nodes=2)) as lb:
        import serial_asyncio_fast

        r, w = await serial_asyncio_fast.open_serial_connection(url=lb.port, baudrate=115200)
        w.write(b"2:async\0")
        assert await asyncio.wait_for(r.readuntil(b"\0"), 2) == b"R2:async\0"
        w.close()
        await asyncio.sleep(0.05)
