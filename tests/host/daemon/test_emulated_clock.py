"""The published emulated clock (host.emuclock) and the event loop that runs on it
(host.daemon.emuloop): time comes from the file, timers fire on emulated time, waits sleep
(no spinning) and wake when the writer's time reaches them."""

from __future__ import annotations

import asyncio
import os
import threading
import time

import pytest

from host.daemon.clock import HostClock
from host.daemon.emuloop import EmulatedClockLoop
from host.emuclock import ClockError, ClockWriter, EmulatedClock, wake_path

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def writer(tmp_path):
    w = ClockWriter(str(tmp_path / "bus.clock"), t0_unix=1_700_000_000.0)
    yield w
    w.close()


def test_reader_sees_what_the_writer_publishes(writer):
    r = EmulatedClock(writer.path)
    try:
        assert r.now_us() == 0
        assert r.t0_unix == 1_700_000_000.0
        assert r.pid == os.getpid()
        writer.publish(1_234_567)
        assert r.now_us() == 1_234_567
        assert r.seconds() == pytest.approx(1.234567)
        assert not r.stopped
    finally:
        r.close()


def test_a_reader_sees_the_new_time_only_once_what_runs_with_it_is_done(writer):
    """publish(t, during): the loopback writes the bytes due by t in ``during``; a reader
    (another process: here a thread) gets t only after them, never the old time once it is
    gone nor t before the bytes are there, and its deadline wake-up comes after them too."""
    r = EmulatedClock(writer.path)
    got: list[int] = []
    try:
        writer.publish(1000)
        r.request_wake(2000)

        def during() -> None:
            th = threading.Thread(target=lambda: got.append(r.now_us()))
            th.start()
            th.join(0.2)  # the reader waits: the clock is being written
            got.append(-1 if th.is_alive() else -2)
            assert writer.wakeups == 0  # no wake-up before the bytes
            during.th = th  # type: ignore[attr-defined]

        writer.publish(2000, during)
        during.th.join(5)  # type: ignore[attr-defined]
        assert got == [-1, 2000]
        assert writer.wakeups == 1
    finally:
        r.close()


def test_the_writer_pokes_the_fifo_once_the_deadline_is_reached(writer):
    r = EmulatedClock(writer.path)
    try:
        assert r.wake_fd is not None
        r.request_wake(5000)
        writer.publish(4999)
        assert writer.wakeups == 0
        writer.publish(5000)
        assert writer.wakeups == 1
        writer.publish(6000)  # the same deadline is signalled once
        assert writer.wakeups == 1
        assert os.read(r.wake_fd, 16) == b"\0"
        r.request_wake(-1)
        writer.publish(10_000)
        assert writer.wakeups == 1
    finally:
        r.close()


def test_a_stopped_clock_runs_on_with_the_wall_clock(tmp_path):
    w = ClockWriter(str(tmp_path / "c"), t0_unix=0.0)
    w.publish(2_000_000)
    r = EmulatedClock(w.path)
    try:
        w.close()
        assert not os.path.exists(w.path) and not os.path.exists(wake_path(w.path))
        assert r.stopped
        t1 = r.now_us()
        time.sleep(0.02)
        assert t1 >= 2_000_000 and r.now_us() > t1  # the mapping outlives the file
    finally:
        r.close()


def test_a_missing_or_foreign_file_is_one_clear_error(tmp_path):
    with pytest.raises(ClockError, match="No such file"):
        EmulatedClock(str(tmp_path / "nope"))
    bad = tmp_path / "bad"
    bad.write_bytes(b"x" * 64)
    with pytest.raises(ClockError, match="not a clock file"):
        EmulatedClock(str(bad))
    bad.write_bytes(b"short")
    with pytest.raises(ClockError, match="not a clock file"):
        EmulatedClock(str(bad))


def _publish_in_steps(w: ClockWriter, stop: threading.Event, step_us: int, wall_s: float,
                      until_us: int) -> None:
    t = 0
    while not stop.is_set() and t < until_us:
        time.sleep(wall_s)
        t += step_us
        w.publish(t)


def test_timers_fire_on_emulated_time_and_waits_do_not_spin(writer):
    """Emulated time at 0.2x (1 ms every 5 ms): a 0.2 s sleep takes ~1 s wall, and the loop
    wakes for it about once (the FIFO), not thousands of times."""
    loop = EmulatedClockLoop(EmulatedClock(writer.path))
    stop = threading.Event()
    th = threading.Thread(target=_publish_in_steps, args=(writer, stop, 1000, 0.005, 10**7))

    async def main() -> tuple[float, float, float]:
        t0 = loop.time()
        w0 = time.monotonic()
        await asyncio.sleep(0.2)
        return t0, loop.time(), time.monotonic() - w0

    th.start()
    try:
        with asyncio.Runner(loop_factory=lambda: loop) as runner:
            t0, t1, wall = runner.run(main())
            sel = loop._selector
    finally:
        stop.set()
        th.join()
    assert t0 < 0.01
    assert t1 >= 0.2  # the sleep ended on emulated time, not before
    assert wall >= 0.99  # 200 publishes, each after >= 5 ms: the sleep followed the clock
    assert sel.wakes >= 1
    # ~1 s of wall time: a wait converted 1:1 would have woken geometrically often, polling
    # the clock would have woken every publish (~200 times); this sleeps between wake-ups
    assert sel.waits <= 2 + int(wall / 0.25) + 2


def test_host_clock_on_the_emulated_loop_is_epoch_plus_emulated_seconds(writer):
    writer.publish(3_000_000)
    loop = EmulatedClockLoop(EmulatedClock(writer.path))

    async def main() -> tuple[float, float]:
        c = HostClock()
        a = c.now()
        writer.publish(3_500_000)
        return a, c.now()

    with asyncio.Runner(loop_factory=lambda: loop) as runner:
        a, b = runner.run(main())
    assert a == pytest.approx(1_700_000_003.0)
    assert b - a == pytest.approx(0.5)
