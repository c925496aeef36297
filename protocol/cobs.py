"""Consistent Overhead Byte Stuffing (Cheshire & Baker), byte-compatible with the `cobs` package.

An encoded block is a code byte c (1..255) followed by c-1 non-zero data bytes; every block
with c < 255 stands for its data followed by a zero, except the last block. So the encoding
never contains 0x00, which the wire uses as the frame delimiter. n bytes encode to at most
n + ceil(n/254) (and at least n + 1) bytes. The *_into functions work on preallocated
buffers with explicit bounds (no allocation on MicroPython); MicroPython-compatible. On a
board with a native emitter (the rp2 port) encode_into/decode_into run protocol.fastloops'
viper loops once the bounds are checked here (same results; the *_py functions are the
plain loops CPython and the WebAssembly port run).
"""

from protocol.errors import CobsError

try:  # machine code where the port has a native emitter (never on CPython, WebAssembly)
    from protocol.fastloops import cobs_decode_span as _ndecode
    from protocol.fastloops import cobs_encode_span as _nencode
except (ImportError, SyntaxError, ValueError):
    _nencode = _ndecode = None

_DECODE_ERRORS = ("", "zero byte inside a COBS frame", "COBS block runs past the frame end",
                  "empty COBS frame")


def max_encoded_len(n):
    """Largest COBS encoding of n bytes."""
    return n + (n + 253) // 254 if n else 1


def encode_into(src, start, end, dst, dpos=0):
    """COBS-encode src[start:end] into dst at dpos; return the index just past the output.

    dst must have room for max_encoded_len(end - start) bytes; IndexError otherwise.
    """
    if _nencode is not None and dpos == 0 and 0 <= start <= end <= len(src) \
            and len(dst) >= max_encoded_len(end - start):
        return _nencode(src, start, end, dst)
    return encode_into_py(src, start, end, dst, dpos)


def encode_into_py(src, start, end, dst, dpos=0):
    """encode_into in plain Python."""
    code_at = dpos
    o = dpos + 1
    code = 1
    i = start
    while i < end:
        b = src[i]
        i += 1
        if b == 0:
            dst[code_at] = code
            code_at = o
            o += 1
            code = 1
        else:
            dst[o] = b
            o += 1
            code += 1
            if code == 0xFF and i < end:
                dst[code_at] = 0xFF
                code_at = o
                o += 1
                code = 1
    dst[code_at] = code
    return o


def check(src, start, end):
    """True if src[start:end] is a structurally valid COBS encoding (cheap: one hop per block)."""
    if end <= start:
        return False
    i = start
    while i < end:
        c = src[i]
        if c == 0:
            return False
        i += c
    if i != end:
        return False
    return True


def decode_into(src, start, end, dst, dpos=0):
    """Decode the COBS block sequence src[start:end] into dst at dpos; return the end index.

    Raises CobsError for a zero byte or a block that runs past end; IndexError if dst is
    too small (callers size dst for the largest body they accept).
    """
    if _ndecode is not None and dpos == 0 and 0 <= start <= end <= len(src) \
            and len(dst) >= end - start:
        m = _ndecode(src, start, end, dst)
        if m < 0:
            raise CobsError(_DECODE_ERRORS[-m])
        return m
    return decode_into_py(src, start, end, dst, dpos)


def decode_into_py(src, start, end, dst, dpos=0):
    """decode_into in plain Python."""
    if end <= start:
        raise CobsError("empty COBS frame")
    i = start
    o = dpos
    while i < end:
        c = src[i]
        if c == 0:
            raise CobsError("zero byte inside a COBS frame")
        nxt = i + c
        if nxt > end:
            raise CobsError("COBS block runs past the frame end")
        i += 1
        while i < nxt:
            b = src[i]
            if b == 0:
                raise CobsError("zero byte inside a COBS frame")
            dst[o] = b
            o += 1
            i += 1
        if c < 0xFF and i < end:
            dst[o] = 0
            o += 1
    return o


def encode(data):
    """COBS-encode bytes-like data; returns bytes without the trailing delimiter."""
    n = len(data)
    out = bytearray(max_encoded_len(n))
    m = encode_into(data, 0, n, out)
    return bytes(out[:m])


def decode(data):
    """Decode one COBS frame (without its delimiter); raises CobsError if malformed."""
    n = len(data)
    out = bytearray(n)
    m = decode_into(data, 0, n, out)
    return bytes(out[:m])
