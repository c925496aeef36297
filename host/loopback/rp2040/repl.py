"""MicroPython's raw REPL over an emulated board's USB serial port, in emulated time.

``raw_exec(engine, addr, code)``: Ctrl-C twice (stop what runs), Ctrl-A (raw REPL), the code,
Ctrl-D; the board answers ``OK``, the output, ``\\x04``, the error output, ``\\x04>``. The
engine runs in steps of ``step_us`` while waiting, so the other boards and the bus go on.
"""

from __future__ import annotations

from typing import Protocol

from host.loopback.rp2040.pico import PicoError

__all__ = ["raw_exec", "raw_start", "raw_finish", "wait_for"]


class _Engine(Protocol):
    t: int

    def advance_to(self, t_us: int) -> None: ...
    def cdc_write(self, addr: int, data: bytes) -> None: ...
    def cdc_take(self, addr: int) -> bytes: ...


def wait_for(eng: _Engine, addr: int, buf: bytearray, marker: bytes, deadline: int,
             step_us: int) -> int:
    """Run until ``marker`` is in ``buf`` (board output appended); its index."""
    while True:
        k = buf.find(marker)
        if k >= 0:
            return k
        if eng.t >= deadline:
            raise PicoError(f"board {addr}: no {marker!r} within the timeout; got "
                            f"{bytes(buf[-200:])!r}")
        eng.advance_to(min(eng.t + step_us, deadline))
        buf += eng.cdc_take(addr)


def raw_exec(eng: _Engine, addr: int, code: str, timeout_us: int = 2_000_000,
             step_us: int = 2000) -> str:
    """Run ``code`` on board ``addr``; return its stdout (PicoError: its traceback)."""
    deadline = eng.t + timeout_us
    buf = raw_start(eng, addr, code, deadline, step_us)
    return raw_finish(eng, addr, buf, deadline, step_us)


def raw_start(eng: _Engine, addr: int, code: str, deadline: int,
              step_us: int = 2000) -> bytearray:
    """Start ``code`` on board ``addr`` (returns once the board said OK: it runs now);
    the caller runs the engine, then calls raw_finish with the returned buffer."""
    buf = bytearray(eng.cdc_take(addr))
    eng.cdc_write(addr, b"\r\x03\x03")
    eng.advance_to(eng.t + 20_000)
    buf = bytearray(eng.cdc_take(addr))
    eng.cdc_write(addr, b"\x01")
    wait_for(eng, addr, buf, b"raw REPL; CTRL-B to exit\r\n>", deadline, step_us)
    buf.clear()
    eng.cdc_write(addr, code.encode() + b"\x04")
    wait_for(eng, addr, buf, b"OK", deadline, step_us)
    del buf[:buf.find(b"OK") + 2]
    return buf


def raw_finish(eng: _Engine, addr: int, buf: bytearray, deadline: int,
               step_us: int = 2000) -> str:
    """Wait for the code started by raw_start to end; its stdout (PicoError: traceback)."""
    buf += eng.cdc_take(addr)
    k1 = wait_for(eng, addr, buf, b"\x04", deadline, step_us)
    out = bytes(buf[:k1]).decode(errors="replace")
    del buf[:k1 + 1]
    k2 = wait_for(eng, addr, buf, b"\x04", deadline, step_us)
    err = bytes(buf[:k2]).decode(errors="replace")
    eng.cdc_write(addr, b"\x02")  # back to the friendly REPL
    if err.strip():
        raise PicoError(f"board {addr}: {err.strip().splitlines()[-1]}\n{err}")
    return out.replace("\r\n", "\n")
