"""host.loopback.rp2040.flashing.reproducible: an emulated Pico's flash image, whatever the
order and the clock of the writes that made its files, rewritten to the same bytes."""

from __future__ import annotations

import littlefs

from host.loopback.rp2040.flashing import _LFS, _MTIME, EPOCH, FS_OFFSET, reproducible

BLOCKS = 64
FILES = {"/lib/a/x.mpy": b"\x4d\x06" + bytes(range(256)) * 9, "/lib/a/y.mpy": b"y" * 10,
         "/main.py": b"print('hi')\n", "/node_config.py": b"ADDRESS = 3\n"}


def _image(tmp_path, name, order, mtime, litter):
    fs = littlefs.LittleFS(block_count=BLOCKS, **_LFS)
    for d in ("/lib", "/lib/a"):
        fs.mkdir(d)
    for path in order:
        if litter:  # a marker made and removed first, as the flash tool's MAINTENANCE is
            with fs.open("/MAINTENANCE", "wb"):
                pass
        with fs.open(path, "wb") as fh:
            fh.write(FILES[path])
        fs.setattr(path, _MTIME, mtime.to_bytes(8, "little"))
        if litter:
            fs.remove("/MAINTENANCE")
    firmware = bytes((i * 7) & 0xFF for i in range(FS_OFFSET))
    out = tmp_path / name
    out.write_bytes(firmware + bytes(fs.context.buffer))
    return out


def test_two_histories_give_the_same_bytes(tmp_path):
    a = _image(tmp_path, "a", sorted(FILES), 1_700_000_000_123_456_000, litter=False)
    b = _image(tmp_path, "b", sorted(FILES, reverse=True), 1_765_000_000_987_000_000, True)
    assert a.read_bytes() != b.read_bytes()
    reproducible(a)
    reproducible(b)
    assert a.read_bytes() == b.read_bytes()
    data = a.read_bytes()
    assert data[:FS_OFFSET] == bytes((i * 7) & 0xFF for i in range(FS_OFFSET))  # untouched
    fs = littlefs.LittleFS(mount=False, block_count=BLOCKS, **_LFS)
    fs.context.buffer = bytearray(data[FS_OFFSET:])
    fs.mount()
    assert sorted(fs.listdir("/")) == ["lib", "main.py", "node_config.py"]
    for path, body in FILES.items():
        with fs.open(path, "rb") as fh:
            assert fh.read() == body
        assert fs.getattr(path, _MTIME) == (EPOCH * 10**9).to_bytes(8, "little")
