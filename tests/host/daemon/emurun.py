"""Test and bench support: the whole daemon on a ``sim://`` loopback's emulated clock.

``run_on_clock(url, body)`` starts the loopback (which publishes its clock), runs a Daemon on
an EmulatedClockLoop on that clock, awaits ``body(daemon, sink, loop)`` and shuts everything
down; it returns (body's result, the stopped Loopback, the loop's selector). The sink keeps
every pose with the loop time it was published at. ``wait_for`` polls a condition on the
loop's (emulated) clock.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any

from host.daemon.app import Daemon, DaemonSettings
from host.daemon.config import load_config
from host.daemon.emuloop import EmulatedClockLoop, EmulatedTimeSelector
from host.daemon.link import open_backend
from host.emuclock import EmulatedClock
from host.loopback.transport import SimBackend


class Collect:
    """A sink keeping (pose, loop time), every bearing and every event's name."""

    def __init__(self) -> None:
        self.poses: list[tuple[Any, float]] = []
        self.bearings: list[Any] = []
        self.events: list[str] = []

    async def start(self) -> None: ...

    async def close(self) -> None: ...

    def pose(self, p: Any) -> None:
        self.poses.append((p, asyncio.get_running_loop().time()))

    def bearing(self, b: Any) -> None:
        self.bearings.append(b)

    def wire(self, t: float, d: str, data: bytes) -> None: ...

    def event(self, t: float, name: str, info: Any) -> None:
        self.events.append(name)


def run_on_clock(url: str, body: Callable[[Daemon, Collect, EmulatedClockLoop], Awaitable[Any]],
                 overrides: dict[str, Any] | None = None, config: Any = None
                 ) -> tuple[Any, Any, EmulatedTimeSelector]:
    ov: dict[str, Any] = {"bus.url": url, "server.listen": "127.0.0.1:0", "server.unix": "",
                          "log_level": "warning"}
    ov.update(overrides or {})
    cfg = config if config is not None else load_config(None, ov)
    backend = open_backend(url, cfg.bus.baud)
    assert isinstance(backend, SimBackend) and backend.emulated_clock
    backend.start_now()
    lb = backend.loopback
    try:
        loop = EmulatedClockLoop(EmulatedClock(backend.clock_path))

        async def main() -> Any:
            sink = Collect()
            d = Daemon(DaemonSettings(config=cfg, sinks=[sink], backend=backend))
            await d.start()
            task = asyncio.create_task(d.serve_forever())
            try:
                return await body(d, sink, loop)
            finally:
                d.shutdown()
                await asyncio.wait_for(task, 60)

        with asyncio.Runner(loop_factory=lambda: loop) as runner:
            out = runner.run(main())
            sel = loop._selector
    finally:
        lb.stop()
    return out, lb, sel


async def wait_for(cond: Callable[[], Any], timeout: float, step: float = 0.05) -> bool:
    """True once ``cond()`` holds, checked every ``step`` emulated s for ``timeout`` emulated s."""
    for _ in range(int(timeout / step)):
        if cond():
            return True
        await asyncio.sleep(step)
    return bool(cond())
