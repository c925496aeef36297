"""The scene the study (host/sim) and the loopback (host/loopback) share: the paper's beacons,
the default speed, and robot paths in one small grammar. Both import it; neither imports the
other for it.

Geometry per DESIGN.md: global bearing theta_i = atan2(y - B_iy, x - B_ix), CCW from +x.

    circle:CX,CY,R                 centre (CX, CY), radius R; starts at angle 0, counter-clockwise
    lissajous:CX,CY,AX,AY,FX,FY    x = CX + AX cos(2π FX s), y = CY + AY sin(2π FY s), s ∈ [0, 1)
                                   one lap; FX, FY positive integers (a closed curve)
    static:X,Y                     the robot stands still at (X, Y)
    polyline:X1,Y1,X2,Y2,...       straight legs through the points and back to the first
                                   (a closed route, e.g. through a warehouse's aisles); at
                                   least two distinct points, no zero-length leg
    route:R,X1,Y1,X2,Y2,...        the same closed polyline with every corner rounded by an arc
                                   of radius R (a robot that cannot turn on the spot: it drives
                                   a coordinated turn at its constant speed); R = 0 is polyline

Every moving path is travelled at constant speed along its arc (units: grid units and seconds),
so `position(t, speed)` and `velocity(t, speed)` are exact for circles, polylines and routes and
accurate to ~1e-6 of the lap length for Lissajous curves (arc-length table). A polyline turns
on the spot at its corners (the velocity jumps there); a route turns along arcs. Times may be
any array shape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Path", "PathError", "parse_path", "DEFAULT_PATH", "DEFAULT_SPEED", "PAPER_BEACONS",
           "wrap_pi"]

#: The paper's three beacons (grid units), the default installation everywhere.
PAPER_BEACONS: tuple[tuple[float, float], ...] = ((-3.0, -3.0), (0.0, 0.0), (3.0, -3.0))
#: The robot's default speed along its path, grid units per second.
DEFAULT_SPEED = 0.5

#: The study's default path: centred on the paper's beacon triangle, radius 1.5. It crosses the
#: line of every beacon pair (where that pair is singular) and comes within 0.5 of beacon (0, 0).
DEFAULT_PATH = "circle:0,-2,1.5"



def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


_ARITY = {"circle": 3, "lissajous": 6, "static": 2, "polyline": -1, "route": -1}
_LISSAJOUS_SAMPLES = 1 << 14


class PathError(ValueError):
    """A path specification that does not parse or describes no valid path."""


@dataclass(frozen=True)
class Path:
    """A parsed path. Use `parse_path`; `kind` and `params` are the parsed specification."""

    kind: str
    params: tuple[float, ...]
    _table: tuple[NDArray[np.float64], NDArray[np.float64]] | None = field(
        default=None, repr=False, compare=False
    )

    @property
    def spec(self) -> str:
        """The canonical specification string (parses back to an equal path)."""
        return self.kind + ":" + ",".join(f"{v:g}" for v in self.params)

    @property
    def length(self) -> float:
        """Length of one lap in grid units (0 for a static path)."""
        if self.kind == "circle":
            return 2.0 * math.pi * self.params[2]
        if self.kind in ("lissajous", "polyline"):
            assert self._table is not None
            return float(self._table[1][-1])
        if self.kind == "route":
            assert self._table is not None
            return float(self._table[0][-1])
        return 0.0

    def lap_time(self, speed: float) -> float:
        """Seconds per lap at `speed` grid units per second (inf for a static path)."""
        if self.length == 0.0:
            return math.inf
        if speed <= 0:
            raise PathError("speed must be > 0 for a moving path")
        return self.length / speed

    def state(self, t: ArrayLike, speed: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Position and velocity at times `t` (s): two arrays of shape t.shape + (2,)."""
        t = np.asarray(t, dtype=float)
        if self.kind == "static":
            pos = np.broadcast_to(np.array(self.params, dtype=float), t.shape + (2,)).copy()
            return pos, np.zeros_like(pos)
        if self.kind == "circle":
            cx, cy, r = self.params
            w = speed / r
            a = w * t
            c, s = np.cos(a), np.sin(a)
            pos = np.stack([cx + r * c, cy + r * s], axis=-1)
            vel = np.stack([-speed * s, speed * c], axis=-1)
            return pos, vel
        if self.kind == "polyline":
            return self._polyline_state(t, speed)
        if self.kind == "route":
            return self._route_state(t, speed)
        return self._lissajous_state(t, speed)

    def position(self, t: ArrayLike, speed: float) -> NDArray[np.float64]:
        """Position at times `t` (s), shape t.shape + (2,)."""
        return self.state(t, speed)[0]

    def velocity(self, t: ArrayLike, speed: float) -> NDArray[np.float64]:
        """Velocity at times `t` (s), shape t.shape + (2,)."""
        return self.state(t, speed)[1]

    def sample(self, n: int = 2000) -> NDArray[np.float64]:
        """`n` points evenly spaced along one lap (for plots and distance checks), shape (n, 2)."""
        if self.kind == "static":
            return np.array([self.params], dtype=float)
        return self.position(np.linspace(0.0, self.length, n, endpoint=False), 1.0)

    def min_distance_to(self, points: ArrayLike) -> float:
        """Smallest distance between the path and any of `points` (K, 2)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        d = np.linalg.norm(self.sample()[:, None, :] - pts[None, :, :], axis=-1)
        return float(d.min())

    def _lissajous_state(
        self, t: NDArray[np.float64], speed: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        cx, cy, ax, ay, fx, fy = self.params
        assert self._table is not None
        s_tab, l_tab = self._table
        total = l_tab[-1]
        dist = speed * t
        laps = np.floor(dist / total)
        s = np.interp(dist - laps * total, l_tab, s_tab)
        ws = 2.0 * math.pi * s
        pos = np.stack([cx + ax * np.cos(fx * ws), cy + ay * np.sin(fy * ws)], axis=-1)
        tang = np.stack([-ax * fx * np.sin(fx * ws), ay * fy * np.cos(fy * ws)], axis=-1)
        norm = np.linalg.norm(tang, axis=-1, keepdims=True)
        vel = speed * tang / np.maximum(norm, 1e-300)
        return pos, vel


    def _polyline_state(
        self, t: NDArray[np.float64], speed: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        assert self._table is not None
        pts, cum = self._table  # (K + 1, 2) closed corner list, (K + 1,) distance at each
        total = cum[-1]
        dist = speed * t
        dist = dist - np.floor(dist / total) * total
        leg = np.clip(np.searchsorted(cum, dist, side="right") - 1, 0, len(cum) - 2)
        start, end = pts[leg], pts[leg + 1]
        seg = (cum[leg + 1] - cum[leg])[..., None]
        direction = (end - start) / seg
        pos = start + direction * (dist - cum[leg])[..., None]
        return pos, speed * direction


    def _route_state(
        self, t: NDArray[np.float64], speed: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        assert self._table is not None
        cum, piece = self._table  # (K + 1,) distance at each piece's start; (K, 7) pieces
        total = cum[-1]
        dist = speed * t
        dist = dist - np.floor(dist / total) * total
        k = np.clip(np.searchsorted(cum, dist, side="right") - 1, 0, len(cum) - 2)
        u = dist - cum[k]  # distance into the piece
        pc = piece[k]
        # a line: start (0, 1), unit direction (2, 3); an arc: centre (0, 1), radius 4,
        # start angle 5, turn sign 6 (+1 counter-clockwise); column 4 is 0 for a line
        r = pc[..., 4]
        arc = r > 0
        ang = pc[..., 5] + pc[..., 6] * u / np.where(arc, r, 1.0)
        lx = pc[..., 0] + pc[..., 2] * u
        ly = pc[..., 1] + pc[..., 3] * u
        ax = pc[..., 0] + r * np.cos(ang)
        ay = pc[..., 1] + r * np.sin(ang)
        pos = np.stack([np.where(arc, ax, lx), np.where(arc, ay, ly)], axis=-1)
        vx = np.where(arc, -pc[..., 6] * np.sin(ang), pc[..., 2])
        vy = np.where(arc, pc[..., 6] * np.cos(ang), pc[..., 3])
        return pos, speed * np.stack([vx, vy], axis=-1)


def _route_table(radius: float, vals: tuple[float, ...]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Lines and corner arcs of a closed polyline rounded with `radius` (see the module doc).

    Raises PathError when two corners' arcs would overlap on a leg.
    """
    pts = np.array(vals, dtype=float).reshape(-1, 2)
    n = len(pts)
    pieces: list[list[float]] = []
    cut = np.zeros(n)  # how far each corner's arc reaches along its two legs
    turn = np.zeros(n)
    for k in range(n):
        a, b, c = pts[k - 1], pts[k], pts[(k + 1) % n]
        d1, d2 = b - a, c - b
        d1, d2 = d1 / np.hypot(*d1), d2 / np.hypot(*d2)
        turn[k] = math.atan2(d1[0] * d2[1] - d1[1] * d2[0], float(d1 @ d2))
        cut[k] = radius * math.tan(abs(turn[k]) / 2.0)
    for k in range(n):  # leg k runs from corner k to corner k + 1
        a, b = pts[k], pts[(k + 1) % n]
        leg = float(np.hypot(*(b - a)))
        if cut[k] + cut[(k + 1) % n] > leg + 1e-9:
            raise PathError(f"path route: radius {radius:g} is too large for the leg from "
                            f"({a[0]:g}, {a[1]:g}) to ({b[0]:g}, {b[1]:g})")
    for k in range(n):
        a, b = pts[k], pts[(k + 1) % n]
        d = (b - a) / np.hypot(*(b - a))
        start = a + d * cut[k]
        length = float(np.hypot(*(b - a))) - cut[k] - cut[(k + 1) % n]
        if length > 1e-12:
            pieces.append([start[0], start[1], d[0], d[1], 0.0, 0.0, 0.0, length])
        j = (k + 1) % n  # the arc round corner j
        if abs(turn[j]) > 1e-12 and radius > 0:
            sign = 1.0 if turn[j] > 0 else -1.0
            normal = np.array([-d[1], d[0]]) * sign  # towards the centre
            entry = b - d * cut[j]
            centre = entry + normal * radius
            a0 = math.atan2(entry[1] - centre[1], entry[0] - centre[0])
            pieces.append([centre[0], centre[1], 0.0, 0.0, radius, a0, sign,
                           radius * abs(turn[j])])
    tab = np.array(pieces)
    cum = np.concatenate([[0.0], np.cumsum(tab[:, 7])])
    return cum, tab[:, :7]


