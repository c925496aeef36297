"""Native (``@micropython.viper``) twin of firmware.pack: MessagePack items written into a
reply's body in place, with a typed pointer (no runtime call per byte). On the rp2 port a
FrameWriter ``put_*`` call (protocol/frames.py is bytecode: a method, a check, minipack's
branches and byte stores, each a runtime call) costs hundreds of µs, and a reply is a dozen of
them: the request's pass then holds the loop for milliseconds (firmware/README.md). Only boards
with a native emitter load this module (the rp2 port, from the ``-march=armv6m`` .mpy that
`make firmware` builds); everywhere else the import fails and firmware.pack's plain functions
run (same bytes: tests/firmware/test_viper_twins.py runs this source on CPython,
tests/rp2040/test_rp2040_fastpack.py the machine code on the emulated Pico).

Values are small ints (|v| < 2**30, what the node sends); each call returns the index after
what it wrote, or -1 if it would not fit in ``len(buf)`` (nothing written then).
"""

import micropython


@micropython.viper
def put_int(buf, n: int, v: int) -> int:
    """The int ``v`` at buf[n]: MessagePack's shortest form (as msgpack packs it)."""
    b = ptr8(buf)  # noqa: F821 - viper's pointer types
    cap = int(len(buf))
    if n < 0 or n + 5 > cap:
        return -1
    if v >= 0:
        if v < 0x80:
            b[n] = v
            return n + 1
        if v <= 0xFF:
            b[n] = 0xCC
            b[n + 1] = v
            return n + 2
        if v <= 0xFFFF:
            b[n] = 0xCD
            b[n + 1] = v >> 8
            b[n + 2] = v
            return n + 3
        b[n] = 0xCE
    else:
        if v >= -32:
            b[n] = v
            return n + 1
        if v >= -0x80:
            b[n] = 0xD0
            b[n + 1] = v
            return n + 2
        if v >= -0x8000:
            b[n] = 0xD1
            b[n + 1] = v >> 8
            b[n + 2] = v
            return n + 3
        b[n] = 0xD2
    b[n + 1] = v >> 24
    b[n + 2] = v >> 16
    b[n + 3] = v >> 8
    b[n + 4] = v
    return n + 5


@micropython.viper
def put_raw(buf, n: int, src) -> int:
    """The bytes ``src`` (already MessagePack: a key packed once) at buf[n]."""
    b = ptr8(buf)  # noqa: F821
    s = ptr8(src)  # noqa: F821
    k = int(len(src))
    if n < 0 or n + k > int(len(buf)):
        return -1
    for i in range(k):
        b[n + i] = s[i]
    return n + k


@micropython.viper
def put_kv(buf, n: int, key, v: int) -> int:
    """A packed key ``key`` and the int ``v`` after it (a map entry), at buf[n]."""
    b = ptr8(buf)  # noqa: F821
    s = ptr8(key)  # noqa: F821
    k = int(len(key))
    if n < 0 or n + k + 5 > int(len(buf)):
        return -1
    for i in range(k):
        b[n + i] = s[i]
    n += k
    if v >= 0:
        if v < 0x80:
            b[n] = v
            return n + 1
        if v <= 0xFF:
            b[n] = 0xCC
            b[n + 1] = v
            return n + 2
        if v <= 0xFFFF:
            b[n] = 0xCD
            b[n + 1] = v >> 8
            b[n + 2] = v
            return n + 3
        b[n] = 0xCE
    else:
        if v >= -32:
            b[n] = v
            return n + 1
        if v >= -0x80:
            b[n] = 0xD0
            b[n + 1] = v
            return n + 2
        if v >= -0x8000:
            b[n] = 0xD1
            b[n + 1] = v >> 8
            b[n + 2] = v
            return n + 3
        b[n] = 0xD2
    b[n + 1] = v >> 24
    b[n + 2] = v >> 16
    b[n + 3] = v >> 8
    b[n + 4] = v
    return n + 5
