"""A site: where the beacons are, what each can see, and the obstacles between them and the robot.

A site file (TOML or JSON, the same keys) describes one installation; the loopback
(`host-loopback --site FILE`), the study (`host-sim study --site FILE`) and the daemon's beacon
list all read it through `load_site`:

    [site]
    name = "warehouse"
    extent = [-2, 50, -2, 34]          # xmin, xmax, ymin, ymax: the floor, for maps (optional)

    [defaults]                          # optional: any beacon key, used where a beacon omits it
    range = 16.0
    fov_deg = 360.0
    bus = "a"

    [[beacon]]
    name = "w01"                        # optional, default "b<address>"
    address = 1                         # bus address 1..254, unique per bus
    bus = "a"                           # which bus it is wired to (a label the daemon maps)
    x = 0.0                             # grid units
    y = 0.0
    heading_deg = 0.0                   # global azimuth of its stepper's zero angle, CCW from +x
    aim_deg = 90.0                      # centre of its field of view (global; default heading)
    fov_deg = 180.0                     # full width of its field of view, 0 < fov <= 360
    range = 16.0                        # farthest robot it sees, grid units (> 0)
    sigma_deg = 1.0                     # bearing noise std (optional, default 1)

    [[obstacle]]                        # a wall or shelf: a polyline, closed for a rectangle
    name = "shelf A"
    points = [[4, 4], [14, 4], [14, 6], [4, 6]]
    closed = true

    [robot]                             # optional: the study's / loopback's default route
    path = "polyline:2,2,46,2,46,30,2,30"
    speed = 0.5

Visibility (the one rule every consumer uses): beacon i sees a point p when |p - B_i| <=
range_i, the direction to p lies within fov_i / 2 of aim_i, and the sight line from B_i to p
crosses no obstacle segment (touching a segment's end counts as crossing; a sight line that
only grazes the beacon's own mounting, within 1e-9 of B_i, does not). `Site.visible(points)`
answers for any array of points at once, (..., 2) -> (..., N) bool.

Bad input raises `SiteError` (a ValueError) with one line naming the file and the key.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from host.scene import PathError, parse_path

__all__ = ["Site", "SiteBeacon", "Obstacle", "SiteError", "load_site", "parse_site",
           "SITES_DIR", "WAREHOUSE"]

#: Sites shipped with optiloc.
SITES_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "sites")
#: The 32-beacon warehouse the issue 14 study runs on.
WAREHOUSE = os.path.join(SITES_DIR, "warehouse.toml")

MAX_FILE_BYTES = 1 << 20
_BEACON_KEYS = {"name", "address", "bus", "x", "y", "heading_deg", "aim_deg", "fov_deg",
                "range", "sigma_deg"}
_TOP_KEYS = {"site", "defaults", "beacon", "obstacle", "robot"}
_EPS = 1e-9
_POINT_CHUNK = 4096  # points per block in visible(): bounds the (P, N, O) temporaries

Array = NDArray[np.float64]


class SiteError(ValueError):
    """A site file that cannot be read or describes no valid site (one line, names the key)."""


@dataclass(frozen=True)
class SiteBeacon:
    """One beacon of a site (angles in radians here; the file gives degrees)."""

    name: str
    address: int
    bus: str
    x: float
    y: float
    heading_rad: float = 0.0
    aim_rad: float = 0.0
    fov_rad: float = 2.0 * math.pi
    range: float = math.inf
    sigma_rad: float = math.radians(1.0)

    @property
    def position(self) -> tuple[float, float]:
        return (self.x, self.y)


@dataclass(frozen=True)
class Obstacle:
    """A wall or shelf outline: segments (K, 2, 2), each [start, end]."""

    name: str
    segments: Array


@dataclass
class Site:
    """Beacons, obstacles, and (optionally) the floor extent and a default robot route."""

    name: str
    beacons: tuple[SiteBeacon, ...]
    obstacles: tuple[Obstacle, ...] = ()
    extent: tuple[float, float, float, float] | None = None
    path: str | None = None
    speed: float | None = None
    source: str = "<site>"
    _seg: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        segs = [o.segments for o in self.obstacles]
        self._seg = np.concatenate(segs) if segs else np.zeros((0, 2, 2))
        b = self.positions
        self._pos = b
        self._range = np.array([bc.range for bc in self.beacons])
        self._aim = np.array([bc.aim_rad for bc in self.beacons])
        self._half_fov = np.array([bc.fov_rad / 2.0 for bc in self.beacons])
        self._all_round = self._half_fov >= math.pi

    # -- what the consumers take ---------------------------------------------------------------
    @property
    def n(self) -> int:
        return len(self.beacons)

    @property
    def positions(self) -> Array:
        """(N, 2) beacon positions, grid units."""
        return np.array([b.position for b in self.beacons], dtype=float).reshape(-1, 2)

    @property
    def headings_rad(self) -> Array:
        return np.array([b.heading_rad for b in self.beacons])

    @property
    def sigmas_rad(self) -> Array:
        return np.array([b.sigma_rad for b in self.beacons])

    @property
    def addresses(self) -> list[int]:
        return [b.address for b in self.beacons]

    @property
    def segments(self) -> Array:
        """Every obstacle segment, (S, 2, 2)."""
        return self._seg

    def buses(self) -> dict[str, list[SiteBeacon]]:
        """The beacons grouped by bus label, in file order."""
        out: dict[str, list[SiteBeacon]] = {}
        for b in self.beacons:
            out.setdefault(b.bus, []).append(b)
        return out

    def bus_labels(self) -> list[str]:
        """The bus labels in the order they first appear in the file (the daemon's buses 0,
        1, ... in that order)."""
        return list(self.buses())

    def only_bus(self, label: str) -> Site:
        """The same site with only the beacons on bus ``label`` (one emulated bus of it);
        SiteError if no beacon is on it."""
        keep = tuple(b for b in self.beacons if b.bus == str(label))
        if not keep:
            raise SiteError(f"{self.source}: no beacon is on bus {label!r} (buses: "
                            f"{', '.join(self.bus_labels())})")
        return Site(self.name, keep, self.obstacles, self.extent, self.path, self.speed,
                    self.source)

    def floor_extent(self, margin: float = 1.0) -> tuple[float, float, float, float]:
        """The declared extent, else the beacons' and obstacles' bounding box plus margin."""
        if self.extent is not None:
            return self.extent
        pts = np.vstack([self.positions, self._seg.reshape(-1, 2)])
        lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
        return (float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1]))

    # -- visibility ------------------------------------------------------------------------------
    def visible(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Which beacons see each point: points (..., 2) -> (..., N) bool (module doc's rule)."""
        p = np.asarray(points, dtype=float)
        shape = p.shape[:-1]
        flat = p.reshape(-1, 2)
        out = np.empty((flat.shape[0], self.n), dtype=bool)
        for k in range(0, flat.shape[0], _POINT_CHUNK):
            out[k:k + _POINT_CHUNK] = self._visible_flat(flat[k:k + _POINT_CHUNK])
        return out.reshape(shape + (self.n,))

    def visible_from(self, i: int, points: ArrayLike) -> NDArray[np.bool_]:
        """Which of `points` (P, 2) beacon i sees, (P,) bool (one beacon: the loopback's)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        b = self.beacons[i]
        d = p - self._pos[i]
        ok = d[:, 0] ** 2 + d[:, 1] ** 2 <= b.range * b.range
        if not self._all_round[i]:
            off = (np.arctan2(d[:, 1], d[:, 0]) - b.aim_rad + np.pi) % (2.0 * np.pi) - np.pi
            ok &= np.abs(off) <= b.fov_rad / 2.0
        if self._seg.shape[0] and ok.any():
            ok &= ~self._blocked(p, i)
        return ok

    def sees(self, i: int, x: float, y: float) -> bool:
        """Does beacon i see the point (x, y)? (One point: plain floats, for the loopback.)"""
        b = self.beacons[i]
        dx, dy = x - b.x, y - b.y
        if dx * dx + dy * dy > b.range * b.range:
            return False
        if not self._all_round[i]:
            off = (math.atan2(dy, dx) - b.aim_rad + math.pi) % (2.0 * math.pi) - math.pi
            if abs(off) > b.fov_rad / 2.0:
                return False
        return not bool(self._blocked(np.array([[x, y]]), i)[0])

    def index_of(self, address: int, bus: str | None = None) -> int:
        """The index of the beacon at `address` (on `bus`, when addresses repeat across
        buses); KeyError if there is none (or more than one without a bus)."""
        hits = [k for k, b in enumerate(self.beacons)
                if b.address == address and (bus is None or b.bus == str(bus))]
        if len(hits) != 1:
            where = f" on bus {bus!r}" if bus is not None else ""
            what = "no beacon" if not hits else "more than one beacon (name the bus)"
            raise KeyError(f"{self.source}: {what} at address {address}{where}")
        return hits[0]

    def visibility(self, addresses: list[int], buses: list[str] | None = None
                   ) -> Callable[[int, float, float], bool]:
        """A `sees(index, x, y)` for a consumer whose beacon `index` is `addresses[index]`
        (on `buses[index]`), e.g. the daemon's beacon list: Fusion's `visible`."""
        idx = [self.index_of(a, None if buses is None else buses[k])
               for k, a in enumerate(addresses)]
        sees = self.sees
        return lambda i, x, y: sees(idx[i], x, y)

    def daemon_beacons(self, bus: str | None = None) -> list[dict[str, Any]]:
        """The beacons (of one bus, or all) as the daemon's config lists them: address,
        position, heading_rad, sigma_rad, bus, name (host/daemon/config.BeaconConfig fields)."""
        return [{"address": b.address, "position": b.position, "heading_rad": b.heading_rad,
                 "sigma_rad": b.sigma_rad, "bus": b.bus, "name": b.name}
                for b in self.beacons if bus is None or b.bus == str(bus)]

    def _visible_flat(self, p: Array) -> NDArray[np.bool_]:
        d = p[:, None, :] - self._pos[None, :, :]  # (P, N, 2)
        r2 = d[..., 0] ** 2 + d[..., 1] ** 2
        ok = r2 <= self._range**2
        if not self._all_round.all():
            off = np.arctan2(d[..., 1], d[..., 0]) - self._aim
            off = (off + np.pi) % (2.0 * np.pi) - np.pi
            ok &= self._all_round | (np.abs(off) <= self._half_fov)
        if self._seg.shape[0]:
            ok &= ~self._crosses(d)
        return ok

    def _blocked(self, p: Array, i: int) -> NDArray[np.bool_]:
        d = p[:, None, :] - self._pos[None, i:i + 1, :]
        return self._crosses(d, self._pos[i:i + 1])[:, 0]

    def _crosses(self, d: Array, origin: Array | None = None) -> NDArray[np.bool_]:
        """Does the sight line origin -> origin + d (P, N, 2) cross any segment? (P, N)."""
        o = self._pos if origin is None else origin  # (N, 2)
        a = self._seg[:, 0, :]  # (S, 2)
        e = self._seg[:, 1, :] - a  # (S, 2)
        ao = a[None, :, :] - o[:, None, :]  # (N, S, 2): segment start seen from the beacon
        sx, sy = d[..., 0][..., None], d[..., 1][..., None]  # (P, N, 1)
        den = sx * e[:, 1] - sy * e[:, 0]  # cross(d, e), (P, N, S)
        num_t = ao[..., 0] * e[:, 1] - ao[..., 1] * e[:, 0]  # cross(ao, e), (N, S)
        num_u = ao[..., 0] * sy - ao[..., 1] * sx  # cross(ao, d), (P, N, S)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num_t / den  # along the sight line, 0 at the beacon, 1 at the point
            u = num_u / den  # along the segment
        hit = (np.abs(den) > 1e-12) & (t > _EPS) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0)
        return hit.any(axis=-1)


# ------------------------------------------------------------------------------------ parsing
def load_site(path: str) -> Site:
    """Read a site from a .toml or .json file (SiteError with one line on any problem)."""
    try:
        size = os.path.getsize(path)
        if size > MAX_FILE_BYTES:
            raise SiteError(f"{path}: larger than {MAX_FILE_BYTES} bytes")
        with open(path, "rb") as fh:
            raw = fh.read()
    except OSError as err:
        raise SiteError(f"{path}: cannot read: {err.strerror or err}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise SiteError(f"{path}: not UTF-8 text") from None
    if path.lower().endswith(".json"):
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as err:
            raise SiteError(f"{path}: not valid JSON: {err.msg} (line {err.lineno})") from None
    else:
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise SiteError(f"{path}: not valid TOML: {err}") from None
    return parse_site(doc, source=path)


def _num(where: str, v: Any, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise SiteError(f"{where}: expected a finite number, got {v!r}")
    if positive and v <= 0:
        raise SiteError(f"{where}: must be > 0, got {v!r}")
    return float(v)


def _point(where: str, v: Any) -> tuple[float, float]:
    if not isinstance(v, list | tuple) or len(v) != 2:
        raise SiteError(f"{where}: expected a point [x, y], got {v!r}")
    return (_num(where, v[0]), _num(where, v[1]))


def _table(where: str, v: Any) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise SiteError(f"{where}: expected a table of keys, got {type(v).__name__}")
    return v


def parse_site(doc: Any, source: str = "<site>") -> Site:
    """Build a Site from the parsed document (dict); see the module doc for the keys."""
    doc = _table(source, doc)
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise SiteError(f"{source}: unknown key {unknown[0]!r} (known: "
                        f"{', '.join(sorted(_TOP_KEYS))})")
    head = _table(f"{source}: [site]", doc.get("site", {}))
    name = str(head.get("name", os.path.splitext(os.path.basename(source))[0]))
    extent = None
    if "extent" in head:
        e = head["extent"]
        if not isinstance(e, list) or len(e) != 4:
            raise SiteError(f"{source}: site.extent: expected [xmin, xmax, ymin, ymax]")
        ex = tuple(_num(f"{source}: site.extent", v) for v in e)
        if ex[1] <= ex[0] or ex[3] <= ex[2]:
            raise SiteError(f"{source}: site.extent: need xmin < xmax and ymin < ymax")
        extent = (ex[0], ex[1], ex[2], ex[3])
    defaults = _table(f"{source}: [defaults]", doc.get("defaults", {}))
    bad = sorted(set(defaults) - (_BEACON_KEYS - {"name", "address", "x", "y"}))
    if bad:
        raise SiteError(f"{source}: defaults.{bad[0]}: not a beacon default")
    rows = doc.get("beacon", [])
    if not isinstance(rows, list) or not rows:
        raise SiteError(f"{source}: no [[beacon]] entries")
    beacons = [_beacon(f"{source}: beacon[{k}]", _table(f"{source}: beacon[{k}]", r), defaults)
               for k, r in enumerate(rows)]
    if len(beacons) < 2:
        raise SiteError(f"{source}: a site needs at least 2 beacons, got {len(beacons)}")
    seen: dict[tuple[str, int], int] = {}
    names: dict[str, int] = {}
    for k, b in enumerate(beacons):
        if (b.bus, b.address) in seen:
            raise SiteError(f"{source}: beacon[{k}].address: {b.address} is already beacon"
                            f"[{seen[(b.bus, b.address)]}]'s on bus {b.bus!r}")
        seen[(b.bus, b.address)] = k
        if b.name in names:
            raise SiteError(f"{source}: beacon[{k}].name: {b.name!r} is already beacon"
                            f"[{names[b.name]}]'s")
        names[b.name] = k
    pos = np.array([b.position for b in beacons])
    dist = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1))
    dist[np.diag_indices(len(beacons))] = np.inf
    if dist.min() <= _EPS:
        i, j = np.unravel_index(np.argmin(dist), dist.shape)
        raise SiteError(f"{source}: beacon[{max(i, j)}]: at the same position as beacon"
                        f"[{min(i, j)}]")
    obstacles = []
    orows = doc.get("obstacle", [])
    if not isinstance(orows, list):
        raise SiteError(f"{source}: obstacle: expected [[obstacle]] entries")
    for k, r in enumerate(orows):
        obstacles.append(_obstacle(f"{source}: obstacle[{k}]", _table(f"{source}: obstacle[{k}]",
                                                                      r), k))
    path = speed = None
    if "robot" in doc:
        robot = _table(f"{source}: [robot]", doc["robot"])
        bad = sorted(set(robot) - {"path", "speed"})
        if bad:
            raise SiteError(f"{source}: robot.{bad[0]}: unknown key (path, speed)")
        if "path" in robot:
            if not isinstance(robot["path"], str):
                raise SiteError(f"{source}: robot.path: expected a path string")
            try:
                path = parse_path(robot["path"]).spec
            except PathError as err:
                raise SiteError(f"{source}: robot.path: {err}") from None
        if "speed" in robot:
            speed = _num(f"{source}: robot.speed", robot["speed"], positive=True)
    site = Site(name, tuple(beacons), tuple(obstacles), extent, path, speed, source)
    for k, b in enumerate(beacons):  # a beacon inside a wall would see nothing at all
        if site.segments.shape[0] and _on_segment(np.array(b.position), site.segments):
            raise SiteError(f"{source}: beacon[{k}] ({b.name}) sits on an obstacle's outline")
    return site


def _beacon(where: str, row: dict[str, Any], defaults: dict[str, Any]) -> SiteBeacon:
    unknown = sorted(set(row) - _BEACON_KEYS)
    if unknown:
        raise SiteError(f"{where}.{unknown[0]}: unknown key (known: "
                        f"{', '.join(sorted(_BEACON_KEYS))})")
    r = {**defaults, **row}
    for key in ("address", "x", "y"):
        if key not in r:
            raise SiteError(f"{where}.{key}: missing")
    addr = r["address"]
    if isinstance(addr, bool) or not isinstance(addr, int) or not 1 <= addr <= 254:
        raise SiteError(f"{where}.address: expected an integer 1..254, got {addr!r}")
    bus = r.get("bus", "0")
    if isinstance(bus, bool) or not isinstance(bus, str | int):
        raise SiteError(f"{where}.bus: expected a bus label (text or integer), got {bus!r}")
    heading = _num(f"{where}.heading_deg", r.get("heading_deg", 0.0))
    aim = _num(f"{where}.aim_deg", r.get("aim_deg", heading))
    fov = _num(f"{where}.fov_deg", r.get("fov_deg", 360.0), positive=True)
    if fov > 360.0:
        raise SiteError(f"{where}.fov_deg: at most 360, got {fov:g}")
    rng = _num(f"{where}.range", r["range"], positive=True) if "range" in r else math.inf
    sigma = _num(f"{where}.sigma_deg", r.get("sigma_deg", 1.0), positive=True)
    name = r.get("name", f"b{addr}")
    if not isinstance(name, str) or not name:
        raise SiteError(f"{where}.name: expected a non-empty string")
    return SiteBeacon(name=name, address=addr, bus=str(bus), x=_num(f"{where}.x", r["x"]),
                      y=_num(f"{where}.y", r["y"]), heading_rad=math.radians(heading),
                      aim_rad=math.radians(aim), fov_rad=math.radians(fov), range=rng,
                      sigma_rad=math.radians(sigma))


def _obstacle(where: str, row: dict[str, Any], k: int) -> Obstacle:
    unknown = sorted(set(row) - {"name", "points", "closed"})
    if unknown:
        raise SiteError(f"{where}.{unknown[0]}: unknown key (name, points, closed)")
    pts = row.get("points")
    if not isinstance(pts, list) or len(pts) < 2:
        raise SiteError(f"{where}.points: expected a list of at least 2 points [x, y]")
    xy = np.array([_point(f"{where}.points[{j}]", p) for j, p in enumerate(pts)])
    closed = row.get("closed", False)
    if not isinstance(closed, bool):
        raise SiteError(f"{where}.closed: expected true or false")
    if closed:
        if len(xy) < 3:
            raise SiteError(f"{where}.points: a closed outline needs at least 3 points")
        xy = np.vstack([xy, xy[:1]])
    segs = np.stack([xy[:-1], xy[1:]], axis=1)
    length = np.hypot(*(segs[:, 1] - segs[:, 0]).T)
    if length.min() <= _EPS:
        raise SiteError(f"{where}.points: two consecutive points are the same")
    return Obstacle(str(row.get("name", f"obstacle {k}")), segs)


def _on_segment(p: Array, segs: Array) -> bool:
    a, b = segs[:, 0], segs[:, 1]
    e = b - a
    t = np.clip(((p - a) * e).sum(axis=-1) / (e * e).sum(axis=-1), 0.0, 1.0)
    closest = a + t[:, None] * e
    return bool((np.hypot(*(closest - p).T) <= 1e-6).any())
