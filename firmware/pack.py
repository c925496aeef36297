"""MessagePack items written into a reply's body in place, for the node's replies
(firmware.commands): an int, pre-packed bytes, a pre-packed key and its int, a BEARING2's whole
payload (``bearing2``: one call, built when a POLL is taken). The plain functions here are the
reference and what CPython and the WebAssembly port run; on a port with a native emitter (rp2)
``put_int``, ``put_raw`` and ``put_kv`` are firmware.fastpack's machine code instead (a reply
10x faster there: firmware/README.md), and so is ``bearing2``. Each returns the index after what
it wrote, or -1 if it would not fit in ``len(buf)`` (nothing written then). Values are small
ints (|v| < 2**30: what the node sends), packed as msgpack packs them (shortest form).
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
    from firmware.fastpack import bearing2, put_int, put_kv, put_raw
except (ImportError, SyntaxError, ValueError):
    put_int = put_int_py
    put_raw = put_raw_py
    put_kv = put_kv_py
    bearing2 = bearing2_py
