"""optiloc frames: encode (host and firmware), decode (a pure framer: bytes in, frames out).

Wire layout (protocol/SPEC.md is the full contract)::

    wire  = COBS(body) 0x00
    body  = +---------+-----+-----+-----+------+-------------------+--------+
            | version | dst | src | seq | kind | payload (msgpack) | CRC-16 |
            +---------+-----+-----+-----+------+-------------------+--------+
              1 B       1 B   1 B   1 B   1 B    >= 1 B              2 B, big-endian
    CRC-16/CCITT-FALSE over version..payload; 8 <= len(body) <= 250.

encode_frame() builds wire bytes from a dict/list payload. FrameWriter is the firmware's
allocation-free encoder into preallocated buffers. FrameDecoder.feed() takes any chunk of the
byte stream and returns the complete frames in it; it keeps at most one encoded frame
(251 bytes) of state, counts what it drops, and raises nothing for bad input.
On CPython payloads go through the `msgpack` package when it is importable; otherwise (on
MicroPython) through protocol.minipack, which produces the same bytes.
"""

from protocol import cobs, minipack
from protocol.crc16 import TABLE, crc16, crc16_fast
from protocol.errors import (
    CrcError,
    FrameError,
    FrameTooLong,
    FrameTooShort,
    PayloadError,
    ShapeError,
    UnknownKind,
    VersionError,
)
from protocol.messages import (
    PROTOCOL_MAX,
    PROTOCOL_VERSION,
    is_known,
    kind_name,
    kind_version,
    validate,
)

try:
    import msgpack as _msgpack
except ImportError:
    _msgpack = None

try:  # machine code where the port has a native emitter (never on CPython, WebAssembly)
    from protocol.fastloops import frame_end as _nend
except (ImportError, SyntaxError, ValueError):
    _nend = None

HEADER_LEN = 5
CRC_LEN = 2
MIN_BODY = HEADER_LEN + 1 + CRC_LEN  # 8: a payload is at least one MessagePack byte
MAX_BODY = 250
MAX_ENCODED = cobs.max_encoded_len(MAX_BODY)  # 251
MAX_WIRE = MAX_ENCODED + 1  # 252, with the 0x00 delimiter
MAX_PAYLOAD = MAX_BODY - HEADER_LEN - CRC_LEN  # 243

# Reasons FrameDecoder counts (protocol.errors.*.reason).
REASONS = ("cobs", "short", "long", "crc", "version", "kind", "payload", "shape")
# Reasons that concern a frame whose CRC is good (its header can be trusted, so a node can
# answer it with ERROR); FrameDecoder(keep_invalid=True) delivers such frames.
ANSWERABLE = ("version", "kind", "payload", "shape")

CODEC = "msgpack" if _msgpack is not None else "minipack"


def _no_ext(code, data):
    raise PayloadError("MessagePack ext types are not supported (%d)" % code)


def packb(obj):
    """MessagePack bytes of obj (msgpack when available, else minipack; same bytes)."""
    if _msgpack is None:
        return minipack.packb(obj)
    try:
        return _msgpack.packb(obj)
    except Exception as e:
        raise PayloadError("cannot pack payload: %s" % e) from e


def unpackb(data, start=0, end=-1):
    """Decode exactly one MessagePack value from data[start:end]; PayloadError otherwise."""
    if end < 0:
        end = len(data)
    if _msgpack is None:
        return minipack.unpackb(data, start, end)
    try:
        return _msgpack.unpackb(
            bytes(data[start:end]), raw=False, strict_map_key=True, ext_hook=_no_ext,
            timestamp=0,
        )
    except PayloadError:
        raise
    except Exception as e:
        raise PayloadError("bad MessagePack: %s" % e) from e


class Frame:
    """One decoded frame.

    version, dst, src, seq, kind: header bytes. payload: the decoded MessagePack value
    (None when it could not be decoded). problem: None for a good frame, else the reason
    ("version", "kind", "payload", "shape") a CRC-valid frame is invalid; detail: why.
    """

    def __init__(self, version, dst, src, seq, kind, payload, problem=None, detail=None):
        self.version = version
        self.dst = dst
        self.src = src
        self.seq = seq
        self.kind = kind
        self.payload = payload
        self.problem = problem
        self.detail = detail

    @property
    def name(self):
        return kind_name(self.kind)

    def _key(self):
        return (self.version, self.dst, self.src, self.seq, self.kind, self.payload,
                self.problem)

    def __eq__(self, other):
        return isinstance(other, Frame) and self._key() == other._key()

    def __repr__(self):
        extra = "" if self.problem is None else ", problem=%r" % self.problem
        return "Frame(v%d %s dst=0x%02x src=0x%02x seq=%d %r%s)" % (
            self.version, self.name, self.dst, self.src, self.seq, self.payload, extra)


