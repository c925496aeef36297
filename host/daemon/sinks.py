"""Where the daemon's output goes: poses and raw bus frames, through one small interface.

A ``Sink`` receives every ``Pose`` the estimator glue produces, the raw bytes the bus master
sends and receives (with host timestamps) and bus events. The pose server is one sink; a
recorder (host.record.writer) is another; a fleet publisher later. Nothing upstream knows who
listens, and a replay source can feed the same glue with recorded bytes.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

#: Pose status values, in the order of increasing trouble.
STATUS_OK = "ok"
STATUS_DEGRADED = "degraded"  # fewer beacons than configured contribute
STATUS_STALE = "stale"  # no bearing for the configured timeout

#: Frame directions as seen from the host.
RX = "rx"
TX = "tx"


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _finite_matrix(m: Sequence[Sequence[float]]) -> list[list[float | None]]:
    """Rows of floats, non-finite entries as None (null); one sum tests the usual all-finite
    case (a sum of floats is finite only if every term is, barring overflow: then each)."""
    rows = [[float(c) for c in row] for row in m]
    if math.isfinite(sum(sum(row) for row in rows)):
        return rows  # type: ignore[return-value]
    return [[_finite(c) for c in row] for row in rows]


@dataclass
class Pose:
    """One estimate of the robot's state, as served (units: grid units, seconds)."""

    seq: int
    time: float  # host Unix time the estimate refers to
    x: float
    y: float
    vx: float
    vy: float
    cov: Sequence[Sequence[float]]  # 4x4, state order x, y, vx, vy
    method: str
    status: str
    age: float  # s from the newest bearing used to when the pose was produced
    pair: tuple[int, int] | None = None  # node addresses of the chosen pair
    S: float | None = None  # sensitivity index of the chosen pair
    beacons: tuple[int, ...] = ()  # addresses whose bearings are live
    rx_mono: float = 0.0  # host monotonic time the triggering frame arrived (not served)
    reissue: bool = False  # a stale heartbeat re-issuing an earlier estimate
    heading: float | None = None  # rad, CCW from +x; only when odometry makes it known
    heading_sigma: float | None = None  # rad
    #: [cov(x, heading), cov(y, heading)] (grid units rad), with heading
    heading_cov: tuple[float, float] | None = None
    w: float | None = None  # yaw rate, rad/s (with heading)
    _line: bytes | None = field(default=None, repr=False, compare=False)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "class": "POSE", "seq": self.seq, "time": round(self.time, 6),
            "x": _finite(self.x), "y": _finite(self.y),
            "vx": _finite(self.vx), "vy": _finite(self.vy),
            "cov": _finite_matrix(self.cov),
            "method": self.method, "status": self.status, "age": round(self.age, 6),
            "beacons": list(self.beacons),
        }
        if self.pair is not None:
            d["pair"] = list(self.pair)
        if self.S is not None and math.isfinite(self.S) and self.S >= 0:
            d["S"] = self.S
        if (self.heading is not None and self.heading_sigma is not None
                and math.isfinite(self.heading) and math.isfinite(self.heading_sigma)):
            d["heading"] = self.heading
            d["heading_sigma"] = self.heading_sigma
            if self.heading_cov is not None:
                d["heading_cov"] = [_finite(c) for c in self.heading_cov]
            if self.w is not None:
                d["w"] = _finite(self.w)
        return d

    def line(self) -> bytes:
        """The POSE JSON line (with newline), built once and shared by every client."""
        if self._line is None:
            self._line = (json.dumps(self.to_dict(), separators=(",", ":"))
                          + "\n").encode()
        return self._line

    def restamped(self, *, seq: int, status: str, age: float) -> Pose:
        """The same estimate re-issued (e.g. as a stale heartbeat) with a new seq/status/age."""
        return Pose(seq=seq, time=self.time, x=self.x, y=self.y, vx=self.vx, vy=self.vy,
                    cov=self.cov, method=self.method, status=status, age=age,
                    pair=self.pair, S=self.S, beacons=self.beacons, rx_mono=self.rx_mono,
                    reissue=True, heading=self.heading, heading_sigma=self.heading_sigma,
                    heading_cov=self.heading_cov, w=self.w)


class Sink:
    """Receives poses and raw frames. Methods are called on the event loop and must not block.

    Override what you need; the defaults do nothing.
    """

    async def start(self) -> None:
        """Open whatever the sink needs (sockets, files)."""

    def pose(self, pose: Pose) -> None:
        """A new pose (or a stale heartbeat re-issuing the last one)."""

    def bearing(self, b: Any) -> None:
        """A bearing exactly as the fusion glue got it (``host.daemon.buscore.Bearing``), so a
        replay can feed the same sequence through a fresh glue."""

    def robot_input(self, inp: Any) -> None:
        """An odometry or gyro sample as the fusion glue took it (``host.daemon.inputs``
        Odometry / GyroRate), so a replay can feed the same inputs in the same order."""

    def wire(self, t: float, direction: str, data: bytes) -> None:
        """Raw bus bytes at host Unix time ``t``: ``tx`` one whole frame (incl. its trailing
        0x00), ``rx`` a chunk exactly as read from the port (any split, garbage included), so a
        replay source can feed the same bytes back through the decoder."""

    def event(self, t: float, name: str, info: dict[str, Any]) -> None:
        """A bus event: node online/offline/rebooted, port lost/reopened."""

    async def close(self) -> None:
        """Flush and release everything; called once at shutdown."""


class SinkSet(Sink):
    """Fans out to several sinks; a sink that raises is logged and the others still get it."""

    def __init__(self, sinks: Iterable[Sink] = ()) -> None:
        self.sinks: list[Sink] = list(sinks)

    def add(self, sink: Sink) -> None:
        self.sinks.append(sink)

    async def start(self) -> None:
        for s in self.sinks:
            await s.start()

    def pose(self, pose: Pose) -> None:
        for s in self.sinks:
            try:
                s.pose(pose)
            except Exception:
                log.exception("sink %r failed on a pose", s)

    def bearing(self, b: Any) -> None:
        for s in self.sinks:
            try:
                s.bearing(b)
            except Exception:
                log.exception("sink %r failed on a bearing", s)

    def robot_input(self, inp: Any) -> None:
        for s in self.sinks:
            take = getattr(s, "robot_input", None)  # sinks written before it may lack it
            if take is None:
                continue
            try:
                take(inp)
            except Exception:
                log.exception("sink %r failed on a robot input", s)

    def wire(self, t: float, direction: str, data: bytes) -> None:
        for s in self.sinks:
            try:
                s.wire(t, direction, data)
            except Exception:
                log.exception("sink %r failed on wire bytes", s)

    def event(self, t: float, name: str, info: dict[str, Any]) -> None:
        for s in self.sinks:
            try:
                s.event(t, name, info)
            except Exception:
                log.exception("sink %r failed on an event", s)

    async def close(self) -> None:
        for s in reversed(self.sinks):
            try:
                await s.close()
            except Exception:
                log.exception("sink %r failed to close", s)
