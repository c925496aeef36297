"""The node's files reach the emulated flash the way a user's do: ``python -m firmware.flash``
(real mpremote) over a pty bridged to the emulated board's USB serial port.

    flash_image(addr)        -> build/rp2040/node-<addr>-<key>.flash (2 MiB), made once
    with pty_bridge(engine, addr) as port: subprocess.run([... "--port", port ...])

The image is cached under build/rp2040, keyed by the build manifest's hash, main.py, the UF2,
the address, the baud rate and the watchdog timeout, so tests and loopbacks boot from it in a
fraction of a second. The firmware is compiled first (``firmware.build``, what `make firmware`
runs) into build/rp2040/fw-<hash of the sources>. A baud rate other than the Board's default
(115200) is set by copying a node_config.py with BOARD={"baud": N} with mpremote after the flash
(the flash tool has no option for it)."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import select
import subprocess
import sys
import tempfile
import threading
import tty
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from host.loopback.rp2040.images import REPO, UF2, image_dir
from host.loopback.rp2040.pico import PicoError

__all__ = ["flash_image", "pty_bridge", "run_flash_tool", "build_firmware", "CACHE"]

CACHE = REPO / "build" / "rp2040"
# node_config.py's stamp in every image made here (SOURCE_DATE_EPOCH): 2026-01-01 00:00 UTC
EPOCH = 1767225600
_built: dict[str, Path] = {}
_lock = threading.Lock()


@contextlib.contextmanager
def _exclusive(name: str) -> Iterator[None]:
    """Hold an advisory lock file under build/ (several processes — pytest-xdist workers, two
    loopbacks — may make the same build or image at once: one makes it, the others wait)."""
    lockdir = REPO / "build"
    lockdir.mkdir(parents=True, exist_ok=True)
    with open(lockdir / f".{name}.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _sources_key() -> str:
    """A hash of everything `make firmware` compiles and of how (build.py, mpy-cross)."""
    from firmware.build import DEFAULT_PACKAGES, find_mpy_cross, mpy_cross_version, sources

    h = hashlib.sha256(mpy_cross_version(find_mpy_cross()).encode())
    h.update((REPO / "firmware" / "build.py").read_bytes())
    for rel in sources(REPO, DEFAULT_PACKAGES):
        h.update(rel.as_posix().encode() + b"\0" + (REPO / rel).read_bytes())
    return h.hexdigest()[:16]


def build_firmware() -> Path:
    """Compile protocol/ and firmware/ as `make firmware` does, into build/rp2040/fw-<key>
    (key: a hash of the sources). A build is never rewritten once made, so a process flashing
    from it cannot read a file another process is recompiling (pytest-xdist workers)."""
    with _lock:
        key = _sources_key()
        if key not in _built:
            from firmware.build import build

            out = CACHE / f"fw-{key}"
            with _exclusive(f"fw-{key}"):
                if not (out / "manifest.json").exists():
                    tmp = CACHE / f"fw-{key}.{os.getpid()}.tmp"
                    build(tmp, jobs=2)
                    tmp.rename(out)
            _built[key] = out
    return _built[key]


def _key(addr: int, baud: int, wdt_ms: int | None, build: Path,
         args: tuple[str, ...] = ()) -> str:
    h = hashlib.sha256()
    h.update((build / "manifest.json").read_bytes())
    h.update((REPO / "firmware" / "main.py").read_bytes())
    h.update((REPO / "firmware" / "flash.py").read_bytes())
    uf2 = image_dir() / UF2
    h.update(str(uf2.stat().st_size).encode() + uf2.name.encode())
    h.update(f"{addr}:{baud}:{wdt_ms}".encode())
    if args:
        h.update("\0".join(args).encode())
    return h.hexdigest()[:16]


@contextlib.contextmanager
def pty_bridge(eng: Any, addr: int, step_us: int = 2000) -> Iterator[tuple[str, Any]]:
    """A pty whose other end is board ``addr``'s USB serial port. Yields (path, pump):
    ``pump()`` moves bytes both ways and runs the emulation ``step_us`` on. When the board
    resets, the pty is hung up (a Pico's USB serial device disappears at a reset)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    pending = bytearray()
    boots = eng.boots[addr]
    up = [True]

    def pump() -> None:
        if not up[0]:
            eng.advance_to(eng.t + step_us)
            return
        if eng.boots[addr] != boots:
            # the board reset: its USB device is gone, as /dev/ttyACM0 vanishes on a Pico
            up[0] = False
            os.close(master)
            os.close(slave)
            return
        r, _, _ = select.select([master], [], [], 0)
        if r:
            try:
                data = os.read(master, 4096)
            except OSError:
                data = b""
            if data:
                eng.cdc_write(addr, data)
        eng.advance_to(eng.t + step_us)
        pending.extend(eng.cdc_take(addr))
        if pending:
            try:
                n = os.write(master, pending)
                del pending[:n]
            except (BlockingIOError, OSError):
                pass

    try:
        yield os.ttyname(slave), pump
    finally:
        if up[0]:
            os.close(master)
            os.close(slave)


def run_flash_tool(eng: Any, addr: int, args: list[str], timeout_s: float = 900.0,
                   module: str = "firmware.flash") -> tuple[int, str]:
    """Run ``python -m firmware.flash --port PTY <args>`` against board ``addr`` while the
    emulation runs; (exit status, output)."""
    import time

    with pty_bridge(eng, addr) as (port, pump):
        cmd = [sys.executable, "-m", module, "--port", port, *args]
        if module == "mpremote":
            cmd = [sys.executable, "-m", "mpremote", "connect", port, *args]
        with tempfile.TemporaryFile() as log:
            proc = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                    env={**os.environ, "SOURCE_DATE_EPOCH": str(EPOCH)})
            end = time.monotonic() + timeout_s
            try:
                while proc.poll() is None:
                    if time.monotonic() > end:
                        proc.kill()
                        proc.wait()
                        raise PicoError(f"{module} on board {addr} did not finish in "
                                        f"{timeout_s:.0f} s")
                    pump()
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            for _ in range(5):
                pump()
            log.seek(0)
            return proc.returncode, log.read().decode(errors="replace")


