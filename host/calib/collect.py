"""Collect bearing samples from every node with the robot standing on a known point.

``BusSampler`` runs the daemon's own bus master (discovery, homing, scanning, polling, clock
mapping) over any bus URL, with every heading offset set to zero so each bearing it delivers is
the node's stepper-frame angle. ``collect(samples)`` gathers that many *new* bearings from every
node (or times out, naming the nodes that fell short). On the loopback (``sim://``) the robot is
moved for you: each point restarts the loopback with the robot parked there
(``path=static:X,Y``), which stands in for "place the robot and press Enter".
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import math
import urllib.parse
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from host.calib.errors import CalibrationError

log = logging.getLogger(__name__)


class Sampler(Protocol):
    """Where samples come from: a bus, or a test double."""

    async def place(self, x: float, y: float) -> None:
        """The robot is now at (x, y) (a real bus: the user put it there)."""

    async def collect(self, samples: int, timeout_s: float) -> NDArray[np.float64]:
        """(N, samples) stepper-frame angles in rad, NaN where a node gave fewer."""

    async def close(self) -> None:
        """Release the bus."""


def is_loopback(url: str) -> bool:
    return url.lower().startswith("sim://")


def loopback_url_at(url: str, x: float, y: float) -> str:
    """The same sim:// URL with the robot parked at (x, y)."""
    parts = urllib.parse.urlsplit(url)
    query = [(k, v) for k, v in urllib.parse.parse_qsl(parts.query, keep_blank_values=True)
             if k not in ("path", "speed")]
    query.append(("path", f"static:{x!r},{y!r}"))
    text = "&".join(f"{k}={urllib.parse.quote(v, safe=':,;+@')}" for k, v in query)
    return f"{parts.scheme}://{parts.netloc}{parts.path}?{text}"  # urlunsplit drops an empty //


class BusSampler:
    """Stepper-frame bearings from the daemon's bus master (headings zeroed)."""

    def __init__(self, cfg: Any, url: str, *, settle_s: float = 0.3) -> None:
        from host.daemon.config import BeaconConfig

        self.cfg = cfg
        self.url = url
        self.settle_s = settle_s
        self.beacons = tuple(BeaconConfig(b.address, b.position, 0.0, b.sigma_rad)
                             for b in cfg.beacons)
        self.index = {b.address: i for i, b in enumerate(self.beacons)}
        self._buf: list[list[float]] = [[] for _ in self.beacons]
        self._since = math.inf
        self._master: Any = None
        self._backend: Any = None
        self._task: asyncio.Task[None] | None = None
        self._url_now: str | None = None

    def _on_bearing(self, b: Any) -> None:
        if b.rx_mono >= self._since:
            self._buf[b.index].append(float(b.theta))

    async def _start(self, url: str) -> None:
        from host.daemon.busmaster import BusMaster
        from host.daemon.link import open_backend
        from host.errors import LinkError

        bus = dataclasses.replace(self.cfg.bus, url=url)
        try:
            self._backend = open_backend(url, bus.baud, bus.rs485)
            await self._backend.start()
            self._master = BusMaster(bus, self.beacons, self._backend,
                                     on_bearing=self._on_bearing)
            await self._master.open()
        except LinkError as err:
            await self._stop()
            raise CalibrationError(str(err)) from err
        self._task = asyncio.create_task(self._master.run(opened=True))
        self._url_now = url

    async def _stop(self) -> None:
        if self._master is not None:
            self._master.stop()
        if self._task is not None:
            with contextlib.suppress(Exception, asyncio.CancelledError):
                await asyncio.wait_for(self._task, 5.0)
        if self._backend is not None:
            with contextlib.suppress(Exception):
                await self._backend.stop()
        self._master = self._backend = self._task = None
        self._url_now = None

    async def place(self, x: float, y: float) -> None:
        url = loopback_url_at(self.url, x, y) if is_loopback(self.url) else self.url
        if url != self._url_now:
            await self._stop()
            await self._start(url)

    async def collect(self, samples: int, timeout_s: float) -> NDArray[np.float64]:
        if self._master is None:
            await self._start(self.url)
        for b in self._buf:
            b.clear()
        loop = asyncio.get_running_loop()  # the bus master's clock: Bearing.rx_mono is on it
        self._since = loop.time() + self.settle_s  # the robot has stopped moving
        deadline = self._since + timeout_s
        while loop.time() < deadline:
            if self._task is not None and self._task.done():
                exc = self._task.exception()
                raise CalibrationError(f"bus {self._url_now}: bus master stopped: {exc}")
            if all(len(b) >= samples for b in self._buf):
                break
            await asyncio.sleep(0.02)
        out = np.full((len(self._buf), samples), np.nan)
        for i, b in enumerate(self._buf):
            vals = b[:samples]
            out[i, :len(vals)] = vals
        self._since = math.inf
        return out

    async def close(self) -> None:
        await self._stop()
