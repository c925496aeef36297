"""The daemon's configuration: TOML (read with tomllib) into frozen dataclasses, validated.

Every option has a default (the paper's three beacons at addresses 1-3), a file overrides the
defaults and command-line options override the file. Anything invalid raises ``ConfigError``
naming the dotted key and the problem, before the daemon touches the bus. The commented example
is ``optiloc.example.toml`` at the top of the repository.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from host.errors import ConfigError

#: Estimator methods the daemon accepts (host.estimator.make_estimator names).
METHODS = (
    "mins-fixed", "mins-variable", "avg-fixed", "avg-variable",
    "ekf-angle", "ml-static", "bearing-filter", "mins-fixed-int",
)
LOG_LEVELS = ("debug", "info", "warning", "error", "critical")
DEFAULT_TCP = "127.0.0.1:4747"
PAPER_BEACONS = ((1, (-3.0, -3.0)), (2, (0.0, 0.0)), (3, (3.0, -3.0)))
#: A config file larger than this is refused unread (``--config /dev/zero`` must not eat RAM).
MAX_CONFIG_BYTES = 1 << 20
#: Bits one poll takes on a UART at least: a GET_BEARING request (10 bytes framed) and its
#: BEARING reply (57 bytes), 10 bit times per byte. ``rate_hz x beacons x POLL_BITS`` above the
#: baud rate asks for more polls than the line can carry.
POLL_BITS = (10 + 57) * 10
RATE_MIN_HZ = 0.1  # slower than this, every pose would be stale before the next bearing
RATE_MAX_HZ = 2000.0  # the bus master's per-node ceiling on an unpaced link (socket://, sim://)
#: Bounds on a measurement covariance R (grid units^2): outside, no fix could ever pass (R huge:
#: "no pose forever") or the filter would trust a bearing beyond floating-point sense.
R_MIN = 1e-12
R_MAX = 1e4
_OCTAL_MODE = re.compile(r"0?[0-7]{3}")


def default_unix_path() -> str:
    """Where the unix socket goes when nothing says: /run/optiloc for root, else per user."""
    if os.geteuid() == 0:
        return "/run/optiloc/optiloc.sock"
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isdir(runtime):
        return os.path.join(runtime, "optiloc.sock")
    return f"/tmp/optiloc-{os.geteuid()}.sock"


@dataclass(frozen=True)
class BeaconConfig:
    """One beacon node: bus address, world position, heading offset and bearing noise."""

    address: int
    position: tuple[float, float]
    heading_rad: float = 0.0  # global azimuth of the stepper frame's zero, CCW from +x
    sigma_rad: float = math.radians(1.0)
    bus: int = 0  # which bus it is on (an index into Config.buses); addresses are per bus

    @property
    def name(self) -> str:
        """How the daemon names the beacon: ``BUS:ADDRESS`` (``0:3``: address 3 on bus 0)."""
        return f"{self.bus}:{self.address}"


@dataclass(frozen=True)
class BusConfig:
    """The bus master: link, polling schedule, timeouts, retries and backoff."""

    url: str = "sim://"
    baud: int = 115200
    rs485: bool = False  # kernel RS-485 direction control on the host UART
    rate_hz: float = 50.0  # GET_BEARING polls per node per second
    timeout_s: float = 0.03  # per request attempt
    retries: int = 2  # extra attempts after the first
    offline_after: int = 3  # consecutive failed polls before a node is offline ...
    offline_after_s: float = 0.0  # ... and no answer from it for this long (0: no floor)
    reprobe_min_s: float = 0.2
    reprobe_max_s: float = 5.0
    home_timeout_s: float = 10.0  # how long a node may stay HOMING
    hint_interval_s: float = 0.25  # HINT a TRACKING node this often (SCANNING/LOST: 20/s)
    sync_interval_s: float = 1.0  # SYNC broadcast period (0 = never)
    reopen_min_s: float = 0.2  # port reopen backoff after it vanished
    reopen_max_s: float = 5.0
    protocol: int = 2  # newest protocol version used (1: GET_BEARING only, even to v2 nodes)
    poll_rounds: int = 1  # v2: each POLL asks every node for this many bearings
    #: v2: how late a node may start in its slot (its loop's jitter); widens every slot
    slot_margin_s: float = 500e-6
    #: v2: read the port once a POLL's schedule is over, not as each reply arrives
    batch_reads: bool = True


#: estimator.publish: when poses go out (EstimatorConfig.publish)
PUBLISH = ("cycle", "bearing")
#: estimator.epochs: what one epoch of a pair method (or ml-static) holds (EstimatorConfig.epochs)
EPOCHS = ("cycle", "bearing")


@dataclass(frozen=True)
class EstimatorConfig:
    """Which estimator, its Q/R, other make_estimator options, and staleness."""

    method: str = "mins-fixed"
    # White-acceleration density, grid units^2/s^3; None = the method's own default
    # (host.estimator EstimatorOptions.q: 0.02 for the CV model, 0.005 for bearing-filter's CT).
    q: float | None = None
    R: tuple[tuple[float, float], tuple[float, float]] | None = None  # R_c, grid units^2
    max_age_s: float = 0.15  # a bearing older than this no longer joins a fix (see
    # default_max_age: 2.5 poll periods when polling is slower than 16.7 Hz)
    stale_after_s: float = 1.0  # no bearing for this long: poses are `stale`
    reset_after_s: float = 5.0  # no bearing for this long: the track restarts from scratch
    options: dict[str, Any] = field(default_factory=dict)  # more make_estimator options
    #: "cycle": one pose per POLL (its bearings fused as they come, the newest estimate out
    #: when the POLL is over); "bearing": one pose per bearing (v1 nodes always)
    publish: str = "cycle"
    #: with publish = "cycle": "cycle" fuses a POLL's bearings as one epoch when it is over
    #: (at the newest bearing's time, the others aligned along the track; README "One epoch
    #: per POLL"), "bearing" each bearing as its own epoch; the bearing filters (ekf-angle,
    #: bearing-filter) update on every bearing either way
    epochs: str = "cycle"


@dataclass(frozen=True)
class ServerConfig:
    """The pose server: addresses and the per-client flow control."""

    listen: str = DEFAULT_TCP  # HOST:PORT, "" = no TCP
    unix: str = field(default_factory=default_unix_path)  # "" = no unix socket
    unix_mode: int = 0o660
    queue_max: int = 256  # lines queued for a client that is not reading; oldest dropped
    queue_bytes: int = 64 * 1024  # ... and at most this many bytes of them per client
    total_queue_bytes: int = 16 * 1024 * 1024  # ... and over all clients together
    drop_after_s: float = 5.0  # a client that has not read for this long is disconnected
    max_clients: int = 1024
    max_line: int = 4096  # longest request line accepted, bytes
    heartbeat_s: float = 1.0  # while stale, POSE is repeated this often to watchers
    # Fan-out coalescing: poses made within this long after a write to the watchers wait for
    # the window's end and go out together (one write per client); 0 = every loop turn.
    coalesce_s: float = 0.0
    # Request budget: a token bucket per client (rate per second, burst) and one shared by
    # all clients. Over its own budget a client gets one ERROR and is read at that rate.
    # Defaults: a ?NODES reply costs ~0.1 ms, so the shared budget (?NODES counts 5) bounds
    # what all clients together can take to ~3% of a core.
    request_rate: float = 100.0
    request_burst: int = 200
    total_request_rate: float = 1000.0


@dataclass(frozen=True)
class Ros2Config:
    """ROS 2 topics over DDS (host.ros2, the ``ros2`` extra); off unless enabled.

    Names follow ROS: relative ones go under ``namespace``, absolute ones (``/diagnostics``)
    stay. ``domain_id`` is ``ROS_DOMAIN_ID`` from the environment unless the file sets it.
    """

    enabled: bool = False
    namespace: str = ""
    domain_id: int = 0
    localhost_only: bool = True  # loopback interface only; false: the network
    frame_id: str = "map"
    pose_topic: str = "optiloc/pose"
    beacons_topic: str = "optiloc/beacons"
    diagnostics_topic: str = "/diagnostics"
    diagnostics_period_s: float = 1.0
    # Writer history (keep-last): how many unacknowledged poses a slow reader may fall behind
    # before it loses the oldest; depth is not matched against readers (rmw's default is 10).
    history_depth: int = 100
    odom_topic: str = ""  # nav_msgs/Odometry to feed the filter ("" = none)


@dataclass(frozen=True)
class LiveConfig:
    """The live Foxglove view (host.live, the ``live`` extra): a WebSocket server."""

    listen: str = ""  # HOST:PORT, "" = off
    scene_rate_hz: float = 10.0  # rays, ellipse, trail redrawn at most this often
    trail_s: float = 30.0  # length of the drawn trail


@dataclass(frozen=True)
class InputsConfig:
    """The robot's own sensors over the pose socket (?ODOM, ?IMU) or from Python
    (host.daemon.inputs): off unless ``enabled``; noise models the pose filter uses."""

    enabled: bool = False  # accept ?ODOM / ?IMU (the socket may be shared: off by default)
    lag_s: float = 0.3  # an input up to this old (host clock) is still fused, at its own time
    future_s: float = 0.1  # an input more than this in the future is counted, not fused
    track: float | None = None  # wheel track (grid units): ?ODOM left/right wheel speeds
    slip: float = 0.02  # wheel-speed noise, a fraction of each wheel's speed (1 sigma)
    v_sigma: float = 0.005  # ... plus this floor, grid units/s
    w_sigma: float = 0.005  # yaw-rate floor of odometry without a track width, rad/s
    gyro_sigma: float = 0.005  # gyro yaw-rate noise per sample, rad/s
    gyro_bias_sigma: float = 0.02  # prior sigma of the gyro's bias, rad/s
    gyro_bias_walk: float = 1e-6  # random walk of the bias, rad^2/s^3
    odom_timeout_s: float = 0.5  # no odometry for this long: poses from the bearings alone


@dataclass(frozen=True)
class Config:
    """Everything the daemon needs, in one object."""

    grid_unit_m: float = 0.23
    log_level: str = "info"
    beacons: tuple[BeaconConfig, ...] = tuple(
        BeaconConfig(a, p) for a, p in PAPER_BEACONS
    )
    bus: BusConfig = field(default_factory=BusConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    server: ServerConfig = field(default_factory=ServerConfig)
    ros2: Ros2Config = field(default_factory=Ros2Config)
    live: LiveConfig = field(default_factory=LiveConfig)
    inputs: InputsConfig = field(default_factory=InputsConfig)

    #: further buses ([[buses]] in the file, or --bus given more than once); ``bus`` is the first
    extra_buses: tuple[BusConfig, ...] = ()
    #: the site file the beacons came from (``site = "FILE"``, ``--site``); None: none
    site: str | None = None
    #: that file read (host.site.Site): the daemon's visibility rule; None without a site
    site_map: Any = field(default=None, compare=False, repr=False)

    @property
    def buses(self) -> tuple[BusConfig, ...]:
        """Every bus, in index order (a beacon's ``bus`` indexes this)."""
        return (self.bus, *self.extra_buses)

    def beacon_index(self, address: int, bus: int = 0) -> int:
        for i, b in enumerate(self.beacons):
            if b.address == address and b.bus == bus:
                return i
        raise KeyError(address)


# ---------------------------------------------------------------------------- validation

def _num(raw: dict[str, Any], key: str, path: str, default: float, *, lo: float | None = None,
         hi: float | None = None, lo_open: bool = False) -> float:
    v = raw.pop(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ConfigError(f"{path}{key}", f"must be a number, got {_show(v)}")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"{path}{key}", "must be finite")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ConfigError(f"{path}{key}", f"must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise ConfigError(f"{path}{key}", f"must be <= {hi:g}, got {v:g}")
    return v


def _int(raw: dict[str, Any], key: str, path: str, default: int, *, lo: int | None = None,
         hi: int | None = None) -> int:
    v = raw.pop(key, default)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{path}{key}", f"must be an integer, got {_show(v)}")
    if lo is not None and v < lo:
        raise ConfigError(f"{path}{key}", f"must be >= {lo}, got {v}")
    if hi is not None and v > hi:
        raise ConfigError(f"{path}{key}", f"must be <= {hi}, got {v}")
    return v


def _str(raw: dict[str, Any], key: str, path: str, default: str) -> str:
    v = raw.pop(key, default)
    if not isinstance(v, str):
        raise ConfigError(f"{path}{key}", f"must be a string, got {_show(v)}")
    return v


def _bool(raw: dict[str, Any], key: str, path: str, default: bool) -> bool:
    v = raw.pop(key, default)
    if not isinstance(v, bool):
        raise ConfigError(f"{path}{key}", f"must be true or false, got {_show(v)}")
    return v


def _table(raw: dict[str, Any], key: str, path: str) -> dict[str, Any]:
    v = raw.pop(key, {})
    if not isinstance(v, dict):
        raise ConfigError(f"{path}{key}", f"must be a table, got {_show(v)}")
    return dict(v)


def _no_extra(raw: dict[str, Any], path: str) -> None:
    if raw:
        key = sorted(raw)[0]
        raise ConfigError(f"{path}{key}", "unknown key")


def _show(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def parse_hostport(text: str, key: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT`` too) -> (host, port); ConfigError naming ``key``."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ConfigError(key, f"must be HOST:PORT, got {text!r}")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    p = int(port)
    if not 0 <= p <= 65535:
        raise ConfigError(key, f"port must be 0..65535, got {p}")
    return host, p


def _beacons(items: Any, n_buses: int = 1) -> tuple[BeaconConfig, ...]:
    if not isinstance(items, list) or not items:
        raise ConfigError("beacons", "must be a non-empty array of tables ([[beacons]])")
    out: list[BeaconConfig] = []
    seen: set[tuple[int, int]] = set()
    for n, item in enumerate(items):
        path = f"beacons[{n}]."
        if not isinstance(item, dict):
            raise ConfigError(f"beacons[{n}]", "must be a table")
        raw = dict(item)
        bus = _int(raw, "bus", path, 0, lo=0, hi=max(n_buses - 1, 0))
        addr = _int(raw, "address", path, n + 1, lo=1, hi=254)
        if (bus, addr) in seen:
            raise ConfigError(f"{path}address", f"duplicate address {addr} on bus {bus}")
        seen.add((bus, addr))
        pos = raw.pop("position", None)
        if (not isinstance(pos, list) or len(pos) != 2
                or not all(isinstance(c, int | float) and not isinstance(c, bool)
                           and math.isfinite(c) and abs(c) <= 1e6 for c in pos)):
            raise ConfigError(f"{path}position", f"must be [x, y] in grid units, got {_show(pos)}")
        heading = _num(raw, "heading_deg", path, 0.0, lo=-360.0, hi=360.0)
        # (0.0001 deg: a smaller sigma squares to an information beyond float sense)
        sigma = _num(raw, "sigma_deg", path, 1.0, lo=1e-4, hi=45.0)
        _no_extra(raw, path)
        out.append(BeaconConfig(addr, (float(pos[0]), float(pos[1])),
                                math.radians(heading), math.radians(sigma), bus))
    if len(out) < 2:
        raise ConfigError("beacons", "at least two beacons are needed to triangulate")
    pts = {b.position for b in out}
    if len(pts) != len(out):
        raise ConfigError("beacons", "two beacons share one position")
    return tuple(out)


def _bus(raw: dict[str, Any], p: str = "bus.", d: BusConfig | None = None) -> BusConfig:
    """One bus's table (``p`` names it in errors); missing keys take ``d``'s values."""
    d = d or BusConfig()
    url = _str(raw, "url", p, d.url).strip()
    if not url:
        raise ConfigError(f"{p}url", "must not be empty")
    cfg = BusConfig(
        url=url,
        baud=_int(raw, "baud", p, d.baud, lo=300, hi=20_000_000),
        rs485=_bool(raw, "rs485", p, d.rs485),
        rate_hz=_num(raw, "rate_hz", p, d.rate_hz, lo=RATE_MIN_HZ, hi=RATE_MAX_HZ),
        timeout_s=_num(raw, "timeout_ms", p, d.timeout_s * 1e3, lo=0.1, hi=60_000.0) / 1e3,
        retries=_int(raw, "retries", p, d.retries, lo=0, hi=100),
        offline_after=_int(raw, "offline_after", p, d.offline_after, lo=1, hi=10_000),
        offline_after_s=_num(raw, "offline_after_s", p, d.offline_after_s, lo=0.0, hi=3600.0),
        # timers: at least 10 ms (a shorter one is a busy loop), at most an hour
        reprobe_min_s=_num(raw, "reprobe_min_s", p, d.reprobe_min_s, lo=0.01, hi=3600.0),
        reprobe_max_s=_num(raw, "reprobe_max_s", p, d.reprobe_max_s, lo=0.01, hi=3600.0),
        home_timeout_s=_num(raw, "home_timeout_s", p, d.home_timeout_s, lo=0.01, hi=3600.0),
        hint_interval_s=_num(raw, "hint_interval_s", p, d.hint_interval_s, lo=0.0, hi=3600.0),
        sync_interval_s=_sync(raw, p, d.sync_interval_s),
        reopen_min_s=_num(raw, "reopen_min_s", p, d.reopen_min_s, lo=0.01, hi=3600.0),
        reopen_max_s=_num(raw, "reopen_max_s", p, d.reopen_max_s, lo=0.01, hi=3600.0),
        protocol=_int(raw, "protocol", p, d.protocol, lo=1, hi=2),
        poll_rounds=_int(raw, "poll_rounds", p, d.poll_rounds, lo=1, hi=255),
        slot_margin_s=_num(raw, "slot_margin_us", p, d.slot_margin_s * 1e6, lo=0.0,
                           hi=100_000.0) / 1e6,
        batch_reads=_bool(raw, "batch_reads", p, d.batch_reads),
    )
    _no_extra(raw, p)
    if cfg.reprobe_max_s < cfg.reprobe_min_s:
        raise ConfigError(f"{p}reprobe_max_s", f"must be >= {p}reprobe_min_s")
    if cfg.reopen_max_s < cfg.reopen_min_s:
        raise ConfigError(f"{p}reopen_max_s", f"must be >= {p}reopen_min_s")
    return cfg


def _buses(raw: dict[str, Any], first: BusConfig) -> tuple[BusConfig, ...]:
    """``[[buses]]``: each table overrides [bus]'s values; absent: the one [bus]."""
    items = raw.pop("buses", None)
    if items is None:
        return (first,)
    if not isinstance(items, list) or not items or len(items) > 16:
        raise ConfigError("buses", "must be an array of 1..16 tables ([[buses]])")
    out = []
    urls: set[str] = set()
    for k, item in enumerate(items):
        if not isinstance(item, dict):
            raise ConfigError(f"buses[{k}]", "must be a table")
        b = _bus(dict(item), f"buses[{k}].", first)
        if b.url in urls and not b.url.startswith("sim://"):
            raise ConfigError(f"buses[{k}].url", f"{b.url} is already bus {sorted(urls)}")
        urls.add(b.url)
        out.append(b)
    return tuple(out)


def _sync(raw: dict[str, Any], p: str, default: float) -> float:
    v = _num(raw, "sync_interval_s", p, default, lo=0.0, hi=3600.0)
    if 0.0 < v < 0.01:
        raise ConfigError(f"{p}sync_interval_s", f"must be 0 (never) or >= 0.01 s, got {v:g}")
    return v


def check_bus_capacity(bus: BusConfig, n_beacons: int) -> None:
    """ConfigError when a UART at ``bus.baud`` cannot carry ``bus.rate_hz`` polls per node.

    Only a local serial device is paced by our baud rate; ``socket://``, ``rfc2217://`` and
    ``sim://`` links are not (the loopback takes its own ``baud=`` in the URL), and for them
    ``RATE_MAX_HZ`` is the bound.
    """
    if "://" in bus.url:
        return
    need = bus.rate_hz * n_beacons * POLL_BITS
    if need > bus.baud:
        most = bus.baud / (n_beacons * POLL_BITS)
        raise ConfigError("bus.rate_hz", f"{bus.rate_hz:g} Hz x {n_beacons} beacons needs "
                          f"{need:.0f} bit/s, more than bus.baud = {bus.baud}; at most "
                          f"{most:.1f} Hz on this line")


def default_max_age(rate_hz: float) -> float:
    """Default estimator.max_age_s: 0.15 s, or 2.5 poll periods when polling is slower."""
    return max(EstimatorConfig.max_age_s, 2.5 / rate_hz)


def _estimator(raw: dict[str, Any], rate_hz: float) -> EstimatorConfig:
    p = "estimator."
    d = EstimatorConfig(max_age_s=default_max_age(rate_hz))
    method = _str(raw, "method", p, d.method)
    if method not in METHODS:
        raise ConfigError("estimator.method",
                          f"unknown method {method!r}; one of: {', '.join(METHODS)}")
    options = _table(raw, "options", p)
    r = raw.pop("R", None)
    if r is not None:
        r = _matrix2(r, "estimator.R")
    for key in ("R", "r_fixed"):  # r_fixed is make_estimator's own name for R
        if key in options:
            options[key] = _matrix2(options[key], f"estimator.options.{key}")
    if "q" in options:
        options["q"] = _num(options, "q", "estimator.options.", 0.0, lo=0.0, hi=1e6,
                            lo_open=True)
    cfg = EstimatorConfig(
        method=method,
        q=None if raw.get("q") is None else _num(raw, "q", p, 0.0, lo=0.0, hi=1e6,
                                                 lo_open=True),
        R=r,
        max_age_s=_num(raw, "max_age_s", p, d.max_age_s, lo=0.0, hi=3600.0, lo_open=True),
        stale_after_s=_num(raw, "stale_after_s", p, d.stale_after_s, lo=0.0, hi=3600.0,
                           lo_open=True),
        reset_after_s=_num(raw, "reset_after_s", p, d.reset_after_s, lo=0.0, hi=86400.0,
                           lo_open=True),
        options=options,
        publish=_str(raw, "publish", p, d.publish),
        epochs=_str(raw, "epochs", p, d.epochs),
    )
    _no_extra(raw, p)
    if cfg.publish not in PUBLISH:
        raise ConfigError("estimator.publish",
                          f"unknown {cfg.publish!r}; one of: {', '.join(PUBLISH)}")
    if cfg.epochs not in EPOCHS:
        raise ConfigError("estimator.epochs",
                          f"unknown {cfg.epochs!r}; one of: {', '.join(EPOCHS)}")
    if cfg.reset_after_s < cfg.stale_after_s:
        raise ConfigError("estimator.reset_after_s", "must be >= estimator.stale_after_s")
    if cfg.max_age_s <= 1.0 / rate_hz:
        raise ConfigError("estimator.max_age_s", f"{cfg.max_age_s:g} s is not more than one "
                          f"poll period (1/bus.rate_hz = {1.0 / rate_hz:g} s): no two "
                          "beacons' bearings would ever meet in a fix")
    return cfg


def _matrix2(v: Any, key: str) -> tuple[tuple[float, float], tuple[float, float]]:
    ok = (isinstance(v, list) and len(v) == 2
          and all(isinstance(row, list) and len(row) == 2 for row in v)
          and all(isinstance(c, int | float) and not isinstance(c, bool) and math.isfinite(c)
                  for row in v for c in row))
    if not ok:
        raise ConfigError(key, f"must be a 2x2 matrix [[a, b], [c, d]], got {_show(v)}")
    (a, b), (c, d) = v
    if abs(b - c) > 1e-9 * max(1.0, abs(b), abs(c)) or a <= 0 or d <= 0 or a * d - b * c <= 0:
        raise ConfigError(key, f"must be symmetric positive definite, got {_show(v)}")
    if not (R_MIN <= a <= R_MAX and R_MIN <= d <= R_MAX):
        raise ConfigError(key, f"variances must be within {R_MIN:g}..{R_MAX:g} grid units^2 "
                          f"(a standard deviation up to {math.sqrt(R_MAX):g} grid units), "
                          f"got {_show(v)}")
    return ((float(a), float(b)), (float(c), float(d)))


def _server(raw: dict[str, Any]) -> ServerConfig:
    p = "server."
    d = ServerConfig()
    listen = _str(raw, "listen", p, d.listen).strip()
    if listen:
        parse_hostport(listen, "server.listen")
    unix = _str(raw, "unix", p, d.unix).strip()
    mode_text = _str(raw, "unix_mode", p, f"{d.unix_mode:04o}")
    if not _OCTAL_MODE.fullmatch(mode_text):  # int(" 0_6_6_0 ", 8) would take it
        raise ConfigError("server.unix_mode", f"must be an octal string like \"0660\" "
                          f"(within 0000..0777), got {_show(mode_text)}")
    mode = int(mode_text, 8)
    cfg = ServerConfig(
        listen=listen,
        unix=unix,
        unix_mode=mode,
        queue_max=_int(raw, "queue_max", p, d.queue_max, lo=1, hi=1_000_000),
        queue_bytes=_int(raw, "queue_bytes", p, d.queue_bytes, lo=1024, hi=1 << 30),
        total_queue_bytes=_int(raw, "total_queue_bytes", p, d.total_queue_bytes, lo=1024,
                               hi=1 << 34),
        request_rate=_num(raw, "request_rate", p, d.request_rate, lo=0.1, hi=1e6),
        request_burst=_int(raw, "request_burst", p, d.request_burst, lo=1, hi=1_000_000),
        total_request_rate=_num(raw, "total_request_rate", p, d.total_request_rate, lo=0.1,
                                hi=1e7),
        drop_after_s=_num(raw, "drop_after_s", p, d.drop_after_s, lo=0.01, hi=3600.0),
        max_clients=_int(raw, "max_clients", p, d.max_clients, lo=1, hi=100_000),
        max_line=_int(raw, "max_line", p, d.max_line, lo=64, hi=1 << 20),
        heartbeat_s=_num(raw, "heartbeat_s", p, d.heartbeat_s, lo=0.01, hi=3600.0),
        coalesce_s=_num(raw, "coalesce_s", p, d.coalesce_s, lo=0.0, hi=1.0),
    )
    _no_extra(raw, p)
    if not cfg.listen and not cfg.unix:
        raise ConfigError("server.listen", "both server.listen and server.unix are empty: "
                          "poses would go nowhere")
    return cfg


#: A ROS name: tokens of letters, digits and _, not starting with a digit, joined by single /.
_ROS_NAME = re.compile(r"/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")
ROS_DOMAIN_MAX = 232  # Cyclone's (and the RTPS port mapping's) last domain id


def _ros_name(raw: dict[str, Any], key: str, default: str, *, empty: bool = False) -> str:
    v = _str(raw, key, "ros2.", default).strip()
    if not v and empty:
        return v
    if not _ROS_NAME.fullmatch(v):
        raise ConfigError(f"ros2.{key}", f"not a ROS name (letters, digits, _ and single /, "
                          f"no token starting with a digit), got {_show(v)}")
    return v


def _domain_id(raw: dict[str, Any]) -> int:
    if "domain_id" in raw:
        return _int(raw, "domain_id", "ros2.", 0, lo=0, hi=ROS_DOMAIN_MAX)
    env = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not env:
        return 0
    if not env.isdigit() or int(env) > ROS_DOMAIN_MAX:
        raise ConfigError("ROS_DOMAIN_ID", f"must be an integer 0..{ROS_DOMAIN_MAX}, "
                          f"got {_show(env)}")
    return int(env)


def _ros2(raw: dict[str, Any]) -> Ros2Config:
    d = Ros2Config()
    ns = _str(raw, "namespace", "ros2.", d.namespace).strip().strip("/")
    if ns and not _ROS_NAME.fullmatch("/" + ns):
        raise ConfigError("ros2.namespace", f"not a ROS namespace, got {_show(ns)}")
    cfg = Ros2Config(
        enabled=_bool(raw, "enabled", "ros2.", d.enabled),
        namespace=ns,
        domain_id=_domain_id(raw),
        localhost_only=_bool(raw, "localhost_only", "ros2.", d.localhost_only),
        frame_id=_ros_name(raw, "frame_id", d.frame_id).lstrip("/"),
        pose_topic=_ros_name(raw, "pose_topic", d.pose_topic),
        beacons_topic=_ros_name(raw, "beacons_topic", d.beacons_topic),
        diagnostics_topic=_ros_name(raw, "diagnostics_topic", d.diagnostics_topic),
        diagnostics_period_s=_num(raw, "diagnostics_period_s", "ros2.",
                                  d.diagnostics_period_s, lo=0.01, hi=3600.0),
        history_depth=_int(raw, "history_depth", "ros2.", d.history_depth, lo=1, hi=10_000),
        odom_topic=_ros_name(raw, "odom_topic", d.odom_topic, empty=True),
    )
    _no_extra(raw, "ros2.")
    return cfg


def _live(raw: dict[str, Any]) -> LiveConfig:
    d = LiveConfig()
    listen = _str(raw, "listen", "live.", d.listen).strip()
    if listen:
        parse_hostport(listen, "live.listen")
    cfg = LiveConfig(
        listen=listen,
        scene_rate_hz=_num(raw, "scene_rate_hz", "live.", d.scene_rate_hz, lo=0.1, hi=100.0),
        trail_s=_num(raw, "trail_s", "live.", d.trail_s, lo=0.0, hi=3600.0),
    )
    _no_extra(raw, "live.")
    return cfg


def _inputs(raw: dict[str, Any]) -> InputsConfig:
    p = "inputs."
    d = InputsConfig()
    track = raw.pop("track", None)
    if track is not None:
        track = _num({"track": track}, "track", p, 0.0, lo=1e-3, hi=1e3)
    cfg = InputsConfig(
        enabled=_bool(raw, "enabled", p, d.enabled),
        lag_s=_num(raw, "lag_s", p, d.lag_s, lo=0.0, hi=5.0),
        future_s=_num(raw, "future_s", p, d.future_s, lo=0.0, hi=5.0),
        track=track,
        slip=_num(raw, "slip", p, d.slip, lo=0.0, hi=1.0),
        v_sigma=_num(raw, "v_sigma", p, d.v_sigma, lo=1e-6, hi=10.0),
        w_sigma=_num(raw, "w_sigma", p, d.w_sigma, lo=1e-6, hi=10.0),
        gyro_sigma=_num(raw, "gyro_sigma", p, d.gyro_sigma, lo=1e-6, hi=10.0),
        gyro_bias_sigma=_num(raw, "gyro_bias_sigma", p, d.gyro_bias_sigma, lo=1e-6, hi=10.0),
        gyro_bias_walk=_num(raw, "gyro_bias_walk", p, d.gyro_bias_walk, lo=0.0, hi=1.0),
        odom_timeout_s=_num(raw, "odom_timeout_s", p, d.odom_timeout_s, lo=0.01, hi=60.0),
    )
    _no_extra(raw, p)
    return cfg


def config_from_dict(data: dict[str, Any]) -> Config:
    """Validate a parsed TOML document (missing keys take their defaults)."""
    raw = dict(data)
    grid = _num(raw, "grid_unit_m", "", 0.23, lo=1e-6, hi=1000.0)
    level = _str(raw, "log_level", "", "info").lower()
    if level not in LOG_LEVELS:
        raise ConfigError("log_level", f"must be one of {', '.join(LOG_LEVELS)}, got {level!r}")
    buses = _buses(raw, _bus(_table(raw, "bus", "")))
    beacons_raw = raw.pop("beacons", None)
    site_file = raw.pop("site", None)
    site = None
    if site_file is not None:
        if beacons_raw is not None:
            raise ConfigError("beacons", "the site file lists the beacons: give either "
                              "site or [[beacons]], not both")
        site_file, site, beacons, buses = _from_site(site_file, buses)
    elif beacons_raw is None:
        beacons = Config().beacons
    else:
        beacons = _beacons(beacons_raw, len(buses))
    bus = buses[0]
    for i, b in enumerate(buses):
        on = sum(1 for x in beacons if x.bus == i)
        if on == 0:
            raise ConfigError(f"buses[{i}]", "no beacon is on this bus (beacons[].bus)")
        check_bus_capacity(b, on)
    est = _estimator(_table(raw, "estimator", ""), bus.rate_hz)
    server = _server(_table(raw, "server", ""))
    ros2 = _ros2(_table(raw, "ros2", ""))
    live = _live(_table(raw, "live", ""))
    inputs = _inputs(_table(raw, "inputs", ""))
    _no_extra(raw, "")
    return Config(grid_unit_m=grid, log_level=level, beacons=beacons, bus=bus,
                  estimator=est, server=server, ros2=ros2, live=live, inputs=inputs,
                  extra_buses=buses[1:], site=site_file, site_map=site)


def _from_site(value: Any, buses: tuple[BusConfig, ...]
               ) -> tuple[str, Any, tuple[BeaconConfig, ...], tuple[BusConfig, ...]]:
    """``site = "FILE"``: (file, Site, beacons, buses) -- the beacons (in the site's order),
    their headings, noise and buses from the site file.

    The site's bus labels, in the order they first appear, are buses 0, 1, ...: one bus URL
    per label, and a ``sim://`` bus without ``site=`` emulates that label's beacons
    (``site=FILE&bus=LABEL`` are added to its URL). One ``sim://`` for a site with several
    labels is one loopback carrying every beacon on one emulated line (the site's addresses
    must then differ across labels): the daemon polls them all on that bus. Of several
    ``sim://`` buses only the first may set the emulated clock; the others follow it
    (``follow=PATH``, host.loopback.config)."""
    from host.site import WAREHOUSE, SiteError, load_site

    if not isinstance(value, str) or not value.strip():
        raise ConfigError("site", f"must be the path of a site file, got {_show(value)}")
    path = WAREHOUSE if value.strip() == "warehouse" else value.strip()
    try:
        site = load_site(path)
    except SiteError as err:
        raise ConfigError("site", str(err)) from None
    labels = site.bus_labels()
    if len(buses) == 1 and len(labels) > 1 and buses[0].url.startswith("sim://"):
        addrs = [b.address for b in site.beacons]
        if len(set(addrs)) != len(addrs):
            raise ConfigError("site", f"{path}: one sim:// carries every beacon on one line, "
                              "but addresses repeat across the site's buses: give one "
                              f"--bus sim:// per bus label ({', '.join(map(repr, labels))})")
        bus_of = dict.fromkeys(labels, 0)
        buses = (_sim_for_site(buses[0], path, None),)
    else:
        if len(buses) != len(labels):
            raise ConfigError("site", f"{path} wires its beacons to {len(labels)} bus(es) "
                              f"({', '.join(map(repr, labels))}) but {len(buses)} bus URL(s) "
                              "are given: one --bus (or [[buses]] entry) per bus label, in "
                              "that order")
        bus_of = {label: k for k, label in enumerate(labels)}
        buses = tuple(_sim_for_site(b, path, label)
                      for b, label in zip(buses, labels, strict=True))
        emulated = [b.url for b in buses if b.url.startswith("sim://")
                    and re.search(r"[?&](time_scale|scale|rp2040)=", b.url)]
        if len(buses) > 1 and (len(emulated) > 1 or emulated and emulated[0] != buses[0].url):
            raise ConfigError("site", f"{emulated[-1]}: only the first of several sim:// buses "
                              "can set the emulated clock (time_scale=, clock=PATH); the others "
                              "follow it (follow=PATH)")
    beacons = []
    for k, b in enumerate(site.beacons):
        where = f"site: {path}: beacon[{k}] ({b.name})"
        if not 1e-4 <= math.degrees(b.sigma_rad) <= 45.0:
            raise ConfigError(where, f"sigma_deg must be within 0.0001..45, got "
                              f"{math.degrees(b.sigma_rad):g}")
        if max(abs(b.x), abs(b.y)) > 1e6:
            raise ConfigError(where, "a position beyond 1e6 grid units")
        beacons.append(BeaconConfig(b.address, b.position, b.heading_rad, b.sigma_rad,
                                    bus_of[b.bus]))
    return path, site, tuple(beacons), buses


def _sim_for_site(bus: BusConfig, path: str, label: str | None) -> BusConfig:
    """A ``sim://`` bus emulates the site's beacons on ``label`` (None: all of them) unless its
    URL names a site."""
    if not bus.url.startswith("sim://"):
        return bus
    from urllib.parse import quote, urlsplit

    keys = {item.partition("=")[0].strip().lower()
            for item in urlsplit(bus.url).query.split("&") if item}
    if "site" in keys:
        return bus
    add = f"site={quote(path, safe='/')}"
    if label is not None and "bus" not in keys:
        add += f"&bus={quote(label, safe='')}"
    sep = "&" if "?" in bus.url and not bus.url.endswith(("?", "&")) else (
        "" if "?" in bus.url else "?")
    return replace(bus, url=f"{bus.url}{sep}{add}")


def set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Put ``value`` at ``a.b.c`` in a nested dict, creating tables on the way."""
    *parents, leaf = dotted.split(".")
    node = data
    for name in parents:
        child = node.get(name)
        if not isinstance(child, dict):
            child = {}
            node[name] = child
        node = child
    node[leaf] = value


def load_config(path: str | Path | None = None,
                overrides: dict[str, Any] | None = None) -> Config:
    """Read ``path`` (TOML; None = defaults only), apply dotted ``overrides``, validate."""
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            with p.open("rb") as fh:
                blob = fh.read(MAX_CONFIG_BYTES + 1)  # bounded: /dev/zero, a FIFO, a huge file
            if len(blob) > MAX_CONFIG_BYTES:
                raise ConfigError("--config", f"{p} is larger than {MAX_CONFIG_BYTES} bytes: "
                                  "not a configuration file")
            data = tomllib.loads(blob.decode("utf-8"))
        except UnicodeDecodeError as err:
            raise ConfigError("--config", f"{p} is not UTF-8 text: {err.reason}") from None
        except FileNotFoundError:
            raise ConfigError("--config", f"no such file: {p}") from None
        except OSError as err:
            raise ConfigError("--config", f"cannot read {p}: {err.strerror}") from err
        except tomllib.TOMLDecodeError as err:
            raise ConfigError("--config", f"{p} is not valid TOML: {err}") from err
        site = data.get("site")
        if isinstance(site, str) and site.strip() not in ("", "warehouse"):
            data["site"] = str(p.parent / site.strip())  # relative to the config file
    for dotted, value in (overrides or {}).items():
        if value is not None:
            set_dotted(data, dotted, value)
    return config_from_dict(data)
