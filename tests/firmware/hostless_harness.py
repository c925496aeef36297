"""Test support: firmware/hostless.py's Master on CPython as the host side of a loopback engine
(the CPython loopback's SimBoard nodes, in virtual time), and the hostless config a flash would
write, computed from float geometry the way ``python -m firmware.flash --hostless`` does.

    eng, master, out = cpython_run(seconds=4.0)      # nodes + master, virtual µs
    poses = parse_poses(out.getvalue())
"""

from __future__ import annotations

import io
import json
import math
from typing import Any

from protocol.ticks import TICKS_MASK


class HostSideBoard:
    """What Master needs of a board (uart.any/readinto, send, ticks_us, byte_us), on the
    host side of a loopback engine: bytes the engine delivers to the host are the UART's
    input, ``send`` is ``host_write`` (the engine keeps the line's timing)."""

    def __init__(self, eng: Any) -> None:
        self.eng = eng
        self.rx = bytearray()
        self.byte_us = int(math.ceil(eng.byte_us)) if eng.byte_us else 1
        self.uart = self
        self.sent = 0
        self.wire: list[tuple[float, str, bytes]] = []  # (s, "tx"/"rx", bytes), as recorded

    def any(self) -> int:
        got = self.eng.take_host_bytes()
        if got:
            self.wire.append((self.eng.t / 1e6, "rx", got))
            self.rx += got
        return len(self.rx)

    def readinto(self, buf: bytearray, n: int) -> int:
        n = min(n, len(self.rx), len(buf))
        buf[:n] = self.rx[:n]
        del self.rx[:n]
        return n

    def send(self, buf: Any) -> None:
        self.sent += 1
        self.wire.append((self.eng.t / 1e6, "tx", bytes(buf)))
        self.eng.host_write(bytes(buf))

    def ticks_us(self) -> int:
        return self.eng.t & TICKS_MASK


def hostless_config(beacons: list[tuple[float, float]], nodes: list[int],
                    r: list[list[float]], headings_deg: list[float] | None = None,
                    q: float = 0.02, v0_std: float = 0.5, **extra: Any) -> dict:
    """The HOSTLESS dict (ints) for these beacons, R_c (gu²) and q (gu²/s³)."""
    from firmware.flash import hostless_settings

    return hostless_settings(nodes, beacons, headings_deg or [0.0] * len(nodes), r, q,
                             v0_std, **extra)


def fixed_r(beacons: list[tuple[float, float]], sigma_deg: float) -> list[list[float]]:
    """The daemon's R_c for mins-fixed: the seed's calibration formula at bearing noise
    sigma_deg (make_estimator's own, default calibration points)."""
    import numpy as np

    from host.estimator import make_estimator

    b = np.array(beacons, dtype=float)
    est = make_estimator("mins-fixed", b, np.full(len(b), math.radians(sigma_deg)))
    return np.asarray(est.r_fixed[0]).tolist()


def parse_poses(text: str, broken: list[str] | None = None) -> list[dict]:
    """The POSE objects of a master's output (other lines skipped). With ``broken`` a list,
    a line that is not JSON is put there instead of raising (the emulated Pico's USB CDC
    output can lose bytes when the emulator's host side reads late; and a run stops
    mid-line); without it, such a line raises."""
    out = []
    for line in text.splitlines():
        if line.startswith("{"):
            try:
                obj = json.loads(line)
            except ValueError:
                if broken is None:
                    raise
                broken.append(line)
                continue
            if obj.get("class") == "POSE":
                out.append(obj)
    return out


def cpython_run(seconds: float = 4.0, seed: int = 3, baud: int = 230400, step_us: int = 100,
                sigma_deg: float = 0.02, faults: str = "",
                **cfg_kw: Any) -> tuple[Any, Any, io.StringIO]:
    """Three SimBoard nodes (the CPython loopback) and a Master on the host side, run for
    ``seconds`` of virtual time; (engine, master, its output)."""
    from firmware.hostless import Master
    from host.loopback.config import LoopbackConfig
    from host.loopback.engine import Engine

    cfg = LoopbackConfig(nodes=3, virtual_time=True, seed=seed, baud=baud, faults=faults)
    eng = Engine(cfg)
    beacons = [tuple(map(float, b)) for b in eng.world.beacons]
    r = fixed_r(beacons, sigma_deg)
    hl = hostless_config(beacons, list(cfg.addresses or [1, 2, 3]), r, **cfg_kw)
    board = HostSideBoard(eng)
    out = io.StringIO()
    m = Master(board, hl, out=out)
    m.hello()
    end = int(seconds * 1e6)
    while eng.t < end:
        m.poll(eng.t)
        eng.advance_to(eng.t + step_us)
    return eng, m, out


