"""MessagePack items written into a reply's body in place, for the node's replies
(firmware.commands): an int, pre-packed bytes, a pre-packed key and its int. The plain
functions here are the reference and what CPython and the WebAssembly port run; on a port with
a native emitter (rp2) ``put_int``, ``put_raw`` and ``put_kv`` are firmware.fastpack's machine
code instead (a reply 10x faster there: firmware/README.md). Each returns the index after what
it wrote, or -1 if it would not fit in ``len(buf)`` (nothing written then). Values are small
ints (|v| < 2**30: what the node sends), packed as msgpack packs them (shortest form).
"""

from protocol import minipack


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


try:  # machine code where the port has a native emitter (never on CPython, WebAssembly)
    from firmware.fastpack import put_int, put_kv, put_raw
except (ImportError, SyntaxError, ValueError):
    put_int = put_int_py
    put_raw = put_raw_py
    put_kv = put_kv_py
