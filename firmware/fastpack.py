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
from micropython import const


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


@micropython.viper
def map_ints(buf, n: int, keys, sc, k: int) -> int:
    """A map's ``k`` entries at buf[n]: the packed keys ``keys`` (short strings, fixstr: back
    to back, each 1 + its length bytes) each followed by its int ``sc[j]`` (an array('i')) in
    MessagePack's shortest form. One call for a whole reply's payload (eight put_kv calls for
    a BEARING cost ~250 µs on the emulated Pico); the index after it, or -1 if it would not
    fit in ``len(buf)`` (then a part may have been written)."""
    b = ptr8(buf)  # noqa: F821
    s = ptr8(keys)  # noqa: F821
    v32 = ptr32(sc)  # noqa: F821
    cap = int(len(buf))
    nk = int(len(keys))
    p = 0
    j = 0
    while j < k:
        if p >= nk:
            return -1
        kl = 1 + (s[p] & 0x1F)
        if n < 0 or n + kl + 5 > cap:
            return -1
        i = 0
        while i < kl:
            b[n + i] = s[p + i]
            i += 1
        n += kl
        p += kl
        v = v32[j]
        j += 1
        if v >= 0:
            if v < 0x80:
                b[n] = v
                n += 1
                continue
            if v <= 0xFF:
                b[n] = 0xCC
                b[n + 1] = v
                n += 2
                continue
            if v <= 0xFFFF:
                b[n] = 0xCD
                b[n + 1] = v >> 8
                b[n + 2] = v
                n += 3
                continue
            b[n] = 0xCE
        else:
            if v >= -32:
                b[n] = v
                n += 1
                continue
            if v >= -0x80:
                b[n] = 0xD0
                b[n + 1] = v
                n += 2
                continue
            if v >= -0x8000:
                b[n] = 0xD1
                b[n + 1] = v >> 8
                b[n + 2] = v
                n += 3
                continue
            b[n] = 0xD2
        b[n + 1] = v >> 24
        b[n + 2] = v >> 16
        b[n + 3] = v >> 8
        b[n + 4] = v
        n += 5
    return n


@micropython.viper
def put_str(buf, n: int, s) -> int:
    """The ASCII text ``s`` (a str or bytes of fewer than 32 characters) at buf[n] as a
    MessagePack fixstr: its bytes read in place (a str is a buffer on MicroPython), not char
    by char (an ERROR's text through minipack took ~9 ms on the emulated Pico). -1 if it
    does not fit or is 32 characters or more."""
    b = ptr8(buf)  # noqa: F821
    src = ptr8(s)  # noqa: F821
    k = int(len(s))
    if k > 31 or n < 0 or n + 1 + k > int(len(buf)):
        return -1
    b[n] = 0xA0 | k
    i = 0
    while i < k:
        b[n + 1 + i] = src[i]
        i += 1
    return n + 1 + k


_Q_NONE = const(8)  # protocol.messages.Q_NONE (a viper module reads no other module's consts)


@micropython.viper
def bearing2(body, sc, seq: int, a: int, now: int, t: int, amp: int, q: int, st: int,
             n: int) -> int:
    """A BEARING2's payload (SPEC 4.11) in ``body``, whose first 6 bytes the caller has set
    once (the version-2 header, its seq byte aside, and the fixarray's header): ``seq`` at
    body[3], then a, now, age (now - t, at least 0; 0 with Q_NONE), amp (at least 0), q, st,
    n mod 256 from body[6]; returns the index after them (body has 31 bytes or more). The
    values are those a node sends, all non-negative and below 2**30 once clamped: each goes
    in its shortest unsigned form, as msgpack packs it. ``sc``: an array('i') of 7, scratch."""
    b = ptr8(body)  # noqa: F821
    s = ptr32(sc)  # noqa: F821
    age = 0
    if (q & _Q_NONE) == 0:
        age = ((now - t + 0x20000000) & 0x3FFFFFFF) - 0x20000000
        if age < 0:
            age = 0
    if amp < 0:
        amp = 0
    s[0] = a
    s[1] = now
    s[2] = age
    s[3] = amp
    s[4] = q
    s[5] = st
    s[6] = n & 0xFF
    b[3] = seq
    w = 6
    i = 0
    while i < 7:
        v = s[i]
        if v < 0x80:
            b[w] = v
            w += 1
        elif v <= 0xFF:
            b[w] = 0xCC
            b[w + 1] = v
            w += 2
        elif v <= 0xFFFF:
            b[w] = 0xCD
            b[w + 1] = v >> 8
            b[w + 2] = v
            w += 3
        else:
            b[w] = 0xCE
            b[w + 1] = v >> 24
            b[w + 2] = v >> 16
            b[w + 3] = v >> 8
            b[w + 4] = v
            w += 5
        i += 1
    return w


