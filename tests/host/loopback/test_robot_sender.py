"""The loopback robot's sender (host.loopback.robot.RobotSender): what ``pump`` sends for a
world time (the emulated clock's path) and the wall-clock thread around it, against a plain
unix socket standing in for the daemon's pose socket."""

from __future__ import annotations

import json
import socket
import threading
import time

from host.loopback.config import LoopbackConfig
from host.loopback.robot import RobotConfig, RobotSender, WheelRobot
from host.loopback.world import World

T0 = 1_700_000_000.0


class Listener:
    """A unix socket that keeps every line it is sent."""

    def __init__(self, path: str) -> None:
        self.srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.srv.bind(path)
        self.srv.listen(1)
        self.buf = b""
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        conn, _ = self.srv.accept()
        with conn:
            while chunk := conn.recv(65536):
                self.buf += chunk

    def lines(self) -> list[tuple[str, dict]]:
        out = []
        for line in self.buf.decode().splitlines():
            kind, _, arg = line.partition("=")
            out.append((kind, json.loads(arg)))
        return out


def _sender(path: str, lag: float, jitter: float, world_s=lambda: 0.0) -> RobotSender:
    world = World(LoopbackConfig(nodes=3))
    rc = RobotConfig(address=path, rate_hz=50.0, lag_s=lag, jitter_s=jitter)
    return RobotSender(WheelRobot(world, rc, seed=1), world_s, T0)


def test_pump_sends_each_sample_once_after_its_lag(tmp_path):
    path = str(tmp_path / "d.sock")
    ls = Listener(path)
    s = _sender(path, lag=0.1, jitter=0.04)
    sent_at: list[tuple[float, int]] = []
    for k in range(0, 201):  # 2 s of world time in 10 ms steps, as quanta
        now = k * 0.01
        before = s.sent
        s.pump(now)
        sent_at.append((now, s.sent - before))
    s.close()
    ls.thread.join(5)
    ls.srv.close()
    got = ls.lines()
    assert len(got) == s.sent
    odom = [a for k, a in got if k == "?ODOM"]
    imu = [a for k, a in got if k == "?IMU"]
    # samples measured by 2 s - (lag + jitter) have all been sent, none twice
    stamps = sorted(round(a["time"] - T0, 6) for a in odom)
    assert stamps == sorted(set(stamps))
    assert stamps[:5] == [0.0, 0.02, 0.04, 0.06, 0.08]
    assert max(stamps) >= 2.0 - 0.14 - 0.02
    assert len(imu) >= len(odom) - 8
    assert all({"v", "w"} <= set(a) for a in odom) and all("wz" in a for a in imu)
    # jitter puts some out of order on the wire (the daemon re-runs them)
    times = [a["time"] for k, a in got if k == "?ODOM"]
    assert any(b < a for a, b in zip(times, times[1:], strict=False))
    # nothing left before its lag - jitter: by world time now, at most the samples measured
    # by now - 0.06 (an odometry and a gyro sample every 20 ms, 10 ms apart)
    total = 0
    for now, n in sent_at:
        total += n
        assert total <= max(0, int((now - 0.06) / 0.01 + 1e-9) + 1), now


def test_the_thread_sends_on_the_wall_clock(tmp_path):
    path = str(tmp_path / "d.sock")
    ls = Listener(path)
    t0 = time.monotonic()
    s = _sender(path, lag=0.0, jitter=0.0, world_s=lambda: time.monotonic() - t0)
    s.start()
    deadline = time.monotonic() + 60  # a loaded machine gets a minute
    while s.sent < 20 and time.monotonic() < deadline:
        time.sleep(0.01)
    s.stop()
    s.join(5)
    assert not s.is_alive() and s.sent >= 20
    ls.thread.join(5)
    ls.srv.close()
    kinds = [k for k, _ in ls.lines()]
    assert kinds[:2] == ["?ODOM", "?IMU"] and len(kinds) == s.sent
