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


class _Unusual(Exception):
    """A pose value the direct encoder does not write (the caller falls back to json)."""


_INF = math.inf
_str_json = json.encoder.encode_basestring_ascii  # json.dumps' own (C) string encoder


def _num(v: Any) -> str:
    """``v`` as json.dumps writes a float or an int (NaN/Infinity included, as it does)."""
    if isinstance(v, float):
        if v != v:
            return "NaN"
        if v == _INF:
            return "Infinity"
        if v == -_INF:
            return "-Infinity"
        return float.__repr__(v)
    if type(v) is int:
        return int.__repr__(v)
    raise _Unusual


def _fin(v: Any) -> str:
    """``_finite(v)`` as JSON: the float's repr, or null."""
    f = float(v)
    return float.__repr__(f) if f - f == 0.0 else "null"


def _item(v: Any) -> str:
    if type(v) is str:
        return _str_json(v)
    if type(v) is int:
        return int.__repr__(v)
    raise _Unusual


#: JSON lists of the beacon tuples seen (the live set and the pair repeat pose after pose),
#: with their items' types: (1,) and (1.0,) or (True,) are equal keys but different JSON
_LISTS: dict[tuple[Any, ...], tuple[tuple[type, ...], str]] = {}


def _list_json(t: Sequence[Any]) -> str:
    types = tuple(map(type, t))
    try:
        hit = _LISTS.get(t)  # type: ignore[call-overload]
    except TypeError:  # unhashable (a list): no cache
        return "[" + ",".join([_item(v) for v in t]) + "]"
    if hit is not None and hit[0] == types:
        return hit[1]
    text = "[" + ",".join([_item(v) for v in t]) + "]"
    if len(_LISTS) >= 1024:
        _LISTS.clear()
    _LISTS[t] = (types, text)  # type: ignore[index]
    return text


_COV = "[[%r,%r,%r,%r],[%r,%r,%r,%r],[%r,%r,%r,%r],[%r,%r,%r,%r]]"
_COV_SYM = "[[%s,%s,%s,%s],[%s,%s,%s,%s],[%s,%s,%s,%s],[%s,%s,%s,%s]]"


def _cov_json(m: Sequence[Sequence[float]]) -> str:
    """A 4x4 matrix as _finite_matrix + json.dumps write it (else _Unusual)."""
    if len(m) != 4:
        raise _Unusual
    flat = [float(c) for row in m if len(row) == 4 for c in row]
    if len(flat) != 16:
        raise _Unusual
    if math.isfinite(sum(flat)):
        f = flat
        upper = (f[1], f[2], f[3], f[6], f[7], f[11])
        # equal mirrored entries print the same, unless one is 0.0 and the other -0.0
        if (f[4], f[8], f[12], f[9], f[13], f[14]) == upper and 0.0 not in upper:
            a, b, c, d, e, g, h, i, j, k = map(repr, (f[0], f[1], f[2], f[3], f[5], f[6],
                                                      f[7], f[10], f[11], f[15]))
            return _COV_SYM % (a, b, c, d, b, e, g, h, c, g, i, j, d, h, j, k)
        return _COV % tuple(flat)
    return "[" + ",".join("[" + ",".join([_fin(c) for c in row]) + "]" for row in m) + "]"


def _pose_text(p: Pose) -> str:
    """The POSE line's JSON text, key for key and byte for byte what to_dict + json.dumps
    give (tests/host/daemon/test_pose_line.py checks it on random, non-finite and partial
    poses)."""
    if type(p.method) is not str or type(p.status) is not str:
        raise _Unusual
    parts = [f'{{"class":"POSE","seq":{_num(p.seq)},"time":{_num(round(p.time, 6))},'
             f'"x":{_fin(p.x)},"y":{_fin(p.y)},"vx":{_fin(p.vx)},"vy":{_fin(p.vy)},'
             f'"cov":{_cov_json(p.cov)},"method":{_str_json(p.method)},'
             f'"status":{_str_json(p.status)},"age":{_num(round(p.age, 6))},'
             f'"beacons":{_list_json(p.beacons)}']
    if p.pair is not None:
        parts.append(',"pair":' + _list_json(p.pair))
    if p.S is not None and math.isfinite(p.S) and p.S >= 0:
        parts.append(',"S":' + _num(p.S))
    if (p.heading is not None and p.heading_sigma is not None
            and math.isfinite(p.heading) and math.isfinite(p.heading_sigma)):
        parts.append(f',"heading":{_num(p.heading)},"heading_sigma":{_num(p.heading_sigma)}')
        if p.heading_cov is not None:
            parts.append(',"heading_cov":' + _list_json_fin(p.heading_cov))
        if p.w is not None:
            parts.append(',"w":' + _fin(p.w))
    parts.append("}")
    return "".join(parts)


def _list_json_fin(v: Sequence[float]) -> str:
    return "[" + ",".join([_fin(c) for c in v]) + "]"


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
        """The POSE JSON line (with newline), built once and shared by every client: the bytes
        ``json.dumps(self.to_dict(), separators=(",", ":"))`` gives, written directly (formatted
        part by part instead of a dict and the encoder's walk over it, a symmetric
        covariance's mirrored entries formatted once: the floats' repr is most of the cost,
        and a line is made for every bearing); a value of a type it does not know (bool, a
        numpy integer, ...) takes json.dumps itself."""
        if self._line is None:
            try:
                text = _pose_text(self)
            except _Unusual:
                text = json.dumps(self.to_dict(), separators=(",", ":"))
            self._line = (text + "\n").encode()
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

    def cycle(self, t: float, begins: bool) -> None:
        """A POLL begins (True) or is over (False) at host Unix time ``t``, as the fusion glue
        was told (``Fusion.cycle``), between the bearings it was given: with one pose per POLL
        these marks say when the poses were published, so a replay of the bearings publishes
        the same ones."""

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

    def cycle(self, t: float, begins: bool) -> None:
        for s in self.sinks:
            take = getattr(s, "cycle", None)  # sinks written before it may lack it
            if take is None:
                continue
            try:
                take(t, begins)
            except Exception:
                log.exception("sink %r failed on a POLL's mark", s)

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
