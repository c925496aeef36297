"""Hostless mode: one board is the bus master for its neighbours (no Linux host). It brings
the beacon nodes up, polls them for bearings under the timing contract of protocol/SPEC.md
§1.1, fuses the bearings with the integer estimator (firmware/intpose.py, `mins-fixed-int`)
and prints one NDJSON POSE line per estimate on its USB serial port, in the daemon's format.

    master = Master(board, HOSTLESS)     # HOSTLESS: the dict node_config.py holds
    while True:
        master.poll(time.ticks_us())     # firmware/main.py runs this loop

HOSTLESS (written by ``python -m firmware.flash --hostless``, every number an int):

    nodes      bus addresses of the beacons, in beacon order             [1, 2, 3]
    beacons    their positions, Q16 grid units                           [[x, y], ...]
    headings   each beacon's heading offset, BAU (global = stepper + h)  [h, ...]
    r          the fixed R_c (r00, r01, r11), Q22 grid units²
    q          white-acceleration density, Q22 gu²/s³
    v0var      prior velocity variance, Q22 (gu/s)²
    rate_hz    GET_BEARING polls per node per second (50)
    max_age_us a bearing older than this joins no fix (150000)
    timeout_us reply timeout beyond the exchange's own air time (30000; SPEC §1.1)
    norm       "inf" (the seed's S) or "fro"
    byte_us    the bus's byte time, µs (from the board's baud rate if absent)

The bus (SPEC §1.1): one request in flight; a reply is matched by (src, seq, kind); the
master waits the request's and a 64-byte reply's air time + ``timeout_us`` before it gives
up; after a reply's last byte, or a timeout, it keeps the line quiet for T_guard = max(2 byte
times, 100 µs) before the next request. The master speaks as the host (src 0x00) and drives
DE only while it sends (firmware.board.Board.send: DE drops from a timer at the last stop
bit). Bring-up per node: PING until it answers, STATUS until it has homed (IDLE: SCAN it),
then GET_BEARING round-robin at ``rate_hz``; a node that fails 3 polls in a row is probed
again every 0.5 s; a BEARING reporting IDLE (a reset node) is answered with SCAN, one
reporting BOOT/HOMING sends the node back to waiting.

Clocks: each node's ticks are mapped to the master's as the daemon maps them
(host/daemon/clock.py): the node read ``now`` for its reply after the request's last stop bit
and before the reply's first start bit, so master − node ticks lies between the request's end
minus ``now`` and the reply's start (its completion time minus its air time) minus ``now``.
The master keeps the tightest of each bound (the largest lower, the smallest upper), each
leaking 4 µs per reply so a drifting crystal is followed (100 ppm at 25 replies/s), and takes
the middle. (Until session 10 it took the upper bound alone: every bearing's time then came
late by the least time a node takes from reading ``now`` to its reply's first start bit,
~1–2 ms on the emulated Pico.) Bounds that cross (a node's clock jumped) start again from the
reply's own. A bearing's lobe time ``t`` + offset is its time on the master.

Fusion, as the daemon's mins-fixed-int does it (host/daemon/fusion.py): every new bearing
(``n`` advanced, no Q_NONE/Q_MULTIPLE) is one epoch at its time (never before the last
epoch): the latest bearing of every beacon measured within ``max_age_us`` (global BAU: the
stepper angle + the heading; an older one turned to the epoch's time by the track's bearing
rate, its age to the update), predict, min-S pair fix, Joseph update with H = [I, −G] for the
turned bearings (firmware/intpose.py; the daemon's mins-fixed). A pose goes out once
the filter is valid and at least two beacons are live: ``status`` ok (all live) or degraded.

The POSE line has the daemon's fields (host/daemon/sinks.py Pose.to_dict): class, seq, time,
x, y, vx, vy, cov (4×4), method, status, age, beacons, pair, S. ``time`` is the master's
uptime in seconds (it has no Unix clock); numbers are decimal fractions made from the
integers (positions to 1e-6 gu, covariances to 1e-7 gu²; no floats on the board). At start
a VERSION line says what it is. Counters: ``requests``, ``timeouts``, ``bad`` (frames not
matching the request in flight), ``bearings``, ``poses``, per node ``polls``/``got``.
"""