def flash_image(addr: int, *, baud: int = 115200, wdt_ms: int | None = None,
                build: str | Path | None = None, args: tuple[str, ...] = (),
                timeout_s: float = 900.0) -> Path:
    """The flash image of a node flashed with address ``addr`` (made and cached once).
    ``args``: more firmware.flash options (e.g. ``--hostless 1,2,3 --baud 230400`` for a
    hostless master; then ``baud`` must stay 115200: ``--baud`` sets it). ``timeout_s``: wall
    seconds the flash tool may take (a loaded machine needs more)."""
    b = Path(build) if build is not None else build_firmware()
    key = _key(addr, baud, wdt_ms, b, tuple(args))
    path = CACHE / f"node-{addr}-{key}.flash"
    if path.exists():
        return path
    CACHE.mkdir(parents=True, exist_ok=True)
    with _exclusive(f"image-{key}"):
        if path.exists():  # another process made it while this one waited
            return path
        _make_image(path, addr, baud, wdt_ms, b, tuple(args), timeout_s)
    return path


def _make_image(path: Path, addr: int, baud: int, wdt_ms: int | None, b: Path,
                args: tuple[str, ...] = (), timeout_s: float = 900.0) -> None:
    from host.loopback.config import LoopbackConfig
    from host.loopback.rp2040.engine import Rp2040Engine

    cfg = LoopbackConfig(nodes=1, addresses=[addr], virtual_time=True, baud=115200)
    eng = Rp2040Engine(cfg, images={addr: None})
    try:
        eng.advance_to(300_000)  # to the REPL (a blank filesystem is made on first boot)
        cmd = ["--addr", str(addr), "--build", str(b), *args]
        if wdt_ms is not None:
            cmd += ["--wdt-ms", str(wdt_ms)]
        rc, out = run_flash_tool(eng, addr, cmd, timeout_s=timeout_s)
        if rc != 0:
            raise PicoError(f"firmware.flash failed on the emulated board (exit {rc}): "
                            f"{out.strip().splitlines()[-3:]}")
        if baud != 115200:
            from firmware.flash import node_config_text

            text = node_config_text(addr, {}, {"baud": baud}, 2000 if wdt_ms is None
                                    else wdt_ms, epoch=EPOCH)
            with tempfile.TemporaryDirectory() as tmp:
                cfgp = Path(tmp) / "node_config.py"
                cfgp.write_text(text)
                eng.advance_to(eng.t + 300_000)  # rebooted, within main.py's grace period
                rc, out = run_flash_tool(eng, addr, ["fs", "cp", str(cfgp), ":node_config.py",
                                                     "+", "reset"], module="mpremote")
            if rc != 0:
                raise PicoError(f"mpremote could not set the baud rate: {out[-300:]}")
        tmp_path = path.with_suffix(f".{os.getpid()}.tmp")
        eng.dump_flash(addr, str(tmp_path))
        reproducible(tmp_path)
        tmp_path.replace(path)
    finally:
        eng.close()


