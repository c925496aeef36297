"""The daemon's ``--replay`` source: recorded bus bytes through the daemon's own bus core.

No serial port: a ``ReplaySource`` walks a recording's ``/bus/frames`` in file order through a
``host.daemon.buscore.BusCore`` it builds itself, the same object the live bus master drives,
through the same public methods: each recorded request (tx) is ``matcher.expect``-ed as the one
in flight (a POLL, protocol v2: ``expect_poll`` with the slots it names); each recorded rx
chunk goes to ``matcher.feed_all`` (decoder, echo and address filtering, reply matching); a
BEARING reply to GET_BEARING (or BEARING2 in a POLL's slot) goes to ``core.bearing`` (clock map,
timestamp checks, repeat and quality filtering, heading offset) and the Bearing to the daemon's
glue (fusion -> sinks -> pose server) exactly as live; a PONG to ``core.pong`` (the reboot rule).
Time comes from the recording: ``ReplayClock`` maps the recorded host times to themselves, so
the same file gives the same doubles every time. ``speed=1`` paces messages at their recorded
spacing; ``speed=None`` ("max") runs flat out, yielding to the event loop so clients are still
served.
"""

from __future__ import annotations

import asyncio
import base64
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from host.daemon.buscore import Bearing, BusCore, Reply, reported_state
from host.record import schemas as S
from host.record.check import robot_input
from host.record.reader import Recording, RecordingError
from protocol import messages as m
from protocol.frames import FrameDecoder

log = logging.getLogger(__name__)

YIELD_EVERY = 64  # messages between event-loop yields at max speed


class ReplayClock:
    """The daemon's clock during a replay: host time is the recording's time."""

    def __init__(self, t0: float = 0.0) -> None:
        self.t = t0

    def now(self) -> float:
        return self.t

    def mono(self) -> float:
        return self.t  # the replay's "monotonic" times are the recorded host times

    def from_mono(self, mono: float) -> float:
        return mono


@dataclass
class ReplayStats:
    messages: int = 0
    tx: int = 0
    rx: int = 0
    replies: int = 0
    bearings: int = 0
    reboots: int = 0
    bad_frames: int = 0  # frames the decoder rejected (CRC, truncation, garbage)
    inputs: int = 0  # robot odometry / gyro samples fed
    wall_s: float = 0.0


def parse_speed(text: str) -> float | None:
    """``--speed``: a positive factor (1 = as recorded) or ``max``; ValueError otherwise."""
    if text.strip().lower() == "max":
        return None
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"--speed {text!r}: a positive number (1 = as recorded) or max") from None
    if not v > 0 or v == float("inf"):
        raise ValueError(f"--speed {text!r}: a positive number (1 = as recorded) or max")
    return v


