"""The published emulated clock: one process advances emulated time, others read it cheaply.

When the loopback's nodes run slower than real time (MicroPython in an emulated Pico), the
loopback server does not follow the wall clock: it advances its engine as fast as it can (or at
a declared, slower time scale) and publishes the current emulated time in a small memory-mapped
file; the daemon's event loop (host.daemon.emuloop) takes its ``time()`` from that file, so
every timeout, poll schedule, retry, clock map and pose time in the daemon runs on the nodes'
time. One clock rules the session.

The file, 64 bytes, little-endian, written by one process (the writer, the loopback server)::

    offset  type     field
     0      8 bytes  magic b"OPTCLK1\\0"
     8      uint64   seq       seqlock: odd while the writer updates t_us / mono_at
    16      int64    t_us      emulated µs since world zero (never decreases)
    24      float64  t0_unix   Unix time of world zero: Unix pose time = t0_unix + t_us / 1e6
    32      int64    wake_us   the reader's next deadline in emulated µs (-1: none); the
                               reader writes it, the writer reads it
    40      uint32   pid       the writer's process id
    44      uint32   flags     1: the writer stopped (time then runs on with the wall clock)
    48      float64  mono_at   the writer's time.monotonic() when it published t_us
    56      float64  rate      emulated s per wall s over the writer's last second (a figure)

Beside it, ``PATH.wake`` is a FIFO: when published time reaches ``wake_us`` the writer writes
one byte there, so a reader waiting for a timer sleeps in ``select`` without polling and wakes
within one quantum of the deadline. The reader also wakes at least every ``GUARD_S`` wall
seconds (a wake-up can be missed when the two processes update their fields at the same
instant: the seqlock orders each side's own stores, nothing orders one side's store before the
other's load), and re-checks.

The seqlock: the writer bumps ``seq`` to odd, stores t_us and mono_at, bumps it to even; a
reader retries while ``seq`` is odd or changed under it. Each field is read or written by a
separate interpreter call, which on x86-64 (stores and loads each stay in order) is all a
seqlock needs.
"""

from __future__ import annotations

import errno
import mmap
import os
import struct
import time
from collections.abc import Callable

__all__ = ["ClockWriter", "EmulatedClock", "ClockError", "SIZE", "wake_path"]

MAGIC = b"OPTCLK1\0"
SIZE = 64
_SEQ, _T, _T0, _WAKE, _PID, _FLAGS, _MONO, _RATE = 8, 16, 24, 32, 40, 44, 48, 56
_U64 = struct.Struct("<Q")
_I64 = struct.Struct("<q")
_F64 = struct.Struct("<d")
_U32 = struct.Struct("<I")
# seq, t, (t0, wake, pid), flags, mono in one read: _SEQ .. _RATE (the reader's hot path)
_STATE = struct.Struct("<Qq20xId")
assert _STATE.size == _RATE - _SEQ
STOPPED = 1
GUARD_S = 0.25  # s (wall): the longest a reader sleeps without re-reading the clock


class ClockError(OSError):
    """The clock file is missing or is not an optiloc emulated clock."""


def wake_path(path: str) -> str:
    return path + ".wake"


class ClockWriter:
    """Publishes emulated time at ``path`` (created here; removed by ``close()``)."""

    def __init__(self, path: str, t0_unix: float) -> None:
        self.path = os.path.abspath(path)
        self.wake = wake_path(self.path)
        tmp = f"{self.path}.{os.getpid()}.new"
        buf = bytearray(SIZE)
        buf[0:8] = MAGIC
        _F64.pack_into(buf, _T0, t0_unix)
        _I64.pack_into(buf, _WAKE, -1)
        _U32.pack_into(buf, _PID, os.getpid())
        _F64.pack_into(buf, _MONO, time.monotonic())
        with open(tmp, "wb") as f:
            f.write(buf)
        for p in (self.wake,):
            if os.path.lexists(p):
                os.unlink(p)
        os.mkfifo(self.wake, 0o600)
        # read-write: the FIFO always has a reader (us), so a write never fails with ENXIO
        self._wake_fd: int | None = os.open(self.wake, os.O_RDWR | os.O_NONBLOCK)
        self._fd = os.open(tmp, os.O_RDWR)
        self._mm = mmap.mmap(self._fd, SIZE)
        os.replace(tmp, self.path)  # readers never see a half-written file
        self.t0_unix = t0_unix
        self.t_us = 0
        self._seq = 0
        self._signalled = -1
        self._rate_at = (time.monotonic(), 0)
        self.wakeups = 0  # bytes written to the FIFO

    def publish(self, t_us: int, during: Callable[[], object] | None = None) -> None:
        """Emulated time is now ``t_us``; wake the reader if its deadline has come.

        ``during()`` runs while the clock is being written (e.g. writing the bytes due by
        ``t_us`` to the host's port): a reader sees the new time only once it is done, so a
        reader woken at its deadline, or by any other file, finds those bytes there, and one
        that read them first stamps them no earlier than ``t_us`` (it waits for the write)."""
        mm = self._mm
        mono = time.monotonic()
        self._seq += 1
        _U64.pack_into(mm, _SEQ, self._seq)
        _I64.pack_into(mm, _T, t_us)
        _F64.pack_into(mm, _MONO, mono)
        try:
            if during is not None:
                during()
        finally:
            self._seq += 1
            _U64.pack_into(mm, _SEQ, self._seq)
        self.t_us = t_us
        m0, t0 = self._rate_at
        if mono - m0 >= 1.0:
            _F64.pack_into(mm, _RATE, (t_us - t0) * 1e-6 / (mono - m0))
            self._rate_at = (mono, t_us)
        self.wake_due()

    def wake_due(self) -> None:
        """Wake the reader if the deadline it asked for has come by the published time."""
        wake = _I64.unpack_from(self._mm, _WAKE)[0]
        if 0 <= wake <= self.t_us and wake != self._signalled:
            self._signalled = wake
            self._poke()

    @property
    def rate(self) -> float:
        return _F64.unpack_from(self._mm, _RATE)[0]

    def _poke(self) -> None:
        if self._wake_fd is None:
            return
        try:
            os.write(self._wake_fd, b"\0")
            self.wakeups += 1
        except BlockingIOError:  # the FIFO is full: the reader has wake-ups waiting anyway
            pass

    def close(self) -> None:
        """Mark the clock stopped (readers go on with the wall clock), wake them, remove it."""
        if self._wake_fd is None:
            return
        mm = self._mm
        self._seq += 1
        _U64.pack_into(mm, _SEQ, self._seq)
        _F64.pack_into(mm, _MONO, time.monotonic())
        _U32.pack_into(mm, _FLAGS, STOPPED)
        self._seq += 1
        _U64.pack_into(mm, _SEQ, self._seq)
        self._poke()
        for p in (self.path, self.wake):
            try:
                os.unlink(p)
            except OSError:
                pass
        os.close(self._wake_fd)
        self._wake_fd = None
        mm.close()
        os.close(self._fd)


