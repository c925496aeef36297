"""A virtual-time host on an Rp2040Engine: ``EmuLink(engine).transact(data, timeout)`` in the
shape host.loopback.probe.BusProbe expects (send, run until a frame came back or the timeout
passed, in emulated time), and ``wait(seconds)``."""

from __future__ import annotations

from typing import Any

__all__ = ["EmuLink"]


class EmuLink:
    """The host side of the emulated bus, one request at a time."""

    def __init__(self, eng: Any, step_us: int = 200) -> None:
        self.eng = eng
        self.step_us = step_us

    @property
    def now(self) -> float:
        return self.eng.t / 1e6

    def wait(self, seconds: float) -> None:
        self.eng.advance_to(self.eng.t + int(round(seconds * 1e6)))

    def transact(self, data: bytes, timeout: float = 0.05) -> bytes:
        """Send ``data``; run until a frame (ending in 0x00) arrived or ``timeout`` s passed.
        Returns what arrived (any bytes not read before the call first)."""
        eng = self.eng
        got = bytearray(eng.take_host_bytes())
        skip = len(got)
        eng.host_write(bytes(data))
        if self.eng.cfg.echo:
            skip += len(data)
        end = eng.t + int(timeout * 1e6)
        # nothing can come back before the request has left
        eng.advance_to(min(end, eng.t + int(len(data) * eng.byte_us)))
        while True:
            got += eng.take_host_bytes()
            z = got.find(0, skip + 1)
            if z > skip or eng.t >= end:
                return bytes(got)
            eng.advance_to(min(end, eng.t + self.step_us))
