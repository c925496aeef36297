"""Native (``@micropython.viper``) versions of the byte loops a node runs per frame: the
CRC-16/CCITT-FALSE and the COBS encode/decode. Only boards with a native emitter load this
module (the rp2 port, from the ``-march=armv6m`` .mpy that `make firmware` builds); CPython
(no ``micropython`` module) and the WebAssembly port (no native emitter: a SyntaxError, or a
ValueError for the armv6m .mpy) fail to import it, and protocol.crc16 / protocol.cobs keep
their plain-Python loops, which give the same results (the emulated-Pico test compares them).

Viper has no bounds checks: the callers (protocol.crc16, protocol.cobs) check the bounds
first, so these only ever see spans inside their buffers. Integers are machine words here:
the CRC stays 16-bit by masking.
"""

import micropython


@micropython.viper
def crc16_span(data, start: int, end: int, crc: int) -> int:
    """CRC-16/CCITT-FALSE of data[start:end] from crc (bitwise: no table to share)."""
    d = ptr8(data)  # noqa: F821 - viper's pointer types
    c = crc
    i = start
    while i < end:
        c ^= d[i] << 8
        k = 0
        while k < 8:
            if c & 0x8000:
                c = ((c << 1) ^ 0x1021) & 0xFFFF
            else:
                c = (c << 1) & 0xFFFF
            k += 1
        i += 1
    return c


@micropython.viper
def cobs_encode_span(src, start: int, end: int, dst) -> int:
    """COBS-encode src[start:end] into dst from 0; returns the encoded length."""
    s = ptr8(src)  # noqa: F821
    o = ptr8(dst)  # noqa: F821
    code_at = 0
    w = 1
    code = 1
    i = start
    while i < end:
        b = s[i]
        i += 1
        if b == 0:
            o[code_at] = code
            code_at = w
            w += 1
            code = 1
        else:
            o[w] = b
            w += 1
            code += 1
            if code == 0xFF and i < end:
                o[code_at] = 0xFF
                code_at = w
                w += 1
                code = 1
    o[code_at] = code
    return w


@micropython.viper
def cobs_decode_span(src, start: int, end: int, dst) -> int:
    """Decode src[start:end] into dst from 0; returns the length, -1 for a zero byte inside
    the frame, -2 for a block running past its end, -3 for an empty frame."""
    s = ptr8(src)  # noqa: F821
    o = ptr8(dst)  # noqa: F821
    if end <= start:
        return -3
    i = start
    w = 0
    while i < end:
        c = s[i]
        if c == 0:
            return -1
        nxt = i + c
        if nxt > end:
            return -2
        i += 1
        while i < nxt:
            b = s[i]
            if b == 0:
                return -1
            o[w] = b
            w += 1
            i += 1
        if c < 0xFF and i < end:
            o[w] = 0
            w += 1
    return w
