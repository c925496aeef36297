"""Bus links by URL scheme: a registered scheme wins, ``sim://`` comes from the loopback's entry
point (the daemon does not import the emulator), pyserial's own schemes and device paths
follow, and anything else is one clear error."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import time

import pytest

from host.daemon import link
from host.errors import LinkError


def test_a_registered_scheme_is_used_and_can_be_removed() -> None:
    made = []

    class Fake(link.Backend):
        def __init__(self, url: str, baud: int, rs485: bool = False) -> None:
            super().__init__(url, baud, rs485)
            made.append(url)

    link.register_scheme("fake", Fake)
    try:
        assert isinstance(link.open_backend("fake://x", 9600), Fake) and made == ["fake://x"]
        assert "fake" in link.known_schemes()
    finally:
        link.unregister_scheme("fake")
    with pytest.raises(LinkError, match="unknown URL scheme 'fake'"):
        link.open_backend("fake://x", 9600)


def test_sim_comes_from_the_loopbacks_entry_point() -> None:
    b = link.open_backend("sim://?nodes=2&baud=230400", 115200)
    assert type(b).__module__ == "host.loopback.transport"
    assert b.byte_time_s == pytest.approx(10 / 230400)
    with pytest.raises(LinkError, match="unknown key"):
        link.open_backend("sim://?bogus=1", 115200)


def test_opening_a_daemon_url_does_not_import_the_emulator() -> None:
    code = ("import sys; from host.daemon import link; link.open_backend('/dev/null', 9600); "
            "link.known_schemes(); print(sorted(m for m in sys.modules if m.startswith("
            "'host.loopback')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"


@pytest.mark.parametrize("url", ["nosuch://x", "http://example.com"])
def test_an_unknown_scheme_names_the_known_ones(url: str) -> None:
    with pytest.raises(LinkError) as err:
        link.open_backend(url, 9600)
    assert "unknown URL scheme" in str(err.value) and "sim" in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.skipif(os.name != "posix", reason="a pty needs a posix system")
def test_a_device_path_is_read_with_one_os_read_as_pyserial_reads_it() -> None:
    """DeviceSerial (a device path's port): with timeout 0, what pyserial's read gives --
    the bytes pending, b"" when none are, SerialException when the other end is gone -- and
    the transport the daemon opens on a device path reads through it."""
    import pty

    import serial

    from host.daemon.link import DeviceSerial, SerialBackend

    master, slave = pty.openpty()
    try:
        name = os.ttyname(slave)
        ser = DeviceSerial(name, baudrate=115200, timeout=0)
        ref = serial.Serial(name, baudrate=115200, timeout=0)
        try:
            assert ser.read(64) == b"" and ref.read(64) == b""
            os.write(master, b"\x00\x01abc\x00")
            deadline = time.monotonic() + 5.0
            got = b""
            while len(got) < 6 and time.monotonic() < deadline:
                got += ser.read(64)
            assert got == b"\x00\x01abc\x00"
            ser.timeout = 0.05  # another timeout: pyserial's own read
            assert ser.read(3) == b""
            ser.timeout = 0

            async def opened() -> type:
                backend = SerialBackend(name, 115200)
                transport, _ = await backend.open(lambda: asyncio.Protocol())
                kind = type(transport.get_extra_info("serial"))
                transport.abort()
                return kind

            assert asyncio.run(opened()) is DeviceSerial
        finally:
            ref.close()
        os.close(master)
        master = -1
        with pytest.raises(serial.SerialException):
            for _ in range(100):  # the pty's other end is gone: EIO (or EOF), never b"" forever
                ser.read(64)
                time.sleep(0.01)
        ser.close()
    finally:
        if master >= 0:
            os.close(master)
        os.close(slave)
