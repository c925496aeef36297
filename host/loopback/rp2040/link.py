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


def boot_nodes(eng: Any, timeout_s: float = 6.0) -> None:
    """Run until every board printed main.py's banner and its grace period has passed."""
    from host.loopback.rp2040.pico import PicoError

    seen: dict[int, bytearray] = {a: bytearray() for a in eng.addresses}
    end = eng.t + int(timeout_s * 1e6)
    while eng.t < end:
        eng.advance_to(eng.t + 20_000)
        for a in eng.addresses:
            seen[a] += eng.cdc_take(a)
        if all(b"starting in" in s for s in seen.values()):
            break
    else:
        raise PicoError(f"boards did not start main.py: {[bytes(s[-80:]) for s in seen.values()]}")
    from re import search

    grace = max(int(search(rb"starting in (\d+) ms", s).group(1)) for s in seen.values())
    eng.advance_to(eng.t + grace * 1000 + 5_000)


def bring_up(eng: Any, probe: Any, link: EmuLink, scan: bool = True,
             timeout_s: float = 5.0, guard_s: float = 0.002) -> None:
    """PING, wait until every node has homed (IDLE), then SCAN each (with ``guard_s`` between
    requests: the host's own guard time)."""
    from protocol import messages as m

    todo = set(eng.addresses)
    end = link.now + timeout_s
    while todo:
        if link.now > end:
            raise RuntimeError(f"nodes {sorted(todo)} did not come up in {timeout_s} s")
        for a in sorted(todo):
            st = probe.status(a)
            link.wait(guard_s)
            state = None if st is None else st.payload.get(m.F_STATE)
            if state in (m.ST_SCANNING, m.ST_TRACKING, m.ST_LOST) or (
                    state == m.ST_IDLE and not scan):
                todo.discard(a)
            elif state == m.ST_IDLE:
                if probe.scan(a) is not None:
                    todo.discard(a)
                link.wait(guard_s)
        link.wait(0.02)