def end_frame_py(body, n, wire, table=None):
    """The end of a frame built in place: the CRC-16 of body[0:n] (header and payload) into
    body[n:n + 2], the COBS encoding of body[0:n + 2] into wire from 0, then the 0x00; returns
    the wire length (delimiter included), or -1 if body has no room for the CRC or wire none
    for the encoding and the delimiter (n + 4 bytes; n <= 250). ``table``: protocol.crc16's
    TABLE, which the machine code takes (unused here)."""
    if n < 0 or n + 2 > len(body) or n + 2 > 252 or n + 4 > len(wire):
        return -1
    c = crc16(body, 0, n)
    body[n] = c >> 8
    body[n + 1] = c & 0xFF
    m = cobs.encode_into(body, 0, n + CRC_LEN, wire, 0)
    wire[m] = 0
    return m + 1


# end_frame(body, n, wire, TABLE): protocol.fastloops' machine code on the rp2 port, called
# as it is (a plain wrapper around it cost ~100 µs a call there: firmware/README.md), else the
# plain function (same bytes: tests/firmware/test_viper_twins.py)
end_frame = _nend if _nend is not None else end_frame_py


def _check_byte(name, v):
    if not isinstance(v, int) or v is True or v is False or not 0 <= v <= 0xFF:
        raise FrameError("%s must be an int 0..255, got %r" % (name, v))


def wrap_body(body):
    """Wire bytes for header+payload bytes: append the CRC, COBS-encode, add 0x00.

    No length check (tests use it to build over-long frames); encode_frame checks.
    """
    c = crc16_fast(body)
    raw = bytearray(body)
    raw.append(c >> 8)
    raw.append(c & 0xFF)
    return cobs.encode(raw) + b"\x00"


def encode_frame(dst, src, seq, kind, payload, version=None, check=True):
    """Full wire bytes (including the trailing 0x00) of one frame.

    version: the header's protocol version; None = the kind's (2 for POLL and BEARING2, else 1).

    payload: a dict (every known kind) or list of MessagePack-able values. With check=True
    a payload of a known kind is validated (ShapeError); unknown kinds are encoded as given.
    Raises FrameTooLong if the body would exceed 250 bytes.
    """
    if version is None:
        version = kind_version(kind) if isinstance(kind, int) else PROTOCOL_VERSION
    _check_byte("version", version)
    _check_byte("dst", dst)
    _check_byte("src", src)
    _check_byte("seq", seq)
    _check_byte("kind", kind)
    if check and is_known(kind):
        validate(kind, payload)
    p = packb(payload)
    if HEADER_LEN + len(p) + CRC_LEN > MAX_BODY:
        raise FrameTooLong("%s body %d > %d bytes" % (
            kind_name(kind), HEADER_LEN + len(p) + CRC_LEN, MAX_BODY))
    return wrap_body(bytes((version, dst, src, seq, kind)) + p)


def _parse_body(body, m):
    """Frame from a decoded body[0:m]; raises FrameTooShort/CrcError for damaged bodies.

    A CRC-valid body always yields a Frame; its .problem tells if it is invalid.
    """
    if m < MIN_BODY:
        raise FrameTooShort("body of %d bytes < %d" % (m, MIN_BODY))
    c = crc16_fast(body, 0, m - CRC_LEN)
    if c != (body[m - 2] << 8) | body[m - 1]:
        raise CrcError("CRC mismatch")
    version = body[0]
    kind = body[4]
    f = Frame(version, body[1], body[2], body[3], kind, None)
    if not PROTOCOL_VERSION <= version <= PROTOCOL_MAX:
        f.problem = VersionError.reason
        f.detail = "protocol version %d, this side speaks %d..%d" % (
            version, PROTOCOL_VERSION, PROTOCOL_MAX)
        return f
    try:
        f.payload = unpackb(body, HEADER_LEN, m - CRC_LEN)
    except PayloadError as e:
        if is_known(kind):
            f.problem = e.reason
            f.detail = str(e)
            return f
    if not is_known(kind):  # checked first: a node answers E_UNKNOWN_KIND, not E_BAD_FIELD
        f.problem = UnknownKind.reason
        f.detail = "unknown kind 0x%02x" % kind
        return f
    try:
        validate(kind, f.payload)
    except ShapeError as e:
        f.problem = e.reason
        f.detail = str(e)
    return f