class EmulatedClock:
    """Reads a clock published by ClockWriter (a mapping: it stays valid after the writer
    removed the file)."""

    def __init__(self, path: str) -> None:
        self.path = os.path.abspath(path)
        try:
            fd = os.open(self.path, os.O_RDWR)
        except OSError as err:
            raise ClockError(err.errno, f"emulated clock {path}: {err.strerror}") from err
        try:
            if os.fstat(fd).st_size < SIZE:
                raise ClockError(errno.EINVAL, f"emulated clock {path}: not a clock file")
            self._mm = mmap.mmap(fd, SIZE)
        finally:
            os.close(fd)
        if self._mm[0:8] != MAGIC:
            self._mm.close()
            raise ClockError(errno.EINVAL, f"emulated clock {path}: not a clock file")
        try:
            self.wake_fd: int | None = os.open(wake_path(self.path), os.O_RDONLY | os.O_NONBLOCK)
        except OSError:
            self.wake_fd = None  # no FIFO: the reader polls every GUARD_S
        self.t0_unix: float = _F64.unpack_from(self._mm, _T0)[0]
        self.pid: int = _U32.unpack_from(self._mm, _PID)[0]
        self._wake = -2
        self.reads = 0

    def _read(self) -> tuple[int, float, int]:
        mm = self._mm
        state, seq = _STATE.unpack_from, _U64.unpack_from
        spins = 0
        while True:
            s1, t, flags, mono = state(mm, _SEQ)  # one copy of the block, then seq again
            if not s1 & 1 and seq(mm, _SEQ)[0] == s1:
                return t, mono, flags
            spins += 1
            if spins >= 64:  # the writer is in publish(): a write of the port's bytes
                os.sched_yield()

    def now_us(self) -> int:
        """Emulated µs since world zero (after the writer stopped: its last time plus the wall
        time since)."""
        self.reads += 1
        t, mono, flags = self._read()
        if flags & STOPPED:
            return t + int((time.monotonic() - mono) * 1e6)
        return t

    def now_stopped(self) -> tuple[int, bool]:
        """(now_us(), stopped) from one read of the clock (the emulated loop's selector)."""
        self.reads += 1
        t, mono, flags = self._read()
        if flags & STOPPED:
            return t + int((time.monotonic() - mono) * 1e6), True
        return t, False

    def seconds(self) -> float:
        return self.now_us() / 1e6

    @property
    def stopped(self) -> bool:
        return bool(self._read()[2] & STOPPED)

    @property
    def rate(self) -> float:
        """Emulated seconds per wall second, as the writer last measured it (0: not yet)."""
        return _F64.unpack_from(self._mm, _RATE)[0]

    def request_wake(self, t_us: int) -> None:
        """Ask the writer to poke ``wake_fd`` when emulated time reaches ``t_us`` (-1: never)."""
        if t_us != self._wake:
            _I64.pack_into(self._mm, _WAKE, t_us)
            self._wake = t_us

    def drain(self) -> None:
        """Empty the wake FIFO (after select said it is readable)."""
        if self.wake_fd is None:
            return
        try:
            while os.read(self.wake_fd, 4096):
                pass
        except BlockingIOError:
            pass

    def close(self) -> None:
        if self.wake_fd is not None:
            os.close(self.wake_fd)
            self.wake_fd = None
        if not self._mm.closed:
            self._mm.close()