import gc
import sys

from firmware.intpose import BAU_MASK, IntPose
from firmware.wire import HEADER_LEN, INT_OK, MapReader, RequestReader, encode_keys
from protocol import messages as M
from protocol.frames import FrameWriter
from protocol.ticks import TICKS_MASK, const, ticks_add, ticks_diff

_K_HINT = (M.F_ANGLE, M.F_RATE)

RELEASE = "optiloc-hostless 0.1.0"
METHOD = "mins-fixed-int"

PH_PROBE = const(0)     # PING until it answers
PH_WAIT = const(1)      # STATUS until it has homed
PH_TRACK = const(2)     # GET_BEARING
PH_SCAN = const(3)      # homed and idle: SCAN
OFFLINE_AFTER = const(3)
REPROBE_US = const(500000)
STATUS_US = const(100000)
GUARD_MIN_US = const(100)
LEAK_US = const(4)
_REPLY_AIR_BYTES = const(64)
HINT_US = const(250000)         # HINT a TRACKING node this often (the daemon's hint_interval_s)
SEARCH_HINT_US = const(50000)   # ... a SCANNING or LOST one
_ALIGN_LIM = const(64 << 16)    # align/hint only within 64 gu of a beacon (Q16) ...
_V_LIM = const(16 << 16)        # ... at speeds up to 16 gu/s ...
_R2_MIN = const(1 << 12)        # ... and beyond 0.25 gu of it (r² in Q16 gu²)
_RATE_LIM = const(205887)       # π rad/s in Q16 (the node's HINT rate limit: half a turn/s)
_CHUNK = const(64)
_CHUNKS = const(8)

_K_BEARING = encode_keys((M.F_ANGLE, M.F_TIME, M.F_NOW, M.F_QUAL, M.F_MSEQ, M.F_STATE))
_K_STATE = encode_keys((M.F_STATE,))
_REJECT_Q = M.Q_NONE | M.Q_MULTIPLE


def _q16(v, out):
    """Append the decimal of a Q16 value (6 places) to the list ``out``."""
    if v < 0:
        out.append("-")
        v = -v
    out.append("%d.%06d" % (v >> 16, ((v & 0xFFFF) * 15625 + 512) >> 10))


def _q22(v, out):
    """Append the decimal of a Q22 value (7 places): frac * 10**7 / 2**22 = frac * 78125 /
    2**15, with the fraction split in two so no product passes 2**30."""
    if v < 0:
        out.append("-")
        v = -v
    f = v & 0x3FFFFF
    a = (f >> 11) * 78125           # <= 2047 * 78125 < 2**28
    b = (f & 2047) * 78125          # < 2**28
    d = (a >> 4) + ((((a & 15) << 11) + b + 16384) >> 15)
    i = v >> 22
    if d >= 10000000:
        i += 1
        d -= 10000000
    out.append("%d.%07d" % (i, d))


def _bau(rate, age_us):
    """BAU turned in age_us (0 .. 10**6) at rate (Q16 rad/s, |rate| <= π·2**16): age in Q15
    s, the product (Q31) taken to Q20 rad in two 15-bit halves (<= π·2**20: no intermediate
    passes 2**30), then Q20 rad -> BAU: x 2**24 / (2π 2**20) = 2.5465 (163/64)."""
    f = (age_us * 512 + 7812) // 15625              # Q15 s, <= 2**15
    v = (((rate >> 15) * f) << 4) + (((rate & 32767) * f + 1024) >> 11)
    return (v * 163 + 32) >> 6