_PROBLEM_ERRORS = {
    VersionError.reason: VersionError,
    UnknownKind.reason: UnknownKind,
    PayloadError.reason: PayloadError,
    ShapeError.reason: ShapeError,
}


def decode_frame(wire, allow_invalid=False):
    """Decode exactly one frame from its wire bytes (trailing 0x00 optional).

    Raises the FrameError subclass for what is wrong; with allow_invalid=True a CRC-valid
    but invalid frame (unknown kind, bad version, payload or shape) is returned instead,
    with .problem set.
    """
    if not isinstance(wire, (bytes, bytearray, memoryview)):
        raise FrameError("decode_frame() takes bytes-like data")
    n = len(wire)
    if n and wire[n - 1] == 0:
        n -= 1
    if n > MAX_ENCODED:
        raise FrameTooLong("encoded frame of %d bytes > %d" % (n, MAX_ENCODED))
    body = bytearray(MAX_BODY)
    m = cobs.decode_into(wire, 0, n, body)
    f = _parse_body(body, m)
    if f.problem is not None and not allow_invalid:
        raise _PROBLEM_ERRORS[f.problem](f.detail)
    return f


class FrameDecoder:
    """Incremental decoder: feed(chunk) -> list of Frames completed by that chunk.

    Bytes between delimiters accumulate in a window of at most 251 bytes (the largest
    encoded frame); a longer run slides the window, keeping the newest bytes, so state is
    bounded and a frame after garbage with no 0x00 in it is still found. When the bytes
    before a delimiter do not decode, the decoder searches the window for a valid frame
    that ends at the delimiter (this recovers a good frame after a truncated one).

    Counters: ``frames`` (delivered), ``discarded`` (bytes, excluding 0x00 delimiters, that
    did not end up in a delivered frame), ``rejected[reason]`` (frames dropped, reasons in
    REASONS), ``flagged[reason]`` (invalid frames delivered with keep_invalid=True).

    keep_invalid: deliver CRC-valid frames with an unsupported version, unknown kind, bad
    MessagePack or wrong payload shape, with ``frame.problem`` set, instead of dropping
    them. A node uses it to answer such requests with ERROR; the host leaves it False.
    """

    def __init__(self, keep_invalid=False):
        self.keep_invalid = keep_invalid
        self._win = bytearray(MAX_ENCODED)
        self._body = bytearray(MAX_BODY)
        self._n = 0
        self._over = False
        self.frames = 0
        self.discarded = 0
        self.rejected = {}
        self.flagged = {}
        for r in REASONS:
            self.rejected[r] = 0
            self.flagged[r] = 0

    @property
    def buffered(self):
        """Bytes waiting for a delimiter (at most 251)."""
        return self._n

    def stats(self):
        """Counters as one dict: frames, discarded, rejected (nonzero), flagged (nonzero)."""
        rej = {}
        fl = {}
        for r in REASONS:
            if self.rejected[r]:
                rej[r] = self.rejected[r]
            if self.flagged[r]:
                fl[r] = self.flagged[r]
        return {"frames": self.frames, "discarded": self.discarded, "rejected": rej,
                "flagged": fl, "buffered": self._n}

    def reset(self):
        """Forget any partial frame (counters are kept)."""
        self.discarded += self._n
        self._n = 0
        self._over = False

    def feed(self, data):
        """Consume a chunk of the byte stream; return the frames it completed (maybe [])."""
        if not isinstance(data, (bytes, bytearray, memoryview)):
            raise FrameError("feed() takes bytes, bytearray or memoryview")
        out = []
        n = len(data)
        fast = not isinstance(data, memoryview)
        i = 0
        while i < n:
            if fast:
                j = data.find(b"\x00", i)
                if j < 0:
                    j = n
            else:
                j = i
                while j < n and data[j] != 0:
                    j += 1
            if j > i:
                self._append(data, i, j, fast)
            if j < n:
                self._end(out)
            i = j + 1
        return out

    def _append(self, data, i, j, fast):
        win = self._win
        cap = MAX_ENCODED
        w = self._n
        L = j - i
        if w + L <= cap:
            if fast:
                win[w:w + L] = data[i:j]
            else:
                for k in range(L):
                    win[w + k] = data[i + k]
            self._n = w + L
            return
        self._over = True
        drop = w + L - cap
        self.discarded += drop
        if drop >= w:
            s = j - cap  # keep data[j-cap:j]
            if fast:
                win[0:cap] = data[s:j]
            else:
                for k in range(cap):
                    win[k] = data[s + k]
        else:
            keep = w - drop
            for k in range(keep):
                win[k] = win[drop + k]
            if fast:
                win[keep:cap] = data[i:j]
            else:
                for k in range(L):
                    win[keep + k] = data[i + k]
        self._n = cap

    def _try(self, k, n):
        m = cobs.decode_into(self._win, k, n, self._body)
        return _parse_body(self._body, m)

    def _end(self, out):
        n = self._n
        over = self._over
        self._n = 0
        self._over = False
        if n == 0:
            return  # an idle delimiter (0x00 0x00 ...) is not an error
        frame = None
        reason = "long"
        if not over:
            try:
                frame = self._try(0, n)
            except FrameError as e:
                reason = e.reason
            if frame is not None:
                self._deliver(frame, n, out)
                return
        # Damaged or over-long: look for a good frame ending at this delimiter.
        win = self._win
        skipped = 0
        for k in range(1, n - MIN_BODY):
            # a body starts with the version byte, so its first COBS code is >= 2
            v = win[k + 1]
            if v < PROTOCOL_VERSION or v > PROTOCOL_MAX or win[k] < 2:
                continue
            if not cobs.check(win, k, n):
                continue
            try:
                frame = self._try(k, n)
            except FrameError:
                continue
            skipped = k
            break
        self.rejected[reason] += 1
        if frame is None:
            self.discarded += n
            return
        self.discarded += skipped
        self._deliver(frame, n - skipped, out)

    def _deliver(self, frame, nbytes, out):
        p = frame.problem
        if p is None:
            self.frames += 1
            out.append(frame)
        elif self.keep_invalid and p in ANSWERABLE:
            self.flagged[p] += 1
            out.append(frame)
        else:
            self.rejected[p] += 1
            self.discarded += nbytes