class ReplaySource:
    """Feeds one recording through a bus core of its own; see the module docstring."""

    def __init__(self, recording: Recording, *, speed: float | None = 1.0) -> None:
        self.rec = recording
        self.speed = speed
        self.clock = ReplayClock(recording.time_range()[0])
        self.byte_time_s = float(recording.session.get("byte_time_s", 0.0) or 0.0)
        self.stats = ReplayStats()
        self.core: BusCore | None = None
        self._on_bearing: Callable[[Bearing], Any] = lambda b: None
        self._on_input: Callable[[Any], Any] = lambda i: None
        self._on_cycle: Callable[[bool], Any] | None = None
        self._on_lost: Callable[[int], Any] | None = None
        self._states: dict[int, Any] = {}  # node address -> the state it last reported
        self._in_cycle = False  # a POLL is under way (said to on_cycle)
        self._cycle_left = 0  # replies it still owes
        self._cycle_done = False  # its last reply is in: over once the chunk is taken
        self._sink: Any = None
        self._tx_decoder = FrameDecoder()
        if not recording.topic(S.T_FRAMES):
            raise RecordingError(f"{recording.path}: no bus frames recorded: nothing to replay")

    def bind(self, beacons: Iterable[Any], on_bearing: Callable[[Bearing], Any],
             sink: Any, on_input: Callable[[Any], Any] | None = None,
             on_cycle: Callable[[bool], Any] | None = None,
             on_lost: Callable[[int], Any] | None = None) -> BusCore:
        """Build the bus core for ``beacons`` (the recorded config's); bearings go to
        ``on_bearing``, the raw frames to ``sink.wire`` as live, recorded odometry / gyro
        samples (host.daemon.inputs Odometry / GyroRate) to ``on_input``, a POLL's beginning
        and end to ``on_cycle`` (Fusion.cycle) as the live bus master says them: the POLL's
        last reply in (or its last slot's), else the next request; a tracking node's
        bearing reply saying it no longer tracks to ``on_lost`` (Fusion.lost), as live.
        Returns the core."""
        self.core = BusCore(beacons, self.clock, self.byte_time_s)
        self._on_bearing = on_bearing
        self._on_cycle = on_cycle
        self._on_lost = on_lost
        if on_input is not None:
            self._on_input = on_input
        self._sink = sink
        return self.core

    def nodes_info(self) -> list[dict[str, Any]]:
        """Node health as the core knows it (for ``?NODES;`` while replaying)."""
        if self.core is None:
            return []
        return self.core.nodes_info(self.clock.t)

    def bus_info(self) -> dict[str, Any]:
        d = {} if self.core is None else self.core.matcher.stats()
        d.update({"url": f"replay:{self.rec.path}", "replay": True})
        return d

    # ------------------------------------------------------------------ feeding
    def _tx(self, t: float, data: bytes) -> None:
        assert self.core is not None
        for f in self._tx_decoder.feed(data):
            self._cycle_over()  # any request: the POLL before it is over (it timed out)
            if f.kind == m.POLL and isinstance(f.payload, list):  # protocol v2: its slots
                p = f.payload
                if self._on_cycle is not None:
                    self._on_cycle(True)
                    self._in_cycle = True
                    self._cycle_left = max(1, len(p) - m.P_ADDRS) * max(1, p[m.P_ROUNDS])
                self.core.matcher.settle()
                self.core.matcher.expect_poll(p[m.P_ADDRS:], f.seq, t, len(data),
                                              p[m.P_FIRST] * 1e-6, p[m.P_SLOT] * 1e-6,
                                              p[m.P_ROUNDS], p[m.P_LATE] * 1e-6)
                continue
            if f.dst == m.ADDR_BROADCAST or f.dst not in self.core.tracks:
                continue
            self.core.matcher.settle()  # a new request: the one before is over
            self.core.matcher.expect(f.dst, f.seq, f.kind, t, len(data))
        self._sink.wire(t, "tx", data)

    def _rx(self, t: float, data: bytes) -> None:
        assert self.core is not None
        for reply in self.core.matcher.feed_all(data, t):
            self._reply(reply)
        if self._cycle_done:
            # as live: the bus master's POLL ends when its coroutine resumes, after every
            # reply of the chunk that completed it has been taken
            self._cycle_done = False
            self._cycle_over()

    def _reply(self, reply: Reply) -> None:
        """A matched reply, processed as the live master would."""
        assert self.core is not None
        self.stats.replies += 1
        frame = reply.frame
        if (frame.kind == m.BEARING and reply.kind == m.GET_BEARING) or (
                frame.kind == m.BEARING2 and reply.kind == m.POLL):
            # the state the node reports, as BusMaster._bearing keeps it: leaving TRACKING
            # voids its last bearing (Fusion.lost) before this reply is taken
            prev = self._states.get(frame.src)
            now = self._states[frame.src] = reported_state(frame.payload, prev)
            if prev == m.ST_TRACKING and now != m.ST_TRACKING and self._on_lost is not None:
                self._on_lost(self.core.tracks[frame.src].index)
            b = self.core.bearing(reply)
            if isinstance(b, Bearing):
                self.stats.bearings += 1
                self._on_bearing(b)
        elif frame.kind == m.PONG and self.core.pong(frame.src, frame.payload):
            self.stats.reboots += 1
        elif frame.kind == m.STATUS_REPLY and reply.kind == m.STATUS:  # BusMaster._status
            p = frame.payload
            self._states[frame.src] = p.get(m.F_STATE) if isinstance(p, dict) else None
        elif frame.kind == m.SCAN_ACK and reply.kind == m.SCAN:  # BusMaster._advance_init
            self._states[frame.src] = m.ST_SCANNING
        if reply.kind == m.POLL and self._in_cycle:  # BusMaster._cycle_reply: any reply
            self._cycle_left -= 1
            if self._cycle_left <= 0 or self.core.matcher.poll_over():
                self._cycle_done = True

    def _cycle_over(self) -> None:
        self._cycle_done = False
        if self._in_cycle and self._on_cycle is not None:
            self._in_cycle = False
            self._on_cycle(False)

    async def run(self) -> ReplayStats:
        """Feed every recorded frame; returns when the recording is exhausted."""
        if self.core is None:
            raise RuntimeError("bind() first")
        wanted = (S.T_FRAMES, S.T_ODOM, S.T_IMU)
        frames = [m for m in self.rec.messages if m.topic in wanted]
        loop = asyncio.get_running_loop()
        wall0 = loop.time()
        t_first = self.rec.topic(S.T_FRAMES)[0].data["t"]
        for k, msg in enumerate(frames):
            d = msg.data
            if msg.topic != S.T_FRAMES:  # the robot's inputs, in the order the glue took them
                inp = robot_input(msg.topic, d)
                self.stats.inputs += 1
                self._on_input(inp)
                continue
            t = float(d["t"])
            if self.speed is not None:
                due = wall0 + (t - t_first) / self.speed
                delay = due - loop.time()
                if delay > 0:
                    await asyncio.sleep(delay)
            elif k % YIELD_EVERY == 0:
                await asyncio.sleep(0)
            self.clock.t = t
            try:
                data = base64.b64decode(d["data"], validate=True)
            except (ValueError, TypeError) as err:
                raise RecordingError(f"{self.rec.path}: corrupted: frame {k} is not base64"
                                     ) from err
            if d.get("dir") == "tx":
                self.stats.tx += 1
                self._tx(t, data)
            else:
                self.stats.rx += 1
                self._rx(t, data)
            self.stats.messages += 1
        self._cycle_over()
        self.stats.wall_s = loop.time() - wall0
        self.stats.bad_frames = self.core.matcher.bad_frames()
        return self.stats


async def replay_poses(recording: Recording, *, speed: float | None = None,
                       sinks: list[Any] | None = None) -> tuple[list[Any], ReplayStats]:
    """Replay through a fresh glue (no server): the poses it publishes, and the stats."""
    from host.daemon.fusion import Fusion
    from host.daemon.sinks import Sink, SinkSet
    from host.record.check import feed_input
    from host.record.session import config_from_session

    class _Collect(Sink):
        def __init__(self) -> None:
            self.poses: list[Any] = []

        def pose(self, pose: Any) -> None:
            self.poses.append(pose)

    try:
        cfg = config_from_session(recording.session)
    except (KeyError, TypeError, ValueError) as err:
        raise RecordingError(f"{recording.path}: the session record has no usable "
                             f"configuration ({type(err).__name__}: {err})") from err
    got = _Collect()
    out = SinkSet([got, *(sinks or [])])
    src = ReplaySource(recording, speed=speed)
    fusion = Fusion(cfg, out, now=src.clock.now)

    src.bind(cfg.beacons, on_bearing=fusion.bearing, sink=out,
             on_input=lambda inp: feed_input(fusion, inp), on_cycle=fusion.cycle,
             on_lost=fusion.lost)
    stats = await src.run()
    return got.poses, stats
