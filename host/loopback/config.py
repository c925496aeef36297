"""LoopbackConfig (every setting of a loopback run) and ``sim://`` URL parsing.

``config_from_url("sim://?nodes=3&path=circle:0,-2,1.5&seed=1&faults=corrupt=0.01")``;
query keys: nodes, beacons (``X,Y;X,Y;...``), headings (degrees, ``H1,H2,...``), path, speed,
noise, faults, seed, micropython, addresses (``1,2,3``), baud, ppm, echo, rp2040 (the nodes
on the real MicroPython rp2 port in emulated Picos), time_scale, tick_ms, robot (the daemon's
pose socket: the robot's odometry goes there), robot_* (LoopbackConfig) and site (a site file,
host/site.py, or ``warehouse``: beacons, headings, addresses, visibility and the route). A bad
key or value raises ``ValueError`` with one line that names it. ``+`` in a query value is a
plus sign (fault specs use it), not a space.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from urllib.parse import unquote, urlsplit

from host.loopback.faults import parse_faults
from host.scene import DEFAULT_PATH, DEFAULT_SPEED, PAPER_BEACONS, parse_path

__all__ = ["LoopbackConfig", "config_from_url", "site_route", "DEFAULT_BEACONS", "DEFAULT_PATH",
           "DEFAULT_SPEED", "parse_beacons"]

DEFAULT_BEACONS = PAPER_BEACONS  # one default scene for the study and the loopback: host.scene


def _default_beacons(n: int) -> list[tuple[float, float]]:
    """The paper's three beacons, then extra ones on a circle of radius 5 around (0, -2)."""
    out = list(DEFAULT_BEACONS[:n])
    extra = n - len(out)
    for k in range(extra):
        a = 2 * math.pi * (k + 0.5) / extra
        out.append((round(5 * math.cos(a), 3), round(-2 + 5 * math.sin(a), 3)))
    return out


