"""The node's receive side of the bus, allocation-free: frames out of a byte stream, and a
reader for the small MessagePack maps requests carry.

RequestReader keeps the bytes since the last 0x00 in a preallocated window (one encoded
frame, 251 bytes; a longer run keeps its newest bytes). At a delimiter it COBS-decodes the
window into a preallocated body, checks length and CRC-16, and, if the whole window is not a
good frame, looks inside it for a good frame ending at the delimiter (garbage before a frame
costs nothing but the garbage). A node's reader skips other nodes' frames after their first
three bytes (see RequestReader). It uses protocol.cobs and protocol.crc16 on explicit bounds
(crc16_fast: C on CPython, the allocation-free table loop on MicroPython) and raises
nothing: bad input only increments a counter (``cobs``, ``short``, ``long``, ``crc``), the
same reasons protocol.frames.FrameDecoder counts on the host.

MapReader walks a MessagePack map in the body: keys are compared with preencoded byte
strings, ints are read without building big ints (a value beyond MicroPython's small-int
range is reported as out of range, not decoded). Any other shape is an error the node
answers with E_BAD_FIELD. The payload shapes are those of protocol.messages.SHAPES.
"""

from protocol import cobs
from protocol.crc16 import TABLE, crc16_fast
from protocol.messages import ADDR_BROADCAST, PROTOCOL_MAX, PROTOCOL_VERSION
from protocol.ticks import const

MAX_BODY = const(250)
MAX_ENCODED = const(251)
HEADER_LEN = const(5)
MIN_BODY = const(8)
_DELIMITER = b"\x00"

try:  # machine code where the port has a native emitter (never on CPython, WebAssembly)
    from protocol.fastloops import copy_span as _ncopy
    from protocol.fastloops import frame_try as _ntry
except (ImportError, SyntaxError, ValueError):
    _ncopy = _ntry = None

# poll_take() results besides this node's index (>= 0)
POLL_NOT_ASKED = const(-1)
POLL_SHAPE = const(-2)
POLL_RANGE = const(-3)
_POLL_TIME_MAX = const(1 << 22)  # µs: a POLL's slot_us, first_us, late_us are below (4.2 s)

# MapReader.read_int() results
INT_OK = const(0)
INT_WRONG_TYPE = const(1)
INT_HUGE = const(2)  # an int, but outside +-2**30