# The rp2 port's filesystem (ports/rp2/modules/_boot.py: VfsLfs2(bdev, progsize=256) on the
# flash after the firmware's 640 KiB; extmod/vfs_lfs.c: readsize 32, lookahead 32, vfs_lfsx.c:
# block_cycles 100) and littlefs's on-disk version in MicroPython v1.27 (lib/littlefs 2.11)
FS_OFFSET = 640 * 1024
_LFS = {"block_size": 4096, "read_size": 32, "prog_size": 256, "lookahead_size": 32,
        "block_cycles": 100, "disk_version": 0x00020001}
_MTIME = 1  # extmod/vfs_lfs.c LFS_ATTR_MTIME: ns since the Epoch, 8 bytes little-endian


def reproducible(path: Path, epoch: int = EPOCH) -> None:
    """Rewrite the filesystem of a flash image the flash tool made as the same files and
    folders written afresh, in one order, every mtime ``epoch``: the same bytes from every
    flash. (The board stamps each file it writes with its clock, which here depends on when
    mpremote's writes arrive in wall time; the stamps reach RAM at boot, and the RP2040's
    random seed hashes RAM — so one run of a test differed from the next in each node's boot
    id, its PONG's length, and from there in every slot: session 12 found a CI run's hostless
    ratio 1.22 where the same commit gave 0.98-1.04 here.)"""
    import littlefs

    data = bytearray(path.read_bytes())
    region = data[FS_OFFSET:]
    blocks = len(region) // _LFS["block_size"]
    src = littlefs.LittleFS(mount=False, block_count=blocks, **_LFS)
    src.context.buffer = bytearray(region)
    src.mount()
    dirs, files = [], []

    def walk(folder: str) -> None:
        for name in sorted(src.listdir(folder)):
            full = f"{folder.rstrip('/')}/{name}"
            if src.stat(full).type == littlefs.LFSStat.TYPE_DIR:
                dirs.append(full)
                walk(full)
            else:
                with src.open(full, "rb") as fh:
                    files.append((full, fh.read()))

    walk("/")
    src.unmount()
    dst = littlefs.LittleFS(block_count=blocks, **_LFS)
    stamp = (epoch * 1_000_000_000).to_bytes(8, "little")
    for d in dirs:
        dst.mkdir(d)
    for name, body in files:
        with dst.open(name, "wb") as fh:
            fh.write(body)
        dst.setattr(name, _MTIME, stamp)
    dst.unmount()
    data[FS_OFFSET:] = dst.context.buffer
    path.write_bytes(bytes(data))


def flashed_engine(cfg: Any, *, wdt_ms: int | None = None, build: str | Path | None = None,
                   **kw: Any) -> Any:
    """An Rp2040Engine whose boards boot from their flashed (cached) images."""
    from host.loopback.rp2040.engine import Rp2040Engine

    images = {a: str(flash_image(a, baud=cfg.baud, wdt_ms=wdt_ms, build=build))
              for a in (cfg.addresses or [])}
    return Rp2040Engine(cfg, images=images, **kw)
