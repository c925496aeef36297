"""MessagePack items written into a reply's body in place, for the node's replies
(firmware.commands): an int, a short text, pre-packed bytes, a pre-packed key and its int, a
map of ints with its keys packed once (``map_ints``: a BEARING's or an ACK's whole payload in
one call), a BEARING2's whole payload (``bearing2``: one call, built when a POLL is taken). The
plain functions here are the reference and what CPython and the WebAssembly port run; on a port
with a native emitter (rp2) they are firmware.fastpack's machine code instead (a reply 10x
faster there: firmware/README.md). Each returns the index after what it wrote, or -1 if it
would not fit in ``len(buf)``. Values are small ints (|v| < 2**30: what the node sends), packed
as msgpack packs them (shortest form).
"""

from protocol import minipack
from protocol.messages import Q_NONE
from protocol.ticks import TICKS_HALF, TICKS_MASK


def put_int_py(buf, n, v):
    """The int ``v`` at buf[n]."""
    if n < 0 or n + 5 > len(buf):
        return -1
    return minipack.put_int(buf, n, v)


def put_raw_py(buf, n, src):
    """The bytes ``src`` (already MessagePack) at buf[n]."""
    k = len(src)
    if n < 0 or n + k > len(buf):
        return -1
    for i in range(k):
        buf[n + i] = src[i]
    return n + k


def put_kv_py(buf, n, key, v):
    """A packed key and the int ``v`` after it (a map entry) at buf[n]."""
    if n < 0 or n + len(key) + 5 > len(buf):
        return -1
    return minipack.put_int(buf, put_raw_py(buf, n, key), v)


def put_str_py(buf, n, s):
    """The ASCII text ``s`` (fewer than 32 characters) at buf[n] as a fixstr; -1 if it does
    not fit or is longer."""
    k = len(s)
    if k > 31 or n < 0 or n + 1 + k > len(buf):
        return -1
    return minipack.put_str(buf, n, s)


def map_ints_py(buf, n, keys, sc, k):
    """A map's ``k`` entries at buf[n]: the packed short-string keys ``keys`` back to back
    (fixstr, 1 + length bytes each), each followed by its int ``sc[j]``; the index after them,
    or -1 if they do not fit (a part may have been written)."""
    p = 0
    for j in range(k):
        if p >= len(keys):
            return -1
        kl = 1 + (keys[p] & 0x1F)
        if n < 0 or n + kl + 5 > len(buf):
            return -1
        for i in range(kl):
            buf[n + i] = keys[p + i]
        n = minipack.put_int(buf, n + kl, sc[j])
        p += kl
    return n


def bearing2_py(body, sc, seq, a, now, t, amp, q, st, n):
    """A BEARING2's payload in ``body`` after its preset 6 bytes (header, fixarray header):
    ``seq`` at body[3], then a, now, age (now - t, at least 0; 0 with Q_NONE), amp (at least
    0), q, st, n mod 256; the index after them. ``sc`` is the machine code's scratch (unused)."""
    age = 0
    if not q & Q_NONE:
        age = ((now - t + TICKS_HALF) & TICKS_MASK) - TICKS_HALF
        if age < 0:
            age = 0
    body[3] = seq & 0xFF
    w = minipack.put_int(body, 6, a)
    w = minipack.put_int(body, w, now)
    w = minipack.put_int(body, w, age)
    w = minipack.put_int(body, w, amp if amp > 0 else 0)
    w = minipack.put_int(body, w, q)
    w = minipack.put_int(body, w, st)
    return minipack.put_int(body, w, n & 0xFF)


try:  # machine code where the port has a native emitter (never on CPython, WebAssembly)
    from firmware.fastpack import bearing2, map_ints, put_int, put_kv, put_raw, put_str
except (ImportError, SyntaxError, ValueError):
    map_ints = map_ints_py
    put_str = put_str_py
    put_int = put_int_py
    put_raw = put_raw_py
    put_kv = put_kv_py
    bearing2 = bearing2_py
