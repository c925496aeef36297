"""Bus links by URL: any pyserial URL through pyserial-asyncio-fast, other schemes by registry.

``open_backend(url)`` picks a backend from the URL's scheme, the way pyserial's
``serial_for_url`` resolves URL handlers: a scheme registered with ``register_scheme`` (tests),
else one a package declares under the ``optiloc.transports`` entry-point group (the loopback
declares ``sim`` in pyproject.toml, so this module never imports the emulator), else the
schemes pyserial opens itself. An unknown scheme is a LinkError naming the known ones.

A backend is started once for the daemon's life (the loopback needs that: its pty must outlive
a port reopen) and then opens an asyncio serial transport as often as the bus master asks, e.g.
after the port vanished. Every failure surfaces as ``LinkError`` with one line saying what and
where.
"""

from __future__ import annotations

import asyncio
import io
import logging
import os
import select
import urllib.parse
from collections.abc import Callable
from importlib import metadata
from typing import Any

import serial
import serial_asyncio_fast

from host.errors import LinkError

log = logging.getLogger(__name__)

#: Schemes pyserial's serial_for_url knows (plus plain device paths, scheme "").
PYSERIAL_SCHEMES = ("", "socket", "rfc2217", "loop", "spy", "hwgrep", "alt", "cp2110")


class DeviceSerial(serial.Serial):  # type: ignore[misc, valid-type]
    """pyserial's port on a device path (a UART, a pty) as the event loop reads it.

    The transport reads only when the loop says the descriptor is readable, with timeout 0;
    pyserial's read() still selects on it first and loops (at 32 beacons, one read a reply,
    ~5% of the daemon's CPU). With timeout 0 this is one ``os.read`` and what pyserial does
    with its outcomes: nothing pending is b"", EOF the SerialException pyserial raises, an
    error a SerialException. Any other timeout: pyserial's own read."""

    def read(self, size: int = 1) -> bytes:
        if self._timeout != 0 or not self.is_open:
            return bytes(super().read(size))
        try:
            buf = os.read(self.fd, size)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as err:
            raise serial.SerialException(f"read failed: {err}") from err
        if not buf:
            # (pyserial sets VMIN 0: b"" is "nothing pending" unless the descriptor says it is
            # readable, which is how pyserial tells a vanished device)
            if not select.select([self.fd], [], [], 0)[0]:
                return b""
            raise serial.SerialException(
                "device reports readiness to read but returned no data (device disconnected "
                "or multiple access on port?)")
        return buf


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
            if "://" not in url and os.name == "posix":  # a device path: DeviceSerial reads it
                ser = await loop.run_in_executor(None, lambda: DeviceSerial(
                    url, baudrate=self.baud, exclusive=True))
                transport, protocol = await serial_asyncio_fast.connection_for_serial(
                    loop, protocol_factory, ser)
            else:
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

    async def open(self, protocol_factory: Callable[[], asyncio.Protocol]
                   ) -> tuple[asyncio.Transport, asyncio.Protocol]:
        transport, protocol = await super().open(protocol_factory)
        # The event loop watches the port's file descriptor; pyserial's loop:// (and other
        # in-memory ports) have none, and would fail every read and write, forever.
        try:
            transport.get_extra_info("serial").fileno()
        except (io.UnsupportedOperation, AttributeError, OSError) as err:
            transport.abort()  # before its first read is scheduled: nothing else is logged
            raise LinkError(f"cannot use bus {self.url}: this port has no file descriptor for "
                            "the event loop to watch (use a device, a pty or socket://)"
                            ) from err
        return transport, protocol


#: The entry-point group a package declares its bus schemes in (``scheme = "module:Class"``).
ENTRY_POINT_GROUP = "optiloc.transports"
_REGISTRY: dict[str, Callable[..., Backend]] = {}


def register_scheme(scheme: str, factory: Callable[..., Backend]) -> None:
    """Serve ``scheme://`` URLs with ``factory(url, baud, rs485)`` (before entry points)."""
    _REGISTRY[scheme.lower()] = factory


def unregister_scheme(scheme: str) -> None:
    _REGISTRY.pop(scheme.lower(), None)


def _entry_points() -> dict[str, metadata.EntryPoint]:
    return {ep.name.lower(): ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def known_schemes() -> list[str]:
    """The schemes open_backend serves besides plain device paths (pyserial's loop:// and
    rfc2217:// open, but have no file descriptor the event loop can watch: refused at open)."""
    return sorted({*_REGISTRY, *_entry_points(), "socket", "spy", "hwgrep", "alt"})


def _factory(scheme: str, url: str) -> Callable[..., Backend] | None:
    f = _REGISTRY.get(scheme)
    if f is not None:
        return f
    ep = _entry_points().get(scheme)
    if ep is None:
        return None
    try:
        return ep.load()
    except (ImportError, AttributeError) as err:
        raise LinkError(f"bus {url}: the {scheme}:// transport ({ep.value}) is not available "
                        f"({err})") from err


def open_backend(url: str, baud: int, rs485: bool = False) -> Backend:
    """The backend for ``url``; LinkError for a scheme nobody knows."""
    scheme = urllib.parse.urlsplit(url).scheme.lower() if "://" in url else ""
    factory = _factory(scheme, url) if scheme else None
    if factory is not None:
        return factory(url, baud, rs485)
    if scheme not in PYSERIAL_SCHEMES:
        raise LinkError(f"bus {url}: unknown URL scheme {scheme!r} (known: device paths, "
                        f"{', '.join(known_schemes())})")
    return SerialBackend(url, baud, rs485)
