"""Message kinds, field names, states, quality flags and error codes of the optiloc bus.

This module is the contract between firmware and host; protocol/SPEC.md documents every
field. Names may be added, never renamed. MicroPython-compatible (no typing, no f-strings).
"""

from protocol.errors import ShapeError, UnknownKind
from protocol.ticks import TICKS_MASK, TICKS_PERIOD, const  # noqa: F401 (re-exported)

PROTOCOL_VERSION = const(1)  # the discovery version: every node answers a v1 PING
PROTOCOL_V2 = const(2)        # POLL / BEARING2: slot polling, a positional BEARING
PROTOCOL_MAX = const(2)       # the newest version this side speaks
VERSIONS = (1, 2)

# Addresses
ADDR_HOST = const(0x00)
ADDR_MIN_NODE = const(0x01)
ADDR_MAX_NODE = const(0xFE)
ADDR_BROADCAST = const(0xFF)

# Binary angle units: a full turn is 2**24 counts; wrap is modular integer arithmetic.
BAU_BITS = const(24)
BAU_PER_TURN = const(1 << 24)
BAU_MASK = const((1 << 24) - 1)

# Requests (host -> node). Every addressed request gets exactly one reply; broadcasts none.
PING = const(0x01)
STATUS = const(0x02)
CONFIG = const(0x03)
HOME = const(0x04)
SCAN = const(0x05)
HINT = const(0x06)
GET_BEARING = const(0x07)
SYNC = const(0x08)  # broadcast only
POLL = const(0x09)  # v2, broadcast: the nodes it names answer in assigned slots
HINTS = const(0x0A)  # v2, broadcast, never answered: HINT for several nodes in one frame

# Replies (node -> host): request kind | 0x80.
REPLY_BIT = const(0x80)
PONG = const(0x81)
STATUS_REPLY = const(0x82)
CONFIG_ACK = const(0x83)
HOME_ACK = const(0x84)
SCAN_ACK = const(0x85)
HINT_ACK = const(0x86)
BEARING = const(0x87)
BEARING2 = const(0x89)  # v2: the compact BEARING, a reply to POLL in the node's slot
ERROR = const(0x7F)

KIND_NAMES = {
    PING: "PING", STATUS: "STATUS", CONFIG: "CONFIG", HOME: "HOME", SCAN: "SCAN",
    HINT: "HINT", GET_BEARING: "GET_BEARING", SYNC: "SYNC", POLL: "POLL", HINTS: "HINTS",
    PONG: "PONG", STATUS_REPLY: "STATUS_REPLY", CONFIG_ACK: "CONFIG_ACK",
    HOME_ACK: "HOME_ACK", SCAN_ACK: "SCAN_ACK", HINT_ACK: "HINT_ACK",
    BEARING: "BEARING", BEARING2: "BEARING2", ERROR: "ERROR",
}
#: The header version a kind is sent with (the v2 kinds need a v2 header; the others v1).
KIND_VERSION = {POLL: 2, BEARING2: 2, HINTS: 2}

# Node states (STATUS "st", BEARING "st").
ST_BOOT = const(0)
ST_HOMING = const(1)
ST_IDLE = const(2)
ST_SCANNING = const(3)
ST_TRACKING = const(4)
ST_LOST = const(5)
ST_FAULT = const(6)
STATE_NAMES = ("BOOT", "HOMING", "IDLE", "SCANNING", "TRACKING", "LOST", "FAULT")

# Bearing quality flags (BEARING "q"), a bit set; 0 = ok.
Q_OK = const(0)
Q_WEAK = const(1)
Q_SATURATED = const(2)
Q_MULTIPLE = const(4)
Q_NONE = const(8)  # no bearing measured yet / since LOST
Q_AMBIENT = const(16)  # an LED-off reading in the lobe was at the rail: ambient light saturates
Q_DISTURBED = const(32)  # samples in the lobe were dropped: the ambient light jumped (PWM)
Q_MISSED = const(64)  # samples in the lobe were never read: the node was busy (interpolated)

# Error codes (ERROR "c").
E_UNKNOWN_KIND = const(1)
E_BAD_FIELD = const(2)     # missing field, wrong type or wrong payload shape
E_OUT_OF_RANGE = const(3)  # CONFIG/HINT value outside its range; old value kept
E_BAD_STATE = const(4)     # command not valid in the current state
E_HOMING_FAILED = const(5)
E_VERSION = const(6)       # unsupported protocol version in the request header
E_INTERNAL = const(7)