class RequestReader:
    """feed(buf, i, n) consumes buf[i:n] up to the end of the first complete good frame and
    returns the index after what it consumed; ``ready`` is then True and ``body[0:size]``
    holds header + payload + CRC. Counters in ``errors`` (a dict made once).

    accept: the node's address, or None (every good frame is delivered). With an address, a
    frame whose header (its first three encoded bytes: the COBS code, the version, the dst)
    names another node or the host is skipped: its bytes up to the next delimiter are
    neither copied nor checked, and it is counted in ``skipped`` (not in ``frames``; a
    skipped run longer than a frame counts as ``long``). On a shared bus most of the bytes
    are the other nodes' replies (a BEARING is 57), and on the rp2 port copying a byte costs
    ~30 µs and checking a 57-byte frame's CRC ~1.7 ms (measured on the emulated Pico), which
    would delay the stepper. The price: a frame for this node glued without a delimiter
    behind garbage that itself looks like another node's header is lost with the garbage."""

    def __init__(self, accept=None):
        self.win = bytearray(MAX_ENCODED)
        self.body = bytearray(MAX_BODY)
        self.accept = accept
        self.n = 0
        self.over = False
        self.skipping = False
        self.ready = False
        self.size = 0
        self.frames = 0
        self.skipped = 0
        self.discarded = 0
        self.errors = {"cobs": 0, "short": 0, "long": 0, "crc": 0}
        self.bad = 0  # damaged runs, all reasons together
    def _foreign(self):
        """True if the window's first three bytes are a header for another node."""
        win = self.win
        v = win[1]
        if v < PROTOCOL_VERSION or v > PROTOCOL_MAX:
            return False
        c = win[0]
        if c == 2:
            return True  # dst is the zero the first block ends in: the host
        if c < 3:
            return False
        dst = win[2]
        return dst != self.accept and dst != ADDR_BROADCAST

    def feed(self, buf, i, n):
        win = self.win
        w = self.n
        check = self.accept is not None
        while i < n:
            j = buf.find(_DELIMITER, i, n)  # the scan is the interpreter's, not a loop here
            end = n if j < 0 else j
            if self.skipping:  # another node's frame: count its bytes, copy nothing
                w += end - i
                i = end
            while i < end:
                if w >= MAX_ENCODED:
                    # no delimiter for a whole frame's length: slide, keep the newest bytes
                    self.over = True
                    half = MAX_ENCODED >> 1
                    for k in range(MAX_ENCODED - half):
                        win[k] = win[half + k]
                    self.discarded += half
                    w = MAX_ENCODED - half
                stop = end if end - i <= MAX_ENCODED - w else i + MAX_ENCODED - w
                if check and w < 3 and not self.over:
                    if stop > i + 3 - w:
                        stop = i + 3 - w  # up to the header's dst, then decide
                if _ncopy is not None:
                    w = _ncopy(win, w, buf, i, stop)  # (a byte a runtime call otherwise)
                else:
                    for k in range(i, stop):
                        win[w] = buf[k]
                        w += 1
                i = stop
                if check and w == 3 and not self.over and self._foreign():
                    self.skipping = True
                    w += end - i
                    i = end
            if j < 0:
                break
            i = j + 1
            self.n = w
            if self.skipping:
                self.skipping = False
                self.n = 0
                if w > MAX_ENCODED:
                    self.bad += 1
                    self.errors["long"] += 1
                    self.discarded += w
                else:
                    self.skipped += 1
                w = 0
                continue
            if self._end():
                return i
            w = 0
        self.n = w
        return n

    def _end(self):
        n = self.n
        over = self.over
        self.n = 0
        self.over = False
        if n == 0:
            return False  # idle delimiters are not errors
        if not over:
            r = self._try(0, n)
            if r == 0:
                return True
        else:
            r = 3
        # damaged: a good frame may still end here (after garbage or a truncated frame)
        win = self.win
        k = 1
        while k < n - MIN_BODY:
            v = win[k + 1]
            if (win[k] >= 2 and PROTOCOL_VERSION <= v <= PROTOCOL_MAX
                    and cobs.check(win, k, n)):
                if self._try(k, n) == 0:
                    self._count(r)
                    self.discarded += k
                    return True
            k += 1
        self._count(r)
        self.discarded += n
        return False

    def _count(self, r):
        self.bad += 1
        e = self.errors
        if r == 1:
            e["cobs"] += 1
        elif r == 2:
            e["short"] += 1
        elif r == 3:
            e["long"] += 1
        else:
            e["crc"] += 1

    def _try(self, k, n):
        """0 if win[k:n] is a good frame (then body/size are set), else a reason 1..4."""
        win = self.win
        if _ntry is not None:  # the same checks in one call of machine code
            m = _ntry(win, k, n, self.body, TABLE)
            if m < 0:
                return -m
            self.size = m
            self.ready = True
            self.frames += 1
            return 0
        if not cobs.check(win, k, n):
            return 1
        # decoded size: at most n - k - 1 (the first code byte is overhead)
        if n - k - 1 > MAX_BODY + 1:
            return 3
        m = _decode(win, k, n, self.body)
        if m < 0:
            return 3
        if m < MIN_BODY:
            return 2
        body = self.body
        if crc16_fast(body, 0, m - 2) != ((body[m - 2] << 8) | body[m - 1]):
            return 4
        self.size = m
        self.ready = True
        self.frames += 1
        return 0