class FrameWriter:
    """Allocation-free frame encoder for the firmware: build one frame in place, then send.

        w = FrameWriter()                  # allocates every buffer once
        w.begin(dst, src, seq, kind)
        w.map_header(2); w.put_key(F_ANGLE); w.put_int(a); w.put_key(F_QUAL); w.put_int(q)
        # put_raw(b) copies pre-packed MessagePack (e.g. keys packed once: slightly faster)
        uart.write(w.finish())             # memoryview of the wire bytes incl. the 0x00

        n = w.tell(); n = packer(w.buf, n, ...); w.seek(n)   # items packed in place

    The put_* calls append MessagePack items exactly as msgpack would encode them (the
    caller gives the right counts to map_header/array_header). On MicroPython nothing here
    allocates for nil, bool, ints of up to 30 bits, ASCII str keys/values and bin. finish()
    returns one of the memoryviews made in __init__ (one per possible wire length, about
    20 bytes each: ~5 KB at max_body=250; pass a smaller max_body to save RAM). The view
    stays valid until the next begin(). Too much payload raises FrameTooLong.

    ``buf`` is the body (header, payload, room for the CRC): a caller's own packer may write
    items into it from ``tell()`` on and then ``seek()`` to where they end (the node's replies
    on the rp2 port, through firmware.pack's machine code: a put_* call costs hundreds of µs
    there); -1 (a packer's "did not fit") raises FrameTooLong.
    """

    def __init__(self, max_body=MAX_BODY):
        if not MIN_BODY <= max_body <= MAX_BODY:
            raise FrameError("max_body must be %d..%d" % (MIN_BODY, MAX_BODY))
        self._body = bytearray(max_body)
        self.buf = self._body
        self._cap = max_body - CRC_LEN
        self._wire = bytearray(cobs.max_encoded_len(max_body) + 1)
        mv = memoryview(self._wire)
        self._views = [mv[:i] for i in range(len(self._wire) + 1)]
        # the wire buffer and a view of each of its lengths, for a frame built in place in
        # another body and ended with end_frame into ``wire`` (the node's BEARING and ACKs:
        # firmware.commands); valid until this writer's next frame
        self.wire = self._wire
        self.views = self._views
        self._n = -1

    def begin(self, dst, src, seq, kind, version=PROTOCOL_VERSION):
        """Start a frame: writes the 5-byte header (seq is taken modulo 256)."""
        if not (0 <= dst <= 255 and 0 <= src <= 255 and 0 <= kind <= 255):
            raise FrameError("dst, src and kind must be 0..255")
        b = self._body
        b[0] = version
        b[1] = dst
        b[2] = src
        b[3] = seq & 0xFF
        b[4] = kind
        self._n = HEADER_LEN

    def tell(self):
        """Bytes of the frame so far (header and payload)."""
        # (the check written out, not self._room(): a call costs ~20 µs on the rp2 port, and
        # tell/seek/finish run on every reply the node sends)
        n = self._n
        if n < HEADER_LEN:
            raise FrameError("FrameWriter: begin() first")
        return n

    def seek(self, n):
        """The frame now ends at ``n`` (items written into ``buf`` from tell() on); -1 or
        beyond the payload's room: FrameTooLong."""
        if self._n < HEADER_LEN:
            raise FrameError("FrameWriter: begin() first")
        if n < self._n:
            if n < 0:
                raise self._full()
            raise FrameError("FrameWriter: seek back")
        if n > self._cap:
            raise self._full()
        self._n = n

    def _room(self):
        if self._n < HEADER_LEN:
            raise FrameError("FrameWriter: begin() first")

    def _full(self):
        self._n = -1
        return FrameTooLong("payload over %d bytes" % (self._cap - HEADER_LEN))

    def map_header(self, n):
        self._room()
        try:
            self._n = minipack.put_map_header(self._body, self._n, n)
        except IndexError:
            raise self._full() from None

    def array_header(self, n):
        self._room()
        try:
            self._n = minipack.put_array_header(self._body, self._n, n)
        except IndexError:
            raise self._full() from None

    def put_key(self, k):
        """A map key: a str constant, or its UTF-8 bytes (encoded as a MessagePack str)."""
        self.put_str(k)

    def put_str(self, s):
        self._room()
        try:
            self._n = minipack.put_str(self._body, self._n, s)
        except IndexError:
            raise self._full() from None

    def put_int(self, v):
        self._room()
        try:
            self._n = minipack.put_int(self._body, self._n, v)
        except IndexError:
            raise self._full() from None

    def put_bool(self, v):
        self._room()
        try:
            self._n = minipack.put_bool(self._body, self._n, v)
        except IndexError:
            raise self._full() from None

    def put_nil(self):
        self._room()
        try:
            self._n = minipack.put_nil(self._body, self._n)
        except IndexError:
            raise self._full() from None

    def put_bytes(self, b):
        self._room()
        try:
            self._n = minipack.put_bin(self._body, self._n, b)
        except IndexError:
            raise self._full() from None

    def put_raw(self, b):
        """Bytes that are already MessagePack (e.g. a key packed once with minipack.packb)."""
        self._room()
        try:
            self._n = minipack.put_raw(self._body, self._n, b)
        except IndexError:
            raise self._full() from None

    def put_float(self, v):
        """A float64 (allocates on MicroPython: floats are boxed there)."""
        self._room()
        try:
            self._n = minipack.put_float(self._body, self._n, v)
        except IndexError:
            raise self._full() from None

    def put(self, obj):
        """Any value of the MessagePack subset (dicts, lists...): convenient, may allocate."""
        self._room()
        try:
            self._n = minipack.pack_into(obj, self._body, self._n)
        except IndexError:
            raise self._full() from None

    def finish(self):
        """CRC + COBS into the wire buffer; return a memoryview of the wire bytes incl. 0x00."""
        n = self._n
        if n < HEADER_LEN:
            raise FrameError("FrameWriter: begin() first")
        if n == HEADER_LEN:
            raise FrameTooShort("FrameWriter: empty payload")
        if n > self._cap:
            raise self._full()
        m = end_frame(self._body, n, self._wire, TABLE)
        if m < 0:
            raise self._full()
        self._n = -1
        return self._views[m]
