"""The daemon's ``sim://`` transport: the loopback (a child process) behind its pty.

Declared in pyproject.toml under the ``optiloc.transports`` entry points, so
``host.daemon.link.open_backend("sim://...")`` finds it without the daemon importing the
emulator (pyserial's URL-handler idea). The URL's query is ``host.loopback.config``'s.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

from host.daemon.link import Backend
from host.errors import LinkError
from host.loopback.config import config_from_url
from host.loopback.loopback import Loopback

log = logging.getLogger(__name__)


class SimBackend(Backend):
    """``sim://...``: the loopback's engine in its own process, on a pty."""

    def __init__(self, url: str, baud: int, rs485: bool = False) -> None:
        super().__init__(url, baud, False)
        try:
            self.lb_config = config_from_url(url)
        except ValueError as err:
            raise LinkError(f"bus {url}: {err}") from err
        b = int(self.lb_config.baud or 0)
        self.byte_time_s = 10.0 / b if b > 0 else 0.0
        self.loopback: Loopback | None = None

    async def start(self) -> None:
        lb = Loopback(self.lb_config)
        try:
            lb.__enter__()
        except Exception as err:
            raise LinkError(f"bus {self.url}: the loopback did not start: {err}") from err
        self.loopback = lb
        log.info("loopback running: %d nodes on %s", self.lb_config.nodes, lb.port)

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
