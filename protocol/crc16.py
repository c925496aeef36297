"""CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no xorout; check 0x29B1.

`crc16` is the portable table-driven version (the table is built once at import; computing
allocates nothing on MicroPython); on a board with a native emitter (the rp2 port) it runs
protocol.fastloops' viper loop instead (same result; measured gain in firmware/README.md).
`crc16_fast` is what frames use: CPython's C `binascii.crc_hqx` (the same CRC when started
at 0xFFFF) where it exists, else `crc16`.
"""

try:
    from array import array
except ImportError:  # pragma: no cover - every MicroPython port we target has array
    array = None

INIT = 0xFFFF
POLY = 0x1021
CHECK = 0x29B1  # crc16(b"123456789")


def _table():
    t = array("H", [0] * 256) if array is not None else [0] * 256
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ POLY) if c & 0x8000 else (c << 1)
        t[i] = c & 0xFFFF
    return t


_T = _table()
TABLE = _T  # the byte-at-a-time table (protocol.fastloops' loops take it as an argument)


try:  # machine code where the port has a native emitter (never on CPython, WebAssembly)
    from protocol.fastloops import crc16_span as _native
except (ImportError, SyntaxError, ValueError):
    _native = None


def crc16(data, start=0, end=-1, crc=INIT):
    """CRC-16/CCITT-FALSE of data[start:end] (end=-1: to the end), continuing from crc."""
    n = len(data)
    if end < 0:
        end = n
    if _native is not None and 0 <= start <= end <= n:
        return _native(data, start, end, crc, _T)
    return crc16_py(data, start, end, crc)


def crc16_py(data, start=0, end=-1, crc=INIT):
    """crc16 in plain Python (the portable loop; what CPython and the WebAssembly port run)."""
    if end < 0:
        end = len(data)
    t = _T
    for i in range(start, end):
        crc = ((crc << 8) & 0xFF00) ^ t[((crc >> 8) ^ data[i]) & 0xFF]
    return crc


try:
    from binascii import crc_hqx as _crc_hqx
except ImportError:
    _crc_hqx = None


def crc16_fast(data, start=0, end=-1, crc=INIT):
    """Same result as crc16; uses binascii.crc_hqx on CPython (it slices, so it allocates)."""
    if _crc_hqx is None:
        return crc16(data, start, end, crc)
    if end < 0:
        end = len(data)
    if start == 0 and end == len(data):
        return _crc_hqx(data, crc)
    return _crc_hqx(memoryview(data)[start:end], crc)
