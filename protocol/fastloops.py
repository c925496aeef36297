"""Native (``@micropython.viper``) versions of the byte loops a node runs per frame: the
CRC-16/CCITT-FALSE (through protocol.crc16's table), the COBS encode/decode, and a frame's whole
end (CRC, COBS, delimiter: FrameWriter.finish's work in one call). Only boards with a native
emitter load this module (the rp2 port, from the ``-march=armv6m`` .mpy that `make firmware`
builds); CPython (no ``micropython`` module) and the WebAssembly port (no native emitter: a
SyntaxError, or a ValueError for the armv6m .mpy) fail to import it, and protocol.crc16 /
protocol.cobs keep their plain-Python loops, which give the same results (the emulated-Pico test
compares them).

Viper has no bounds checks: the callers (protocol.crc16, protocol.cobs) check the bounds first,
so these only ever see spans inside their buffers (frame_end checks its own). Integers are
machine words here: the CRC stays 16-bit by masking.
"""

import micropython


@micropython.viper
def crc16_span(data, start: int, end: int, crc: int, table) -> int:
    """CRC-16/CCITT-FALSE of data[start:end] from crc, a byte at a time through ``table``
    (protocol.crc16's: array('H') of 256; 8x fewer steps than bitwise: 104 -> ~15 µs for
    28 bytes on the emulated Pico, firmware/README.md)."""
    d = ptr8(data)  # noqa: F821 - viper's pointer types
    t = ptr16(table)  # noqa: F821
    c = crc
    i = start
    while i < end:
        c = ((c << 8) & 0xFF00) ^ t[((c >> 8) ^ d[i]) & 0xFF]
        i += 1
    return c


@micropython.viper
def frame_end(body, n: int, wire, table) -> int:
    """A frame's end in one call (protocol.frames.end_frame): the CRC-16 of body[0:n] into
    body[n], body[n + 1] (big-endian), the COBS encoding of body[0:n + 2] into wire from 0,
    then the 0x00 delimiter; returns the wire length (delimiter included), or -1 if body has
    no room for the CRC or wire none for the encoding (nothing encoded then). Bodies up to
    252 bytes: one COBS overhead byte."""
    b = ptr8(body)  # noqa: F821
    o = ptr8(wire)  # noqa: F821
    t = ptr16(table)  # noqa: F821
    end = n + 2
    if n < 0 or end > int(len(body)) or end > 252 or end + 2 > int(len(wire)):
        return -1
    c = 0xFFFF
    i = 0
    while i < n:
        c = ((c << 8) & 0xFF00) ^ t[((c >> 8) ^ b[i]) & 0xFF]
        i += 1
    b[n] = c >> 8
    b[n + 1] = c
    code_at = 0
    w = 1
    code = 1
    i = 0
    while i < end:
        x = b[i]
        i += 1
        if x == 0:
            o[code_at] = code
            code_at = w
            w += 1
            code = 1
        else:
            o[w] = x
            w += 1
            code += 1
    o[code_at] = code
    o[w] = 0
    return w + 1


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


@micropython.viper
def frame_try(win, k: int, n: int, body, table) -> int:
    """A node's check of one received frame (firmware.wire.RequestReader._try) in one call:
    win[k:n] COBS-checked and decoded into ``body`` (its length the largest body), at least 8
    bytes, its CRC-16 (the last two, big-endian) right. The decoded length, or the reason it
    is not a frame: -1 a COBS error, -2 too short, -3 too long, -4 a bad CRC. On the emulated
    Pico the plain path (cobs.check, the decode loop, crc16_fast: three calls) cost ~230 µs
    for a 10-byte request."""
    s = ptr8(win)  # noqa: F821
    o = ptr8(body)  # noqa: F821
    t = ptr16(table)  # noqa: F821
    if n <= k:
        return -1
    i = k
    while i < n:  # the structure first: one hop a block
        c = s[i]
        if c == 0:
            return -1
        i += c
    if i != n:
        return -1
    cap = int(len(body))
    if n - k - 1 > cap + 1:
        return -3
    i = k
    w = 0
    while i < n:
        c = s[i]
        nxt = i + c
        i += 1
        if w + (nxt - i) > cap:
            return -3
        while i < nxt:
            o[w] = s[i]
            w += 1
            i += 1
        if c < 0xFF and i < n:
            if w >= cap:
                return -3
            o[w] = 0
            w += 1
    if w < 8:
        return -2
    crc = 0xFFFF
    i = 0
    e = w - 2
    while i < e:
        crc = ((crc << 8) & 0xFF00) ^ t[((crc >> 8) ^ o[i]) & 0xFF]
        i += 1
    if crc != ((o[e] << 8) | o[e + 1]):
        return -4
    return w


@micropython.viper
def copy_span(dst, d: int, src, i: int, j: int) -> int:
    """src[i:j] into dst from d (the caller checks the bounds); the index after it in dst."""
    a = ptr8(dst)  # noqa: F821
    b = ptr8(src)  # noqa: F821
    while i < j:
        a[d] = b[i]
        d += 1
        i += 1
    return d
