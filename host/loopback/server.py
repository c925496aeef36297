"""The loopback server: the engine behind a pty, in its own process, on one of two clocks.

Wall clock (the default for CPython and WebAssembly nodes): ``Server.serve()`` loops: wait
(select) for host bytes, a control command or the next thing the engine has scheduled, at most
``tick_ms``; run the nodes up to now (they catch up in world time, so each step and sample
still happens at its exact emulated time); pass host bytes to the bus and bus bytes to the host.

Emulated clock (``rp2040``, or a ``time_scale``: nodes slower than real time): the engine does
not follow the wall clock. The server advances it in quanta of ``tick_ms`` emulated time, as
fast as it can but never faster than ``time_scale`` x wall time (1.0 for rp2040: never ahead of
the wall), and after each quantum passes the bus bytes that reached the host to the pty and
publishes the engine's time in a clock file (host.emuclock, default ``LINK.clock``). Host bytes
read from the pty enter the bus at the published time (the engine's own time between quanta),
so nothing the host sends is placed before the moment the host could have seen. The daemon's
event loop runs on that clock (host.daemon.emuloop), and so does everything it times; fault
times and a vanished port's return count emulated time too. The robot's odometry and gyro
(``robot``: host.loopback.robot) leave after each quantum too, at their exact emulated send
times (on the wall clock a thread sends them), so a loaded machine makes a run slower, not
different.

Loopback (host.loopback.loopback) runs this in a child process,
``python -m host.loopback.server --control``, and talks to it over stdin/stdout JSON lines:
the first stdout line is ``{"port": LINK, "slave": PATH, "t0": UNIX_TIME_OF_WORLD_ZERO}``, then
one response per request ``{"id": N, "op": ..., ...}``; on the emulated clock the first line
also has ``"clock": PATH``. stdin closing stops the server.
"""

from __future__ import annotations

import functools
import json
import os
import select
import signal
import sys
import time
from typing import Any

from host.emuclock import ClockWriter, EmulatedClock
from host.loopback.config import LoopbackConfig
from host.loopback.engine import Engine
from host.loopback.pty import PtyPort

__all__ = ["Server", "format_stats", "make_engine"]

_IDLE_WAIT = 0.05  # s between wake-ups when nothing is scheduled


def make_engine(cfg: LoopbackConfig) -> Any:
    """The engine ``cfg`` asks for: emulated Picos (rp2040) or the firmware on CPython/WASM."""
    if cfg.rp2040:
        try:
            from host.loopback.rp2040.flashing import flashed_engine
        except ImportError as err:
            raise RuntimeError(f"rp2040 nodes are not available here ({err})") from err
        return flashed_engine(cfg)
    return Engine(cfg)


