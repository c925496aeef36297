"""An asyncio event loop whose ``time()`` is a published emulated clock (host.emuclock).

When the nodes are emulated slower than real time, the daemon runs in this loop: every timer
(``call_later``, ``asyncio.sleep``, ``wait_for``), the bus master's schedule, timeouts and
retries, and the host clock that stamps poses (Unix time = the clock's ``t0_unix`` + emulated
seconds) then run on the nodes' time, whatever the wall clock does.

The loop is the default selector loop with two changes: ``time()`` reads the clock, and its
selector converts waits. asyncio hands the selector a timeout in loop seconds (here: emulated);
waiting that long on the wall clock would wake far too early on a slow emulation and then spin
with ever shorter waits. The selector instead asks the clock's writer to wake it at the
deadline (``EmulatedClock.request_wake``: a byte on the clock's FIFO, which it watches beside
the loop's own file descriptors) and sleeps until I/O, that byte, or ``GUARD_S`` of wall time,
whichever comes first; then it re-reads the clock. No wait ever spins: an idle daemon wakes
once per timer and at most 1 / GUARD_S times a second besides.

    loop = EmulatedClockLoop(EmulatedClock(path))
    with asyncio.Runner(loop_factory=lambda: loop) as r:   # or run(coro, path)
        r.run(main())
"""

from __future__ import annotations

import asyncio
import math
import selectors
from collections.abc import Coroutine
from typing import Any, TypeVar

from host.emuclock import GUARD_S, EmulatedClock

__all__ = ["EmulatedClockLoop", "EmulatedTimeSelector", "run"]

T = TypeVar("T")
_WAKE = object()  # the selector key data of the clock's FIFO
_MIN_POLL_S = 0.001  # s (wall): shortest wait when no FIFO wakes the loop


class EmulatedTimeSelector(selectors.DefaultSelector):  # type: ignore[misc, valid-type]
    """A selector whose ``select(timeout)`` counts ``timeout`` in the clock's emulated seconds."""

    def __init__(self, clock: EmulatedClock) -> None:
        super().__init__()
        self.clock = clock
        self.waits = 0  # real select() calls that may sleep
        self.wakes = 0  # of which ended by the clock's FIFO
        self._fifo = clock.wake_fd
        if self._fifo is not None:
            super().register(self._fifo, selectors.EVENT_READ, _WAKE)

    def _drop_fifo(self) -> None:
        if self._fifo is not None:
            super().unregister(self._fifo)
            self._fifo = None

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        if timeout is not None and timeout <= 0:
            return self._filter(super().select(0))
        clock = self.clock
        now, stopped = clock.now_stopped()  # one read of the clock a pass (each costs µs)
        deadline = None if timeout is None else now + math.ceil(timeout * 1e6)
        clock.request_wake(-1 if deadline is None else deadline)
        while True:
            if stopped:
                self._drop_fifo()  # a FIFO without a writer reads as always ready
            wall: float | None = None  # no deadline: wait for I/O only
            if deadline is not None:
                left = (deadline - now) * 1e-6
                if left <= 0:
                    return self._filter(super().select(0))
                if stopped:
                    wall = left  # the wall clock rules again
                elif self._fifo is None:  # no FIFO to wake us: look again now and then
                    wall = min(max(left, _MIN_POLL_S), GUARD_S)
                else:
                    wall = GUARD_S
            self.waits += 1
            out = self._filter(super().select(wall))
            if out:
                return out
            # the deadline's wake-up, a stale one, or the guard: re-read the clock
            now, stopped = clock.now_stopped()

    def _filter(self, events: list[tuple[selectors.SelectorKey, int]]
                ) -> list[tuple[selectors.SelectorKey, int]]:
        out = []
        for key, ev in events:
            if key.data is _WAKE:
                self.wakes += 1
                self.clock.drain()
            else:
                out.append((key, ev))
        return out

    def close(self) -> None:
        self._drop_fifo()
        super().close()


class EmulatedClockLoop(asyncio.SelectorEventLoop):
    """The selector event loop on an emulated clock. ``unix_epoch`` is the Unix time of loop
    time 0 (host.daemon.clock.HostClock uses it for pose times)."""

    def __init__(self, clock: EmulatedClock) -> None:
        self.clock = clock
        self.unix_epoch = clock.t0_unix
        super().__init__(EmulatedTimeSelector(clock))
        self._clock_resolution = 1e-6  # the clock counts µs

    def time(self) -> float:
        """The emulated time, read afresh at every call, as asyncio's own loop reads
        time.monotonic(). (A pass's callbacks sharing one reading, libuv's way, stamped a
        request sent late in a long pass of a starved daemon with the pass's start: its reply
        then seemed to start late, and a POLL's timer ran early.)"""
        return self.clock.now_us() / 1e6

    def close(self) -> None:
        super().close()
        self.clock.close()


def run(coro: Coroutine[Any, Any, T], clock_path: str) -> T:
    """``asyncio.run(coro)`` on the emulated clock published at ``clock_path``."""
    loop = EmulatedClockLoop(EmulatedClock(clock_path))
    with asyncio.Runner(loop_factory=lambda: loop) as runner:
        return runner.run(coro)