def _polyline_table(vals: tuple[float, ...]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Corners closed back to the first, and the cumulative distance at each corner."""
    pts = np.array(vals, dtype=float).reshape(-1, 2)
    pts = np.vstack([pts, pts[:1]])
    legs = np.hypot(*np.diff(pts, axis=0).T)
    return pts, np.concatenate([[0.0], np.cumsum(legs)])


def _lissajous_table(
    ax: float, ay: float, fx: float, fy: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cumulative arc length over one lap, s ∈ [0, 1], by the trapezoid rule on a fine grid."""
    s = np.linspace(0.0, 1.0, _LISSAJOUS_SAMPLES + 1)
    ws = 2.0 * math.pi * s
    speed = 2.0 * math.pi * np.hypot(ax * fx * np.sin(fx * ws), ay * fy * np.cos(fy * ws))
    seg = 0.5 * (speed[1:] + speed[:-1]) * np.diff(s)
    return s, np.concatenate([[0.0], np.cumsum(seg)])


def parse_path(spec: str) -> Path:
    """Parse `circle:CX,CY,R`, `lissajous:CX,CY,AX,AY,FX,FY`, `static:X,Y` or
    `polyline:X1,Y1,X2,Y2,...`.

    Raises
    ------
    PathError
        With a one-line message naming what is wrong.
    """
    if not isinstance(spec, str) or ":" not in spec:
        raise PathError(
            f"malformed path {spec!r}: expected circle:CX,CY,R, "
            "lissajous:CX,CY,AX,AY,FX,FY, static:X,Y or polyline:X1,Y1,X2,Y2,..."
        )
    kind, _, rest = spec.partition(":")
    kind = kind.strip().lower()
    if kind not in _ARITY:
        raise PathError(f"unknown path kind {kind!r} (circle, lissajous, static or polyline)")
    parts = [p.strip() for p in rest.split(",")]
    if kind == "route":
        if len(parts) < 7 or len(parts) % 2 == 0:
            raise PathError(f"path route takes R then X,Y pairs of at least three points, got "
                            f"{len(parts)} numbers in {spec!r}")
    elif kind == "polyline":
        if len(parts) < 4 or len(parts) % 2:
            raise PathError(f"path polyline takes X,Y pairs of at least two points, got "
                            f"{len(parts)} numbers in {spec!r}")
    elif len(parts) != _ARITY[kind]:
        raise PathError(f"path {kind} takes {_ARITY[kind]} numbers, got {len(parts)} in {spec!r}")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise PathError(f"path {spec!r}: not a number in {rest!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise PathError(f"path {spec!r}: numbers must be finite")
    if kind == "circle":
        if vals[2] <= 0:
            raise PathError(f"path {spec!r}: radius must be > 0")
        return Path(kind, vals)
    if kind == "lissajous":
        _, _, ax, ay, fx, fy = vals
        if ax <= 0 or ay <= 0:
            raise PathError(f"path {spec!r}: amplitudes AX, AY must be > 0")
        if fx <= 0 or fy <= 0 or fx != int(fx) or fy != int(fy):
            raise PathError(f"path {spec!r}: frequencies FX, FY must be positive integers")
        return Path(kind, vals, _lissajous_table(ax, ay, fx, fy))
    if kind == "route":
        if vals[0] < 0:
            raise PathError(f"path {spec!r}: the corner radius R must be >= 0")
        if np.min(np.diff(_polyline_table(vals[1:])[1])) <= 1e-9:
            raise PathError(f"path {spec!r}: two consecutive points are the same (a leg of "
                            "length 0)")
        return Path(kind, vals, _route_table(vals[0], vals[1:]))
    if kind == "polyline":
        table = _polyline_table(vals)
        if np.min(np.diff(table[1])) <= 1e-9:
            raise PathError(f"path {spec!r}: two consecutive points are the same (a leg of "
                            "length 0)")
        return Path(kind, vals, table)
    return Path(kind, vals)
