"""The scene a person watches: beacons, bearing rays, the robot with its covariance and trail.

``SceneSink`` is a daemon sink. It keeps the little state a picture needs and writes Foxglove
messages (JSON encoding, Foxglove's own schema names, so its 3D panel draws them) to one or more
*outlets*: the live WebSocket server (host.live.server) and the ``--record`` file (the
recorder's ``write_json``). Both get the very same bytes, so a recorded session and a live one
look the same. Everything is in the ``map`` frame, metres, z = 0:

    /scene/map     foxglove.SceneUpdate   beacons: a cube and a name each        (1 Hz)
    /scene/rays    foxglove.SceneUpdate   each beacon's last bearing ray and its state colour:
                                          tracking green, searching amber, offline red
    /scene/robot   foxglove.SceneUpdate   the 95 % covariance ellipse, heading arrow (once the
                                          estimator has a heading), the trail (trail_s long)
    /scene/pose    foxglove.PoseInFrame   the latest pose (with the robot; every pose at its
                                          full rate is the recorder's /pose)
    /health        optiloc.NodeHealth     each node's health, the estimator's status (1 Hz)
    /log           foxglove.Log           the daemon's log records (INFO and above)

Rays, robot and pose are redrawn at most ``live.scene_rate_hz`` (10 Hz), the trail at 2 Hz,
so the cost does not grow with the pose rate (a pose costs the scene a few attribute stores);
a topic that no viewer subscribed to (and no recording takes) is not encoded at all.
The 95 % ellipse of a 2-D Gaussian is k = sqrt(5.991) standard deviations along each
eigenvector of the position covariance.
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

from host.daemon.sinks import Pose, Sink

log = logging.getLogger(__name__)

FRAME = "map"
K95 = math.sqrt(5.991)  # chi-square(2) 95 % quantile, square-rooted
TRAIL_PERIOD_S = 0.2  # one trail point per this much pose time
TRAIL_REDRAW_S = 0.5
SLOW_PERIOD_S = 1.0  # map and health
LOG_MAX = 200  # log records kept between two drains

T_MAP = "/scene/map"
T_RAYS = "/scene/rays"
T_ROBOT = "/scene/robot"
T_POSE = "/scene/pose"
T_HEALTH = "/health"
T_LOG = "/log"

#: topic -> (schema name, JSON schema). Foxglove identifies its types by name.
SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    T_MAP: ("foxglove.SceneUpdate", {"title": "foxglove.SceneUpdate", "type": "object"}),
    T_RAYS: ("foxglove.SceneUpdate", {"title": "foxglove.SceneUpdate", "type": "object"}),
    T_ROBOT: ("foxglove.SceneUpdate", {"title": "foxglove.SceneUpdate", "type": "object"}),
    T_POSE: ("foxglove.PoseInFrame", {"title": "foxglove.PoseInFrame", "type": "object"}),
    T_HEALTH: ("optiloc.NodeHealth", {
        "title": "optiloc.NodeHealth", "type": "object",
        "properties": {"ok": {"type": "boolean"}, "nodes": {"type": "array"},
                       "estimator": {"type": "object"}}}),
    T_LOG: ("foxglove.Log", {"title": "foxglove.Log", "type": "object"}),
}

COLOURS = {
    "tracking": {"r": 0.1, "g": 0.75, "b": 0.2, "a": 1.0},
    "searching": {"r": 1.0, "g": 0.65, "b": 0.0, "a": 1.0},
    "offline": {"r": 0.9, "g": 0.1, "b": 0.1, "a": 1.0},
    "robot": {"r": 0.15, "g": 0.45, "b": 1.0, "a": 0.35},
    "trail": {"r": 0.15, "g": 0.45, "b": 1.0, "a": 0.8},
    "label": {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0},
}
#: One encoder for every message (json.dumps with options builds a new one per call).
_ENC = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
#: Stands in for the trail's points in the robot message; replaced by their JSON, each point
#: encoded once when it joins the trail (a long trail is most of the scene's encoding work).
_TRAIL_POINTS = "\u0000optiloc-trail-points"

#: Python log level -> foxglove.Log level (1 DEBUG .. 5 FATAL)
LOG_LEVELS = {logging.DEBUG: 1, logging.INFO: 2, logging.WARNING: 3, logging.ERROR: 4,
              logging.CRITICAL: 5}


class Outlet(Protocol):
    """Where scene messages go: ``write_json(topic, schema name, schema, t, data)``."""

    def write_json(self, topic: str, schema_name: str, schema: dict[str, Any], t: float,
                   data: bytes) -> None: ...


def _wants(outlet: Any, topic: str) -> bool:
    """Whether an outlet takes ``topic`` now (a live server: someone subscribed to it; an
    outlet without ``wants``, like the recorder, takes everything)."""
    wants = getattr(outlet, "wants", None)
    return True if wants is None else bool(wants(topic))


def node_state(node: dict[str, Any] | None) -> str:
    """tracking / searching / offline of a ``?NODES`` entry (None: never heard of)."""
    if not node or not node.get("online"):
        return "offline"
    return "tracking" if node.get("state") == "TRACKING" else "searching"


def _time(t: float) -> dict[str, int]:
    ns = max(0, int(round(t * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _v(x: float, y: float, z: float = 0.0) -> dict[str, float]:
    return {"x": round(x, 4), "y": round(y, 4), "z": round(z, 4)}


def _yaw_q(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def _pose(x: float, y: float, yaw: float = 0.0, z: float = 0.0) -> dict[str, Any]:
    return {"position": _v(x, y, z), "orientation": _yaw_q(yaw)}


def _entity(t: float, eid: str, **prims: list[dict[str, Any]]) -> dict[str, Any]:
    e: dict[str, Any] = {"timestamp": _time(t), "frame_id": FRAME, "id": eid,
                         "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
                         "metadata": []}
    e.update(prims)
    return e


def ellipse(cov: Any) -> tuple[float, float, float] | None:
    """(semi-axis 1, semi-axis 2, yaw) of the 95 % ellipse of a 2x2 covariance (same units
    as sqrt(cov)); None if it is not a finite positive semi-definite matrix."""
    try:
        cxx, cxy, cyy = float(cov[0][0]), float(cov[0][1]), float(cov[1][1])
    except (TypeError, ValueError, IndexError):
        return None
    if not all(math.isfinite(v) for v in (cxx, cxy, cyy)):
        return None
    mean = 0.5 * (cxx + cyy)
    d = math.hypot(0.5 * (cxx - cyy), cxy)
    l1, l2 = mean + d, mean - d
    if l2 < 0.0:
        if l2 < -1e-12 * max(1.0, abs(l1)):
            return None
        l2 = 0.0
    return K95 * math.sqrt(l1), K95 * math.sqrt(l2), 0.5 * math.atan2(2.0 * cxy, cxx - cyy)


class _LogTap(logging.Handler):
    """Keeps the daemon's log records (any thread) until the scene drains them."""

    def __init__(self, level: int = logging.INFO) -> None:
        super().__init__(level)
        self.records: collections.deque[logging.LogRecord] = collections.deque(maxlen=LOG_MAX)
        self._guard = threading.Lock()  # not `lock`: logging.Handler holds that one

    def emit(self, record: logging.LogRecord) -> None:
        with self._guard:
            self.records.append(record)

    def drain(self) -> list[logging.LogRecord]:
        with self._guard:
            out = list(self.records)
            self.records.clear()
        return out