class Server:
    """Runs an engine behind a PtyPort, on the wall clock or on the published emulated clock."""

    def __init__(self, cfg: LoopbackConfig, control: bool = False) -> None:
        self.cfg = cfg
        self.engine = make_engine(cfg)
        self.port = PtyPort(cfg.link)
        self.clock: ClockWriter | None = None
        self.clock_path = (cfg.clock or self.port.link + ".clock") if cfg.emulated_clock else None
        self.control = control
        self._stop = False
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._reopen_at: float | None = None
        self._ctl_buf = b""
        hooks = getattr(self.engine, "on_vanish", None)  # engines without faults have none
        if hooks is not None:
            hooks.append(self._vanish)
        self.t0_mono = 0.0
        self.t0_unix = 0.0
        self.max_lag_us = 0
        self._warned = False
        self.robot: Any = None  # host.loopback.robot.RobotSender when cfg.robot is set

    def _start_robot(self) -> None:
        """The robot's odometry and gyro to the daemon's socket (host.loopback.robot)."""
        cfg = self.cfg
        if not cfg.robot:
            return
        from host.loopback.robot import RobotConfig, RobotSender, WheelRobot

        rc = RobotConfig(address=cfg.robot, rate_hz=cfg.robot_rate_hz, track=cfg.robot_track,
                         slip=cfg.robot_slip, gyro_bias_dps=cfg.robot_bias_dps,
                         lag_s=cfg.robot_lag_ms / 1e3, jitter_s=cfg.robot_jitter_ms / 1e3,
                         wheels=cfg.robot_wheels)
        robot = WheelRobot(self.engine.world, rc, cfg.seed)
        self.robot = RobotSender(robot, lambda: self.now_us() * 1e-6, self.t0_unix)
        if self.clock is None:
            self.robot.start()  # on the wall clock: a thread; else _serve_emulated pumps it

    # ----- lifecycle
    def stop(self, *_: Any) -> None:
        self._stop = True
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    def _vanish(self, seconds: float) -> None:
        self.port.close()
        self._reopen_at = self.engine.t + seconds * 1e6  # world µs, on either clock

    def now_us(self) -> int:
        """World µs now: the wall clock's, or the engine's own on the emulated clock."""
        if self.clock is not None:
            return self.engine.t
        return int((time.monotonic() - self.t0_mono) * 1e6)

    def _reopen_due(self) -> None:
        if self._reopen_at is not None and self.engine.t >= self._reopen_at:
            self._reopen_at = None
            self.port.open()

    def serve(self, ready: Any = None) -> dict:
        """Serve until stop(); returns the final stats. ``ready(server)`` runs once the pty is
        up (the CLI prints the link there)."""
        self.port.open()
        self.t0_mono = time.monotonic()
        self.t0_unix = time.time() - (time.monotonic() - self.t0_mono)
        try:
            if self.clock_path is not None:
                self.clock = ClockWriter(self.clock_path, self.t0_unix)
                self.clock.publish(self.engine.t)
            if ready is not None:
                ready(self)
            self._start_robot()
            if self.clock is not None:
                self._serve_emulated()
            else:
                self._serve_wall()
        finally:
            if self.robot is not None:
                self.robot.stop()
                if self.robot.is_alive():
                    self.robot.join(2.0)
                self.robot.close()
            stats = self.stats()
            if self.clock is not None:
                self.clock.close()
            self.engine.close()
            self.port.destroy()
            os.close(self._wake_r)
            os.close(self._wake_w)
        return stats

    def _fds(self) -> list[int]:
        fds = [self._wake_r]
        if self.port.master is not None:
            fds.append(self.port.master)
        if self.control:
            fds.append(0)
        return fds

    def _handle_ready(self, r: list[int]) -> None:
        if self._wake_r in r:
            try:
                os.read(self._wake_r, 64)
            except BlockingIOError:
                pass
        if self.control and 0 in r:
            self._control_input()

    def _serve_emulated(self) -> None:
        """Advance in quanta of tick_ms emulated time, at most ``scale`` x wall time, and at
        that rate at most also after a stall (no catching up)."""
        eng = self.engine
        clock = self.clock
        assert clock is not None
        q = max(1, int(round(self.cfg.tick_ms * 1000)))
        scale = self.cfg.scale
        wall0 = time.monotonic()
        lead = self._leader()
        while not self._stop:
            if lead is not None:  # never ahead of the leader's clock
                allowed = lead.now_us() if not lead.stopped else eng.t + q
            else:
                allowed = int(scale * (time.monotonic() - wall0) * 1e6)
                if allowed > eng.t + 2 * q:
                    # behind (the process was stopped, or the machine is slower than the
                    # scale): time lost is lost, not caught up in a burst faster than the
                    # scale, which would leave a daemon on this clock less wall time per
                    # emulated second than the scale promises
                    wall0 = time.monotonic() - (eng.t + q) / (scale * 1e6)
                    allowed = eng.t + q
            target = eng.t + q
            wait = 0.0 if allowed >= target else (target - allowed) * 1e-6 / scale
            r, _, _ = select.select(self._fds(), [], [], wait)
            if self.port.master is not None and self.port.master in r:
                data = self.port.read()
                if data:
                    eng.host_write(data)  # at the published time: the host saw no later one
            self._handle_ready(r)
            if self._stop:
                break
            if lead is not None:
                go = lead.now_us() >= target or lead.stopped
            else:
                go = int(scale * (time.monotonic() - wall0) * 1e6) >= target
            if go:
                eng.advance_to(target)
                out = eng.take_host_bytes()
                # the time and the bytes that arrived by then together (written while the
                # clock is): a host that read them before the clock moved would stamp them
                # (and count its guard time after the reply, SPEC 1.1) up to a quantum
                # before they were on the line, and one that saw the new time first would
                # run a timer due then (a reply's timeout) before the reply was there
                clock.publish(eng.t, functools.partial(self.port.write, out) if out else None)
                if self.robot is not None:
                    # the robot's messages due by now, after the time (the daemon refuses
                    # an input stamped ahead of its clock)
                    self.robot.pump(eng.t * 1e-6)
                self._reopen_due()

    def _leader(self) -> EmulatedClock | None:
        """``follow``: the leader's clock, read from its mapping only (its wake-up FIFO is the
        daemon's: a second reader would take the daemon's wake-ups)."""
        if self.cfg.follow is None:
            return None
        lead = EmulatedClock(self.cfg.follow)
        if lead.wake_fd is not None:
            os.close(lead.wake_fd)
            lead.wake_fd = None
        return lead

    def _serve_wall(self) -> None:
        tick = self.cfg.tick_ms * 1e-3
        eng = self.engine
        while not self._stop:
            now = self.now_us()
            # deliveries to the host on time; node work in batches of at least a tick
            # (the nodes catch up in world time, so batching changes no result)
            timeout = _IDLE_WAIT
            io = eng.next_io()
            if io is not None:
                timeout = min(timeout, max((io - now) * 1e-6, 0.0))
            due = eng.group.next_due()
            if due is not None:
                timeout = min(timeout, max((due - now) * 1e-6, tick))
            if self._reopen_at is not None:
                timeout = min(timeout, max((self._reopen_at - now) * 1e-6, 0.0))
            r, _, _ = select.select(self._fds(), [], [], timeout)
            eng.advance_to(self.now_us())
            self._check_lag()
            if self.port.master is not None and self.port.master in r:
                data = self.port.read()
                if data:
                    eng.host_write(data)
            out = eng.take_host_bytes()
            if out:
                self.port.write(out)
            self._handle_ready(r)
            self._reopen_due()

    def _check_lag(self) -> None:
        """Node emulation slower than real time shows as lag; say so once, keep the worst."""
        lag = self.now_us() - self.engine.t
        if lag > self.max_lag_us:
            self.max_lag_us = lag
            if lag > 100_000 and not self._warned:
                self._warned = True
                print(f"host-loopback: the node emulation runs {lag / 1e3:.0f} ms behind the "
                      "wall clock (too slow for real time on this machine)", file=sys.stderr)

    def stats(self) -> dict:
        s = self.engine.stats
        s["max_lag_ms"] = round(self.max_lag_us / 1e3, 3)
        if self.clock is not None:
            s["clock"] = self.clock_path
            s["time_scale"] = self.cfg.scale
            s["rate"] = round(self.clock.rate, 4)  # emulated s per wall s, last second
        if self.robot is not None:
            s["robot_sent"] = self.robot.sent
            s["robot_errors"] = self.robot.errors
        s["overflow"] = self.port.overflow
        s["port"] = self.port.link
        s["slave"] = self.port.slave_path
        return s

    # ----- control channel (stdin/stdout JSON lines)
    def _control_input(self) -> None:
        try:
            chunk = os.read(0, 65536)
        except BlockingIOError:
            return
        if not chunk:
            self._stop = True  # the parent went away
            return
        self._ctl_buf += chunk
        while b"\n" in self._ctl_buf:
            line, self._ctl_buf = self._ctl_buf.split(b"\n", 1)
            if line.strip():
                self._reply(self._handle(line))

    def _handle(self, line: bytes) -> dict:
        try:
            req = json.loads(line)
            op = req["op"]
        except (ValueError, KeyError, TypeError):
            return {"ok": False, "error": "bad control request"}
        rid = req.get("id")
        eng = self.engine
        try:
            result: Any = None
            if op == "stats":
                result = self.stats()
            elif op == "set_faults":
                eng.set_faults(str(req["spec"]))
            elif op == "kill":
                eng.kill_node(int(req["addr"]))
            elif op == "restore":
                eng.restore_node(int(req["addr"]))
            elif op == "reboot":
                eng.reboot_node(int(req["addr"]))
            elif op == "vanish":
                eng._vanish(float(req["seconds"]))
            elif op == "stop":
                self._stop = True
            else:
                raise ValueError(f"unknown op {op!r}")
        except AttributeError:  # e.g. rp2040 nodes: no fault injection
            return {"id": rid, "ok": False,
                    "error": f"{op}: not supported by {type(eng).__name__}"}
        except (ValueError, KeyError, TypeError) as err:
            return {"id": rid, "ok": False, "error": str(err)}
        return {"id": rid, "ok": True, "result": result}

    def _reply(self, msg: dict) -> None:
        sys.stdout.write(json.dumps(msg, default=str) + "\n")
        sys.stdout.flush()