# Field names (MessagePack map keys, kept short: the body is at most 250 bytes).
# PONG
F_FW = "fw"          # str, firmware version
F_PROTO = "proto"    # int, protocol version
F_SPT = "spt"        # int, (micro)steps per turn
F_ADDR = "addr"      # int, node address
F_BOOT = "boot"      # int, boot id (changes at every reset: the host detects reboots)
F_PMAX = "pmax"      # int, optional: the newest protocol version the node speaks (absent: 1)
F_TFIRST = "tfirst"  # int µs, optional: the shortest POLL first_us the node keeps (absent: 0)
F_TLATE = "tlate"    # int µs, optional: the POLL late_us the node needs (absent: 0)
# STATUS_REPLY
F_STATE = "st"       # int, ST_*
F_UPTIME = "up"      # int, ms since boot
F_ERRORS = "err"     # map of counter name -> int
F_LAST_ERROR = "le"  # int, last error code (0 none)
# CONFIG / CONFIG_ACK (any subset in CONFIG; the full config in CONFIG_ACK)
F_SECTOR = "sector"  # int, BAU, full width of a tracking sweep
F_SPEED = "speed"    # int, steps/s, maximum stepping rate
F_ACCEL = "accel"    # int, steps/s^2
F_THRESH = "thr"     # int, ADC counts, minimum lobe height (0 = from noise)
F_LOST_K = "lostk"   # int, missed sweeps before LOST
# HINT
F_ANGLE = "a"        # int, BAU in the node's stepper frame
F_RATE = "r"         # int, BAU/s (signed)
# BEARING
F_TIME = "t"         # int, node µs at the lobe centre, modulo 2**30 (MicroPython ticks period)
F_NOW = "now"        # int, node µs (mod 2**30) when the reply was built (node -> host clock)
F_AMP = "amp"        # int, peak amplitude, ADC counts (LED-on minus LED-off)
F_WIDTH = "w"        # int, lobe width, BAU
F_QUAL = "q"         # int, Q_* flags
F_MSEQ = "n"         # int, measurement sequence (increments per new bearing)
# SYNC
F_HOST_TIME = "ht"   # int, host µs (Unix epoch)
# ERROR
F_CODE = "c"         # int, E_*
F_TEXT = "m"         # str, short human-readable text
F_REQ_KIND = "k"     # int, optional: kind of the request that caused the error

# Node timestamps ("t", "now") are µs modulo 2**30: the period of MicroPython's ticks_us(),
# so they stay small ints (no heap allocation on the node). TICKS_MASK and TICKS_PERIOD are
# protocol.ticks' (imported above); its ticks_diff/ticks_add do the wrapped arithmetic.

REQUESTS = (PING, STATUS, CONFIG, HOME, SCAN, HINT, GET_BEARING, SYNC, POLL, HINTS)
REPLIES = (PONG, STATUS_REPLY, CONFIG_ACK, HOME_ACK, SCAN_ACK, HINT_ACK, BEARING, BEARING2,
           ERROR)

# v2 positional payloads (arrays of ints; SPEC 4.10, 4.11): the index of each element.
# POLL = [slot_us, first_us, late_us, rounds, addr_0, addr_1, ...]
P_SLOT = const(0)    # µs from one slot's start to the next's
P_FIRST = const(1)   # µs from the POLL's last byte to slot 0's start
P_LATE = const(2)    # µs a node may start after its slot's start; later, it skips the slot
P_ROUNDS = const(3)  # rounds: the list is answered this many times over
P_ADDRS = const(4)   # the first address; slot k of round r is addrs[k], at (r*N + k)*slot_us
POLL_MAX_NODES = const(200)
# BEARING2 = [a, now, age, amp, q, st, n]
B2_ANGLE = const(0)  # BAU, node stepper frame
B2_NOW = const(1)    # node µs mod 2**30 when the reply was built
B2_AGE = const(2)    # µs from the lobe centre to now (t = now - age); 0 with Q_NONE
B2_AMP = const(3)    # ADC counts
B2_QUAL = const(4)   # Q_* flags
B2_STATE = const(5)  # ST_*
B2_MSEQ = const(6)   # measurement sequence mod 256
B2_LEN = const(7)
# HINTS = [addr, a, r, addr, a, r, ...]: HINT's fields (4.6) for each node named
H_STRIDE = const(3)
HINTS_MAX_NODES = const(40)
#: kind -> (least elements, most elements, signed): the payload is an array of ints
#: (non-negative unless signed).
ARRAY_SHAPES = {POLL: (P_ADDRS + 1, P_ADDRS + POLL_MAX_NODES, False),
                BEARING2: (B2_LEN, B2_LEN, False),
                HINTS: (H_STRIDE, H_STRIDE * HINTS_MAX_NODES, True)}

# Payload shapes, checked by validate(). A field is (name, type). Every payload is a map.
T_INT = const(1)    # int (not bool)
T_STR = const(2)    # str
T_BOOL = const(3)   # bool
T_MAP = const(4)    # map of str -> int
T_LIST = const(5)   # array
TYPE_NAMES = {T_INT: "int", T_STR: "str", T_BOOL: "bool", T_MAP: "map", T_LIST: "array"}

CONFIG_FIELDS = (
    (F_SECTOR, T_INT), (F_SPEED, T_INT), (F_ACCEL, T_INT), (F_THRESH, T_INT), (F_LOST_K, T_INT),
)
_ACK = ((F_STATE, T_INT),)

