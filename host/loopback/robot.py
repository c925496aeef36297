"""The loopback's robot as a differential-drive robot: wheel odometry and a gyro, sent to the
daemon over its pose socket (``?ODOM=`` / ``?IMU=``) as a real robot would.

``WheelRobot`` (no I/O) measures at a world time: the robot drives the World's path, its
heading is the direction of travel and its yaw rate the heading's rate; each wheel's speed
v ∓ ω track/2 is off by (slip · |speed| + v_sigma) · N(0, 1) (slip noise, a fraction of the
wheel's speed), the gyro reads ω + bias + gyro_sigma · N(0, 1); every draw is seeded.

``RobotSender`` (a thread of the loopback server on the wall clock; on the emulated clock the
server calls its ``pump`` after each quantum instead) samples at ``rate_hz`` of world time, holds
each sample for ``lag`` ± ``jitter`` (uniform) and writes it to the daemon's socket stamped
with its measurement time in Unix seconds (the loopback's start + world time: the clock the
daemon runs on, as a robot synced by chrony would stamp). The daemon's socket is a unix path
or HOST:PORT; the sender reconnects until the daemon is there.
"""

from __future__ import annotations

import heapq
import json
import math
import random
import select
import socket
import threading
from collections.abc import Callable
from dataclasses import dataclass

from host.loopback.world import World

__all__ = ["RobotConfig", "WheelRobot", "RobotSender"]


@dataclass(frozen=True)
class RobotConfig:
    """The wheels and the gyro of the loopback's robot, and how its messages travel."""

    address: str  # the daemon's pose socket: a unix socket path or HOST:PORT
    rate_hz: float = 50.0
    track: float = 1.0  # grid units
    slip: float = 0.02
    v_sigma: float = 0.005
    gyro_bias_dps: float = 0.5
    gyro_sigma: float = 0.005  # rad/s
    lag_s: float = 0.0
    jitter_s: float = 0.0
    wheels: bool = False  # send left/right wheel speeds (the daemon needs inputs.track)


class WheelRobot:
    """Measurements of the robot on ``world``'s path (module docstring)."""

    def __init__(self, world: World, cfg: RobotConfig, seed: int = 0) -> None:
        self.world = world
        self.cfg = cfg
        self.rng = random.Random(seed * 7919 + 15)

    def truth(self, t: float) -> tuple[float, float, float]:
        """(speed, heading, yaw rate) at world time t."""
        h = 1e-3
        _, _, vx, vy = self.world.pose(t)
        _, _, ax, ay = self.world.pose(t - h)
        _, _, bx, by = self.world.pose(t + h)
        turn = math.atan2(by, bx) - math.atan2(ay, ax)
        turn = (turn + math.pi) % (2 * math.pi) - math.pi
        return math.hypot(vx, vy), math.atan2(vy, vx), turn / (2 * h)

    def measure(self, t: float) -> tuple[dict[str, float], dict[str, float]]:
        """The ?ODOM and ?IMU arguments measured at world time t (times left for the sender)."""
        c, g = self.cfg, self.rng.gauss
        v, _, w = self.truth(t)
        half = 0.5 * c.track * w
        vl, vr = v - half, v + half
        ml = vl + (c.slip * abs(vl) + c.v_sigma) * g(0.0, 1.0)
        mr = vr + (c.slip * abs(vr) + c.v_sigma) * g(0.0, 1.0)
        if c.wheels:
            odom = {"left": ml, "right": mr}
        else:
            odom = {"v": 0.5 * (ml + mr), "w": (mr - ml) / c.track}
        imu = {"wz": w + math.radians(c.gyro_bias_dps) + c.gyro_sigma * g(0.0, 1.0)}
        return odom, imu


class RobotSender(threading.Thread):
    """Sends the robot's samples to the daemon (module docstring)."""

    def __init__(self, robot: WheelRobot, world_s: Callable[[], float], t0_unix: float,
                 poll_s: float = 0.002) -> None:
        super().__init__(name="optiloc-robot", daemon=True)
        self.robot = robot
        self.world_s = world_s  # world time now, s
        self.t0_unix = t0_unix
        self.poll_s = poll_s
        self.stop_event = threading.Event()
        self.sent = 0
        self.connects = 0
        self.errors = 0  # ERROR lines the daemon answered (inputs off, malformed...)
        self.rng = random.Random(robot.rng.random())
        self._sock: socket.socket | None = None
        self._k = 0  # next sample index (world time k / rate_hz)
        self._n = 0  # messages made (the heap's tie-break: their order)
        self._due: list[tuple[float, int, str]] = []  # (world time to send, order, line)

    def stop(self) -> None:
        self.stop_event.set()

    def _connect(self) -> socket.socket | None:
        addr = self.robot.cfg.address
        try:
            if ":" in addr and not addr.startswith("/"):
                host, _, port = addr.rpartition(":")
                s = socket.create_connection((host.strip("[]"), int(port)), timeout=1.0)
            else:
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                s.settimeout(1.0)
                s.connect(addr)
        except (OSError, ValueError):
            return None
        self.connects += 1
        return s

    def run(self) -> None:
        try:
            while not self.stop_event.wait(self.poll_s):
                self.pump(self.world_s())
        finally:
            self.close()

    def pump(self, now: float) -> None:
        """Measure every sample due by world time ``now`` (s) and send those whose lag has
        passed. The thread calls it every ``poll_s`` of wall time; on the emulated clock the
        loopback server calls it itself after each quantum (never started as a thread), so the
        robot's messages leave at exact emulated times however loaded the machine is."""
        cfg = self.robot.cfg
        period = 1.0 / cfg.rate_hz
        while self._k * period <= now:
            t = self._k * period
            odom, imu = self.robot.measure(t)
            stamp = round(self.t0_unix + t, 6)
            for kind, arg, dt in (("ODOM", odom, 0.0), ("IMU", imu, 0.5 * period)):
                arg = {"time": round(stamp + dt, 6), **arg}
                delay = cfg.lag_s + self.rng.uniform(-cfg.jitter_s, cfg.jitter_s)
                line = f"?{kind}=" + json.dumps(arg, separators=(",", ":")) + "\n"
                heapq.heappush(self._due, (t + dt + max(0.0, delay), self._n, line))
                self._n += 1
            self._k += 1
        due = self._due
        out = []
        while due and due[0][0] <= now:
            out.append(heapq.heappop(due)[2])
        if out:
            self._send("".join(out), len(out))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _send(self, text: str, count: int) -> None:
        if self._sock is None:
            self._sock = self._connect()
            if self._sock is None:
                return  # the daemon is not up yet: these samples are lost, as on a robot
        try:
            self._sock.sendall(text.encode())
            self.sent += count
            # read what the daemon says (VERSION, ERRORs), never waiting for it
            while select.select([self._sock], [], [], 0.0)[0]:
                got = self._sock.recv(65536)
                if not got:
                    raise OSError("closed")
                self.errors += got.count(b'"class":"ERROR"')
        except OSError:
            self._sock.close()
            self._sock = None