def format_stats(s: dict) -> str:
    """The exit summary: traffic, collisions and each fault injected."""
    faults = s.get("faults") or {}
    fl = ", ".join(f"{k} {v}" for k, v in sorted(faults.items())) or "none"
    return (
        f"loopback: {s['time']:.1f} s, frames host->nodes {s['frames_from_host']}, "
        f"nodes->host {s['frames_from_nodes']}, collisions {s['collisions']} "
        f"(with host {s['host_collisions']}), out-of-turn replies {s['out_of_turn']}; "
        f"faults injected: {fl}"
    )


def _control_main() -> int:
    """Child-process entry: config JSON on argv, control on stdin/stdout."""
    cfg = LoopbackConfig.from_dict(json.loads(sys.argv[2]))
    try:
        srv = Server(cfg, control=True)
    except (OSError, RuntimeError) as err:  # e.g. no rp2040 image: one line for the parent
        sys.stdout.write(json.dumps({"error": str(err)}) + "\n")
        sys.stdout.flush()
        return 1
    signal.signal(signal.SIGTERM, srv.stop)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides (Ctrl-C hits the group)
    os.set_blocking(0, False)

    def ready(s: Server) -> None:
        first = {"port": s.port.link, "slave": s.port.slave_path, "t0": s.t0_unix,
                 "pid": os.getpid()}
        if s.clock_path is not None:
            first["clock"] = s.clock_path
        s._reply(first)

    stats = srv.serve(ready)
    srv._reply({"id": None, "final": stats})
    return 0


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "--control":
        sys.exit(_control_main())
    print("usage: python -m host.loopback.server --control CONFIG_JSON (use host-loopback)",
          file=sys.stderr)
    sys.exit(2)
