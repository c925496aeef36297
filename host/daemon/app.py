"""The daemon's lifecycle: one settings object in, ``serve_forever()`` / ``shutdown()``.

    daemon = Daemon(DaemonSettings(config=load_config(...)))
    await daemon.serve_forever()        # until shutdown() (SIGINT/SIGTERM in the CLI)

``start()`` does everything that can fail on a user's mistake before anything runs: builds the
estimator (ConfigError), resolves every bus URL and opens each port once (LinkError), binds the
pose server (OSError). Each bus (``Config.buses``) gets its own bus master with the beacons on
it; all of them feed the one estimator (a beacon's index is its place in ``Config.beacons``,
its name ``BUS:ADDRESS``). Then the bus master, the stale heartbeat and the sinks run until
``shutdown()``, which closes the port, the sockets (the unix socket file is removed) and the
loopback, and leaves no task behind.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from host.daemon.buscore import Bearing
from host.daemon.busmaster import BusMaster
from host.daemon.clock import HostClock
from host.daemon.config import Config
from host.daemon.fusion import Fusion, build_estimator
from host.daemon.inputs import Inputs
from host.daemon.link import Backend, open_backend
from host.daemon.server import PoseServer
from host.daemon.sinks import Pose, Sink, SinkSet

log = logging.getLogger(__name__)

TICK_S = 0.1  # stale heartbeat check period


def release() -> str:
    try:
        return metadata.version("optiloc")
    except metadata.PackageNotFoundError:
        return "0+unknown"


@dataclass
class DaemonSettings:
    """Everything the daemon needs: the validated config plus what only code can give."""

    config: Config
    sinks: list[Sink] = field(default_factory=list)  # extra sinks (recorder, publisher, ...)
    serve: bool = True  # run the pose server (False: sinks only, e.g. a headless recorder)
    # A replay source (host.record.replay.ReplaySource) instead of a bus: recorded bytes go
    # through the bus core (host.daemon.buscore), the glue and the sinks exactly as live.
    replay: Any | None = None
    # A bus backend already started (host-daemon starts a sim:// loopback on the emulated clock
    # before the event loop that runs on it); None: open_backend(config.bus.url).
    backend: Backend | None = None


def site_visibility(cfg: Config) -> Any:
    """Fusion's ``visible(index, x, y)`` from the config's site (None without one): the
    config lists the site's beacons in the site's order, so beacon ``index`` is the site's."""
    site = cfg.site_map
    return None if site is None else site.sees