class RecordingBoard(HostSideBoard):
    """HostSideBoard that keeps, per poll step, the bytes the master read and the frames it
    sent: a transcript to replay on MicroPython (tests/mp/hostless_mp.py)."""

    def __init__(self, eng: Any) -> None:
        super().__init__(eng)
        self.step = 0
        self.rx_log: dict[int, bytes] = {}
        self.tx_log: list[tuple[int, bytes]] = []

    def readinto(self, buf: bytearray, n: int) -> int:
        k = super().readinto(buf, n)
        if k:
            self.rx_log[self.step] = self.rx_log.get(self.step, b"") + bytes(buf[:k])
        return k

    def send(self, buf: Any) -> None:
        self.tx_log.append((self.step, bytes(buf)))
        super().send(buf)


def transcript(seconds: float = 3.0, seed: int = 3, step_us: int = 100) -> dict:
    """A CPython master run as a replayable transcript: its config, the bytes it read at
    each step, the frames it sent and every line it wrote except STATS (whose cost and heap
    figures are the interpreter's)."""
    from firmware.hostless import Master
    from host.loopback.config import LoopbackConfig
    from host.loopback.engine import Engine

    cfg = LoopbackConfig(nodes=3, virtual_time=True, seed=seed, baud=230400)
    eng = Engine(cfg)
    beacons = [tuple(map(float, b)) for b in eng.world.beacons]
    hl = hostless_config(beacons, [1, 2, 3], fixed_r(beacons, 0.02))
    board = RecordingBoard(eng)
    out = io.StringIO()
    m = Master(board, hl, out=out)
    m.hello()
    steps = int(seconds * 1e6) // step_us
    for k in range(steps):
        board.step = k
        m.poll(eng.t)
        eng.advance_to(eng.t + step_us)
    lines = [x for x in out.getvalue().splitlines() if '"class":"STATS"' not in x]
    return {"cfg": hl, "step_us": step_us, "steps": steps, "byte_us": board.byte_us,
            "rx": {k: v.hex() for k, v in board.rx_log.items()},
            "tx": [(k, v.hex()) for k, v in board.tx_log], "lines": lines}


def frames_on_the_bus(bus: list[tuple[float, int]], byte_us: float
                      ) -> list[tuple[float, str, bytes]]:
    """Bytes heard on the bus (time each byte's stop bit ended, µs; value) -> frames as the
    daemon's recorder keeps them: (s, "tx", frame) for the master's requests (src 0x00) at
    their first start bit, (s, "rx", frame) for replies at their last stop bit."""
    from protocol.frames import FrameDecoder

    out: list[tuple[float, str, bytes]] = []
    cur = bytearray()
    t_first = 0.0
    for t, b in bus:
        if not cur:
            t_first = t - byte_us
        cur.append(b)
        if b == 0:
            frames = FrameDecoder().feed(bytes(cur))
            if frames:
                f = frames[0]
                if f.src == 0:
                    out.append((t_first / 1e6, "tx", bytes(cur)))
                else:
                    out.append((t / 1e6, "rx", bytes(cur)))
            cur = bytearray()
    return out


def daemon_replay(frames: list[tuple[float, str, bytes]], beacons: list[tuple[float, float]],
                  r: list[list[float]], method: str, byte_time_s: float,
                  q: float = 0.02) -> list[Any]:
    """The host daemon's bus core and fusion (what ``host-daemon --replay`` drives) on the
    frames a hostless master exchanged: its poses (host time = the frames' time)."""
    from dataclasses import replace

    from host.daemon.buscore import Bearing, BusCore
    from host.daemon.config import load_config
    from host.daemon.fusion import Fusion
    from host.daemon.sinks import Sink
    from host.record.replay import ReplayClock
    from protocol import messages as m

    cfg = load_config(None, {"estimator.method": method, "log_level": "error",
                             "server.listen": "127.0.0.1:0", "server.unix": ""})
    cfg = replace(cfg, beacons=tuple(replace(b, position=tuple(p))
                                     for b, p in zip(cfg.beacons, beacons, strict=True)),
                  estimator=replace(cfg.estimator, R=(tuple(r[0]), tuple(r[1])), q=q))

    class Keep(Sink):
        def __init__(self) -> None:
            self.poses: list[Any] = []

        def pose(self, pose: Any) -> None:
            self.poses.append(pose)

    clock = ReplayClock(frames[0][0] if frames else 0.0)
    core = BusCore(cfg.beacons, clock, byte_time_s)
    sink = Keep()
    fusion = Fusion(cfg, sink, now=clock.now)
    from protocol.frames import FrameDecoder

    dec = FrameDecoder()
    for t, d, data in frames:
        clock.t = t
        if d == "tx":
            for f in dec.feed(data):
                if f.dst in core.tracks:
                    core.matcher.settle()
                    core.matcher.expect(f.dst, f.seq, f.kind, t, len(data))
            continue
        reply = core.matcher.feed(data, t)
        if reply is None:
            continue
        if reply.frame.kind == m.BEARING and reply.kind == m.GET_BEARING:
            b = core.bearing(reply)
            if isinstance(b, Bearing):
                fusion.bearing(b)
        elif reply.frame.kind == m.PONG:
            core.pong(reply.frame.src, reply.frame.payload)
    return [p for p in sink.poses if not p.reissue]
