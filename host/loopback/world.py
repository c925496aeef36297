"""The loopback's world: beacon positions and heading offsets, the robot on its path, and what
each beacon's photodiode can see of it (angle in the beacon's stepper frame and range).

Geometry per DESIGN.md: global bearing theta_i = atan2(y - B_iy, x - B_ix); the stepper frame of
beacon i is the global frame rotated by heading h_i, so its stepper angle is theta_i - h_i.
Paths come from host.scene (the study's grammar too); the world never re-implements them.
With a site (`LoopbackConfig.site`, host/site.py) a beacon sees the robot only within its range
and field of view and with no obstacle between them; where it cannot, its photodiode sees no
lobe (the firmware then loses the track and scans, as it does for a hidden node).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from host.loopback.config import LoopbackConfig
from host.scene import parse_path, wrap_pi
from host.site import Site, load_site

__all__ = ["World"]

_RATE = 1000.0  # fast-position table: points per second
_BLOCK_BITS = 10
_BLOCK = 1 << _BLOCK_BITS


class World:
    """Beacons, headings and the robot's path, all as functions of world time (seconds)."""

    def __init__(self, cfg: LoopbackConfig) -> None:
        self.cfg = cfg
        self.beacons: list[tuple[float, float]] = list(cfg.beacons or [])
        self.headings: list[float] = [math.radians(h) for h in cfg.headings_deg or []]
        self.path = parse_path(cfg.path)
        self.speed = cfg.speed
        self.hidden: set[int] = set()  # beacon indices that cannot see the robot now
        self.site: Site | None = load_site(cfg.site) if cfg.site else None
        if self.site is not None and cfg.site_bus is not None:
            self.site = self.site.only_bus(cfg.site_bus)  # node i is the bus's beacon i
        self._block = None
        self._xs: list[float] = []
        self._ys: list[float] = []

    def pose(self, t: float) -> tuple[float, float, float, float]:
        """Ground-truth (x, y, vx, vy) at world time t (s), exact (host.scene)."""
        pos, vel = self.path.state(float(t), self.speed)
        return float(pos[0]), float(pos[1]), float(vel[0]), float(vel[1])

    def position(self, t: float) -> tuple[float, float]:
        """(x, y) at t, fast: linear interpolation between exact points 1 ms apart (the
        error on the default circle is ~1e-8 grid units). The optics call this per sample."""
        k = t * _RATE
        i = math.floor(k)
        b = i >> _BLOCK_BITS
        if b != self._block:
            ts = (np.arange(_BLOCK + 1) + (b << _BLOCK_BITS)) / _RATE
            pos, _ = self.path.state(ts, self.speed)
            self._xs, self._ys = pos[:, 0].tolist(), pos[:, 1].tolist()
            self._block = b
        j = i - (b << _BLOCK_BITS)
        f = k - i
        xs, ys = self._xs, self._ys
        x0, y0 = xs[j], ys[j]
        return x0 + (xs[j + 1] - x0) * f, y0 + (ys[j + 1] - y0) * f

    def bearing(self, i: int, t: float) -> float:
        """Global bearing from beacon i to the robot at time t, radians in [-pi, pi)."""
        x, y, _, _ = self.pose(t)
        bx, by = self.beacons[i]
        return math.atan2(y - by, x - bx)

    def stepper_view(self, i: int, t: float) -> tuple[float, float] | None:
        """(angle in beacon i's stepper frame, range) of the robot at t, None when hidden."""
        if i in self.hidden:
            return None
        x, y = self.position(t)
        if self.site is not None and not self.site.sees(i, x, y):
            return None
        bx, by = self.beacons[i]
        dx, dy = x - bx, y - by
        return wrap_pi(math.atan2(dy, dx) - self.headings[i]), math.hypot(dx, dy)

    def views(self, i: int, ts: np.ndarray) -> tuple[list[float], list[float]]:
        """Beacon i's stepper-frame angles (not wrapped) and ranges of the robot at world
        times ts (s), exact and vectorised; where the site says beacon i cannot see the robot
        the range is inf (no lobe); hiding is the caller's business."""
        pos, _ = self.path.state(ts, self.speed)
        bx, by = self.beacons[i]
        dx, dy = pos[:, 0] - bx, pos[:, 1] - by
        rng = np.hypot(dx, dy)
        if self.site is not None:
            rng = np.where(self.site.visible_from(i, pos), rng, np.inf)
        return (np.arctan2(dy, dx) - self.headings[i]).tolist(), rng.tolist()

    def target_fn(self, i: int, world_time: Callable[[int], float]) -> Callable:
        """A SimBoard target for beacon i: fn(t_us node clock) -> (angle, range) | None.

        ``world_time`` maps the node's µs clock to world seconds (offset, drift, wrap).
        """
        view = self.stepper_view

        def target(t_us: int) -> tuple[float, float] | None:
            return view(i, world_time(t_us))

        return target