def _decode(src, start, end, dst):
    """COBS-decode a checked src[start:end] into dst; -1 if it does not fit."""
    cap = len(dst)
    i = start
    o = 0
    while i < end:
        c = src[i]
        nxt = i + c
        i += 1
        if o + (nxt - i) > cap:
            return -1
        for k in range(i, nxt):
            dst[o] = src[k]
            o += 1
        i = nxt
        if c < 0xFF and i < end:
            if o >= cap:
                return -1
            dst[o] = 0
            o += 1
    return o


def encode_keys(names):
    """Preencoded keys for MapReader.key(): a tuple of bytes (made once, at start-up)."""
    out = []
    for s in names:
        out.append(s.encode())
    return tuple(out)


class MapReader:
    """Walks one MessagePack map in buf[pos:end]; state in attributes, nothing allocated.

        r.begin(buf, pos, end)  -> number of entries, or -1 if not exactly one map
        r.array_begin(buf, pos, end) -> number of elements, or -1 if not an array
        r.key(keys)             -> index in keys, -1 unknown key, -2 malformed
        r.read_int()            -> INT_OK (value in r.value), INT_WRONG_TYPE, INT_HUGE
        r.skip()                -> True if a scalar value was skipped
        r.low30()               -> low 30 bits of an unsigned int (SYNC's host µs)
    """

    def __init__(self):
        self.buf = None
        self.pos = 0
        self.end = 0
        self.value = 0

    def begin(self, buf, pos, end):
        self.buf = buf
        self.end = end
        if pos >= end:
            return -1
        b = buf[pos]
        if 0x80 <= b <= 0x8F:
            self.pos = pos + 1
            return b & 0x0F
        if b == 0xDE and pos + 3 <= end:
            self.pos = pos + 3
            return (buf[pos + 1] << 8) | buf[pos + 2]
        return -1

    def array_begin(self, buf, pos, end):
        """Like begin() for an array: its number of elements, or -1."""
        self.buf = buf
        self.end = end
        if pos >= end:
            return -1
        b = buf[pos]
        if 0x90 <= b <= 0x9F:
            self.pos = pos + 1
            return b & 0x0F
        if b == 0xDC and pos + 3 <= end:
            self.pos = pos + 3
            return (buf[pos + 1] << 8) | buf[pos + 2]
        return -1

    def done(self):
        return self.pos == self.end

    def key(self, keys):
        buf = self.buf
        p = self.pos
        if p >= self.end:
            return -2
        b = buf[p]
        if 0xA0 <= b <= 0xBF:
            n = b & 0x1F
            p += 1
        elif b == 0xD9 and p + 2 <= self.end:
            n = buf[p + 1]
            p += 2
        else:
            return -2
        if p + n > self.end:
            return -2
        self.pos = p + n
        for j in range(len(keys)):
            k = keys[j]
            if len(k) != n:
                continue
            same = True
            for q in range(n):
                if k[q] != buf[p + q]:
                    same = False
                    break
            if same:
                return j
        return -1

    def read_int(self):
        buf = self.buf
        p = self.pos
        end = self.end
        if p >= end:
            return INT_WRONG_TYPE
        b = buf[p]
        if b <= 0x7F:
            self.value = b
            self.pos = p + 1
            return INT_OK
        if b >= 0xE0:
            self.value = b - 0x100
            self.pos = p + 1
            return INT_OK
        if 0xCC <= b <= 0xCF:
            n = 1 << (b - 0xCC)
            signed = False
        elif 0xD0 <= b <= 0xD3:
            n = 1 << (b - 0xD0)
            signed = True
        else:
            return INT_WRONG_TYPE
        if p + 1 + n > end:
            return INT_WRONG_TYPE
        self.pos = p + 1 + n
        p += 1
        if n <= 2:
            v = buf[p] if n == 1 else (buf[p] << 8) | buf[p + 1]
            if signed and buf[p] >= 0x80:
                v -= 0x100 if n == 1 else 0x10000
            self.value = v
            return INT_OK
        # 4 or 8 bytes: the value must fit in +-2**30 (MicroPython's small ints)
        lo = p + n - 4  # the low 4 bytes
        neg = signed and buf[p] >= 0x80
        ext = 0xFF if neg else 0x00
        for q in range(p, lo):
            if buf[q] != ext:
                return INT_HUGE
        top = buf[lo]
        if neg:
            if top < 0xC0:
                return INT_HUGE
        elif top >= 0x40:
            return INT_HUGE
        v = ((top & 0x3F) << 24) | (buf[lo + 1] << 16) | (buf[lo + 2] << 8) | buf[lo + 3]
        if neg:
            v = (v - 0x20000000) - 0x20000000
        self.value = v
        return INT_OK

    def low30(self):
        """Low 30 bits of an unsigned int value (of any width); -1 if not an unsigned int."""
        buf = self.buf
        p = self.pos
        end = self.end
        if p >= end:
            return -1
        b = buf[p]
        if b <= 0x7F:
            self.pos = p + 1
            return b
        if not 0xCC <= b <= 0xCF:
            return -1
        n = 1 << (b - 0xCC)
        if p + 1 + n > end:
            return -1
        v = 0
        for q in range(n):
            v = ((v & 0x3FFFFF) << 8) | buf[p + 1 + q]
        self.pos = p + 1 + n
        return v

    def skip(self):
        """Skip one scalar value (nil, bool, int, float, str, bin); False otherwise."""
        buf = self.buf
        p = self.pos
        end = self.end
        if p >= end:
            return False
        b = buf[p]
        if b <= 0x7F or b >= 0xE0 or b in (0xC0, 0xC2, 0xC3):
            n = 1
        elif 0xA0 <= b <= 0xBF:
            n = 1 + (b & 0x1F)
        elif 0xCC <= b <= 0xCF:
            n = 1 + (1 << (b - 0xCC))
        elif 0xD0 <= b <= 0xD3:
            n = 1 + (1 << (b - 0xD0))
        elif b == 0xCA:
            n = 5
        elif b == 0xCB:
            n = 9
        elif b == 0xC4 or b == 0xD9:
            if p + 2 > end:
                return False
            n = 2 + buf[p + 1]
        elif b == 0xC5 or b == 0xDA:
            if p + 3 > end:
                return False
            n = 3 + ((buf[p + 1] << 8) | buf[p + 2])
        else:
            return False
        if p + n > end:
            return False
        self.pos = p + n
        return True