class Daemon:
    """Bus master + estimator glue + pose server, as one object with one lifecycle."""

    def __init__(self, settings: DaemonSettings) -> None:
        self.settings = settings
        cfg = settings.config
        self.cfg = cfg
        self.clock: Any = settings.replay.clock if settings.replay is not None else HostClock()
        self.sinks = SinkSet(settings.sinks)
        self.server: PoseServer | None = None
        self.backend: Backend | None = None  # bus 0's
        self.bus: BusMaster | None = None  # bus 0's master
        self.backends: list[Backend] = []
        self.masters: list[BusMaster] = []
        self.fusion: Fusion | None = None
        self.inputs: Inputs | None = None  # the robot's odometry / gyro (host.daemon.inputs)
        self._tasks: list[asyncio.Task[Any]] = []
        self._stop = asyncio.Event()
        self._started = False
        self._closed = False
        self.bearing_hooks: list[Any] = []  # callables(Bearing, Pose | None), for benches

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        """Build, open and bind everything; raises ConfigError / LinkError / OSError."""
        if self._started:
            return
        self._started = True
        cfg = self.cfg
        try:
            estimator = build_estimator(cfg)
            self.fusion = Fusion(cfg, self.sinks, self.clock.now, estimator,
                                 visible=site_visibility(cfg))
            self.inputs = Inputs(cfg.inputs, self.clock.now, self.fusion)
            replay = self.settings.replay
            if replay is not None:
                replay.bind(cfg.beacons, on_bearing=self._bearing, sink=self.sinks,
                            on_input=self._robot_input, on_cycle=self.fusion.cycle,
                            on_lost=self.fusion.lost)
            else:
                for i, bcfg in enumerate(cfg.buses):
                    given = self.settings.backend if i == 0 else None
                    backend = given or open_backend(bcfg.url, bcfg.baud, bcfg.rs485)
                    self.backends.append(backend)
                    on = [(k, b) for k, b in enumerate(cfg.beacons) if b.bus == i]
                    self.masters.append(BusMaster(
                        bcfg, tuple(b for _, b in on), backend, on_bearing=self._bearing,
                        hint=self.fusion.hint, sink=self.sinks, clock=self.clock,
                        bus_index=i, indices=tuple(k for k, _ in on)))
                for mb in self.masters:
                    mb.tag_bus = len(self.masters) > 1
                    mb.on_lost = self.fusion.lost
                    mb.on_cycle = self.fusion.cycle
                self.backend = self.backends[0]
                self.bus = self.masters[0]
            if self.settings.serve:
                self.server = PoseServer(cfg.server, release=release(),
                                         nodes_provider=self.nodes_info,
                                         pose_provider=self.fusion.current,
                                         bus_provider=self.bus_info,
                                         unix_clock=self.clock.now,
                                         inputs=self.inputs)
                self.sinks.sinks.insert(0, self.server)
            for backend, master in zip(self.backends, self.masters, strict=True):
                await backend.start()
                await master.open()
            # the server goes first in the fan-out (clients get a pose first) but starts last:
            # a recorder that cannot create its file stops the start before any socket exists
            for sink in self.sinks.sinks:
                if sink is not self.server:
                    await sink.start()
            if self.server is not None:
                await self.server.start()
        except BaseException:
            await self._close()
            raise
        if replay is not None:
            self._tasks = [asyncio.create_task(self._replay(replay), name="optiloc-bus")]
        else:
            self._tasks = [asyncio.create_task(mb.run(opened=True), name=f"optiloc-bus{i}")
                           for i, mb in enumerate(self.masters)]
        self._tasks.append(asyncio.create_task(self._heartbeat(), name="optiloc-heartbeat"))
        log.info("host-daemon %s: bus %s, %d beacons, method %s", release(),
                 ", ".join(b.url for b in cfg.buses), len(cfg.beacons), cfg.estimator.method)

    async def serve_forever(self) -> None:
        """Start (if needed) and run until shutdown(); a crashed task ends it with its error.

        A replay that reaches the end of its recording does not end it: the last pose stays
        served (turning stale) until shutdown(), as after a live bus went quiet.
        """
        await self.start()
        stop = asyncio.create_task(self._stop.wait())
        pending = {stop, *self._tasks}
        try:
            while stop in pending:
                done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
                for t in done:
                    if t is not stop and not t.cancelled() and t.exception() is not None:
                        raise t.exception()  # type: ignore[misc]
        finally:
            stop.cancel()
            await self._close()

    def shutdown(self) -> None:
        """Ask serve_forever() to return (safe from a signal handler)."""
        self._stop.set()
        for mb in self.masters:
            mb.stop()

    async def aclose(self) -> None:
        """Shut down and wait until everything is released."""
        self.shutdown()
        await self._close()

    async def _close(self) -> None:
        if self._closed:
            return
        self._closed = True
        ran = bool(self._tasks)
        for mb in self.masters:
            mb.stop()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks = []
        await self.sinks.close()
        for mb in self.masters:
            mb.close_link()
            await mb.wait_closed()
        for backend in self.backends:
            await backend.stop()
        # let transports' connection_lost callbacks run before the loop goes away
        await asyncio.sleep(0)
        if ran:
            log.info("host-daemon stopped")

    # ------------------------------------------------------------------ glue
    def _bearing(self, b: Bearing) -> None:
        assert self.fusion is not None
        pose = self.fusion.bearing(b)
        for hook in self.bearing_hooks:
            hook(b, pose)

    def _robot_input(self, inp: Any) -> None:
        """A recorded odometry / gyro sample from a replay, as the inputs handed it over."""
        assert self.fusion is not None
        if hasattr(inp, "wz"):
            self.fusion.imu(inp)
        else:
            self.fusion.odom(inp)

    async def _replay(self, replay: Any) -> None:
        stats = await replay.run()
        log.info("replay finished: %d frames, %d bearings in %.1f s; still serving the last "
                 "pose", stats.messages, stats.bearings, stats.wall_s)

    async def _heartbeat(self) -> None:
        assert self.fusion is not None
        while True:
            await asyncio.sleep(TICK_S)
            self.fusion.tick()

    # ------------------------------------------------------------------ health
    def nodes_info(self) -> list[dict[str, Any]]:
        if self.masters:
            return [d for mb in self.masters for d in mb.nodes_info()]
        if self.settings.replay is not None:
            return self.settings.replay.nodes_info()
        return []

    def bus_info(self) -> dict[str, Any]:
        """Bus 0's health; with several buses, every bus's under ``buses`` as well."""
        if self.masters:
            d = self.masters[0].bus_info()
            if len(self.masters) > 1:
                d["buses"] = [mb.bus_info() for mb in self.masters]
            return d
        if self.settings.replay is not None:
            return self.settings.replay.bus_info()
        return {}

    def status(self) -> dict[str, Any]:
        d: dict[str, Any] = {}
        if self.bus is not None or self.settings.replay is not None:
            d["bus"] = self.bus_info()
            d["nodes"] = self.nodes_info()
        if self.server is not None:
            d["server"] = self.server.stats()
        if self.fusion is not None:
            d["bearings"] = self.fusion.bearings
            p = self.fusion.current()
            d["pose"] = p.to_dict() if isinstance(p, Pose) else None
        return d