@dataclass
class LoopbackConfig:
    """Settings of one loopback.

    nodes, addresses   number of emulated beacon nodes and their bus addresses (default 1..N)
    beacons            beacon positions, grid units (default: the paper's three)
    headings_deg       heading offset of each beacon's stepper frame, degrees CCW (default 0):
                       global bearing = stepper angle + heading
    path, speed        the robot's path (host.scene grammar) and speed (grid units/s)
    noise              photodiode noise sigma in ADC counts (None: the simboard's default)
    faults             fault spec (host.loopback.faults grammar)
    seed               every random draw (optics noise, clock offsets, faults) follows it
    virtual_time       True: no pty, the host side is driven by the Python API (tests, benches)
    micropython        run the nodes in the MicroPython WebAssembly port (Node.js)
    baud               bus bit rate, bytes take 10 bits (0: bytes move instantly)
    clock_ppm          each node's crystal is off by a seeded drift within +-clock_ppm
    echo               the host hears its own frames, as on a half-duplex line
    link               path of the stable symlink to the pty (default: in a temp dir)
    tick_ms            engine granularity, ms: wall-clock mode advances at least this much at
                       once; emulated-clock mode advances in quanta of exactly this much
                       emulated time, passing host bytes in and out between quanta
    rp2040             the nodes are the firmware on MicroPython's rp2 port in emulated Picos
                       (host.loopback.rp2040); implies the emulated clock
    time_scale         None: the engine follows the wall clock (CPython/WebAssembly nodes).
                       A number s in (0, 1]: the emulated clock (host.emuclock) — the server
                       advances emulated time no faster than s x wall time (as fast as it can
                       when the nodes are slower) and publishes it; the daemon's event loop
                       runs on it. rp2040 without time_scale means 1.0 (never ahead of the wall)
    clock              where the emulated clock is published (default: beside the link,
                       LINK.clock); only with the emulated clock
    follow             another loopback's published clock (its ``clock``): this one runs on
                       the emulated clock never ahead of that one (catching up as fast as it
                       can), so one daemon's event loop can run several sim:// buses on the
                       first's clock; implies the emulated clock
    robot              the daemon's pose socket (unix path or HOST:PORT): the robot's wheel
                       odometry and gyro are sent there (host.loopback.robot), at
                       robot_rate_hz, robot_lag_ms +- robot_jitter_ms late, wheel slip
                       robot_slip, track robot_track, gyro bias robot_bias_dps;
                       robot_wheels: left/right wheel speeds instead of v and w
    optics             extra SimBoard keyword arguments (beam width, amplitude, ...)
    node_factory       "module:function" building (board, node) for one address instead of the
                       firmware (tests use a stand-in node); see nodes.CPythonGroup
    site               a site file (host/site.py; "warehouse" = the shipped one): the nodes,
                       their positions, headings and addresses come from it (unless given), a
                       beacon sees the robot only where the site says, and its robot route is
                       the default path
    site_bus           with a site: emulate only the beacons wired to this bus label (the
                       site's ``bus``), one sim:// per bus of a daemon with several (URL key
                       ``bus``)
    v1                 addresses whose firmware speaks protocol version 1 only (setting
                       proto_max = 1: no POLL), for a mixed bus (CPython nodes)
    """

    nodes: int = 3
    beacons: list[tuple[float, float]] | None = None
    headings_deg: list[float] | None = None
    path: str = DEFAULT_PATH
    speed: float = DEFAULT_SPEED
    noise: float | None = None
    faults: str = ""
    seed: int = 0
    virtual_time: bool = False
    micropython: bool = False
    addresses: list[int] | None = None
    baud: int = 115200
    clock_ppm: float = 20.0
    echo: bool = False
    link: str | None = None
    tick_ms: float = 1.0
    optics: dict[str, float] = field(default_factory=dict)
    node_factory: str | None = None
    rp2040: bool = False
    time_scale: float | None = None
    clock: str | None = None
    follow: str | None = None
    site: str | None = None
    site_bus: str | None = None
    v1: list[int] = field(default_factory=list)
    robot: str | None = None
    robot_rate_hz: float = 50.0
    robot_lag_ms: float = 0.0
    robot_jitter_ms: float = 0.0
    robot_slip: float = 0.02
    robot_track: float = 1.0
    robot_bias_dps: float = 0.5
    robot_wheels: bool = False

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Fill defaults and check every field; raises ValueError naming the field."""
        if self.site_bus is not None and self.site is None:
            raise ValueError(f"bus={self.site_bus}: only with a site (site=FILE)")
        if self.site is not None:
            self._from_site()
        if not isinstance(self.nodes, int) or not 1 <= self.nodes <= 254:
            raise ValueError(f"nodes={self.nodes!r}: expected an integer 1..254")
        n = self.nodes
        if self.beacons is None:
            self.beacons = _default_beacons(n)
        self.beacons = [(float(x), float(y)) for x, y in self.beacons]
        if len(self.beacons) != n:
            raise ValueError(f"beacons: {len(self.beacons)} positions for {n} nodes")
        if len(set(self.beacons)) != n:
            raise ValueError("beacons: two beacons at the same position")
        if self.headings_deg is None:
            self.headings_deg = [0.0] * n
        self.headings_deg = [float(h) for h in self.headings_deg]
        if len(self.headings_deg) != n:
            raise ValueError(f"headings: {len(self.headings_deg)} values for {n} nodes")
        if self.addresses is None:
            self.addresses = list(range(1, n + 1))
        self.addresses = [int(a) for a in self.addresses]
        if len(self.addresses) != n or len(set(self.addresses)) != n:
            raise ValueError(f"addresses: need {n} distinct addresses")
        if any(not 1 <= a <= 254 for a in self.addresses):
            raise ValueError("addresses: each must be within 1..254")
        self.v1 = [int(a) for a in self.v1]
        if any(a not in self.addresses for a in self.v1):
            raise ValueError(f"v1: {self.v1} names an address that is not a node")
        if self.v1 and (self.micropython or self.rp2040):
            raise ValueError("v1: only with the CPython nodes")
        if not (math.isfinite(self.speed) and self.speed >= 0):
            raise ValueError(f"speed={self.speed}: expected a finite number >= 0")
        if self.noise is not None and not (math.isfinite(self.noise) and self.noise >= 0):
            raise ValueError(f"noise={self.noise}: expected ADC counts >= 0")
        if self.baud < 0:
            raise ValueError(f"baud={self.baud}: expected >= 0")
        if not 0 <= self.clock_ppm <= 1000:
            raise ValueError(f"ppm={self.clock_ppm}: expected 0..1000")
        if not 0.1 <= self.tick_ms <= 100:
            raise ValueError(f"tick_ms={self.tick_ms}: expected 0.1..100")
        if self.time_scale is not None:
            if not (math.isfinite(self.time_scale) and 0 < self.time_scale <= 1):
                raise ValueError(f"time_scale={self.time_scale}: expected a number in (0, 1]")
        if self.rp2040 and self.faults:
            raise ValueError("faults: not available with rp2040 nodes (the emulated Picos' "
                             "bus injects none)")
        if self.rp2040 and self.micropython:
            raise ValueError("rp2040 and micropython: pick one kind of node")
        if self.clock is not None and not self.emulated_clock:
            raise ValueError("clock: only with the emulated clock (rp2040 or time_scale)")
        for name in ("robot_rate_hz", "robot_track"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v}: expected a number > 0")
        for name in ("robot_lag_ms", "robot_jitter_ms", "robot_slip", "robot_bias_dps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}={v}: expected a number >= 0")
        if self.robot_jitter_ms > self.robot_lag_ms:
            raise ValueError("robot_jitter_ms: must not exceed robot_lag_ms (no sample is "
                             "sent before it was measured)")
        parse_path(self.path)  # PathError (a ValueError) naming what is wrong
        plan = parse_faults(self.faults)
        unknown = plan.addresses - set(self.addresses)
        if unknown:
            raise ValueError(f"faults: no node at address {min(unknown)}")

    def _from_site(self) -> None:
        """Fill nodes, beacons, headings and addresses from the site file (SiteError is a
        ValueError naming the file and key)."""
        from host.site import WAREHOUSE, load_site

        if self.site == "warehouse":
            self.site = WAREHOUSE
        assert self.site is not None
        site = load_site(self.site)
        if self.site_bus is not None:
            site = site.only_bus(self.site_bus)
        # one emulated bus carries every beacon of every bus: addresses must differ (below)
        self.nodes = site.n
        if self.beacons is None:
            self.beacons = [(float(x), float(y)) for x, y in site.positions]
        if self.headings_deg is None:
            self.headings_deg = [math.degrees(h) for h in site.headings_rad]
        if self.addresses is None:
            self.addresses = site.addresses
        # the route: the site's, unless another path was given (the default circle lies
        # outside most sites' floors)
        if self.path == DEFAULT_PATH and site.path:
            self.path = site.path
            if self.speed == DEFAULT_SPEED and site.speed:
                self.speed = site.speed

    @property
    def emulated_clock(self) -> bool:
        """True when the session runs on the published emulated clock (host.emuclock)."""
        return self.rp2040 or self.time_scale is not None or self.follow is not None

    @property
    def scale(self) -> float:
        """The cap on emulated seconds per wall second (emulated-clock mode)."""
        return 1.0 if self.time_scale is None else self.time_scale

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> LoopbackConfig:
        d = dict(d)
        if d.get("beacons") is not None:
            d["beacons"] = [tuple(b) for b in d["beacons"]]
        return cls(**d)


def parse_beacons(text: str) -> list[tuple[float, float]]:
    """``"X,Y;X,Y;..."`` -> [(x, y), ...]."""
    out = []
    for part in text.split(";"):
        if not part.strip():
            continue
        xy = part.split(",")
        try:
            if len(xy) != 2:
                raise ValueError
            x, y = float(xy[0]), float(xy[1])
        except ValueError:
            raise ValueError(f"beacons: bad position {part.strip()!r} (expected X,Y)") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"beacons: bad position {part.strip()!r}")
        out.append((x, y))
    if not out:
        raise ValueError("beacons: expected X,Y;X,Y;...")
    return out


def _floats(key: str, text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{key}={text}: expected comma-separated numbers") from None


def _bool(key: str, text: str) -> bool:
    t = text.strip().lower()
    if t in ("1", "true", "yes", "on", ""):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"{key}={text}: expected 1 or 0")


def _int(key: str, text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"{key}={text}: expected an integer") from None


def _float(key: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{key}={text}: expected a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{key}={text}: expected a finite number")
    return v


def site_route(site: str) -> tuple[str, float | None]:
    """The site's robot route (else the default path) and speed (None: not given)."""
    from host.site import WAREHOUSE, load_site

    s = load_site(WAREHOUSE if site == "warehouse" else site)
    return s.path or DEFAULT_PATH, s.speed