# kind -> (required fields, optional fields, closed). closed: a field not listed is a shape
# error (CONFIG: a setting the node does not know must not be silently ignored); otherwise
# unknown fields are ignored so that newer peers can add optional fields.
SHAPES = {
    PING: ((), (), False),
    STATUS: ((), (), False),
    CONFIG: ((), CONFIG_FIELDS, True),
    HOME: ((), (), False),
    SCAN: ((), (), False),
    HINT: (((F_ANGLE, T_INT), (F_RATE, T_INT)), (), False),
    GET_BEARING: ((), (), False),
    SYNC: (((F_HOST_TIME, T_INT),), (), False),
    PONG: (((F_FW, T_STR), (F_PROTO, T_INT), (F_SPT, T_INT), (F_ADDR, T_INT), (F_BOOT, T_INT)),
           ((F_PMAX, T_INT), (F_TFIRST, T_INT), (F_TLATE, T_INT)), False),
    STATUS_REPLY: (((F_STATE, T_INT), (F_UPTIME, T_INT), (F_ERRORS, T_MAP),
                    (F_LAST_ERROR, T_INT)), (), False),
    CONFIG_ACK: (CONFIG_FIELDS, (), False),
    HOME_ACK: (_ACK, (), False),
    SCAN_ACK: (_ACK, (), False),
    HINT_ACK: (_ACK, (), False),
    BEARING: (((F_ANGLE, T_INT), (F_TIME, T_INT), (F_NOW, T_INT), (F_AMP, T_INT),
               (F_WIDTH, T_INT), (F_QUAL, T_INT), (F_MSEQ, T_INT), (F_STATE, T_INT)), (), False),
    ERROR: (((F_CODE, T_INT), (F_TEXT, T_STR)), ((F_REQ_KIND, T_INT),), False),
}


def kind_name(kind):
    """Name of a kind number, or its hex form if unknown."""
    name = KIND_NAMES.get(kind)
    return name if name is not None else "0x%02x" % kind


def is_known(kind):
    return kind in SHAPES or kind in ARRAY_SHAPES


def kind_version(kind):
    """The header version ``kind`` is sent with (1 for the v1 kinds and unknown ones)."""
    return KIND_VERSION.get(kind, PROTOCOL_VERSION)


def _type_ok(v, t):
    if t == T_INT:
        return isinstance(v, int) and v is not True and v is not False
    if t == T_STR:
        return isinstance(v, str)
    if t == T_BOOL:
        return v is True or v is False
    if t == T_LIST:
        return isinstance(v, list)
    if t == T_MAP:
        if not isinstance(v, dict):
            return False
        for k in v:
            x = v[k]
            if not isinstance(k, str) or not isinstance(x, int) or x is True or x is False:
                return False
        return True
    return False


def validate(kind, payload):
    """Check payload against the shape of kind; raise ShapeError (or UnknownKind).

    Types only: value ranges (e.g. an angle outside 0 .. 2**24-1) are the receiver's business
    (a node answers E_OUT_OF_RANGE).
    """
    arr = ARRAY_SHAPES.get(kind)
    if arr is not None:
        if not isinstance(payload, list):
            raise ShapeError("%s payload must be an array" % kind_name(kind))
        if not arr[0] <= len(payload) <= arr[1]:
            raise ShapeError("%s: %d elements, must be %d..%d" % (
                kind_name(kind), len(payload), arr[0], arr[1]))
        neg_ok = arr[2]
        for v in payload:
            # (type(v) is int first: a plain int, never a bool; the host checks 8 a bearing)
            if (type(v) is not int and not _type_ok(v, T_INT)) or (v < 0 and not neg_ok):
                raise ShapeError("%s: elements must be non-negative ints" % kind_name(kind))
        if kind == HINTS and len(payload) % H_STRIDE:
            raise ShapeError("HINTS: elements must come in threes (addr, a, r)")
        return
    shape = SHAPES.get(kind)
    if shape is None:
        raise UnknownKind("unknown kind 0x%02x" % kind)
    if not isinstance(payload, dict):
        raise ShapeError("%s payload must be a map" % kind_name(kind))
    required, optional, closed = shape
    for name, t in required:
        if name not in payload:
            raise ShapeError("%s: missing field %r" % (kind_name(kind), name))
        if not _type_ok(payload[name], t):
            raise ShapeError("%s: field %r must be %s" % (kind_name(kind), name, TYPE_NAMES[t]))
    for name, t in optional:
        if name in payload and not _type_ok(payload[name], t):
            raise ShapeError("%s: field %r must be %s" % (kind_name(kind), name, TYPE_NAMES[t]))
    if closed:
        for k in payload:
            ok = False
            for name, _ in required:
                if k == name:
                    ok = True
            for name, _ in optional:
                if k == name:
                    ok = True
            if not ok:
                raise ShapeError("%s: unknown field %r" % (kind_name(kind), k))
