"""Bus links by URL: any pyserial URL through pyserial-asyncio-fast, or ``sim://`` (loopback).

``open_backend(url)`` picks a backend from the URL's scheme. A backend is started once for the
daemon's life (the loopback needs that: its pty must outlive a port reopen) and then opens an
asyncio serial transport as often as the bus master asks, e.g. after the port vanished. Every
failure surfaces as ``LinkError`` with one line saying what and where.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import urllib.parse
from collections.abc import Callable
from typing import Any

import serial
import serial_asyncio_fast

from host.errors import LinkError

log = logging.getLogger(__name__)

#: Schemes pyserial's serial_for_url knows (plus plain device paths, scheme "").
PYSERIAL_SCHEMES = ("", "socket", "rfc2217", "loop", "spy", "hwgrep", "alt", "cp2110")


class Backend:
    """One kind of link. ``byte_time_s`` is the wire time of one byte (0 when unknown/instant)."""

    byte_time_s: float = 0.0

    def __init__(self, url: str, baud: int, rs485: bool = False) -> None:
        self.url = url
        self.baud = baud
        self.rs485 = rs485

    async def start(self) -> None:
        """Prepare the link (e.g. start the loopback). Called once."""

    def port_url(self) -> str:
        """What pyserial opens."""
        return self.url

    async def open(self, protocol_factory: Callable[[], asyncio.Protocol]
                   ) -> tuple[asyncio.Transport, asyncio.Protocol]:
        """Open the port and connect ``protocol_factory()`` to it."""
        loop = asyncio.get_running_loop()
        url = self.port_url()
        try:
            transport, protocol = await serial_asyncio_fast.create_serial_connection(
                loop, protocol_factory, url, baudrate=self.baud, exclusive=True)
        except serial.SerialException as err:
            raise LinkError(f"cannot open bus {self.url}: {_why(err)}") from err
        except ValueError as err:  # pyserial: bad URL or settings
            raise LinkError(f"cannot open bus {self.url}: {err}") from err
        except OSError as err:
            raise LinkError(f"cannot open bus {self.url}: {err.strerror or err}") from err
        if self.rs485:
            try:
                from serial.rs485 import RS485Settings

                ser = transport.get_extra_info("serial")
                ser.rs485_mode = RS485Settings()  # type: ignore[union-attr]
            except (ValueError, OSError, AttributeError) as err:
                transport.abort()
                raise LinkError(f"bus {self.url}: cannot enable RS-485 mode: {err}") from err
        return transport, protocol  # type: ignore[return-value]

    async def stop(self) -> None:
        """Release what start() took."""

    def describe(self) -> dict[str, Any]:
        return {"url": self.url, "baud": self.baud}


def _why(err: BaseException) -> str:
    text = str(err)
    # pyserial: "[Errno 2] could not open port /dev/x: [Errno 2] No such file or directory: ..."
    if "No such file or directory" in text:
        return "no such device"
    if "Permission denied" in text:
        return "permission denied (is the user in the dialout group?)"
    if "Device or resource busy" in text or "Could not exclusively lock" in text:
        return "port busy (another program has it open)"
    return text


class SerialBackend(Backend):
    """A real UART, pty, ``socket://``, ``rfc2217://``... anything serial_for_url opens."""

    def __init__(self, url: str, baud: int, rs485: bool = False) -> None:
        super().__init__(url, baud, rs485)
        scheme = urllib.parse.urlsplit(url).scheme if "://" in url else ""
        # a UART's bytes take 10 bit times; sockets and rfc2217 are not paced by our baud
        self.byte_time_s = 10.0 / baud if scheme == "" else 0.0

    async def start(self) -> None:
        if "://" not in self.url and not os.path.exists(self.url):
            raise LinkError(f"cannot open bus {self.url}: no such device")


class SimBackend(Backend):
    """``sim://...``: the loopback (its engine in a child process) on a pty.

    A loopback on the emulated clock (``rp2040=1`` or ``time_scale=``) must be started before
    the event loop that runs on its clock: ``start_now()`` (host-daemon does it), then run the
    daemon in ``host.daemon.emuloop`` on ``clock_path``. ``start()`` refuses any other loop.
    """

    def __init__(self, url: str, baud: int, rs485: bool = False) -> None:
        super().__init__(url, baud, False)
        try:
            from host.loopback import config_from_url
        except ImportError as err:
            raise LinkError(f"bus {url}: the loopback is not available ({err})") from err
        try:
            self.lb_config = config_from_url(url)
        except ValueError as err:
            raise LinkError(f"bus {url}: {err}") from err
        b = int(getattr(self.lb_config, "baud", 0) or 0)
        self.byte_time_s = 10.0 / b if b > 0 else 0.0
        self.loopback: Any = None

    @property
    def emulated_clock(self) -> bool:
        return bool(getattr(self.lb_config, "emulated_clock", False))

    @property
    def clock_path(self) -> str | None:
        """Where the started loopback publishes its emulated clock (None: the wall clock)."""
        return None if self.loopback is None else getattr(self.loopback, "clock", None)

    def start_now(self) -> None:
        """Start the loopback (blocking; idempotent)."""
        if self.loopback is not None:
            return
        from host.loopback import Loopback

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
            if self.emulated_clock:
                raise LinkError(f"bus {self.url}: this loopback runs on an emulated clock; the "
                                "daemon's event loop must run on it (host-daemon does that)")
            self.start_now()
        if self.clock_path is not None:
            loop_clock = getattr(asyncio.get_running_loop(), "clock", None)
            if getattr(loop_clock, "path", None) != self.clock_path:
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


BACKENDS: dict[str, type[Backend]] = {"sim": SimBackend}


def open_backend(url: str, baud: int, rs485: bool = False) -> Backend:
    """The backend for ``url``; LinkError for a scheme nobody knows."""
    scheme = urllib.parse.urlsplit(url).scheme.lower() if "://" in url else ""
    cls = BACKENDS.get(scheme)
    if cls is not None:
        return cls(url, baud, rs485)
    if scheme not in PYSERIAL_SCHEMES:
        known = ", ".join(sorted({*BACKENDS, "socket", "rfc2217", "loop"}))
        raise LinkError(f"bus {url}: unknown URL scheme {scheme!r} (known: device paths, "
                        f"{known})")
    return SerialBackend(url, baud, rs485)