def config_from_url(url: str, **overrides: object) -> LoopbackConfig:
    """Parse ``sim://?key=value&...`` into a LoopbackConfig (keys in the module docstring).

    ``overrides`` set fields the URL cannot (e.g. ``virtual_time=True``).
    """
    parts = urlsplit(url)
    if parts.scheme != "sim":
        raise ValueError(f"{url!r}: not a sim:// URL")
    if parts.netloc or parts.path.strip("/"):
        raise ValueError(f"{url!r}: expected sim://?key=value&... (nothing before '?')")
    kw: dict[str, object] = {}
    for item in parts.query.split("&"):
        if not item:
            continue
        key, _, value = item.partition("=")
        key, value = unquote(key).strip().lower(), unquote(value).strip()
        if key == "nodes":
            kw["nodes"] = _int(key, value)
        elif key == "beacons":
            kw["beacons"] = parse_beacons(value)
        elif key in ("headings", "headings_deg"):
            kw["headings_deg"] = _floats(key, value)
        elif key == "path":
            kw["path"] = value
        elif key == "speed":
            kw["speed"] = _float(key, value)
        elif key == "noise":
            kw["noise"] = _float(key, value)
        elif key == "faults":
            kw["faults"] = value
        elif key == "seed":
            kw["seed"] = _int(key, value)
        elif key in ("micropython", "mp"):
            kw["micropython"] = _bool(key, value)
        elif key == "addresses":
            kw["addresses"] = [_int(key, v) for v in value.split(",") if v.strip()]
        elif key == "baud":
            kw["baud"] = _int(key, value)
        elif key == "ppm":
            kw["clock_ppm"] = _float(key, value)
        elif key == "echo":
            kw["echo"] = _bool(key, value)
        elif key == "rp2040":
            kw["rp2040"] = _bool(key, value)
        elif key in ("time_scale", "scale"):
            kw["time_scale"] = _float(key, value)
        elif key == "tick_ms":
            kw["tick_ms"] = _float(key, value)
        elif key == "site":
            kw["site"] = value
        elif key == "bus":
            kw["site_bus"] = value
        elif key == "follow":
            kw["follow"] = value
        elif key == "clock":
            kw["clock"] = value
        elif key == "v1":
            kw["v1"] = [_int(key, v) for v in value.split(",") if v.strip()]
        elif key == "robot":
            kw["robot"] = value
        elif key in ("robot_rate_hz", "robot_lag_ms", "robot_jitter_ms", "robot_slip",
                     "robot_track", "robot_bias_dps"):
            kw[key] = _float(key, value)
        elif key == "robot_wheels":
            kw[key] = _bool(key, value)
        else:
            raise ValueError(
                f"sim:// URL: unknown key {key!r} (known: nodes, beacons, headings, path, "
                "speed, noise, faults, seed, micropython, addresses, baud, ppm, echo, rp2040, "
                "time_scale, tick_ms, robot, robot_rate_hz, robot_lag_ms, robot_jitter_ms, "
                "robot_slip, robot_track, robot_bias_dps, robot_wheels, site, bus, follow, "
                "clock, v1)"
            )
    if "site" in kw:
        path, speed = site_route(str(kw["site"]))
        kw.setdefault("path", path)
        if speed is not None:
            kw.setdefault("speed", speed)
    if "nodes" not in kw:
        for k in ("beacons", "headings_deg", "addresses"):
            if k in kw:
                kw["nodes"] = len(kw[k])  # type: ignore[arg-type]
                break
    kw.update(overrides)
    return LoopbackConfig(**kw)  # type: ignore[arg-type]