_poll_reader = MapReader()


def poll_take_py(body, p0, p1, addr, out):
    """A POLL's payload (SPEC 4.10) in body[p0:p1]: an array of at least 5 ints, each in
    0 .. 2**30 - 1, nothing after it, rounds 1..255, slot_us > 0. Returns this node's index in
    the address list (the first time ``addr`` is named), with out[0..4] = slot_us, first_us,
    late_us, rounds, the number of addresses; POLL_NOT_ASKED if ``addr`` is not named,
    POLL_SHAPE if the POLL is malformed, POLL_RANGE if a time is 2**22 µs or more. The plain
    reference of firmware.fastpack.poll_take (machine code on the rp2 port, where this walk
    cost ~1.3 ms)."""
    mp = _poll_reader
    n = mp.array_begin(body, p0, p1)
    if n < 5:
        return POLL_SHAPE
    slot = first = late = rounds = 0
    k = -1
    for i in range(n):
        if mp.read_int() != INT_OK or mp.value < 0:
            return POLL_SHAPE
        v = mp.value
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
    if not mp.done() or not 1 <= rounds <= 255 or slot <= 0:
        return POLL_SHAPE
    if k < 0:
        return POLL_NOT_ASKED
    if slot >= _POLL_TIME_MAX or first >= _POLL_TIME_MAX or late >= _POLL_TIME_MAX:
        return POLL_RANGE
    out[0] = slot
    out[1] = first
    out[2] = late
    out[3] = rounds
    out[4] = n - 4
    return k


try:  # machine code where the port has a native emitter (never on CPython, WebAssembly)
    from firmware.fastpack import poll_take
except (ImportError, SyntaxError, ValueError):
    poll_take = poll_take_py