class SceneSink(Sink):
    """Draws the daemon's state as Foxglove messages on the given outlets.

    cfg: the daemon's Config (beacons, grid unit, ``live`` settings). nodes(): ``?NODES``-style
    health; current(): the latest pose with its status; now(): the daemon's Unix clock.
    """

    def __init__(self, cfg: Any, outlets: list[Outlet], *,
                 nodes: Callable[[], list[dict[str, Any]]] | None = None,
                 current: Callable[[], Pose | None] | None = None,
                 now: Callable[[], float] | None = None, capture_log: bool = True) -> None:
        self.cfg = cfg
        self.outlets = list(outlets)
        self.g = float(cfg.grid_unit_m)
        self.nodes = nodes or (lambda: [])
        self.current = current or (lambda: None)
        self.now = now or time.time
        self.period = 1.0 / float(cfg.live.scene_rate_hz)
        self.trail_s = float(cfg.live.trail_s)
        self.beacons = {b.address: b for b in cfg.beacons}
        self.rays: dict[int, float] = {}  # address -> last global bearing (rad)
        self.state: dict[int, str] = {a: "offline" for a in self.beacons}
        self.latest: Pose | None = None
        #: (pose time, x m, y m, the point's JSON) per trail point
        self.trail: collections.deque[tuple[float, float, float, str]] = collections.deque()
        self._dirty = False
        self._trail_drawn = -math.inf
        self._slow_drawn = -math.inf
        self._task: asyncio.Task[None] | None = None
        self._tap: _LogTap | None = _LogTap() if capture_log else None
        self.written: dict[str, int] = {t: 0 for t in SCHEMAS}
        self.skipped = 0  # messages not encoded: no outlet wanted their topic
        span = [abs(c) for b in cfg.beacons for c in b.position]
        self.ray_len = 3.0 * max(span + [1.0]) * self.g  # metres: across the whole site

    # ------------------------------------------------------------------ output
    def wants(self, topic: str) -> bool:
        """Whether any outlet takes ``topic`` now."""
        return any(_wants(o, topic) for o in self.outlets)

    def _emit(self, topic: str, t: float, msg: dict[str, Any], trail: str = "") -> None:
        outlets = [o for o in self.outlets if _wants(o, topic)]
        if not outlets:  # no viewer subscribed to it and no recording: encode nothing
            self.skipped += 1
            return
        name, schema = SCHEMAS[topic]
        text = _ENC.encode(msg)
        if trail:
            text = text.replace(_ENC.encode(_TRAIL_POINTS), trail, 1)
        data = text.encode()
        for o in outlets:
            try:
                o.write_json(topic, name, schema, t, data)
            except Exception:
                log.exception("scene outlet %r failed", o)
        self.written[topic] += 1

    # ------------------------------------------------------------------ sink interface
    async def start(self) -> None:
        if self._tap is not None:
            logging.getLogger().addHandler(self._tap)
        self.draw_map(self.now())
        self._task = asyncio.create_task(self._run(), name="optiloc-scene")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        if self._tap is not None:
            logging.getLogger().removeHandler(self._tap)
            self.draw_log(self.now())

    def pose(self, pose: Pose) -> None:
        if pose.reissue:
            return
        x, y = pose.x, pose.y
        if not (math.isfinite(x) and math.isfinite(y)):
            return
        self.latest = pose
        self._dirty = True
        if not self.trail or pose.time - self.trail[-1][0] >= TRAIL_PERIOD_S:
            px, py = x * self.g, y * self.g
            self.trail.append((pose.time, px, py, _ENC.encode(_v(px, py))))
        while self.trail and pose.time - self.trail[0][0] > self.trail_s:
            self.trail.popleft()

    def bearing(self, b: Any) -> None:
        if math.isfinite(b.theta):
            self.rays[int(b.address)] = float(b.theta)
            self._dirty = True

    def event(self, t: float, name: str, info: dict[str, Any]) -> None:
        addr = info.get("address")
        if name == "node_offline" and addr in self.state:
            self.state[addr] = "offline"
            self.rays.pop(addr, None)
            self._dirty = True
        elif name == "node_online" and addr in self.state:
            self.state[addr] = "searching"
            self._dirty = True

    def redraw(self, _topic: str = "") -> None:
        """Draw everything at the next tick (a viewer just subscribed: nothing is latched)."""
        self._slow_drawn = -math.inf
        self._trail_drawn = -math.inf
        self._dirty = True

    # ------------------------------------------------------------------ drawing
    async def _run(self) -> None:
        while True:
            await asyncio.sleep(self.period)
            try:
                self.tick(self.now())
            except Exception:
                log.exception("scene: drawing failed")

    def tick(self, now: float) -> None:
        """One redraw: rays and robot if anything changed, map/health/log once a second."""
        if now - self._slow_drawn >= SLOW_PERIOD_S:
            self._slow_drawn = now
            nodes = self.nodes()
            for n in nodes:
                if n.get("address") in self.state:
                    self.state[n["address"]] = node_state(n)
            self.draw_map(now)
            self.draw_health(now, nodes)
            self._dirty = True
        if self._dirty:
            self._dirty = False
            self.draw_rays(now)
            self.draw_robot(now)
        self.draw_log(now)

    def _nobody(self, *topics: str) -> bool:
        """True (and counted) when no outlet takes any of ``topics``: nothing to build."""
        if any(self.wants(tp) for tp in topics):
            return False
        self.skipped += len(topics)
        return True

    def draw_map(self, t: float) -> None:
        if self._nobody(T_MAP):
            return
        ents = []
        for addr, b in self.beacons.items():
            x, y = b.position[0] * self.g, b.position[1] * self.g
            ents.append(_entity(t, f"beacon/{addr}", cubes=[{
                "pose": _pose(x, y, b.heading_rad), "size": _v(0.12, 0.12, 0.12),
                "color": COLOURS[self.state.get(addr, "offline")]}], texts=[{
                    "pose": _pose(x, y + 0.15, 0.0, 0.1), "billboard": True, "font_size": 14.0,
                    "scale_invariant": True, "color": COLOURS["label"],
                    "text": f"node {addr}"}]))
        self._emit(T_MAP, t, {"deletions": [], "entities": ents})

    def draw_rays(self, t: float) -> None:
        if self._nobody(T_RAYS):
            return
        ents = []
        deletions = []
        for addr, b in self.beacons.items():
            theta = self.rays.get(addr)
            st = self.state.get(addr, "offline")
            if theta is None or st == "offline":
                deletions.append({"timestamp": _time(t), "type": 0, "id": f"ray/{addr}"})
                continue
            x, y = b.position[0] * self.g, b.position[1] * self.g
            length = self.ray_len
            p = self.latest
            if p is not None:  # to just past the robot
                length = min(length, 1.3 * math.hypot(p.x * self.g - x, p.y * self.g - y) + 0.3)
            ents.append(_entity(t, f"ray/{addr}", lines=[{
                "type": 0, "pose": _pose(0.0, 0.0), "thickness": 0.02,
                "scale_invariant": False,
                "points": [_v(x, y), _v(x + length * math.cos(theta),
                                        y + length * math.sin(theta))],
                "color": COLOURS[st], "colors": [], "indices": []}]))
        self._emit(T_RAYS, t, {"deletions": deletions, "entities": ents})

    def draw_robot(self, t: float) -> None:
        p = self.latest
        if p is None or self._nobody(T_POSE, T_ROBOT):
            return
        g = self.g
        x, y = p.x * g, p.y * g
        heading = getattr(p, "heading", None)
        yaw = float(heading) if heading is not None and math.isfinite(heading) else 0.0
        self._emit(T_POSE, p.time, {"timestamp": _time(p.time), "frame_id": FRAME,
                                    "pose": _pose(x, y, yaw)})
        prims: dict[str, list[dict[str, Any]]] = {}
        e = ellipse([[c * g * g for c in row[:2]] for row in p.cov[:2]])
        if e is not None:
            a, b, yaw = e
            prims["spheres"] = [{"pose": _pose(x, y, yaw),
                                 "size": _v(max(2 * a, 0.01), max(2 * b, 0.01), 0.01),
                                 "color": COLOURS["robot"]}]
        if heading is not None and math.isfinite(heading):
            prims["arrows"] = [{"pose": _pose(x, y, float(heading)), "shaft_length": 0.25,
                                "shaft_diameter": 0.03, "head_length": 0.1,
                                "head_diameter": 0.08, "color": COLOURS["trail"]}]
        ents = [_entity(t, "robot", **prims)]
        trail = ""
        if t - self._trail_drawn >= TRAIL_REDRAW_S and len(self.trail) >= 2:
            self._trail_drawn = t
            trail = "[" + ",".join(p[3] for p in self.trail) + "]"
            ents.append(_entity(t, "trail", lines=[{
                "type": 0, "pose": _pose(0.0, 0.0), "thickness": 0.02,
                "scale_invariant": False, "points": _TRAIL_POINTS,
                "color": COLOURS["trail"], "colors": [], "indices": []}]))
        self._emit(T_ROBOT, t, {"deletions": [], "entities": ents}, trail)

    def draw_health(self, t: float, nodes: list[dict[str, Any]]) -> None:
        if self._nobody(T_HEALTH):
            return
        p = self.current()
        est = {"status": "none"} if p is None else {
            "status": p.status, "seq": p.seq, "method": p.method, "age": round(p.age, 4),
            "beacons": list(p.beacons)}
        rows = [{"address": n.get("address"), "state": node_state(n),
                 **{k: n.get(k) for k in ("phase", "frames", "timeouts", "retries", "errors",
                                          "offline_count")}} for n in nodes]
        ok = bool(rows) and all(r["state"] == "tracking" for r in rows) \
            and est["status"] == "ok"
        self._emit(T_HEALTH, t, {"timestamp": _time(t), "ok": ok, "nodes": rows,
                                 "estimator": est})

    def draw_log(self, t: float) -> None:
        if self._tap is None:
            return
        for r in self._tap.drain():
            if r.name.startswith("host.live"):
                continue  # the scene's own complaints would echo forever
            try:
                text = r.getMessage()
            except Exception:
                text = str(r.msg)
            self._emit(T_LOG, t, {"timestamp": _time(r.created), "level":
                                  LOG_LEVELS.get(r.levelno, 2), "message": text[:2000],
                                  "name": r.name, "file": r.filename, "line": r.lineno})
