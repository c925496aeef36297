"""The daemon's ``sim://`` transport: the loopback (a child process) behind its pty.

Declared in pyproject.toml under the ``optiloc.transports`` entry points, so
``host.daemon.link.open_backend("sim://...")`` finds it without the daemon importing the
emulator (pyserial's URL-handler idea). The URL's query is ``host.loopback.config``'s.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
from typing import Any

from host.daemon.link import Backend
from host.errors import LinkError
from host.loopback.config import config_from_url
from host.loopback.loopback import Loopback

log = logging.getLogger(__name__)


class SimBackend(Backend):
    """``sim://...``: the loopback's engine in its own process, on a pty.

    A loopback on the emulated clock (``rp2040=1`` or ``time_scale=``) must be started before
    the event loop that runs on its clock: ``start_now()`` (host-daemon does it, seeing
    ``emulated_clock``), then run the daemon in ``host.daemon.emuloop`` on ``clock_path``.
    ``start()`` refuses any other loop.
    """

    def __init__(self, url: str, baud: int, rs485: bool = False) -> None:
        super().__init__(url, baud, False)
        try:
            self.lb_config = config_from_url(url)
        except ValueError as err:
            raise LinkError(f"bus {url}: {err}") from err
        b = int(self.lb_config.baud or 0)
        self.byte_time_s = 10.0 / b if b > 0 else 0.0
        self.loopback: Loopback | None = None

    @property
    def emulated_clock(self) -> bool:
        """True when this loopback publishes an emulated clock the daemon must run on."""
        return self.lb_config.emulated_clock

    @property
    def clock_path(self) -> str | None:
        """Where the started loopback publishes its emulated clock (None: the wall clock);
        for one that follows another's clock (``follow=``), that clock: the daemon's loop
        runs on it."""
        if self.loopback is None:
            return None
        return self.lb_config.follow or self.loopback.clock

    def start_now(self) -> None:
        """Start the loopback (blocking; idempotent)."""
        if self.loopback is not None:
            return
        lb = Loopback(self.lb_config)
        try:
            lb.__enter__()
        except Exception as err:
            raise LinkError(f"bus {self.url}: the loopback did not start: {err}") from err
        self.loopback = lb
        log.info("loopback running: %d nodes on %s%s", self.lb_config.nodes, lb.port,
                 f", emulated clock {lb.clock}" if lb.clock else "")

    async def start(self) -> None:
        if self.loopback is None:
            follow = self.lb_config.follow
            loop_clock = getattr(asyncio.get_running_loop(), "clock", None)
            on_it = follow is not None and getattr(loop_clock, "path", None) == \
                os.path.abspath(follow)
            if self.emulated_clock and not on_it:
                raise LinkError(f"bus {self.url}: this loopback runs on an emulated clock; the "
                                "daemon's event loop must run on it (host-daemon does that)")
            self.start_now()  # (a follower: on the loop of the clock it follows)
        if self.clock_path is not None:
            loop_clock = getattr(asyncio.get_running_loop(), "clock", None)
            if getattr(loop_clock, "path", None) != os.path.abspath(self.clock_path):
                await self.stop()
                raise LinkError(f"bus {self.url}: the event loop does not run on the "
                                f"loopback's emulated clock {self.clock_path}")

    def port_url(self) -> str:
        assert self.loopback is not None, "start() first"
        return str(self.loopback.port)

    async def stop(self) -> None:
        lb, self.loopback = self.loopback, None
        if lb is not None:
            with contextlib.suppress(Exception):
                await asyncio.get_running_loop().run_in_executor(None, lb.__exit__,
                                                                 None, None, None)

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        if self.loopback is not None:
            d["port"] = str(self.loopback.port)
        return d