class Master:
    """The bus master and pose source of a hostless build (see the module docstring)."""

    def __init__(self, board, cfg, out=None):
        nodes = cfg["nodes"]
        n = len(nodes)
        if n < 2:
            raise ValueError("hostless: need at least 2 beacon nodes")
        for a in nodes:
            if not M.ADDR_MIN_NODE <= a <= M.ADDR_MAX_NODE:
                raise ValueError("hostless: node address %r is not 1..254" % (a,))
        if len(cfg["beacons"]) != n or len(cfg.get("headings", [0] * n)) != n:
            raise ValueError("hostless: one beacon position and heading per node")
        self.board = board
        self.nodes = list(nodes)
        self.n = n
        self.heading = list(cfg.get("headings", [0] * n))
        self.ip = IntPose(cfg["beacons"], cfg["r"], cfg["q"], cfg["v0var"],
                          cfg.get("norm", "inf"))
        self.out = out if out is not None else sys.stdout
        rate = cfg.get("rate_hz", 50)
        self.period_us = 1000000 // rate
        self.max_age_us = cfg.get("max_age_us", 150000)
        byte_us = cfg.get("byte_us", getattr(board, "byte_us", 87))
        self.byte_us = byte_us
        self.guard_us = max(2 * byte_us, GUARD_MIN_US)
        self.timeout_us = cfg.get("timeout_us", 30000)
        uart = board.uart
        self._any = uart.any
        self._readinto = uart.readinto
        self._send = board.send
        self._chunk = bytearray(_CHUNK)
        self.reader = RequestReader(None)
        self._map = MapReader()
        self._writer = FrameWriter()
        # per node
        self.phase = [PH_PROBE] * n
        self.due = [0] * n          # ticks: when the node is next asked
        self.fails = [0] * n
        self.polls = [0] * n
        self.got = [0] * n          # replies
        self.bearings_n = [-1] * n  # the node's last measurement seq
        self.off = [0] * n          # master ticks - node ticks (mod 2**30): the middle of
        self.off_lo = [0] * n       # the largest lower bound (request end - node now) and
        self.off_hi = [0] * n       # the smallest upper bound (reply start - node now)
        self.have_off = [False] * n
        self.th = [0] * n           # latest global bearing, BAU
        self.th_e = [0] * n         # the epoch's bearings (aligned to its time)
        self.age_e = [0] * n        # µs each was turned by (0: as measured)
        self.tb = [0] * n           # its time, master ticks
        self.have_b = [False] * n
        self.boot = [-1] * n
        self.a_raw = [0] * n        # latest stepper-frame bearing, BAU
        self.hint_due = [0] * n
        self.state = [-1] * n       # the node's last reported state
        self.hints = 0
        self.align = cfg.get("align", True)
        # the request in flight
        self.busy = False
        self.cur = -1
        self.kind = 0
        self.seq = 0
        self.req_end = 0            # ticks: the request's last stop bit, at the earliest
        self.deadline = 0
        self.quiet_until = 0
        self.rr = 0                 # round-robin start
        self._started = False
        # the estimator's clock
        self.t_epoch = 0
        self.have_epoch = False
        self.up_s = 0               # uptime of the last epoch: seconds + µs
        self.up_us = 0
        # counters
        self.requests = 0
        self.timeouts = 0
        self.bad = 0
        self.errors = 0             # ERROR replies
        self.bearings = 0
        self.poses = 0
        self.epoch_us = 0           # cost of the last epoch (board clock)
        self.cost_n = 0             # bearings handled since the last STATS line, and
        self.cost_sum = 0           # their cost: reply parsed -> epoch -> POSE line written
        self.cost_max = 0
        self.epoch_max = 0
        self.stats_us = cfg.get("stats_us", 1000000)
        self.stats_due = 0
        self._mem_free = getattr(gc, "mem_free", None)

    # ------------------------------------------------------------------ output
    def hello(self):
        """The VERSION line (printed once at start)."""
        self.out.write('{"class":"VERSION","release":"%s","method":"%s","nodes":[%s]}\n'
                       % (RELEASE, METHOD, ",".join("%d" % a for a in self.nodes)))

    def stats_line(self):
        """A STATS line: bus counters, per-node replies, and what a bearing costs here (µs:
        reply parsed -> epoch -> POSE written, mean and max since the last line; the epoch
        alone, max), free heap. Not a daemon class: clients skip it."""
        n = self.cost_n
        self.out.write(
            '{"class":"STATS","requests":%d,"timeouts":%d,"bad":%d,"errors":%d,'
            '"bearings":%d,"poses":%d,"hints":%d,"got":[%s],"bearing_us_mean":%d,'
            '"bearing_us_max":%d,"epoch_us_max":%d,"mem_free":%d}\n'
            % (self.requests, self.timeouts, self.bad, self.errors, self.bearings, self.poses,
               self.hints, ",".join("%d" % g for g in self.got),
               self.cost_sum // n if n else 0, self.cost_max, self.epoch_max,
               self._mem_free() if self._mem_free is not None else -1))
        self.cost_n = 0
        self.cost_sum = 0
        self.cost_max = 0
        self.epoch_max = 0

    def discard(self):
        """Read and drop what the UART holds (replies to nobody: set-up and grace time)."""
        chunk = self._chunk
        for _ in range(_CHUNKS * 16):
            k = self._any()
            if k <= 0:
                break
            k = self._readinto(chunk, k if k < _CHUNK else _CHUNK)
            if not k:
                break

    # ------------------------------------------------------------------ the loop
    def poll(self, now):
        """One pass: take what arrived, give up on a late reply, send the next request."""
        now &= TICKS_MASK
        if not self._started:  # every schedule counts from the first poll
            self._started = True
            for i in range(self.n):
                self.due[i] = now
            self.stats_due = now
            self.quiet_until = now
        if self._any() > 0:
            self._receive()
        if self.stats_us and ticks_diff(now, self.stats_due) >= 0:
            self.stats_due = ticks_add(now, self.stats_us)
            self.stats_line()
        if self.busy:
            if ticks_diff(now, self.deadline) < 0:
                return
            self.busy = False
            self.timeouts += 1
            self._failed(self.cur, now)
            self.quiet_until = ticks_add(now, self.guard_us)
            return
        if ticks_diff(now, self.quiet_until) < 0:
            return
        n = self.n
        best = -1
        for k in range(n):
            i = (self.rr + k) % n
            if ticks_diff(now, self.due[i]) >= 0:
                best = i
                break
        if best < 0:
            return
        self.rr = (best + 1) % n
        ph = self.phase[best]
        if ph == PH_TRACK:
            if self.ip.valid and ticks_diff(now, self.hint_due[best]) >= 0:
                if self._hint(best, now):
                    return
            self._request(best, M.GET_BEARING, now)
            self.due[best] = ticks_add(self.due[best], self.period_us)
            if ticks_diff(now, self.due[best]) > 0:  # fell behind: no burst to catch up
                self.due[best] = ticks_add(now, self.period_us)
        elif ph == PH_WAIT:
            self._request(best, M.STATUS, now)
            self.due[best] = ticks_add(now, STATUS_US)
        elif ph == PH_SCAN:
            self._request(best, M.SCAN, now)
            self.due[best] = ticks_add(now, STATUS_US)
        else:
            self._request(best, M.PING, now)
            self.due[best] = ticks_add(now, REPROBE_US)

    def _hint(self, i, now):
        """HINT node i with the filter's predicted bearing (stepper frame) and its rate, if
        the geometry allows; True if sent. The next one is due in HINT_US (TRACKING) or
        SEARCH_HINT_US (SCANNING, LOST)."""
        st = self.state[i]
        self.hint_due[i] = ticks_add(now, HINT_US if st == M.ST_TRACKING else SEARCH_HINT_US)
        rate = self._rate(i)
        if rate is None or not self.have_b[i]:
            return False
        # the bearing now = the last one + rate × its age (the lobe was measured at tb)
        age = ticks_diff(now, self.tb[i])
        if age < 0 or age > 1000000:
            return False
        a = (self.a_raw[i] + _bau(rate, age)) & BAU_MASK
        r = (rate * 163) >> 2  # Q16 rad/s -> BAU/s: x 2**24 / (2π 2**16) = 40.74 (163/4)
        self._send_request(i, M.HINT, now, a, r)
        self.hints += 1
        return True

    def _rate(self, i):
        """dθ_i/dt of the filter's state (Q16 rad/s): (d × v) / |d|², d = p − B_i; None out
        of the bounds that keep it in small ints (within 64 gu, 16 gu/s, beyond 0.25 gu)."""
        ip = self.ip
        x = ip.x
        dx = x[0] - ip.bx[i]
        dy = x[1] - ip.by[i]
        vx = x[2]
        vy = x[3]
        if (dx > _ALIGN_LIM or dx < -_ALIGN_LIM or dy > _ALIGN_LIM or dy < -_ALIGN_LIM
                or vx > _V_LIM or vx < -_V_LIM or vy > _V_LIM or vy < -_V_LIM):
            return None
        dx >>= 8                    # Q8: |d| <= 2**14, |v| <= 2**12
        dy >>= 8
        vx >>= 8
        vy >>= 8
        r2 = dx * dx + dy * dy      # Q16 gu², <= 2**29
        if r2 < _R2_MIN:
            return None
        c = dx * vy - dy * vx       # Q16 gu²/s, |c| <= 2**27
        while r2 >= 16384:          # r2 < 2**14 so the remainder's shift below stays small
            r2 >>= 1
            c >>= 1
        if r2 == 0:
            return None
        q0 = c // r2                # |c / r2| <= |v| / |d| <= 64 rad/s
        rate = (q0 << 16) + (((c - q0 * r2) << 16) // r2)
        if rate > _RATE_LIM:
            rate = _RATE_LIM
        elif rate < -_RATE_LIM:
            rate = -_RATE_LIM
        return rate

    def _request(self, i, kind, now):
        self._send_request(i, kind, now, -1, 0)

    def _send_request(self, i, kind, now, a, r):
        w = self._writer
        self.seq = (self.seq + 1) & 0xFF
        w.begin(self.nodes[i], M.ADDR_HOST, self.seq, kind)
        if kind == M.HINT:
            w.map_header(2)
            w.put_key(_K_HINT[0])
            w.put_int(a)
            w.put_key(_K_HINT[1])
            w.put_int(r)
        else:
            w.map_header(0)
        buf = w.finish()
        self.cur = i
        self.kind = kind
        self.busy = True
        air = (len(buf) + _REPLY_AIR_BYTES) * self.byte_us
        self.deadline = ticks_add(now, air + self.timeout_us)
        self.requests += 1
        self.polls[i] += 1
        # its bytes go out after this: the earliest its last stop bit can be
        self.req_end = ticks_add(self.board.ticks_us() & TICKS_MASK, len(buf) * self.byte_us)
        self._send(buf)

    def _failed(self, i, now):
        self.fails[i] += 1
        if self.fails[i] >= OFFLINE_AFTER and self.phase[i] != PH_PROBE:
            self.phase[i] = PH_PROBE
            self.have_b[i] = False
            self.due[i] = ticks_add(now, REPROBE_US)

    # ------------------------------------------------------------------ receive
    def _receive(self):
        rd = self.reader
        chunk = self._chunk
        for _ in range(_CHUNKS):
            k = self._any()
            if k <= 0:
                return
            k = self._readinto(chunk, k if k < _CHUNK else _CHUNK)
            if not k:
                return
            i = 0
            while i < k:
                i = rd.feed(chunk, i, k)
                if rd.ready:
                    rd.ready = False
                    self._frame()

    def _frame(self):
        rd = self.reader
        body = rd.body
        if body[1] != M.ADDR_HOST or body[2] == M.ADDR_HOST:
            return  # a request (ours heard back, or another master's): not a reply
        now = self.board.ticks_us() & TICKS_MASK
        i = self.cur
        kind = body[4]
        if (not self.busy or body[2] != self.nodes[i] or body[3] != self.seq
                or (kind != (self.kind | M.REPLY_BIT) and kind != M.ERROR)):
            self.bad += 1
            return
        self.busy = False
        self.quiet_until = ticks_add(now, self.guard_us)
        self.fails[i] = 0
        self.got[i] += 1
        if kind == M.ERROR:
            self.errors += 1
            if self.kind == M.SCAN:  # not homed after all (E_BAD_STATE): wait again
                self.phase[i] = PH_WAIT
            return
        r = self._map
        end = rd.size - 2
        if r.begin(body, HEADER_LEN, end) < 0:
            self.bad += 1
            return
        if kind == M.BEARING:
            b0 = self.bearings
            self._bearing(i, r, now, rd.size)
            if self.bearings != b0:
                c = ticks_diff(self.board.ticks_us(), now)
                self.cost_n += 1
                self.cost_sum += c
                if c > self.cost_max:
                    self.cost_max = c
        elif kind == M.PONG:
            self.phase[i] = PH_WAIT
            self.due[i] = now
        elif kind == M.STATUS_REPLY:
            st = self._state(r)
            if st == M.ST_IDLE:
                self.phase[i] = PH_SCAN
                self.due[i] = now
            elif st in (M.ST_SCANNING, M.ST_TRACKING, M.ST_LOST):
                self.phase[i] = PH_TRACK
                self.due[i] = now
        elif kind == M.SCAN_ACK:
            self.phase[i] = PH_TRACK
            self.due[i] = ticks_add(now, self.period_us)

    def _state(self, r):
        st = -1
        keys = _K_STATE
        for _ in range(16):
            if r.done():
                break
            k = r.key(keys)
            if k == 0 and r.read_int() == INT_OK:
                st = r.value
            elif k < -1 or not r.skip():
                break
        return st

    def _bearing(self, i, r, now, size):
        a = t = nw = q = mseq = st = -1
        keys = _K_BEARING
        for _ in range(16):
            if r.done():
                break
            k = r.key(keys)
            if k < 0:
                if k < -1 or not r.skip():
                    self.bad += 1
                    return
                continue
            if r.read_int() != INT_OK:
                self.bad += 1
                return
            v = r.value
            if k == 0:
                a = v
            elif k == 1:
                t = v
            elif k == 2:
                nw = v
            elif k == 3:
                q = v
            elif k == 4:
                mseq = v
            else:
                st = v
        if a < 0 or t < 0 or nw < 0 or q < 0 or mseq < 0 or st < 0:
            self.bad += 1
            return
        self.state[i] = st
        if st == M.ST_IDLE:  # reset and homed again: scan
            self.phase[i] = PH_SCAN
            self.due[i] = now
            self.have_b[i] = False
            return
        if st == M.ST_BOOT or st == M.ST_HOMING or st == M.ST_FAULT:
            self.phase[i] = PH_WAIT
            self.have_b[i] = False
            return
        # clock map: the reply's first byte began (size + COBS + delimiter) byte times ago
        began = ticks_add(now, -(size + 2) * self.byte_us)
        hi = (began - nw) & TICKS_MASK
        lo = (self.req_end - nw) & TICKS_MASK
        if self.have_off[i]:
            h = ticks_add(self.off_hi[i], LEAK_US)
            if ticks_diff(hi, h) < 0:
                h = hi
            g = ticks_add(self.off_lo[i], -LEAK_US)
            if ticks_diff(lo, g) > 0:
                g = lo
            if ticks_diff(h, g) >= 0:
                hi, lo = h, g
        self.off_hi[i] = hi  # (bounds that cross: this reply's own)
        self.off_lo[i] = lo
        self.have_off[i] = True
        self.off[i] = ticks_add(lo, ticks_diff(hi, lo) // 2)
        if q & _REJECT_Q or mseq == self.bearings_n[i]:
            self.bearings_n[i] = mseq
            return
        self.bearings_n[i] = mseq
        tb = (t + self.off[i]) & TICKS_MASK
        if ticks_diff(tb, now) > 0:  # a lobe after the reply that reports it: not a time
            self.bad += 1
            return
        if self.have_b[i] and ticks_diff(tb, self.tb[i]) <= 0:
            return
        self.th[i] = (a + self.heading[i]) & BAU_MASK
        self.a_raw[i] = a
        self.tb[i] = tb
        self.have_b[i] = True
        self.bearings += 1
        self._epoch(tb, now)

    # ------------------------------------------------------------------ fusion
    def _epoch(self, tb, now):
        if not self.have_epoch:
            self.t_epoch = tb
            self.have_epoch = True
            self.up_s = tb // 1000000
            self.up_us = tb % 1000000
            dt = 0
        else:
            dt = ticks_diff(tb, self.t_epoch)
            if dt < 0:
                dt = 0  # never predict backwards: the epoch is at the last one's time
            else:
                self.t_epoch = tb
                us = self.up_us + dt
                while us >= 1000000:
                    us -= 1000000
                    self.up_s += 1
                self.up_us = us
        fresh = 0
        live = 0
        t_e = self.t_epoch
        ip = self.ip
        th = self.th_e
        ages = self.age_e
        for j in range(self.n):
            th[j] = self.th[j]
            ages[j] = 0
            if self.have_b[j]:
                age = ticks_diff(t_e, self.tb[j])
                if age <= self.max_age_us:
                    fresh |= 1 << j
                    live += 1
                    if age > 0 and self.align and ip.valid:
                        # the bearing as it would be at the epoch's time, by the filter's
                        # bearing rate (the float mins-fixed's `align`, to first order)
                        rate = self._rate(j)
                        if rate is not None:
                            th[j] = (th[j] + _bau(rate, age)) & BAU_MASK
                            ages[j] = age
        t0 = self.board.ticks_us()
        # the ages: the update's H = [I, −G] (the fix moves with the velocity the turn used)
        ip.epoch(dt, th, fresh, ages)
        self.epoch_us = ticks_diff(self.board.ticks_us(), t0)
        if self.epoch_us > self.epoch_max:
            self.epoch_max = self.epoch_us
        if ip.valid and live >= 2:
            self._pose(fresh, live, now)

    def _pose(self, fresh, live, now):
        ip = self.ip
        self.poses += 1
        x = ip.x
        P = ip.P
        o = ["{\"class\":\"POSE\",\"seq\":%d,\"time\":%d.%06d,\"x\":" % (
            self.poses, self.up_s, self.up_us)]
        _q16(x[0], o)
        o.append(",\"y\":")
        _q16(x[1], o)
        o.append(",\"vx\":")
        _q16(x[2], o)
        o.append(",\"vy\":")
        _q16(x[3], o)
        o.append(",\"cov\":[")
        for r in range(4):
            o.append("[" if r == 0 else "],[")
            for c in range(4):
                if c:
                    o.append(",")
                _q22(P[4 * r + c], o)
        age = ticks_diff(now, self.t_epoch)
        if age < 0:
            age = 0
        o.append("]],\"method\":\"%s\",\"status\":\"%s\",\"age\":%d.%06d,\"beacons\":["
                 % (METHOD, "ok" if live == self.n else "degraded", age // 1000000,
                    age % 1000000))
        first = True
        for j in range(self.n):
            if (fresh >> j) & 1:
                o.append("%d" % self.nodes[j] if first else ",%d" % self.nodes[j])
                first = False
        o.append("]")
        if ip.pair_i >= 0:
            o.append(",\"pair\":[%d,%d],\"S\":" % (self.nodes[ip.pair_i], self.nodes[ip.pair_j]))
            s = ip.s  # Q12 gu/rad: to six places as Q16
            _q16(s << 4, o)
        o.append("}\n")
        self.out.write("".join(o))