@micropython.viper
def poll_take(body, p0: int, p1: int, addr: int, out) -> int:
    """A POLL's payload (SPEC 4.10) in body[p0:p1], as firmware.wire.poll_take_py reads it:
    an array of at least 5 ints, each in 0 .. 2**30 - 1 (any MessagePack int form), nothing
    after it, rounds 1..255, slot_us > 0. Returns this node's index in the address list (the
    first time ``addr`` is named) with out[0..4] = slot_us, first_us, late_us, rounds, the
    number of addresses; -1 if ``addr`` is not named, -2 if the POLL is malformed ("shape"),
    -3 if slot_us, first_us or late_us is 2**22 or more ("range"). ``out``: array('i') of 5."""
    b = ptr8(body)  # noqa: F821
    o = ptr32(out)  # noqa: F821
    if p0 >= p1:
        return -2
    h = b[p0]
    p = p0 + 1
    if h >= 0x90 and h <= 0x9F:
        cnt = h & 0x0F
    elif h == 0xDC and p0 + 3 <= p1:
        cnt = (b[p0 + 1] << 8) | b[p0 + 2]
        p = p0 + 3
    else:
        return -2
    if cnt < 5:
        return -2
    slot = 0
    first = 0
    late = 0
    rounds = 0
    k = -1
    i = 0
    while i < cnt:
        if p >= p1:
            return -2
        c = b[p]
        if c <= 0x7F:
            v = c
            p += 1
        elif c == 0xCC or c == 0xD0:
            if p + 2 > p1:
                return -2
            v = b[p + 1]
            if c == 0xD0 and v >= 0x80:
                return -2  # negative
            p += 2
        elif c == 0xCD or c == 0xD1:
            if p + 3 > p1:
                return -2
            if c == 0xD1 and b[p + 1] >= 0x80:
                return -2
            v = (b[p + 1] << 8) | b[p + 2]
            p += 3
        elif c == 0xCE or c == 0xD2 or c == 0xCF or c == 0xD3:
            if c == 0xCF or c == 0xD3:
                if p + 9 > p1:
                    return -2
                if (b[p + 1] | b[p + 2] | b[p + 3] | b[p + 4]) != 0:
                    return -2  # 2**32 or more, or negative
                p += 4
            elif p + 5 > p1:
                return -2
            if b[p + 1] >= 0x40:
                return -2  # 2**30 or more, or negative: not a small int
            v = (b[p + 1] << 24) | (b[p + 2] << 16) | (b[p + 3] << 8) | b[p + 4]
            p += 5
        else:
            return -2  # not a non-negative int
        if i == 0:
            slot = v
        elif i == 1:
            first = v
        elif i == 2:
            late = v
        elif i == 3:
            rounds = v
        elif v == addr and k < 0:
            k = i - 4
        i += 1
    if p != p1 or rounds < 1 or rounds > 255 or slot <= 0:
        return -2
    if k < 0:
        return -1
    if slot >= 0x400000 or first >= 0x400000 or late >= 0x400000:
        return -3
    o[0] = slot
    o[1] = first
    o[2] = late
    o[3] = rounds
    o[4] = cnt - 4
    return k
